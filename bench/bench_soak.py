"""Soak bench (issue 7 point 12): the graph runs for a long time; memory, latency and losses must
not drift.

    make soak                                   # 600 s (10 min), case 1, BSMC
    .venv/bin/python bench/bench_soak.py --duration 60    # a 1-minute check

Prints the machine, the command, and for the run: each node's resident memory (VmRSS) after the
start-up, once the publishers' bounded history is full (their last 10000 samples, 50 s at
200 Hz: the first minute's growth) and at the end, and the growth from then on (goal < 10 MB
per node: a leak keeps growing, a full history does not); the command latency p50 of each
minute (or tenth of the run) and their drift: the trend of a line fit through the windows after the
first (goal: a rise < 10 %; a soak looks for a loop that slows down, so a fall is printed, not
failed; the last against the first window is printed too);
lost commands and missing samples (goal 0); with the bare ``time.sleep`` loop's lateness over the
same run beside them (bench_loop.sleep_baseline), since this VM stalls every process now and
then. A bench, not a test: it prints figures and a verdict, exit status 0 either way (2 for bad
arguments).
"""
from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_loop import machine, sleep_baseline  # noqa: E402
from pneumatic_control.harness import run_graph  # noqa: E402
from pneumatic_msgs_py import topics as tp  # noqa: E402
from pneumatic_msgs_py.topics import PUBLISHER_DEPTH  # noqa: E402
from pneumatic_control.harness.graph import NODE_MODULES  # noqa: E402

RSS_GOAL_MB, DRIFT_GOAL = 10.0, 0.10


def _children() -> dict[str, int]:
    """node name -> pid of this process's node children (found by their command line)."""
    out = {}
    me = str(os.getpid())
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = (d / "stat").read_text().rsplit(")", 1)[1].split()[1]
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if ppid != me:
            continue
        for name, module in NODE_MODULES.items():
            if f"-m {module} " in cmd + " ":
                out[name] = int(d.name)
    return out


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


class RssSampler(threading.Thread):
    """VmRSS of every node process every ``period`` s while the run goes."""

    def __init__(self, period: float) -> None:
        super().__init__(daemon=True)
        self.period = period
        self.samples: dict[str, list[tuple[float, float]]] = {}
        self.stop = threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        while not self.stop.wait(self.period):
            for name, pid in _children().items():
                self.samples.setdefault(name, []).append((time.monotonic() - t0, _rss_mb(pid)))


def _latency_windows(res, windows: int) -> list[float]:
    """p50 command latency (ms) of each of ``windows`` equal parts of the run."""
    rows = sorted(res.samples["plant/timing"])
    lat = np.array([r.command_latency for _, r in rows], dtype=float)
    parts = np.array_split(lat, windows)
    return [float(1e3 * np.nanmedian(p)) if np.isfinite(p).any() else float("nan") for p in parts]


def latency_drift(p50: list[float]) -> tuple[float, float]:
    """(trend, last vs first) of the per-window p50 latencies, as fractions. The trend is the
    least-squares line through the windows after the first (the first holds the start-up:
    discovery, first compilations), its change from the first of them to the last, over their
    mean: a drift moves every window, one window the VM stalled more moves the line little (the
    per-minute medians of a 10-minute run spread over 1.29-2.10 ms with no trend)."""
    v = np.asarray(p50, dtype=float)
    last_first = (v[-1] - v[0]) / v[0] if v[0] > 0 else float("nan")
    rest = v[1:] if len(v) > 2 else v
    if len(rest) < 2 or not np.isfinite(rest).all() or rest.mean() <= 0:
        return float("nan"), last_first
    slope = np.polyfit(np.arange(len(rest)), rest, 1)[0]
    return float(slope * (len(rest) - 1) / rest.mean()), float(last_first)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], prog="bench_soak.py")
    ap.add_argument("--duration", type=float, default=600.0, help="s of plant time (default 600)")
    ap.add_argument("--case", default="1")
    ap.add_argument("--controller", default="bsmc", choices=("bsmc", "pid"))
    ap.add_argument("--rss-period", type=float, default=5.0, help="s between memory samples")
    a = ap.parse_args(argv)
    if not a.duration >= 30.0:
        print("bench_soak.py: error: --duration must be >= 30 s", file=sys.stderr)
        return 2
    print(f"machine: {machine()}")
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    sampler = RssSampler(a.rss_period)
    base: dict = {}
    bare = threading.Thread(target=lambda: base.update(sleep_baseline(a.duration)), daemon=True)
    sampler.start()
    t0 = time.monotonic()
    bare.start()
    res = run_graph(a.case, a.controller, duration=a.duration, seed=0)
    sampler.stop.set()
    bare.join(timeout=5.0)
    print(f"run: case {a.case}, {a.controller}, {a.duration:g} s of plant time, {time.monotonic() - t0:.0f} s wall, "
          f"clean stop {res.clean_stop}")
    ok = True
    # The 200 Hz publishers keep their last PUBLISHER_DEPTH samples (transient local, 50 s at
    # 200 Hz): that history fills during the first minute and is bounded. Growth is measured from
    # then on (a leak keeps growing after it); the first column is the start-up, for comparison.
    full_s = PUBLISHER_DEPTH / tp.RATE_HZ + 10.0
    print(f"{'node':16s} {'RSS first (MB)':>15s} {f'RSS at {full_s:g} s':>14s} {'RSS end (MB)':>13s} "
          f"{'growth after (MB)':>18s}")
    for name, rows in sorted(sampler.samples.items()):
        rows = [r for r in rows if np.isfinite(r[1])]
        if len(rows) < 2:
            continue
        first = rows[min(len(rows) - 1, 2)]  # after the start-up (imports, first compilations)
        full = next((r for r in rows if r[0] >= full_s), rows[-1])
        growth = rows[-1][1] - full[1]
        ok &= growth < RSS_GOAL_MB
        print(f"{name:16s} {first[1]:15.1f} {full[1]:14.1f} {rows[-1][1]:13.1f} {growth:18.2f}")
    windows = max(2, min(10, int(round(a.duration / 60.0))))
    p50 = _latency_windows(res, windows)
    drift, last_first = latency_drift(p50)
    ok &= drift < DRIFT_GOAL  # (a soak looks for a loop that slows down; a fall is printed, not failed)
    print(f"latency p50 per {a.duration / windows:g} s window (ms): " + ", ".join(f"{v:.3f}" for v in p50))
    print(f"latency p50 drift: trend over the windows after the first {100 * drift:+.1f} % of their mean "
          f"(goal: a rise < {100 * DRIFT_GOAL:g} %); last vs first window {100 * last_first:+.1f} %")
    lost, missing = res.timing.get("lost_commands", float("nan")), res.timing.get("missing_samples", float("nan"))
    ok &= lost == 0 and missing == 0
    print(f"lost commands: {lost:g}, missing samples: {missing:g}, late fraction {res.timing['late_fraction']:.4f}, "
          f"RMSE {1e3 * res.metrics['rmse_m']:.4f} mm")
    if base:
        print(f"bare sleep loop, same time: late p50 {base['late_p50_ms']:.3f} ms, p99 {base['late_p99_ms']:.3f} ms, "
              f"max {base['late_max_ms']:.1f} ms, > 2.5 ms late {100 * base['late_fraction']:.2f} %")
    print(f"verdict: {'PASS' if ok else 'FAIL'} (RSS growth < {RSS_GOAL_MB:g} MB per node, p50 rise < "
          f"{100 * DRIFT_GOAL:g} %, no lost command, no missing sample)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
