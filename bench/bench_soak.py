"""Soak bench (issue 7 point 12): the graph runs for a long time; memory, latency and losses must
not drift.

    make soak                                   # 600 s (10 min), case 1, BSMC
    .venv/bin/python bench/bench_soak.py --duration 120   # a 2-minute check

Prints the machine, the command, and for the run:

* each node's resident memory (VmRSS, sampled every ``--rss-period`` s) after the start-up, once
  the publishers' bounded history is full (their last PUBLISHER_DEPTH = 10000 samples, 50 s at
  200 Hz, plus 10 s: the warm-up) and at the end, and the RSS slope after the warm-up: a linear
  least-squares fit of the node's VmRSS samples against time, in MB/h, with its standard error
  and the number of points (goal < 1 MB/h per node: a leak keeps growing, a full history does
  not; at least 3 points after the warm-up are needed, a shorter run fails the bar);
* the command latency p50 of each minute (or tenth of the run) and their drift: the trend of a
  line fit through the windows after the first (goal: a rise < 10 %; a soak looks for a loop
  that slows down, so a fall is printed, not failed; the last against the first window is
  printed too);
* the host's speed per window: a fixed piece of pure-Python work (pack, unpack, a dict, float
  arithmetic: what the nodes do per sample) timed every 10 s in a separate process, the median ms
  of each window (lower is faster; no bar: it tells a host that slowed from a loop that did), and
  the latency drift of the p50 over that time (INFO);
* lost commands and missing samples (goal 0);
* the late commands (% of commands that missed the next plant tick) beside the bare
  ``time.sleep`` loop's late wake-ups (% more than 2.5 ms late, bench_loop.sleep_baseline, run
  side by side over the same time, since this VM stalls every process now and then) and their
  ratio (goal <= 1.5: the graph is not late more often than the machine makes a bare loop late;
  the bare fraction is floored at one wake-up, 1 / wake-ups, so a bare loop never late does not
  divide by zero).

A bench, not a test: it prints figures and a verdict, exit status 0 either way (2 for bad
arguments).
"""
from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_loop import machine, sleep_baseline  # noqa: E402
from pneumatic_control.harness import run_graph  # noqa: E402
from pneumatic_msgs_py import topics as tp  # noqa: E402
from pneumatic_msgs_py.topics import PUBLISHER_DEPTH  # noqa: E402
from pneumatic_control.harness.graph import COMPOSED_MODULE, NODE_MODULES  # noqa: E402

#: Goals: RSS slope after the warm-up (MB/h per node), rise of the latency p50 (fraction), late
#: commands over the bare loop's late wake-ups (ratio).
RSS_SLOPE_GOAL_MB_H, DRIFT_GOAL, LATE_RATIO_GOAL = 1.0, 0.10, 1.5
#: Fewest VmRSS samples after the warm-up the slope is fitted to.
MIN_FIT_POINTS = 3
#: s between two timings of the speed probe.
PROBE_PERIOD = 10.0
#: The speed probe's child process: times :func:`work` every ``argv[1]`` s and prints one line
#: ``<s since its start> <ms>`` per timing.
_PROBE = r"""
import struct, sys, time


def work():
    d, acc = {}, 0.0
    for i in range(2000):
        x = struct.unpack("<dddd", struct.pack("<dddd", i * 0.1, 2.0, 3.0, 4.0))
        d[i & 63] = x
        acc += x[0] * 1.0001 + x[1] / (x[2] + 1.0)
    return acc


period = float(sys.argv[1])
t0 = time.monotonic()
k = 0
while True:
    s = time.perf_counter()
    work()
    print(f"{time.monotonic() - t0:.3f} {1e3 * (time.perf_counter() - s):.4f}", flush=True)
    k += 1
    time.sleep(max(0.0, t0 + k * period - time.monotonic()))
"""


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
        for name, module in {**NODE_MODULES, "graph_node": COMPOSED_MODULE}.items():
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


class SpeedProbe:
    """The host's speed while the run goes: :data:`_PROBE` in a child process, one timing every
    ``period`` s; :attr:`rows` holds ``(s since the start, ms)``."""

    def __init__(self, period: float = PROBE_PERIOD) -> None:
        self.rows: list[tuple[float, float]] = []
        self._proc = subprocess.Popen([sys.executable, "-c", _PROBE, repr(float(period))],
                                      stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self._proc.stdout:
            t, ms = line.split()
            self.rows.append((float(t), float(ms)))

    def stop(self) -> None:
        self._proc.terminate()
        try:
            self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._reader.join(timeout=5.0)


def probe_windows(rows: Sequence[tuple[float, float]], duration: float, windows: int) -> list[float]:
    """Median probe time (ms) in each of ``windows`` equal parts of ``[0, duration]`` s (NaN for a
    part without a timing; timings after ``duration`` go to the last part)."""
    if not (duration > 0 and windows >= 1):
        raise ValueError(f"need duration > 0 s and windows >= 1, got {duration}, {windows}")
    parts: list[list[float]] = [[] for _ in range(windows)]
    for t, ms in rows:
        parts[min(windows - 1, max(0, int(t / duration * windows)))].append(ms)
    return [float(np.median(p)) if p else float("nan") for p in parts]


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


class RssSlope(NamedTuple):
    """The RSS fit of one node."""

    slope_mb_h: float  #: MB/h (NaN with too few points)
    stderr_mb_h: float  #: standard error of the slope, MB/h (NaN with fewer than 3 points)
    points: int  #: VmRSS samples fitted
    passed: bool  #: slope < RSS_SLOPE_GOAL_MB_H (False when NaN)


class LateRatio(NamedTuple):
    """The graph's late commands against the bare loop's late wake-ups."""

    ratio: float  #: graph late fraction / bare_used
    bare_used: float  #: max(bare late fraction, 1 / wake-ups)
    passed: bool  #: ratio <= LATE_RATIO_GOAL


def rss_slope(rows: Sequence[tuple[float, float]], *, after: float) -> RssSlope:
    """RSS slope of one node from its VmRSS samples ``(s since the start, MB)``: the linear
    least-squares fit of the finite samples at ``t >= after`` s.

    Returns:
        slope (MB/h), its standard error (MB/h), points fitted, and whether the slope is below
        :data:`RSS_SLOPE_GOAL_MB_H`; slope and error are NaN with fewer than
        :data:`MIN_FIT_POINTS` points or no spread in time (the bar then fails).
    """
    if not math.isfinite(after):
        raise ValueError(f"after must be finite s, got {after}")
    pts = np.array([(t, mb) for t, mb in rows if t >= after and math.isfinite(t) and math.isfinite(mb)],
                   dtype=float).reshape(-1, 2)
    n = len(pts)
    if n < max(3, MIN_FIT_POINTS):
        return RssSlope(math.nan, math.nan, n, False)
    t_h, mb = pts[:, 0] / 3600.0, pts[:, 1]
    dt = t_h - t_h.mean()
    sxx = float(dt @ dt)
    if sxx <= 0.0:
        return RssSlope(math.nan, math.nan, n, False)
    slope = float(dt @ (mb - mb.mean()) / sxx)
    resid = mb - mb.mean() - slope * dt
    err = math.sqrt(float(resid @ resid) / (n - 2) / sxx)
    return RssSlope(slope, err, n, slope < RSS_SLOPE_GOAL_MB_H)


def late_ratio(graph_late: float, bare_late: float, *, wakeups: int) -> LateRatio:
    """The graph's late-command fraction over the bare loop's late-wake-up fraction.

    Args:
        graph_late: fraction of commands late (0..1).
        bare_late: fraction of the bare loop's wake-ups more than 2.5 ms late (0..1).
        wakeups: the bare loop's wake-ups (>= 1); its fraction is floored at ``1 / wakeups``
            (one late wake-up), so a bare loop never late gives a finite ratio.

    Returns:
        the ratio, the bare fraction used (``max(bare_late, 1 / wakeups)``) and whether the ratio
        is at most :data:`LATE_RATIO_GOAL`.
    """
    if int(wakeups) != wakeups or wakeups < 1:
        raise ValueError(f"wakeups must be an integer >= 1, got {wakeups}")
    for name, v in (("graph_late", graph_late), ("bare_late", bare_late)):
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"{name} must be a fraction in [0, 1], got {v}")
    floor = max(float(bare_late), 1.0 / wakeups)
    ratio = float(graph_late) / floor
    return LateRatio(ratio, floor, ratio <= LATE_RATIO_GOAL)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, prog="bench_soak.py",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=600.0,
                    help="s of plant time, >= 30 (default 600; the RSS slope needs >= %d VmRSS samples "
                         "after the 60 s warm-up, e.g. 120 s at the default period)" % MIN_FIT_POINTS)
    ap.add_argument("--case", default="1", help="scenario (default 1)")
    ap.add_argument("--controller", default="bsmc", choices=("bsmc", "pid"), help="controller (default bsmc)")
    ap.add_argument("--layout", default="composed", choices=("composed", "separate"),
                    help="composed: the four nodes in one graph_node process (the default layout of "
                         "pneumatic run); separate: one process each (default composed)")
    ap.add_argument("--rss-period", type=float, default=10.0,
                    help="s between VmRSS samples of each node, > 0 (default 10)")
    a = ap.parse_args(argv)
    if not (math.isfinite(a.duration) and a.duration >= 30.0):
        print("bench_soak.py: error: --duration must be >= 30 s", file=sys.stderr)
        return 2
    if not (math.isfinite(a.rss_period) and a.rss_period > 0.0):
        print("bench_soak.py: error: --rss-period must be > 0 s", file=sys.stderr)
        return 2
    print(f"machine: {machine()}")
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    sampler = RssSampler(a.rss_period)
    probe = SpeedProbe()
    base: dict = {}
    bare = threading.Thread(target=lambda: base.update(sleep_baseline(a.duration)), daemon=True)
    sampler.start()
    t0 = time.monotonic()
    bare.start()
    res = run_graph(a.case, a.controller, duration=a.duration, seed=0, composed=a.layout == "composed")
    sampler.stop.set()
    probe.stop()
    bare.join(timeout=5.0)
    print(f"run: case {a.case}, {a.controller}, {a.layout}, {a.duration:g} s of plant time, {time.monotonic() - t0:.0f} s wall, "
          f"clean stop {res.clean_stop}")
    fails: list[str] = []
    # The 200 Hz publishers keep their last PUBLISHER_DEPTH samples (transient local, 50 s at
    # 200 Hz): that history fills during the first minute and is bounded. The slope is fitted from
    # then on (a leak keeps growing after it); the first column is the start-up, for comparison.
    full_s = PUBLISHER_DEPTH / tp.RATE_HZ + 10.0
    print(f"{'node':16s} {'RSS first (MB)':>15s} {f'RSS at {full_s:g} s (MB)':>19s} {'RSS end (MB)':>13s} "
          f"{'slope after (MB/h)':>19s} {'+- (MB/h)':>10s} {'points':>7s}")
    for name, rows in sorted(sampler.samples.items()):
        rows = [r for r in rows if np.isfinite(r[1])]
        if len(rows) < 2:
            continue
        first = rows[min(len(rows) - 1, 2)]  # after the start-up (imports, first compilations)
        full = next((r for r in rows if r[0] >= full_s), rows[-1])
        slope, err, n, passed = rss_slope(rows, after=full_s)
        if not passed:
            fails.append(f"{name} RSS slope {slope:.2f} MB/h" if math.isfinite(slope) else
                         f"{name}: {n} RSS points after {full_s:g} s, < {MIN_FIT_POINTS}")
        print(f"{name:16s} {first[1]:15.1f} {full[1]:19.1f} {rows[-1][1]:13.1f} {slope:19.2f} {err:10.2f} {n:7d}")
    if not sampler.samples:
        fails.append("no RSS sample of any node")
    windows = max(2, min(10, int(round(a.duration / 60.0))))
    p50 = _latency_windows(res, windows)
    drift, last_first = latency_drift(p50)
    if not drift < DRIFT_GOAL:  # (a soak looks for a loop that slows down; a fall is printed, not failed)
        fails.append(f"p50 drift {100 * drift:+.1f} %")
    print(f"latency p50 per {a.duration / windows:g} s window (ms): " + ", ".join(f"{v:.3f}" for v in p50))
    print(f"latency p50 drift: trend over the windows after the first {100 * drift:+.1f} % of their mean "
          f"(goal: a rise < {100 * DRIFT_GOAL:g} %); last vs first window {100 * last_first:+.1f} %")
    speed = probe_windows(probe.rows, a.duration, windows)
    print(f"host speed per window (ms for the same Python work in a separate process, every "
          f"{PROBE_PERIOD:g} s, median; lower is faster): " + ", ".join(f"{v:.3f}" for v in speed))
    ratio_drift, _ = latency_drift([p / v if v > 0 else float("nan") for p, v in zip(p50, speed)])
    print(f"INFO latency p50 over the host's time per window: trend {100 * ratio_drift:+.1f} % (the "
          f"drift with the host's speed taken out)")
    lost, missing = res.timing.get("lost_commands", float("nan")), res.timing.get("missing_samples", float("nan"))
    if not (lost == 0 and missing == 0):
        fails.append(f"{lost:g} lost commands, {missing:g} missing samples")
    late = res.timing["late_fraction"]
    print(f"lost commands: {lost:g}, missing samples: {missing:g}, late commands {100 * late:.3f} % "
          f"(missed the next plant tick), RMSE {1e3 * res.metrics['rmse_m']:.4f} mm")
    if base:
        ratio, floor, passed = late_ratio(late, base["late_fraction"], wakeups=int(base["wakeups"]))
        print(f"bare sleep loop, same time: {int(base['wakeups'])} wake-ups, late p50 {base['late_p50_ms']:.3f} ms, "
              f"p99 {base['late_p99_ms']:.3f} ms, max {base['late_max_ms']:.1f} ms, > 2.5 ms late "
              f"{100 * base['late_fraction']:.3f} %")
        print(f"late commands / bare late wake-ups: {ratio:.2f} (goal <= {LATE_RATIO_GOAL:g}; the bare fraction used "
              f"{100 * floor:.3f} %: floored at one wake-up, {100 / base['wakeups']:.4f} %)")
        if not passed:
            fails.append(f"late ratio {ratio:.2f}")
    else:
        fails.append("no bare-loop figures (its thread did not finish)")
    print(f"verdict: {'PASS' if not fails else 'FAIL: ' + '; '.join(fails)} (goals: RSS slope after "
          f"{full_s:g} s < {RSS_SLOPE_GOAL_MB_H:g} MB/h per node, p50 rise < {100 * DRIFT_GOAL:g} %, no lost "
          f"command, no missing sample, late commands <= {LATE_RATIO_GOAL:g}x the bare loop's late wake-ups)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
