"""Loop timing, CPU and tracking of the ROS 2 graph, side by side in one run (not a test).

    unshare -n sh -c 'ip link set lo up && exec .venv/bin/python bench/bench_loop.py'     (make bench-loop)
    .venv/bin/python bench/bench_loop.py --duration 20 --repeats 2 --graphs 3 --json

In one run, on the same machine state, one after the other:

1. the machine itself (``--baseline`` s, no ROS): a bare Python loop sleeping to absolute 5 ms
   deadlines, and how often it wakes up more than 2.5 ms late. A virtual machine whose vCPUs are
   descheduled by the host shows stalls there that no ROS setting can remove;
2. real time, one graph: four node processes (``separate``) and the composed ``graph_node``
   (``composed``; one process, one hot loop), ``--repeats`` each: measurement rate, command latency
   p50/p99/max, late commands (missed the next tick), RMSE over ROS / offline RMSE (same case and
   seed), CPU of the graph's processes (% of one core, during the run);
3. real time, ``--graphs`` graphs side by side (namespaces ``/cyl_1`` ... on one domain), each layout;
4. lockstep on simulated time, each layout: loop time of the run (first measurement to last
   command), times real time, and the RMSE difference from the offline run (0 when exact).

Then the issue's goals, PASS/MISS. Every figure is printed with its unit, with the machine line
and the command; ``--json`` adds all of them as JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pneumatic_control.cli.run import add_realtime_arguments  # noqa: E402
from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_control.core.simulate import simulate  # noqa: E402
from pneumatic_control.harness import run_graph  # noqa: E402
from pneumatic_control.nodes.env import pick_domain_id  # noqa: E402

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
            "cpu": dict(res.cpu), "loop_s": res.loop_s, "wall_s": res.wall_s, "clean_stop": res.clean_stop}


def fmt_row(label: str, r: dict[str, Any]) -> str:
    return (f"{label:<28} rate {r['rate_hz']:8.2f} Hz | latency p50 {r['latency_p50_ms']:6.3f} p99 "
            f"{r['latency_p99_ms']:7.3f} max {r['latency_max_ms']:7.2f} ms | late {int(r['late_commands'])}/"
            f"{int(r['commands'])} ({100 * r['late_fraction']:.3f} %), lost {int(r['lost_commands'])} | RMSE ROS/offline "
            f"{r['rmse_ratio']:.4f} | CPU {r['cpu_percent']:.1f} % of a core")


def run_side_by_side(graphs: int, a: argparse.Namespace, composed: bool, lockstep: bool = False) -> list[Any]:
    """``graphs`` runs at once, namespaces /cyl_1 ... on one domain; their RunResults."""
    domain = pick_domain_id()
    out: list[Any] = [None] * graphs

    def one(i: int) -> None:
        try:
            out[i] = run_graph(a.case, a.controller, duration=a.duration, seed=a.seed, composed=composed,
                               lockstep=lockstep, namespace=f"/cyl_{i + 1}" if graphs > 1 else "/",
                               domain_id=domain, rt_priority=a.rt_priority, cpu_affinity=a.cpu_affinity,
                               params={"plant_node": {"catch_up": a.catch_up}})
        except BaseException as exc:  # printed by the caller
            out[i] = exc

    threads = [threading.Thread(target=one, args=(i,)) for i in range(graphs)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for r in out:
        if isinstance(r, BaseException):
            raise r
    return out


def real_time(a: argparse.Namespace, offline_rmse: float) -> dict[str, Any]:
    """Sections 2 and 3: one graph per layout (repeats), then ``--graphs`` side by side."""
    out: dict[str, Any] = {"single": {}, "side_by_side": {}}
    print(f"real time, one graph ({a.duration:g} s each):")
    for layout in a.layouts:
        rows = []
        for i in range(a.repeats):
            (res,) = run_side_by_side(1, a, layout == "composed")
            rows.append(row_of(res, offline_rmse))
            print("  " + fmt_row(f"{layout}, run {i + 1}", rows[-1]), flush=True)
        out["single"][layout] = rows
    if a.graphs > 1:
        print(f"real time, {a.graphs} graphs side by side ({a.duration:g} s, namespaces /cyl_1 ..):")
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
    """The issue's goals: (label, passed (None: not measured), figures)."""
    out = []
    single = rt["single"]
    if "composed" in single:
        comp = single["composed"]
        p50 = max(r["latency_p50_ms"] for r in comp)
        p99 = max(r["latency_p99_ms"] for r in comp)
        late = max(r["late_fraction"] for r in comp)
        out.append(("composed latency p50 <= 0.4 ms", p50 <= 0.4, f"{p50:.3f} ms (worst run)"))
        out.append(("composed latency p99 <= 1.5 ms", p99 <= 1.5, f"{p99:.3f} ms (worst run)"))
        if base is not None:
            lim = 1.5 * base["late_fraction"]
            out.append(("composed late <= 1.5x the bare loop's", late <= lim,
                        f"{100 * late:.3f} % vs 1.5 x {100 * base['late_fraction']:.3f} %"))
        if "separate" in single:
            cs = sum(r["cpu_percent"] for r in comp) / len(comp)
            ss = sum(r["cpu_percent"] for r in single["separate"]) / len(single["separate"])
            out.append(("composed CPU <= half of separate", cs <= 0.5 * ss, f"{cs:.1f} % vs {ss:.1f} % of a core"))
    for layout, side in rt["side_by_side"].items():
        out.append((f"{a.graphs} graphs side by side ({layout}) < 1 % late", side["late_fraction"] < 0.01,
                    f"{100 * side['late_fraction']:.3f} %"))
    scale = a.duration / 20.0  # the figures are for a 20 s run
    for layout, limit, what in (("separate", 6.5, ">= 3x"), ("composed", 2.0, "goal 10x")):
        if layout in ls:
            r = ls[layout]
            out.append((f"lockstep {layout}: 20 s in <= {limit:g} s ({what})", r["loop_s"] <= limit * scale,
                        f"{r['loop_s']:.2f} s for {a.duration:g} s"))
            out.append((f"lockstep {layout}: RMSE equals offline (1e-9 m)", abs(r["rmse_diff_m"]) <= 1e-9,
                        f"{r['rmse_diff_m']:.3g} m"))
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
    add_realtime_arguments(p)  # (the nodes' rt_priority / cpu_affinity parameters, as `pneumatic run`)
    p.add_argument("--catch-up", choices=("lockstep", "hold"), default="lockstep",
                   help="plant_node's catch-up after its own late tick in real time (default lockstep)")
    p.add_argument("--baseline", type=float, default=10.0, metavar="S",
                   help="s of the bare sleep-loop measurement of the machine first (default 10, 0 = skip)")
    p.add_argument("--json", action="store_true", help="also print every figure as JSON")
    a = p.parse_args(argv)
    a.layouts = tuple(x for x in a.layouts.split(",") if x)
    if (a.repeats < 1 or a.graphs < 1 or not a.duration > 0 or a.baseline < 0
            or not a.layouts or set(a.layouts) - set(LAYOUTS)):
        p.error("--repeats and --graphs must be >= 1, --duration > 0 s, --baseline >= 0 s, "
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
    offline = simulate(get_scenario(a.case), a.controller, seed=a.seed, duration=a.duration).metrics
    print(f"offline: RMSE {offline['rmse_m'] * 1e3:.4f} mm")
    rt = real_time(a, offline["rmse_m"])
    ls = {} if a.no_lockstep else lockstep(a, offline["rmse_m"])
    print("load average after: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    print("goals:")
    results = goals(a, base, rt, ls)
    for label, ok, shown in results:
        print(f"  {'PASS' if ok else 'MISS'}  {label:<48} {shown}")
    if a.json:
        print(json.dumps({"machine": machine(), "command": sys.argv, "baseline": base, "offline": offline,
                          "real_time": rt, "lockstep": ls,
                          "goals": [{"goal": g, "passed": ok, "figures": s} for g, ok, s in results]},
                         indent=2, default=str))
    return 0 if all(ok for _, ok, _ in results) else 1


if __name__ == "__main__":
    sys.exit(main())
