"""pneumatic_control.nodes.realtime and the process values of run_node: CPU lists, the one
priority / CPU set of a composed process, and the OS applying or REFUSING SCHED_FIFO for real (in a
forked child that drops its own rights first)."""
from __future__ import annotations

import json
import os
import resource
import threading

import pytest

from pneumatic_control.nodes.params import CPU_AFFINITY, RT_PRIORITY, process_realtime
from pneumatic_control.nodes.realtime import (apply_realtime, check_cpu_affinity, format_cpus,
                                              parse_cpu_list, present_cpus, thread_ids)

NOBODY = 65534


@pytest.mark.parametrize("text, cpus", [
    ("0", {0}), ("1", {1}), ("0,1", {0, 1}), ("0-1", {0, 1}), (" 0 - 3 ", {0, 1, 2, 3}),
    ("0-1,3", {0, 1, 3}), ("2,0", {0, 2}),
])
def test_cpu_lists(text, cpus):
    assert parse_cpu_list(text) == cpus
    assert parse_cpu_list(format_cpus(cpus)) == cpus


@pytest.mark.parametrize("text, match", [
    ("a", "is not a CPU list"), ("0,", "is not a CPU list"), ("-1", "is not a CPU list"),
    ("0-", "is not a CPU list"), ("1.5", "is not a CPU list"), ("3-1", "the range 3-1 is empty"),
])
def test_bad_cpu_lists_are_refused(text, match):
    with pytest.raises(ValueError, match=match):
        parse_cpu_list(text)
    reason = CPU_AFFINITY.check(text)
    assert reason is not None and reason.startswith("cpu_affinity ") and match.split()[-1] in reason


def test_cpus_not_present_are_refused_and_present_ones_taken():
    absent = max(present_cpus()) + 1
    assert f"CPU {absent} not present" in check_cpu_affinity(f"0,{absent}")
    assert CPU_AFFINITY.check(format_cpus(present_cpus())) is None
    assert CPU_AFFINITY.check("") is None
    assert "above its range" in RT_PRIORITY.check(100)


@pytest.mark.parametrize("values, prio, cpus, note", [
    ([(0, "")], 0, None, None),
    ([(10, "0"), (10, "0")], 10, {0}, None),
    ([(10, "0"), (30, "0")], 30, {0}, "rt_priority differs between the nodes (10, 30): the process takes the largest, 30"),
    ([(5, "0"), (5, "1")], 5, {0, 1}, "cpu_affinity differs between the nodes: the process takes their union, 0-1"),
    ([(5, "0"), (5, "")], 5, None, "cpu_affinity differs between the nodes: the process takes their union, all CPUs"),
])
def test_a_composed_process_takes_the_largest_priority_and_the_union_of_cpus(values, prio, cpus, note):
    got = process_realtime([{"rt_priority": p, "cpu_affinity": c} for p, c in values])
    assert got == (prio, None if cpus is None else frozenset(cpus), note)


def _in_child(body) -> dict:
    """Run ``body()`` (returns a JSON-able dict) in a forked child; its result."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # (the child: never back into pytest)
        code = 0
        try:
            os.close(r)
            out = json.dumps(body()).encode()
        except BaseException as exc:  # noqa: BLE001 (reported to the parent)
            out, code = json.dumps({"error": repr(exc)}).encode(), 1
        os.write(w, out)
        os._exit(code)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    os.waitpid(pid, 0)
    res = json.loads(data)
    assert "error" not in res, res["error"]
    return res


def _policies() -> dict[str, list[int]]:
    return {str(t): [os.sched_getscheduler(t), os.sched_getparam(t).sched_priority] for t in thread_ids()}


def _with_helper_thread(body):
    """``body()`` while a second thread of the process exists (the settings are per thread)."""
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    try:
        return body()
    finally:
        stop.set()
        t.join()


def _drop_rights() -> None:
    """No real-time priority allowed, no locked memory, and (as root) no capabilities."""
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))
    if os.geteuid() == 0:
        os.setgid(NOBODY)
        os.setuid(NOBODY)  # (all capabilities go with uid 0)


def test_a_refusal_is_one_warning_and_the_normal_scheduler():
    def body():
        _drop_rights()
        res = _with_helper_thread(lambda: (apply_realtime(priority=10, cpus=None), _policies()))
        return {"warning": res[0].warning(), "fifo": res[0].fifo, "policies": res[1]}

    got = _in_child(body)
    assert not got["fifo"]
    assert got["warning"] == (
        "real-time settings refused: mlockall (Operation not permitted: no CAP_IPC_LOCK and "
        "RLIMIT_MEMLOCK 0); SCHED_FIFO priority 10 (Operation not permitted: no CAP_SYS_NICE and "
        "RLIMIT_RTPRIO below the priority (root or CAP_SYS_NICE needed)); running with the normal scheduler")
    assert len(got["policies"]) >= 2
    assert all(pol == [os.SCHED_OTHER, 0] for pol in got["policies"].values()), got["policies"]


def _rt_allowed() -> bool:
    def body():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            return {"ok": True}
        except OSError:
            return {"ok": False}

    return _in_child(body)["ok"]


def test_every_thread_gets_the_priority_and_the_cpus_and_a_higher_one_is_kept():
    if not _rt_allowed():
        pytest.skip("SCHED_FIFO not permitted here (no CAP_SYS_NICE)")
    cpu = min(os.sched_getaffinity(0))

    def body():
        started, stop = threading.Event(), threading.Event()
        tid: list[int] = []

        def watchdog():  # (like the valve's watchdog thread: its own higher priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))
            tid.append(threading.get_native_id())
            started.set()
            stop.wait()

        t = threading.Thread(target=watchdog, daemon=True)
        t.start()
        started.wait(10)
        res = apply_realtime(priority=10, cpus=frozenset({cpu}))
        later = threading.Thread(target=lambda: tid.append(os.sched_getparam(0).sched_priority))
        later.start()
        later.join()
        out = {"warning": res.warning(), "kept": {str(k): v for k, v in res.kept.items()},
               "policies": _policies(), "cpus": {str(t): sorted(os.sched_getaffinity(t)) for t in thread_ids()},
               "watchdog": tid[0], "later": tid[1], "locked": res.locked}
        stop.set()
        t.join()
        return out

    got = _in_child(body)
    wd = str(got["watchdog"])
    assert got["warning"] is None and got["locked"]
    assert got["kept"] == {wd: 20}
    assert got["policies"].pop(wd) == [os.SCHED_FIFO, 20]
    assert got["policies"] and all(p == [os.SCHED_FIFO, 10] for p in got["policies"].values())
    assert got["later"] == 10  # (a thread created afterwards inherits it)
    assert all(c == [cpu] for c in got["cpus"].values())
