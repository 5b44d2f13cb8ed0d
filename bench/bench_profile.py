"""Where the graph's CPU goes, per node and kind of work, in us per 5 ms sample (a bench).

    scripts/isolated .venv/bin/python bench/bench_profile.py [--duration 20] [--layouts composed,separate]

For each layout it runs case 1 (BSMC) in real time with the harness (the monitor subscribing to
every topic, as in bench_loop.py), the node processes with ``PNEUMATIC_PROFILE`` set
(:mod:`pneumatic_control.nodes.profiling`: the 200 Hz path's functions timed, self time per
node and kind; each process writes its profile when it stops), then prints per node the us per
sample of each kind:

``wait`` (the loop's wait set, CPU time), ``take`` (messages from DDS), ``decode``, ``guard``,
``compute`` (plant integration, observer, control law, reference), ``callback`` (the rest of
the 200 Hz callbacks: matching, valve driver, tracking, hand-over), ``encode``, ``publish``
(rclpy's ``Publisher.publish``: bytes into Fast DDS and its deliveries), ``loop`` (the rest of
the loop thread's CPU time), ``executor`` (the parameter-service thread's CPU time), and the
process's CPU time from ``/proc`` (every thread: DDS's too) beside them, also with the profiler
off (its own cost shows as the difference). A bench: it prints, asserts nothing.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_loop import machine  # noqa: E402
from pneumatic_control.harness import run_graph  # noqa: E402
from pneumatic_control.nodes.env import isolated_env  # noqa: E402
from pneumatic_control.nodes.profiling import PROFILE_ENV  # noqa: E402

COLUMNS = ("wait", "take", "decode", "guard", "compute", "callback", "encode", "publish", "loop", "executor")


def rows_of(profiles: list[dict], layout: str, samples: float) -> dict[str, dict[str, float]]:
    """node -> column -> us per sample, from the processes' profile files."""
    rows: dict[str, dict[str, float]] = {}
    for prof in profiles:
        nodes = prof["nodes"]
        own = [n for n in nodes if n != "process"]
        home = "loop" if layout == "composed" else (own[0] if own else prof["prog"])
        for node, kinds in nodes.items():
            row = rows.setdefault(home if node == "process" else node, {})
            for kind, s in kinds.items():
                row[kind] = row.get(kind, 0.0) + 1e6 * s / samples
        row = rows.setdefault(home, {})
        row["wait"] = row.get("wait", 0.0) + 1e6 * prof["wait_cpu_s"] / samples
        row["loop"] = row.get("loop", 0.0) + 1e6 * prof["unattributed_loop_s"] / samples
        row["executor"] = row.get("executor", 0.0) + 1e6 * (prof.get("executor_thread_cpu_s") or 0.0) / samples
    return rows


def profile(layout: str, a: argparse.Namespace, *, on: bool) -> tuple[dict[str, dict[str, float]], dict[str, float]]:
    """(rows, process CPU in us per sample by process) of one run."""
    with tempfile.TemporaryDirectory(prefix="bench_profile_") as tmp:
        env = isolated_env()
        if on:
            env[PROFILE_ENV] = tmp
        res = run_graph("1", "bsmc", duration=a.duration, composed=layout == "composed", env=env)
        samples = a.duration * res.rate_hz
        profiles = []
        for f in sorted(Path(tmp).glob("*.json")):
            d = json.loads(f.read_text())
            d["prog"] = f.stem.rsplit("-", 1)[0]
            profiles.append(d)
    cpu = {k: 1e4 * v / res.rate_hz for k, v in res.cpu.items() if k != "recorder"}  # % of a core -> us/sample
    return rows_of(profiles, layout, samples), cpu


def table(rows: dict[str, dict[str, float]]) -> str:
    head = f"  {'node':<16}" + "".join(f"{k:>9}" for k in COLUMNS) + f"{'sum':>9}"
    lines = [head]
    total = {k: 0.0 for k in COLUMNS}
    for node in sorted(rows):
        r = rows[node]
        lines.append(f"  {node:<16}" + "".join(f"{r.get(k, 0.0):9.1f}" for k in COLUMNS)
                     + f"{sum(r.get(k, 0.0) for k in COLUMNS):9.1f}")
        for k in COLUMNS:
            total[k] += r.get(k, 0.0)
    lines.append(f"  {'all':<16}" + "".join(f"{total[k]:9.1f}" for k in COLUMNS) + f"{sum(total.values()):9.1f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=20.0, help="s of plant time per run (default 20)")
    p.add_argument("--layouts", default="composed,separate", help="comma-separated: composed, separate")
    a = p.parse_args(argv)
    layouts = [x for x in a.layouts.split(",") if x]
    if not layouts or set(layouts) - {"composed", "separate"} or not a.duration > 0:
        p.error("--layouts of composed, separate; --duration > 0 s")
    print(f"machine: {machine()}")
    print(f"command: {shlex.join([sys.executable] + sys.argv)}")
    print("load average before: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    for layout in layouts:
        rows, cpu_on = profile(layout, a, on=True)
        _, cpu_off = profile(layout, a, on=False)
        print(f"\n{layout}: us of CPU per 5 ms sample, case 1 BSMC, {a.duration:g} s real time, the "
              f"harness's monitor on every topic:")
        print(table(rows))
        print("  process CPU (/proc, every thread), us per sample: profiled "
              + ", ".join(f"{k} {v:.0f}" for k, v in cpu_on.items())
              + f" (sum {sum(cpu_on.values()):.0f}); not profiled "
              + ", ".join(f"{k} {v:.0f}" for k, v in cpu_off.items()) + f" (sum {sum(cpu_off.values()):.0f})",
              flush=True)
    print("\nload average after: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
