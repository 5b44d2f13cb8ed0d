"""Loop timing and tracking of the ROS 2 graph against the issue's targets (not a test).

    unshare -n sh -c 'ip link set lo up && exec .venv/bin/python bench/bench_loop.py'
    .venv/bin/python bench/bench_loop.py --case 1 --controller bsmc --duration 20 --repeats 3 --json

Each repeat runs the graph headless (pneumatic_control.harness.run_graph: one process per node,
Fast DDS on localhost, a domain of its own) and prints the measured measurement rate, command
latency p50/p99/max, late fraction, timer period jitter and stalls, plus the RMSE over ROS divided
by the offline simulator's RMSE for the same case and seed. Targets: rate within 1 % of 200 Hz,
latency p99 < 2.5 ms (goal 1.5 ms), < 0.1 % late, RMSE ratio <= 1.25.

First it measures the machine itself (``--baseline`` s, no ROS): a bare Python loop sleeping to
absolute 5 ms deadlines, and how late it wakes up. A virtual machine whose vCPUs are descheduled
by the host shows stalls there that no ROS setting can remove; read the ROS figures against it.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pneumatic_control.harness import run_graph  # noqa: E402
from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_control.core.simulate import simulate  # noqa: E402

TARGETS = (  # (label, key, test, shown limit)
    ("rate within 1 % of 200 Hz", "rate_err", lambda v: v <= 0.01, "<= 1 %"),
    ("latency p99 < 2.5 ms", "latency_p99_ms", lambda v: v < 2.5, "< 2.5 ms (goal 1.5 ms)"),
    ("late commands < 0.1 %", "late_fraction", lambda v: v < 0.001, "< 0.1 %"),
    ("RMSE ROS / offline <= 1.25", "rmse_ratio", lambda v: v <= 1.25, "<= 1.25"),
)


def machine() -> str:
    return (f"{platform.node()}: {os.cpu_count()} cores (nproc), {platform.machine()}, "
            f"Python {platform.python_version()}, {platform.platform()}")


def sleep_baseline(seconds: float, period: float = 0.005) -> dict[str, float]:
    """Wake-up lateness of a bare ``time.sleep`` loop at absolute deadlines ``t0 + k period``.

    Returns:
        p50/p99/max lateness (ms), and how many wake-ups were more than 2.5 ms / 10 ms late.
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
    return {"wakeups": n, "late_p50_ms": 1e3 * pick(0.5), "late_p99_ms": 1e3 * pick(0.99),
            "late_max_ms": 1e3 * late[-1], "over_2_5_ms": sum(x > 0.0025 for x in late),
            "over_10_ms": sum(x > 0.010 for x in late)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--case", default="1")
    p.add_argument("--controller", default="bsmc", choices=("bsmc", "pid"))
    p.add_argument("--duration", type=float, default=20.0, help="s of plant time per repeat (default 20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="run the nodes with SCHED_FIFO priority N (default: normal scheduler)")
    p.add_argument("--catch-up", choices=("lockstep", "hold"), default="lockstep",
                   help="plant_node's catch-up after its own late tick (default lockstep)")
    p.add_argument("--baseline", type=float, default=10.0, metavar="S",
                   help="s of the bare sleep-loop measurement of the machine first (default 10, 0 = skip)")
    p.add_argument("--json", action="store_true", help="also print every figure as JSON")
    a = p.parse_args(argv)
    if a.repeats < 1 or not a.duration > 0 or a.baseline < 0:
        p.error("--repeats must be >= 1, --duration > 0 s and --baseline >= 0 s")
    print(f"machine: {machine()}")
    print(f"command: {shlex.join([sys.executable] + sys.argv)}")
    try:
        load = os.getloadavg()
        print(f"load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    except OSError:
        pass
    base = None
    if a.baseline > 0:
        base = sleep_baseline(a.baseline)
        print(f"machine baseline (bare 200 Hz sleep loop, {a.baseline:g} s, no ROS): wake-up lateness "
              f"p50 {base['late_p50_ms']:.3f} ms, p99 {base['late_p99_ms']:.3f} ms, max "
              f"{base['late_max_ms']:.3f} ms; {base['over_2_5_ms']} of {base['wakeups']} > 2.5 ms, "
              f"{base['over_10_ms']} > 10 ms", flush=True)
    print(f"plant catch-up after its own late ticks: {a.catch_up}")
    print(f"scheduling: {'SCHED_FIFO priority %d for the four nodes' % a.rt_priority if a.rt_priority else 'normal (SCHED_OTHER)'}")
    sc = get_scenario(a.case)
    offline = simulate(sc, a.controller, seed=a.seed, duration=a.duration).metrics
    print(f"offline: case {sc.name}, {a.controller}, seed {a.seed}, {a.duration:g} s: "
          f"RMSE {offline['rmse_m'] * 1e3:.4f} mm")
    rows = []
    for i in range(a.repeats):
        res = run_graph(sc.name, a.controller, duration=a.duration, seed=a.seed, rt_priority=a.rt_priority,
                        params={"plant_node": {"catch_up": a.catch_up}})
        t = res.timing
        row = {
            "repeat": i + 1, "rate_hz": t.get("rate_hz"), "rate_err": abs(t.get("rate_hz", 0.0) / 200.0 - 1.0),
            "latency_p50_ms": t.get("latency_p50_ms"), "latency_p99_ms": t.get("latency_p99_ms"),
            "latency_max_ms": t.get("latency_max_ms"), "late_fraction": t.get("late_fraction"),
            "late_commands": t.get("late_commands"), "lost_commands": t.get("lost_commands"),
            "commands": t.get("timing_rows"), "period_std_ms": t.get("period_std_ms"),
            "period_p99_ms": t.get("period_p99_ms"), "jitter_p99_ms": t.get("jitter_p99_ms"),
            "period_max_ms": t.get("period_max_ms"), "stalls": t.get("stalls"),
            "catch_up_samples": t.get("catch_up_samples"), "missing_samples": t.get("missing_samples"),
            "rmse_ros_m": res.metrics["rmse_m"], "rmse_offline_m": offline["rmse_m"],
            "rmse_ratio": res.metrics["rmse_m"] / offline["rmse_m"], "clean_stop": res.clean_stop,
            "max_stop_s": max(n.stop_s for n in res.nodes), "wall_s": res.wall_s,
        }
        rows.append(row)
        print(f"run {i + 1}/{a.repeats}: rate {row['rate_hz']:.3f} Hz; latency p50 {row['latency_p50_ms']:.3f} ms, "
              f"p99 {row['latency_p99_ms']:.3f} ms, max {row['latency_max_ms']:.3f} ms; "
              f"late {int(row['late_commands'])}/{int(row['commands'])} ({100 * row['late_fraction']:.3f} %), "
              f"lost {int(row['lost_commands'])}; timer period std {row['period_std_ms']:.3f} ms, "
              f"p99 {row['period_p99_ms']:.3f} ms, jitter p99 {row['jitter_p99_ms']:.3f} ms, "
              f"max {row['period_max_ms']:.3f} ms, stalls (> 10 ms) {int(row['stalls'])}, "
              f"caught up {int(row['catch_up_samples'])}; RMSE ROS {row['rmse_ros_m'] * 1e3:.4f} mm "
              f"/ offline {row['rmse_offline_m'] * 1e3:.4f} mm = {row['rmse_ratio']:.4f}; "
              f"stop {row['max_stop_s']:.2f} s, clean {row['clean_stop']}; wall {row['wall_s']:.1f} s", flush=True)
    print("targets (every repeat):")
    ok_all = True
    for label, key, test, limit in TARGETS:
        vals = [r[key] for r in rows]
        ok = all(v is not None and test(v) for v in vals)
        ok_all &= ok
        shown = ", ".join(f"{100 * v:.3f} %" if key in ("rate_err", "late_fraction") else f"{v:.3f}" for v in vals)
        print(f"  {'PASS' if ok else 'MISS'}  {label:<30} {shown}  (target {limit})")
    if a.json:
        print(json.dumps({"machine": machine(), "command": sys.argv, "baseline": base, "offline": offline,
                          "runs": rows}, indent=2))
    return 0 if ok_all else 1


if __name__ == "__main__":
    sys.exit(main())
