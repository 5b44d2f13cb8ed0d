#!/usr/bin/env python3
"""Scaling of the sweeps on the distributed engine (``--cluster``, pneumatic_control.cluster).

Runs the Monte Carlo study (``pneumatic robustness`` without the one-at-a-time rows: the nominal
plant and N joint draws per case and controller) in one process (numba on every core, what a run
without ``--cluster`` does), on ``local:1`` (one worker process, one thread) and on ``local:2``;
prints wall time, throughput, the speed-up and whether every result is identical to the bit. Then
the engine's cost on a 100-run job (start and numba warm-up of the workers; the job's wall time
against the compute time the workers report), and a tune interrupted after a few chunks and
resumed from its checkpoint on local:2 against the same tune uninterrupted in one process.

Usage: python bench/bench_cluster.py [--cases 1,2,3,4] [--monte-carlo 1000] [--chunk-size 64]
       python bench/bench_cluster.py --quick   (case 1, 60 draws, chunks of 16: shows it works)
       python bench/bench_cluster.py --estimate [--cluster ADDRESS|local:N] "tune bsmc ..." ...

``--estimate``: instead, measure the throughput of the engine (simulated seconds per second, on a
batch of Monte Carlo plants of case 1 after the warm-up) and print, for each quoted ``pneumatic
tune`` / ``pneumatic robustness`` command, its runs, simulated seconds and the wall time they
would take at that throughput (``scripts/make_results.sh --estimate`` uses it).

Goals, each printed as a PASS or MISS line at the end: local:2 >= 1.7x the throughput of one
process on the Monte Carlo study, with the identical result (judged twice: against one worker
process, local:1, and against one process without ``--cluster``, whose numba already runs on
every core, so on 2 cores only a poor numba scaling lets local:2 reach 1.7x of it); engine
overhead on a 100-run job (start, warm-up and the job's wall beyond its compute) < 2 s; the
resumed tune gives the same gains. Prints figures with the machine (CPU, cores, load
average), command and commit; asserts nothing (not a test). Wall times are only meaningful on a machine nothing else loads (the load average is printed).
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from pneumatic_control import cluster  # noqa: E402
from pneumatic_control.cluster import Runner  # noqa: E402
from pneumatic_control.core import robustness as rb  # noqa: E402
from pneumatic_control.core import tuning  # noqa: E402
from pneumatic_control.core.scenarios import get_scenario  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
TUNE = dict(samples=48, refine=16, latencies=(0.0,), seed=1)
#: Goals (module docstring).
SPEEDUP_GOAL = 1.7
OVERHEAD_GOAL_S = 2.0
GOALS: list[tuple[bool, str]] = []


def goal(ok: bool, text: str) -> None:
    GOALS.append((ok, text))


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _commit() -> str:
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} / {five:.2f} / {fifteen:.2f} (1 / 5 / 15 min)"


def _same(a: rb.StudyResult, b: rb.StudyResult) -> bool:
    return all(np.asarray(a.runs[c][k][m]).tobytes() == np.asarray(b.runs[c][k][m]).tobytes()
               for c in a.runs for k in a.runs[c] for m in a.runs[c][k])


def _study(args: argparse.Namespace, engine: str | None) -> tuple[rb.StudyResult, float, float]:
    """(result, wall s of the study, s to start the engine and warm its workers)."""
    env = rb.Envelope({}, dict(rb.DEFAULT_ENVELOPE.monte_carlo))
    with Runner(engine, chunk_size=args.chunk_size) as r:
        t0 = time.perf_counter()
        if engine is not None:
            r._connect()
        start = time.perf_counter() - t0
        t1 = time.perf_counter()
        res = rb.run_study(args.cases.split(","), ["bsmc", "pid"], env, n_monte_carlo=args.monte_carlo,
                           seed=0, runner=r)
        return res, time.perf_counter() - t1, start


def scaling(args: argparse.Namespace) -> None:
    cases = args.cases.split(",")
    runs = len(cases) * 2 * (1 + args.monte_carlo)
    sim_s = sum(2 * (1 + args.monte_carlo) * get_scenario(c).duration for c in cases)
    print(f"\nMonte Carlo study: cases {args.cases}, bsmc and pid, nominal + {args.monte_carlo} draws = "
          f"{runs} runs ({sim_s:.0f} s simulated), chunks of {args.chunk_size} runs")
    print("| engine | start + warm-up s | wall s | runs/s | simulated s per s | x 1 process | "
          "x local:1 | identical to 1 process | load at the end |")
    print("|---|---:|---:|---:|---:|---:|---:|---|---|")
    base = one = None
    for engine in (None, "local:1", "local:2"):
        res, wall, start = _study(args, engine)
        base = base or (res, wall)
        if engine == "local:2":
            same, x, xl = _same(res, base[0]), base[1] / wall, one / wall
            goal(same and xl >= SPEEDUP_GOAL, f"local:2 {xl:.2f}x the throughput of one worker process (local:1) on "
                 f"the Monte Carlo study ({runs} runs; goal >= {SPEEDUP_GOAL}x), identical to the bit: "
                 f"{'yes' if same else 'NO'}")
            goal(same and x >= SPEEDUP_GOAL, f"local:2 {x:.2f}x the throughput of 1 process without --cluster "
                 f"(numba on all {os.cpu_count()} cores already) on the same study (goal >= {SPEEDUP_GOAL}x), "
                 f"identical to the bit: {'yes' if same else 'NO'}")
        one = wall if engine == "local:1" else one
        x1 = f"{base[1] / wall:.2f}"
        xl = f"{one / wall:.2f}" if one else "-"
        print(f"| {engine or '1 process (no --cluster)'} | {start:.2f} | {wall:.2f} | {runs / wall:.1f} | "
              f"{sim_s / wall:.0f} | {x1} | {xl} | {'yes' if _same(res, base[0]) else 'NO'} | "
              f"{os.getloadavg()[0]:.2f} |", flush=True)


def overhead() -> None:
    from distributed import get_task_stream

    sc = get_scenario("1")
    plants = [sc.plant.replace(mass=sc.plant.mass * (0.5 + 0.015 * i)) for i in range(100)]
    with Runner() as r:
        t0 = time.perf_counter()
        want = r.simulate_batch(sc, "bsmc", plants=plants)
        here = time.perf_counter() - t0
    with Runner("local:2", chunk_size=50) as r:
        t0 = time.perf_counter()
        r._connect()
        start = time.perf_counter() - t0
        with get_task_stream(r._client) as ts:
            t1 = time.perf_counter()
            got = r.simulate_batch(sc, "bsmc", plants=plants)
            wall = time.perf_counter() - t1
        per_worker: dict[str, float] = {}
        for task in ts.data:
            for ss in task["startstops"]:
                if ss["action"] == "compute":
                    per_worker[task["worker"]] = per_worker.get(task["worker"], 0.0) + ss["stop"] - ss["start"]
        compute = max(per_worker.values())
    same = all(np.asarray(want[k]).tobytes() == np.asarray(got[k]).tobytes() for k in want)
    cost = wall - compute
    goal(same and start + cost < OVERHEAD_GOAL_S, f"engine overhead on a 100-run job {start + cost:.2f} s: start "
         f"and warm-up {start:.2f} s + {cost:.2f} s of the job beyond its compute (goal < {OVERHEAD_GOAL_S:g} s), "
         f"identical: {'yes' if same else 'NO'}")
    print(f"\n100-run job (case 1, bsmc, 20 s each), local:2 in 2 chunks of 50: engine start {start:.2f} s "
          f"(scheduler, 2 worker processes, numba warm-up per worker {', '.join(f'{s:.2f}' for s in r.warmup_s)} s); "
          f"job wall {wall:.2f} s of which the busiest worker computed {compute:.2f} s -> engine overhead "
          f"{wall - compute:.2f} s per job, {start + wall - compute:.2f} s with the start (goal < 2 s); "
          f"the same job in 1 process {here:.2f} s; identical: {'yes' if same else 'NO'}; {_load()}")


def resumed_tune() -> None:
    import tempfile

    want = tuning.tune("pid", ["1"], **TUNE)
    real = cluster.run_call
    with tempfile.TemporaryDirectory() as tmp:
        ck = os.path.join(tmp, "tune.npz")
        count = [0]

        def interrupted(call: cluster.BatchCall) -> dict:
            count[0] += 1
            if count[0] > 5:
                raise KeyboardInterrupt
            return real(call)

        cluster.run_call = interrupted
        try:
            with Runner(checkpoint=ck, chunk_size=8) as r:
                tuning.tune("pid", ["1"], runner=r, **TUNE)
        except KeyboardInterrupt:
            pass
        finally:
            cluster.run_call = real
        with Runner("local:2", checkpoint=ck, chunk_size=8) as r:
            got = tuning.tune("pid", ["1"], runner=r, **TUNE)
        resumed, computed = r.resumed, r.computed
    same = (got.gains, got.rmse_per_case, got.objective) == (want.gains, want.rmse_per_case, want.objective)
    goal(same and resumed > 0, f"tune resumed from its checkpoint ({resumed} chunks kept, {computed} run) "
         f"gives the gains of the uninterrupted run: {'yes' if same else 'NO'}")
    print(f"\ntune pid --cases 1 --samples 48 --refine 16 --latencies 0: interrupted after 5 chunks of 8 in 1 "
          f"process, resumed on local:2 from its checkpoint ({resumed} chunks kept, {computed} run): "
          f"gains identical to the uninterrupted run in 1 process: {'yes' if same else 'NO'}")


def simulated_seconds(command: str) -> tuple[int, float]:
    """(runs, simulated s) of one ``pneumatic tune`` / ``robustness`` command line (its own parser)."""
    import shlex

    from pneumatic_control.cli.main import build_parser

    a = build_parser().parse_args(shlex.split(command))
    cases = [get_scenario(c.strip()) for c in a.cases.split(",") if c.strip()]
    if a.command == "tune":
        lat = len(a.latencies.split(","))
        plants = 1
        if a.robust:
            env = rb.load_envelope(a.envelope) if a.envelope else tuning.ROBUST_ENVELOPE
            plants += len(env.rows()) + (3 if a.robust_draws is None else a.robust_draws)
        per_case = (a.samples + 4 * max(1, a.refine // 4)) * lat * plants  # at most (BSMC drops a few)
        return per_case * len(cases), sum(per_case * sc.duration for sc in cases)
    env = rb.load_envelope(a.envelope) if a.envelope else rb.DEFAULT_ENVELOPE
    per_case = len(a.controllers.split(",")) * (1 + len(env.rows()) + (a.monte_carlo if env.monte_carlo else 0))
    return per_case * len(cases), sum(per_case * (a.duration or sc.duration) for sc in cases)


def estimate(engine: str | None, commands: list[str]) -> None:
    sc = get_scenario("1")
    draws = rb.draw_factors(rb.DEFAULT_ENVELOPE, 256, 0)
    plants = rb.study_plants(sc, rb.Envelope({}, rb.DEFAULT_ENVELOPE.monte_carlo), draws)[1:]
    with Runner(engine) as r:
        r.simulate_batch(sc, "bsmc", plants=plants[:8])  # warm-up (and the engine's start)
        t0 = time.perf_counter()
        r.simulate_batch(sc, "bsmc", plants=plants)
        rate = len(plants) * sc.duration / (time.perf_counter() - t0)
    print(f"throughput on {engine or '1 process'}: {rate:.0f} simulated s per s ({len(plants)} Monte Carlo "
          f"plants of case 1, bsmc; {_load()})")
    print("| block | runs | simulated s | estimated wall |\n|---|---:|---:|---:|")
    total = 0.0
    for cmd in commands:
        runs, sim = simulated_seconds(cmd)
        total += sim / rate
        print(f"| pneumatic {cmd} | {runs} | {sim:.0f} | {sim / rate / 60:.1f} min |")
    print(f"| all | | | {total / 60:.1f} min |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default="1,2,3,4")
    ap.add_argument("--monte-carlo", type=int, default=1000, help="draws per case (default 1000)")
    ap.add_argument("--chunk-size", type=int, default=cluster.DEFAULT_CHUNK_SIZE)
    ap.add_argument("--quick", action="store_true",
                    help="a short run that shows the bench works: case 1, 60 draws, chunks of 16 (figures not the goals')")
    ap.add_argument("--estimate", action="store_true", help="estimate the wall time of COMMANDs instead")
    ap.add_argument("--cluster", default=None, help="with --estimate: the engine (as --cluster of the CLI)")
    ap.add_argument("commands", nargs="*", metavar="COMMAND", help="with --estimate: 'tune ...' / 'robustness ...'")
    args = ap.parse_args()
    if args.quick:
        args.cases, args.monte_carlo, args.chunk_size = "1", 60, 16
    print(f"command: python {' '.join(sys.argv)}")
    print(f"machine: {_cpu()}, {os.cpu_count()} cores ({len(os.sched_getaffinity(0))} usable), "
          f"{platform.machine()}, Python {platform.python_version()}, {platform.platform()}")
    print(f"commit: {_commit()}; {_load()} at the start")
    rb.run_study(["1"], ["bsmc"], rb.DEFAULT_ENVELOPE, duration=0.05)  # numba's cache, for the workers too
    if args.estimate:
        estimate(args.cluster, args.commands)
        return 0
    scaling(args)
    overhead()
    resumed_tune()
    print(f"\n{_load()} at the end{' (--quick: a short run, its speed-up is not the goal' + chr(39) + 's measurement)' if args.quick else ''}")
    for ok, text in GOALS:
        print(f"{'PASS' if ok else 'MISS'} {text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
