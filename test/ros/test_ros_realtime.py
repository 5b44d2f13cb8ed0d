"""``rt_priority`` / ``cpu_affinity`` on real node processes: every thread under SCHED_FIFO on the
CPUs asked, the valve watchdog (thread and process) above the loop; and the OS refusing (the child
started without CAP_SYS_NICE / CAP_IPC_LOCK and with RLIMIT_RTPRIO 0): one warning line, the
normal scheduler, a clean stop."""
from __future__ import annotations

import ctypes
import os
import resource
import signal
import subprocess
import time
from pathlib import Path

import pytest

from rostest_helpers import node_cmd

pytestmark = pytest.mark.ros

PLANT = "pneumatic_sim.nodes.plant_node"
REFERENCE = "pneumatic_control.nodes.reference_node"
PR_CAPBSET_DROP, CAP_IPC_LOCK, CAP_SYS_NICE = 24, 14, 23


def _drop_rights() -> None:  # (preexec_fn: in the child, before exec)
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_IPC_LOCK, CAP_SYS_NICE):  # root's exec gets only the bounding set
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0 and os.geteuid() == 0:
            raise OSError(ctypes.get_errno(), "PR_CAPBSET_DROP")


def _start(module: str, args: list[str], env: dict[str, str], log: Path, **kw) -> subprocess.Popen:
    # (not the fork server: it cannot run a preexec_fn)
    return subprocess.Popen(node_cmd(module, *args), env=env, stdout=subprocess.DEVNULL,
                            stderr=open(log, "w"), **kw)


def _wait_line(p: subprocess.Popen, log: Path, text: str, timeout: float = 90.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = [ln for ln in log.read_text().splitlines() if text in ln]
        if found:
            return found[0]
        assert p.poll() is None, log.read_text()
        time.sleep(0.1)
    pytest.fail(f"no {text!r} line within {timeout} s: {log.read_text()}")


def _stop(p: subprocess.Popen, log: Path) -> str:
    p.send_signal(signal.SIGINT)
    try:
        p.wait(timeout=30)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
    out = log.read_text()
    assert p.returncode == 0 and "Traceback" not in out, out
    return out


def _threads(pid: int) -> dict[int, tuple[int, int, set[int]]]:
    """TID -> (policy, priority, CPUs) of every thread of ``pid``."""
    out = {}
    for t in os.listdir(f"/proc/{pid}/task"):
        tid = int(t)
        try:
            out[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority,
                        set(os.sched_getaffinity(tid)))
        except ProcessLookupError:
            pass
    return out


def _children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def _rt_allowed() -> bool:
    r = subprocess.run(["python3", "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"],
                       capture_output=True)
    return r.returncode == 0


@pytest.mark.parametrize("prio, watchdog_line", [
    (10, None),
    (25, "rt_priority 25 >= watchdog_rt_priority 20: the valve's watchdog does not preempt the loop"),
])
def test_every_thread_runs_sched_fifo_on_the_cpus_and_the_watchdog_above(node_env, tmp_path, prio, watchdog_line):
    if not _rt_allowed():
        pytest.skip("SCHED_FIFO not permitted here (no CAP_SYS_NICE)")
    cpu = str(max(os.sched_getaffinity(0)))
    log = tmp_path / "plant.log"
    p = _start(PLANT, ["-p", f"rt_priority:={prio}", "-p", f"cpu_affinity:={cpu}"], node_env, log)
    try:
        line = _wait_line(p, log, "real-time:")
        threads = _threads(p.pid)
        watchdog_prios = [os.sched_getparam(c).sched_priority for c in _children(p.pid)]
    finally:
        out = _stop(p, log)
    assert f"SCHED_FIFO {prio} with mlockall, CPUs {cpu}" in line, line
    assert len(threads) > 5 and all(c == {int(cpu)} for _, _, c in threads.values()), threads
    assert all(pol == os.SCHED_FIFO for pol, _, _ in threads.values()), threads
    prios = sorted(pr for _, pr, _ in threads.values())
    if watchdog_line is None:  # the valve watchdog thread kept its 20, every other thread has 10
        assert prios.count(20) == 1 and set(prios) == {10, 20}, prios
        assert "kept higher" in line and "at 20" in line, line
        assert "watchdog_rt_priority" not in out, out
    else:
        assert set(prios) == {prio}, prios
        assert sum(watchdog_line in ln for ln in out.splitlines()) == 1, out
    assert watchdog_prios == [20]  # the valve's watchdog process: its own priority


def test_a_refused_priority_is_one_warning_and_the_normal_scheduler(node_env, tmp_path):
    log = tmp_path / "reference.log"
    p = _start(REFERENCE, ["-p", "rt_priority:=10"], node_env, log, preexec_fn=_drop_rights)
    try:
        _wait_line(p, log, "warning: real-time settings refused")
        threads = _threads(p.pid)
    finally:
        out = _stop(p, log)
    warnings = [ln for ln in out.splitlines() if "warning" in ln]
    assert warnings == [
        "reference_node: warning: real-time settings refused: mlockall (Operation not permitted: no "
        "CAP_IPC_LOCK and RLIMIT_MEMLOCK 0); SCHED_FIFO priority 10 (Operation not permitted: no "
        "CAP_SYS_NICE and RLIMIT_RTPRIO below the priority (root or CAP_SYS_NICE needed)); running "
        "with the normal scheduler"], out
    assert threads and all(pol == os.SCHED_OTHER for pol, _, _ in threads.values()), threads


def test_graph_node_takes_the_largest_priority_of_its_nodes(node_env, tmp_path):
    """The composed process: one priority for every thread (the largest its nodes were given),
    said in one line; the watchdog thread keeps its higher one."""
    if not _rt_allowed():
        pytest.skip("SCHED_FIFO not permitted here (no CAP_SYS_NICE)")
    params = tmp_path / "rt.yaml"
    params.write_text("/**/plant_node:\n  ros__parameters:\n    rt_priority: 5\n"
                      "/**/controller_node:\n  ros__parameters:\n    rt_priority: 10\n    cpu_affinity: '0'\n"
                      "/**/eso_node:\n  ros__parameters:\n    cpu_affinity: '0'\n"
                      "/**/reference_node:\n  ros__parameters:\n    cpu_affinity: '0'\n")
    log = tmp_path / "graph.log"
    p = _start("pneumatic_control.nodes.graph_node", ["--params-file", str(params)], node_env, log)
    try:
        line = _wait_line(p, log, "real-time:")
        threads = _threads(p.pid)
    finally:
        out = _stop(p, log)
    notes = [ln for ln in out.splitlines() if "differs between the nodes" in ln]
    assert notes == ["graph_node: rt_priority differs between the nodes (5, 0, 0, 10): the process takes "
                     "the largest, 10; cpu_affinity differs between the nodes: the process takes their "
                     "union, all CPUs"], out
    assert "SCHED_FIFO 10 with mlockall" in line and "CPUs" not in line, line
    prios = sorted(pr for pol, pr, _ in threads.values() if pol == os.SCHED_FIFO)
    assert len(prios) == len(threads) and prios.count(20) == 1 and set(prios) == {10, 20}, threads
