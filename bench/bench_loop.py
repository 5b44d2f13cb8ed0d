"""Loop timing, CPU and tracking of the ROS 2 graph, side by side in one run (not a test).

    unshare -n sh -c 'ip link set lo up && exec .venv/bin/python bench/bench_loop.py'     (make bench-loop)
    .venv/bin/python bench/bench_loop.py --duration 20 --repeats 2 --graphs 3 --json

In one run, on the same machine state, one after the other:

1. the machine itself (``--baseline`` s, no ROS): a bare Python loop sleeping to absolute 5 ms
   deadlines, and how often it wakes up more than 2.5 ms late. A virtual machine whose vCPUs are
   descheduled by the host shows stalls there that no ROS setting can remove;
2. the graph alone, each layout: its processes started as ``ros2 run`` starts them, with no harness
   and no reader outside (nothing subscribes to a topic from another process): the CPU of the
   graph itself (% of one core) and its plant's own account of the commands (late, latency);
3. real time, one graph: four node processes (``separate``) and the composed ``graph_node``
   (``composed``; one process, one hot loop), ``--repeats`` each: measurement rate, command latency
   p50/p99/max, late commands (missed the next tick), RMSE over ROS / offline RMSE (same case and
   seed), CPU of the graph's processes (% of one core, during the run); then one graph beside a
   recorder and ``--listeners`` topic listeners, and beside ``--busy`` busy loops (normal
   scheduler, then ``--busy-rt-priority``);
4. real time, ``--graphs`` graphs side by side (namespaces ``/cyl_1`` ... on one domain), each
   layout: first as ``ros2 run`` starts them, no reader outside (each plant's own account: the
   goal), then with the harness reading every topic of each (its monitor, in this process, takes
   every message of every graph: a measuring instrument that costs the graphs their CPU, INFO);
5. lockstep on simulated time, each layout: loop time of the run (first measurement to last
   command), times real time, and the RMSE difference from the offline run (0 when exact);
6. the overload row (``--overload-graphs`` graphs of four processes with a recorder each; last,
   as its load takes minutes to drain).

Then the goals (docs/ROS.md), PASS/MISS. Every figure is printed with its unit, with the machine line
and the command; ``--json`` adds all of them as JSON.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import re
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pneumatic_control.cli.run import add_realtime_arguments  # noqa: E402
from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_control.core.simulate import simulate  # noqa: E402
from pneumatic_control.harness import run_graph  # noqa: E402
from pneumatic_control.harness.graph import COMPOSED_MODULE, NODE_MODULES  # noqa: E402
from pneumatic_control.nodes.env import isolated_env, pick_domain_id  # noqa: E402

LAYOUTS = ("separate", "composed")


def machine() -> str:
    return (f"{platform.node()}: {os.cpu_count()} cores (nproc), {platform.machine()}, "
            f"Python {platform.python_version()}, {platform.platform()}")


def sleep_baseline(seconds: float, period: float = 0.005) -> dict[str, float]:
    """Wake-up lateness of a bare ``time.sleep`` loop at absolute deadlines ``t0 + k period``.

    Returns:
        p50/p99/max lateness (ms), how many wake-ups were more than 2.5 ms / 10 ms late, and the
        fraction more than 2.5 ms late (``late_fraction``, comparable with late commands).
    """
    n = max(1, int(round(seconds / period)))
    t0 = time.monotonic()
    late = []
    for k in range(1, n + 1):
        target = t0 + k * period
        d = target - time.monotonic()
        if d > 0:
            time.sleep(d)
        late.append(time.monotonic() - target)
    late.sort()
    pick = lambda q: late[min(n - 1, int(q * n))]  # noqa: E731
    over = sum(x > 0.0025 for x in late)
    return {"wakeups": n, "late_p50_ms": 1e3 * pick(0.5), "late_p99_ms": 1e3 * pick(0.99),
            "late_max_ms": 1e3 * late[-1], "over_2_5_ms": over, "over_10_ms": sum(x > 0.010 for x in late),
            "late_fraction": over / n}


def row_of(res: Any, offline_rmse: float) -> dict[str, Any]:
    """The figures of one run."""
    t = res.timing
    return {"namespace": res.namespace, "rate_hz": t.get("rate_hz"), "latency_p50_ms": t.get("latency_p50_ms"),
            "latency_p99_ms": t.get("latency_p99_ms"), "latency_max_ms": t.get("latency_max_ms"),
            "late_fraction": t.get("late_fraction"), "late_commands": t.get("late_commands"),
            "lost_commands": t.get("lost_commands"), "commands": t.get("timing_rows"),
            "stalls": t.get("stalls"), "rmse_ros_m": res.metrics["rmse_m"], "rmse_ratio": res.metrics["rmse_m"] / offline_rmse,
            "rmse_diff_m": res.metrics["rmse_m"] - offline_rmse, "cpu_percent": res.cpu_percent,
            "cpu": dict(res.cpu), "loop_s": res.loop_s, "wall_s": res.wall_s, "clean_stop": res.clean_stop,
            "watchdog_trips": watchdog_trips(res), "overload": list(res.overload),
            "stop_margin_m": stop_margin(res), "stop_speed_mps": stop_approach(res)[0],
            "moving_margin_m": stop_approach(res)[1]}


def watchdog_trips(res: Any) -> int:
    """Trips of the plant's valve watchdog (its summary line at shutdown), -1 if not found."""
    m = re.search(r"watchdog tripped (\d+) times", res.plant_summary)
    return int(m.group(1)) if m else -1


def stop_margin(res: Any) -> float:
    """m between the piston's furthest position (the plant's truth) and its end stop (0: contact)."""
    half = get_scenario(res.case).plant.half_stroke
    pos = [row.position for _, row in res.samples.get("plant/truth", [])]
    return half - max(abs(p) for p in pos) if pos else float("nan")


#: m/s: a piston moving slower than this is creeping (at 0 V the valve's centre leakage lets a
#: differential cylinder drift at a few mm/s); within this distance of a stop, m, it touches it
CREEP_SPEED, CONTACT = 0.02, 0.001


def stop_approach(res: Any) -> tuple[float, float]:
    """(fastest speed towards a stop within ``CONTACT`` of it, m/s (0 if it never came there);
    closest it came to a stop while moving towards it faster than ``CREEP_SPEED``, m), from the
    plant's truth; NaNs without it."""
    half = get_scenario(res.case).plant.half_stroke
    rows = [row for _, row in res.samples.get("plant/truth", [])]
    if not rows:
        return float("nan"), float("nan")
    hits = [abs(r.velocity) for r in rows if abs(r.position) >= half - CONTACT and r.position * r.velocity > 0]
    moving = [half - abs(r.position) for r in rows if r.position * r.velocity > CREEP_SPEED * abs(r.position)]
    return max(hits, default=0.0), min(moving, default=half)


@contextlib.contextmanager
def beside(*, listeners: int = 0, busy: int = 0, domain: int, namespace: str = "/") -> Iterator[None]:
    """``listeners`` topic_listener.py processes (a user's ``ros2 topic echo``/``hz``) on the graph's
    domain and ``busy`` busy loops (``while True: pass``, normal priority) for the block."""
    env = isolated_env(domain)
    procs = [subprocess.Popen([sys.executable, str(Path(__file__).with_name("topic_listener.py")),
                               "--namespace", namespace], env=env, stdout=subprocess.DEVNULL)
             for _ in range(listeners)]
    procs += [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
    try:
        if listeners:
            time.sleep(3.0)  # (their start: an interpreter and rclpy each, before the graph's)
        yield
    finally:
        for p in procs:
            p.send_signal(signal.SIGINT if p.args[1] != "-c" else signal.SIGKILL)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def fmt_row(label: str, r: dict[str, Any]) -> str:
    return (f"{label:<28} rate {r['rate_hz']:8.2f} Hz | latency p50 {r['latency_p50_ms']:6.3f} p99 "
            f"{r['latency_p99_ms']:7.3f} max {r['latency_max_ms']:7.2f} ms | late {int(r['late_commands'])}/"
            f"{int(r['commands'])} ({100 * r['late_fraction']:.3f} %), lost {int(r['lost_commands'])} | RMSE ROS/offline "
            f"{r['rmse_ratio']:.4f} | CPU {r['cpu_percent']:.1f} % of a core | watchdog trips {r['watchdog_trips']}")


def run_side_by_side(graphs: int, a: argparse.Namespace, composed: bool, lockstep: bool = False, *,
                     domain: int | None = None, record: bool = False, rt_priority: int | None = None,
                     first: tuple[float, float] | None = None, ends: list[int] | None = None) -> list[Any]:
    """``graphs`` runs at once, namespaces /cyl_1 ... on one domain; their RunResults.

    ``record``: each with a recorder (bags in a temporary directory); ``rt_priority``: instead of
    ``--rt-priority``; ``first = (duration, head start)``: graph 1 runs that long and the others
    start that many s after it (a load that comes and goes; each of them gives up if it has no
    measurement within 3x its duration, 60 s at least); ``ends``: filled with the system clock
    (ns) at which each graph's processes were stopped, run or not."""
    domain = pick_domain_id() if domain is None else domain
    out: list[Any] = [None] * graphs
    stopped = [0] * graphs
    tmp = tempfile.TemporaryDirectory(prefix="bench_loop_bags_") if record else None
    prio = a.rt_priority if rt_priority is None else rt_priority

    def one(i: int) -> None:
        try:
            if first is not None and i > 0:  # (one start a second: 25 interpreters starting at once
                time.sleep(first[1] + 2 * (i - 1))  # on 2 cores took longer than the harness waits)
            out[i] = run_graph(a.case, a.controller, duration=first[0] if first is not None and i == 0 else a.duration,
                               seed=a.seed, composed=composed,
                               lockstep=lockstep, namespace=f"/cyl_{i + 1}" if graphs > 1 else "/",
                               domain_id=domain, rt_priority=prio or None, cpu_affinity=a.cpu_affinity,
                               record_dir=Path(tmp.name) / f"cyl_{i + 1}" if tmp is not None else None,
                               start_timeout=(180.0 if i == 0 else max(60.0, 3 * a.duration)) if first is not None else 60.0,
                               params={"plant_node": {"catch_up": a.catch_up}})
        except BaseException as exc:  # printed by the caller
            out[i] = exc
        finally:
            stopped[i] = time.time_ns()

    threads = [threading.Thread(target=one, args=(i,)) for i in range(graphs)]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        if tmp is not None:
            tmp.cleanup()
    if ends is not None:
        ends[:] = stopped
    for i, r in enumerate(out):
        if isinstance(r, BaseException):
            if first is None or i == 0:
                raise r
            print(f"  /cyl_{i + 1} did not run: {r}", flush=True)  # (a load graph that could not
    return [r for r in out if not isinstance(r, BaseException)]  # start under the load)


def _cpu_ticks(pids: list[int]) -> int:
    """utime + stime of ``pids`` (clock ticks; every thread), 0 for one that is gone."""
    total = 0
    for pid in pids:
        try:
            total += sum(int(x) for x in Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[11:13])
        except (OSError, ValueError, IndexError):
            pass
    return total


def _wait_log(path: Path, text: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in path.read_text(errors="replace"):
            return True
        time.sleep(0.05)
    return False


def _alone_commands(a: argparse.Namespace, layout: str, namespace: str) -> list[list[str]]:
    """The command lines of one graph as ``ros2 run`` starts it (no harness), in ``namespace``."""
    plant = {"case": str(a.case), "seed": a.seed, "duration": a.duration, "wait_for_subscribers": 3,
             "catch_up": a.catch_up}
    params = {"plant_node": plant, "eso_node": {"case": str(a.case)},
              "reference_node": {"case": str(a.case)},
              "controller_node": {"case": str(a.case), "controller": a.controller}}
    head = ["--ros-args", *([] if not a.rt_priority else ["-p", f"rt_priority:={a.rt_priority}"]),
            *([] if namespace == "/" else ["-r", f"__ns:={namespace}"])]
    if layout == "composed":
        merged = {k: v for d in params.values() for k, v in d.items()}
        return [[sys.executable, "-m", COMPOSED_MODULE, *head,
                 *[x for k, v in merged.items() for x in ("-p", f"{k}:={v}")]]]
    return [[sys.executable, "-m", module, *head, *[x for k, v in params[name].items() for x in ("-p", f"{k}:={v}")]]
            for name, module in NODE_MODULES.items()]


def run_alone(a: argparse.Namespace, layout: str, graphs: int = 1) -> list[dict[str, Any]]:
    """``graphs`` graphs of ``layout`` at once (namespaces /cyl_1 ... on one domain when more than
    one), no harness and no reader outside: per graph, its processes' CPU (% of one core, from 1 s
    after the last plant's first sample until every plant finished) and its plant's own summary
    (commands, late, lost, latency, watchdog trips, overload episodes)."""
    env = isolated_env(pick_domain_id())
    names = ["/"] if graphs == 1 else [f"/cyl_{i + 1}" for i in range(graphs)]
    with tempfile.TemporaryDirectory(prefix="bench_alone_") as tmp:
        logs = [Path(tmp) / f"log{i}" for i in range(graphs)]
        procs: list[list[subprocess.Popen]] = []
        for ns, log in zip(names, logs):
            with open(log, "w") as f:
                procs.append([subprocess.Popen(c, env=env, stdout=f, stderr=subprocess.STDOUT)
                              for c in _alone_commands(a, layout, ns)])
        pids = [[p.pid for p in g] for g in procs]
        try:
            started = all(_wait_log(log, "plant_node]: starting:", 120.0) for log in logs)
            time.sleep(1.0)
            t0, c0 = time.monotonic(), [_cpu_ticks(g) for g in pids]
            finished = started and all(_wait_log(log, "plant_node]: finished:", a.duration + 60.0) for log in logs)
            t1, c1 = time.monotonic(), [_cpu_ticks(g) for g in pids]
        finally:
            for p in (p for g in procs for p in g):
                p.send_signal(signal.SIGINT)
            for p in (p for g in procs for p in g):
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
        texts = [log.read_text(errors="replace") for log in logs]
    rows = []
    for ns, text, a0, a1 in zip(names, texts, c0, c1):
        cpu = 100.0 * (a1 - a0) / os.sysconf("SC_CLK_TCK") / max(t1 - t0, 1e-9)
        m = re.search(r"(\d+) commands \((\d+) late, (\d+) lost.*?latency p50 ([\d.]+) ms, p99 ([\d.]+) ms", text)
        trips = re.search(r"watchdog tripped (\d+) times", text)
        rows.append({"namespace": ns, "cpu_percent": cpu, "finished": bool(finished),
                     "commands": int(m.group(1)) if m else -1,
                     "late_commands": int(m.group(2)) if m else -1,
                     "late_fraction": int(m.group(2)) / max(int(m.group(1)), 1) if m else float("nan"),
                     "lost_commands": int(m.group(3)) if m else -1,
                     "latency_p50_ms": float(m.group(4)) if m else float("nan"),
                     "latency_p99_ms": float(m.group(5)) if m else float("nan"),
                     "watchdog_trips": int(trips.group(1)) if trips else -1,
                     "overloaded": "]: overloaded: " in text})
    return rows


def fmt_alone(label: str, r: dict[str, Any]) -> str:
    return (f"{label:<28} CPU {r['cpu_percent']:5.1f} % of a core | plant: {r['commands']} commands, "
            f"{100 * r['late_fraction']:.3f} % late, {r['lost_commands']} lost, latency p50 "
            f"{r['latency_p50_ms']:.3f} ms, p99 {r['latency_p99_ms']:.3f} ms, watchdog trips {r['watchdog_trips']}"
            + (", said overloaded" if r["overloaded"] else "")
            + ("" if r["finished"] else " | the run did not finish in time"))


def alone(a: argparse.Namespace) -> dict[str, Any]:
    """Section 2: each layout's processes with no harness and no outside reader."""
    print(f"the graph alone, no reader outside ({a.duration:g} s each; CPU from 1 s after the first sample):")
    out: dict[str, Any] = {}
    for layout in a.layouts:
        (out[layout],) = run_alone(a, layout)
        print("  " + fmt_alone(layout, out[layout]), flush=True)
    return out


def real_time(a: argparse.Namespace, offline_rmse: float) -> dict[str, Any]:
    """Sections 2 and 3: one graph per layout (repeats), then ``--graphs`` side by side."""
    out: dict[str, Any] = {"single": {}, "side_by_side": {}, "alone": alone(a)}
    print(f"real time, one graph, the harness reading every topic ({a.duration:g} s each):")
    for layout in a.layouts:
        rows = []
        for i in range(a.repeats):
            (res,) = run_side_by_side(1, a, layout == "composed")
            rows.append(row_of(res, offline_rmse))
            print("  " + fmt_row(f"{layout}, run {i + 1}", rows[-1]), flush=True)
        out["single"][layout] = rows
    for key, title, kw, opts in (
            ("loaded", f"with a recorder and {a.listeners} topic listeners (a user's ros2 topic echo/hz)",
             dict(listeners=a.listeners), dict(record=True)),
            ("loaded_rt", f"with a recorder and {a.listeners} topic listeners, rt_priority {a.busy_rt_priority}",
             dict(listeners=a.listeners), dict(record=True, rt_priority=a.busy_rt_priority)),
            ("busy", f"with {a.busy} busy loops beside it, normal scheduler", dict(busy=a.busy), dict(rt_priority=0)),
            ("busy_rt", f"with {a.busy} busy loops beside it, rt_priority {a.busy_rt_priority}",
             dict(busy=a.busy), dict(rt_priority=a.busy_rt_priority))):
        if not kw[next(iter(kw))]:
            continue
        print(f"real time, one graph {title} ({a.duration:g} s each):")
        out[key] = {}
        for layout in a.layouts:
            domain = pick_domain_id()
            with beside(domain=domain, **kw):
                (res,) = run_side_by_side(1, a, layout == "composed", domain=domain, **opts)
            out[key][layout] = row_of(res, offline_rmse)
            print("  " + fmt_row(layout, out[key][layout]), flush=True)
    if a.graphs > 1:
        out["side_by_side_alone"] = {}
        print(f"real time, {a.graphs} graphs side by side as ros2 run starts them, no reader outside "
              f"({a.duration:g} s, namespaces /cyl_1 ..; the plants' own account):")
        for layout in a.layouts:
            rows = run_alone(a, layout, a.graphs)
            for r in rows:
                print("  " + fmt_alone(f"{layout}, {r['namespace']}", r), flush=True)
            late = sum(r["late_commands"] for r in rows) / max(sum(r["commands"] for r in rows), 1)
            cpu = sum(r["cpu_percent"] for r in rows)
            print(f"  {layout}: all {a.graphs} graphs: {100 * late:.3f} % late, CPU {cpu:.1f} % of a core "
                  f"({cpu / a.graphs:.1f} % per graph)", flush=True)
            out["side_by_side_alone"][layout] = {"rows": rows, "late_fraction": late, "cpu_percent": cpu}
        print(f"real time, {a.graphs} graphs side by side, the harness reading every topic of each "
              f"({a.duration:g} s):")
        for layout in a.layouts:
            rows = [row_of(r, offline_rmse) for r in run_side_by_side(a.graphs, a, layout == "composed")]
            for r in rows:
                print("  " + fmt_row(f"{layout}, {r['namespace']}", r), flush=True)
            late = sum(r["late_commands"] for r in rows) / sum(r["commands"] for r in rows)
            cpu = sum(r["cpu_percent"] for r in rows)
            print(f"  {layout}: all {a.graphs} graphs: {100 * late:.3f} % late, CPU {cpu:.1f} % of a core "
                  f"({cpu / a.graphs:.1f} % per graph)", flush=True)
            out["side_by_side"][layout] = {"rows": rows, "late_fraction": late, "cpu_percent": cpu}
    return out


#: s after the last load graph stopped before graph 1's recovery is judged (the overload guard's
#: 200-sample leave window and the slew-limited resume)
SETTLE_S = 3.0


def overload(a: argparse.Namespace, offline_rmse: float) -> dict[str, Any]:
    """Graph 1 (four processes and a recorder) runs ``7 * duration`` s; ``--overload-graphs - 1``
    more like it start ``duration`` s after it and run ``duration`` s (their start-up, under the
    load, takes seconds more): the load comes and goes. Graph 1's recovery is its RMSE from
    ``SETTLE_S`` after the last of the others stopped (their processes gone) to its end."""
    long = 7 * a.duration
    print(f"overload: {a.overload_graphs} graphs of four processes with a recorder each; graph 1 runs "
          f"{long:g} s, the others start {a.duration:g} s after it and run {a.duration:g} s:")
    ends: list[int] = []
    results = run_side_by_side(a.overload_graphs, a, False, record=True, first=(long, a.duration), ends=ends)
    rows = [row_of(r, offline_rmse) for r in results]
    arr = results[0].arrays
    quiet_from = max(ends[1:], default=0) + int(SETTLE_S * 1e9)
    tail = arr["stamp_ns"] > quiet_from
    window = float(tail.sum()) / 200.0 if tail.any() else 0.0  # (samples with a command, at 200 Hz)
    after = (float(np.sqrt(np.mean((arr["position"][tail] - arr["reference"][tail]) ** 2)))
             if tail.sum() >= 200 else float("nan"))
    for r in rows:
        print("  " + fmt_row(f"overload, {r['namespace']}", r), flush=True)
        print(f"    end-stop margin {1e3 * r['stop_margin_m']:.1f} mm (moving faster than {1e3 * CREEP_SPEED:g} mm/s: "
              f"{1e3 * r['moving_margin_m']:.1f} mm), at a stop at up to {1e3 * r['stop_speed_mps']:.1f} mm/s; plant said: "
              + (" | ".join(r["overload"]) or "nothing"), flush=True)
    print(f"  graph 1 from {SETTLE_S:g} s after the last load graph stopped to its end ({window:.1f} s of "
          f"answered samples): RMSE {1e3 * after:.4f} mm = {after / offline_rmse:.2f}x the offline RMSE "
          f"of the case" + (" (under 1 s: no load-free window)" if window < 1.0 else ""), flush=True)
    return {"rows": rows, "after_load_rmse_m": after, "after_load_ratio": after / offline_rmse,
            "after_load_window_s": window}


def lockstep(a: argparse.Namespace, offline_rmse: float) -> dict[str, Any]:
    """Section 4: one lockstep run per layout."""
    out = {}
    print(f"lockstep on simulated time ({a.duration:g} s of plant time, as fast as the loop goes):")
    for layout in a.layouts:
        (res,) = run_side_by_side(1, a, layout == "composed", lockstep=True)
        r = row_of(res, offline_rmse)
        out[layout] = r
        print(f"  {layout:<9} loop {r['loop_s']:.2f} s = {a.duration / r['loop_s']:.1f}x real time, "
              f"{r['rate_hz']:.0f} samples/s; RMSE ROS - offline {r['rmse_diff_m']:.3g} m; "
              f"CPU {r['cpu_percent']:.1f} % of a core", flush=True)
    return out


def goals(a: argparse.Namespace, base: dict | None, rt: dict, ls: dict) -> list[tuple[str, bool | None, str]]:
    """The goals of the bench (docs/ROS.md): (label, passed, figures)."""
    out = []
    single = rt["single"]
    mean = lambda rows, key: sum(r[key] for r in rows) / len(rows)  # noqa: E731
    worst = lambda rows, key: max(r[key] for r in rows)  # noqa: E731
    for layout, limit in (("composed", 15.0), ("separate", 40.0)):
        if layout in rt.get("alone", {}):
            cpu = rt["alone"][layout]["cpu_percent"]
            out.append((f"{layout} alone: CPU <= {limit:g} % of a core", cpu <= limit, f"{cpu:.1f} %"))
        if layout in single:
            cpu = mean(single[layout], "cpu_percent")
            out.append((f"{layout} + harness reading every topic: CPU", None, f"{cpu:.1f} % (mean of runs)"))
    if "composed" in single:
        comp = single["composed"]
        late, p50, p99 = worst(comp, "late_fraction"), worst(comp, "latency_p50_ms"), worst(comp, "latency_p99_ms")
        if base is not None:
            lim = 1.5 * base["late_fraction"] + 0.001
            out.append(("composed quiet: late <= 1.5x bare loop + 0.1 point", late <= lim,
                        f"{100 * late:.3f} % vs {100 * lim:.3f} %"))
        out.append(("composed quiet: latency p50 <= 0.5 ms", p50 <= 0.5, f"{p50:.3f} ms (worst run)"))
        out.append(("composed quiet: latency p99 <= 2 ms", p99 <= 2.0, f"{p99:.3f} ms (worst run)"))
    if "separate" in single:
        late = worst(single["separate"], "late_fraction")
        out.append(("separate quiet: late <= 1 %", late <= 0.01, f"{100 * late:.3f} %"))
    for key, what in (("loaded", "recorder + listeners"), ("loaded_rt", "recorder + listeners + rt_priority"),
                      ("busy_rt", "busy loops + rt_priority"),
                      ("busy", "busy loops, normal scheduler")):
        for layout, r in rt.get(key, {}).items():
            loaded = key.startswith("loaded")
            ok = r["late_fraction"] < 0.01 and (not loaded or r["watchdog_trips"] == 0)
            out.append((f"{layout} {what}: late < 1 %" + (", no watchdog trip" if loaded else ""),
                        ok if key != "busy" else None,
                        f"{100 * r['late_fraction']:.3f} %, {r['watchdog_trips']} trips"))
    for key, what in (("side_by_side_alone", ""), ("side_by_side", ", harness reading all")):
        for layout, side in rt.get(key, {}).items():
            limit = 0.01 if layout == "composed" else 0.05
            out.append((f"{a.graphs} graphs side by side ({layout}{what}) < {100 * limit:g} % late",
                        side["late_fraction"] < limit if not what else None,
                        f"{100 * side['late_fraction']:.3f} %"))
    scale = a.duration / 20.0  # the goals are for a 20 s run
    for layout, limit in (("separate", 5.0), ("composed", 1.5)):
        if layout in ls:
            r = ls[layout]
            out.append((f"lockstep {layout}: 20 s in <= {limit:g} s", r["loop_s"] <= limit * scale,
                        f"{r['loop_s']:.2f} s for {a.duration:g} s"))
            out.append((f"lockstep {layout}: RMSE equals offline (1e-9 m)", abs(r["rmse_diff_m"]) <= 1e-9,
                        f"{r['rmse_diff_m']:.3g} m"))
    if "overload" in rt:
        rows = rt["overload"]["rows"]
        margin = min(r["stop_margin_m"] for r in rows)
        moving = min(r["moving_margin_m"] for r in rows)
        speed = max(r["stop_speed_mps"] for r in rows)
        out.append((f"overload: no end-stop impact (contact only creeping, <= {1e3 * CREEP_SPEED:g} mm/s)",
                    speed <= CREEP_SPEED,
                    f"at a stop at up to {1e3 * speed:.1f} mm/s; closest {1e3 * margin:.1f} mm, "
                    f"{1e3 * moving:.1f} mm moving"))
        said = sum(any(x.startswith("overloaded") for x in r["overload"]) for r in rows)
        out.append(("overload: every plant reports it", said == len(rows),
                    f"{said} of the {len(rows)} that ran (of {a.overload_graphs} started)"))
        back = any(x.startswith("no longer overloaded") for x in rows[0]["overload"])
        ratio = rt["overload"]["after_load_ratio"]
        out.append(("overload: graph 1 tracks again after the load (< 2x offline)", back and ratio < 2.0,
                    f"{ratio:.2f}x offline RMSE over the {rt['overload']['after_load_window_s']:.1f} s "
                    f"after the load; said the load went: {back}"))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--case", default="1")
    p.add_argument("--controller", default="bsmc", choices=("bsmc", "pid"))
    p.add_argument("--duration", type=float, default=20.0, help="s of plant time per run (default 20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=1, help="real-time runs of one graph per layout (default 1)")
    p.add_argument("--graphs", type=int, default=3, help="graphs side by side (default 3; 1 = skip)")
    p.add_argument("--layouts", default="separate,composed", help="comma-separated: separate, composed")
    p.add_argument("--no-lockstep", action="store_true", help="skip the lockstep runs")
    p.add_argument("--listeners", type=int, default=2, metavar="N",
                   help="topic listeners beside the graph in the 'loaded' rows, with a recorder (default 2; 0 = skip)")
    p.add_argument("--busy", type=int, default=2, metavar="N",
                   help="busy loops beside the graph in the 'busy' rows (default 2; 0 = skip)")
    p.add_argument("--busy-rt-priority", type=int, default=10, metavar="N",
                   help="rt_priority of the nodes in the 'busy_rt' rows (default 10: below the valve "
                        "watchdog's 20)")
    p.add_argument("--overload-graphs", type=int, default=6, metavar="N",
                   help="graphs of the overload row (default 6; 0 = skip)")
    add_realtime_arguments(p)  # (the nodes' rt_priority / cpu_affinity parameters, as `pneumatic run`)
    p.add_argument("--catch-up", choices=("lockstep", "hold"), default="lockstep",
                   help="plant_node's catch-up after its own late tick in real time (default lockstep)")
    p.add_argument("--baseline", type=float, default=10.0, metavar="S",
                   help="s of the bare sleep-loop measurement of the machine first (default 10, 0 = skip)")
    p.add_argument("--json", action="store_true", help="also print every figure as JSON")
    a = p.parse_args(argv)
    a.layouts = tuple(x for x in a.layouts.split(",") if x)
    if (a.repeats < 1 or a.graphs < 1 or not a.duration > 0 or a.baseline < 0 or min(a.listeners, a.busy) < 0
            or a.overload_graphs < 0 or not 1 <= a.busy_rt_priority <= 99
            or not a.layouts or set(a.layouts) - set(LAYOUTS)):
        p.error("--repeats and --graphs must be >= 1, --duration > 0 s, --baseline >= 0 s, --listeners, "
                "--busy, --overload-graphs >= 0, --busy-rt-priority 1-99, "
                f"--layouts of {', '.join(LAYOUTS)}")
    print(f"machine: {machine()}")
    print(f"command: {shlex.join([sys.executable] + sys.argv)}")
    print("load average before: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    base = None
    if a.baseline > 0:
        base = sleep_baseline(a.baseline)
        print(f"machine baseline (bare 200 Hz sleep loop, {a.baseline:g} s, no ROS): wake-up lateness "
              f"p50 {base['late_p50_ms']:.3f} ms, p99 {base['late_p99_ms']:.3f} ms, max "
              f"{base['late_max_ms']:.3f} ms; {base['over_2_5_ms']} of {base['wakeups']} "
              f"({100 * base['late_fraction']:.3f} %) > 2.5 ms, {base['over_10_ms']} > 10 ms", flush=True)
    print(f"case {a.case}, {a.controller}, seed {a.seed}; plant catch-up in real time: {a.catch_up}; scheduling: "
          f"{'SCHED_FIFO priority %d' % a.rt_priority if a.rt_priority else 'normal (SCHED_OTHER)'}"
          f"{', CPUs ' + a.cpu_affinity if a.cpu_affinity else ''}")
    sc = get_scenario(a.case)
    simulate(sc, a.controller, seed=a.seed, duration=1.0)  # (compiled kernels loaded)
    t0 = time.perf_counter()
    offline = simulate(sc, a.controller, seed=a.seed, duration=a.duration).metrics
    took = time.perf_counter() - t0
    print(f"offline: RMSE {offline['rmse_m'] * 1e3:.4f} mm; the machine's speed: that simulation "
          f"({a.duration:g} s of plant time) took {took:.3f} s = {a.duration / took:.0f}x real time")
    rt = real_time(a, offline["rmse_m"])
    ls = {} if a.no_lockstep else lockstep(a, offline["rmse_m"])  # (before the overload: its load drains for minutes)
    if a.overload_graphs > 1:
        rt["overload"] = overload(a, offline["rmse_m"])
    print("load average after: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    print("goals:")
    results = goals(a, base, rt, ls)
    for label, ok, shown in results:
        print(f"  {'INFO' if ok is None else 'PASS' if ok else 'MISS'}  {label:<58} {shown}")
    if a.json:
        print(json.dumps({"machine": machine(), "command": sys.argv, "baseline": base, "offline": offline,
                          "real_time": rt, "lockstep": ls,
                          "goals": [{"goal": g, "passed": ok, "figures": s} for g, ok, s in results]},
                         indent=2, default=str))
    return 0 if all(ok is not False for _, ok, _ in results) else 1


if __name__ == "__main__":
    sys.exit(main())
