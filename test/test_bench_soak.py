"""bench_soak's verdict: the latency drift (a trend moves it, one noisy window inside the run or
the start-up window barely does; one at the end does: a line's end has leverage, so the last vs
first is printed beside it), the RSS slope after the warm-up and the late ratio against the bare
loop, on synthetic series."""
from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def soak():
    sys.path.insert(0, str(REPO / "bench"))
    try:
        spec = importlib.util.spec_from_file_location("bench_soak", REPO / "bench" / "bench_soak.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(REPO / "bench"))
    return mod


@pytest.fixture(scope="module")
def latency_drift(soak):
    return soak.latency_drift


@pytest.mark.parametrize("p50, trend, last_first", [
    ([1.0] * 10, 0.0, 0.0),
    ([3.0] + [1.0] * 9, 0.0, -2.0 / 3.0),  # the start-up window: not a drift
    ([1.0, 1.0, 1.1, 1.2, 1.3, 1.4], 0.4 / 1.2, 0.4),  # a steady rise: its whole size
    ([1.0, 1.0, 0.9, 0.8, 0.7, 0.6], -0.4 / 0.8, -0.4),
])
def test_drift_is_the_trend_after_the_first_window(latency_drift, p50, trend, last_first):
    got = latency_drift(p50)
    assert got == pytest.approx((trend, last_first), abs=1e-9)


def test_one_stalled_window_in_the_run_moves_the_trend_little(latency_drift):
    trend, last_first = latency_drift([1.0] * 5 + [1.5] + [1.0] * 4)  # the 6th window of 10 stalled
    assert last_first == 0.0 and abs(trend) < 0.05


def test_no_trend_without_two_finite_windows(latency_drift):
    import math
    assert math.isnan(latency_drift([1.0, float("nan"), 1.0])[0])


# --- the memory bar: the RSS slope after the warm-up ---------------------------------------------
def _series(mb_per_h, *, noise=0.0, start=0.0, period=10.0, until=600.0, warmup_step=0.0, seed=0):
    """VmRSS samples (s, MB) every ``period`` s: 190 MB, ``warmup_step`` MB more by 60 s (the
    publishers' history filling), then ``mb_per_h`` and gaussian ``noise`` (MB)."""
    rng = np.random.default_rng(seed)
    t = np.arange(start, until + 1e-9, period)
    mb = 190.0 + warmup_step * np.minimum(t, 60.0) / 60.0 + mb_per_h * t / 3600.0 + noise * rng.standard_normal(len(t))
    return list(zip(t.tolist(), mb.tolist()))


@pytest.mark.parametrize("mb_per_h, noise, passed", [
    (0.0, 0.0, True), (0.5, 0.0, True), (0.99, 0.0, True), (1.01, 0.0, False), (5.0, 0.0, False),
    (-3.0, 0.0, True), (0.0, 0.005, True), (20.0, 0.005, False),
])
def test_rss_slope_is_the_fit_after_the_warm_up(soak, mb_per_h, noise, passed):
    rows = _series(mb_per_h, noise=noise, warmup_step=12.0)  # 12 MB while the history fills: ignored
    fit = soak.rss_slope(rows, after=60.0)
    assert fit.points == 55 and fit.passed is passed
    assert fit.slope_mb_h == pytest.approx(mb_per_h, abs=1e-9 + 50 * noise)
    assert fit.stderr_mb_h == pytest.approx(0.0, abs=1e-6) if noise == 0 else 0 < fit.stderr_mb_h < 50 * noise


def test_rss_slope_from_the_start_would_see_the_history_filling(soak):
    rows = _series(0.0, warmup_step=12.0)
    assert soak.rss_slope(rows, after=0.0).slope_mb_h > 10.0 and soak.rss_slope(rows, after=60.0).slope_mb_h == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("rows, points", [
    ([(70.0, 190.0), (80.0, 191.0)], 2),  # two points: too few
    ([(10.0, 190.0), (20.0, 190.0), (70.0, 190.0)], 1),  # before the warm-up: not counted
    ([(70.0, 190.0), (80.0, float("nan")), (90.0, 190.0)], 2),  # a sample of a process gone: skipped
    ([(70.0, 190.0), (70.0, 191.0), (70.0, 192.0)], 3),  # no spread in time
    ([], 0),
])
def test_rss_slope_without_enough_points_fails_the_bar(soak, rows, points):
    fit = soak.rss_slope(rows, after=60.0)
    assert math.isnan(fit.slope_mb_h) and fit.points == points and not fit.passed


def test_rss_slope_units_are_mb_per_hour_and_bad_input_is_refused(soak):
    fit = soak.rss_slope([(60.0, 200.0), (1860.0, 200.5), (3660.0, 201.0)], after=60.0)  # 1 MB in an hour
    assert fit.slope_mb_h == pytest.approx(1.0) and not fit.passed and fit.points == 3
    with pytest.raises(ValueError, match="after must be finite"):
        soak.rss_slope([], after=float("nan"))
    with pytest.raises(TypeError):
        soak.rss_slope([], 60.0)  # keyword-only


# --- the late bar: late commands against the bare loop's late wake-ups ---------------------------
@pytest.mark.parametrize("graph, bare, wakeups, ratio, used, passed", [
    (0.003, 0.002, 120_000, 1.5, 0.002, True),  # at the goal: passes
    (0.0031, 0.002, 120_000, 1.55, 0.002, False),
    (0.0, 0.002, 120_000, 0.0, 0.002, True),
    (0.0059, 0.0016, 120_000, 3.6875, 0.0016, False),
    (0.0, 0.0, 1000, 0.0, 0.001, True),  # neither late
    (0.001, 0.0, 1000, 1.0, 0.001, True),  # bare never late: floored at one wake-up
    (0.002, 0.0, 1000, 2.0, 0.001, False),
    (0.0015, 0.0005, 1000, 1.5, 0.001, True),  # a bare fraction under one wake-up is floored too
    (1.0, 1.0, 1, 1.0, 1.0, True),
])
def test_late_ratio(soak, graph, bare, wakeups, ratio, used, passed):
    got = soak.late_ratio(graph, bare, wakeups=wakeups)
    assert got.ratio == pytest.approx(ratio, rel=1e-12) and got.bare_used == pytest.approx(used, rel=1e-12)
    assert got.passed is passed


@pytest.mark.parametrize("graph, bare, wakeups, match", [
    (0.1, 0.1, 0, "wakeups"), (0.1, 0.1, 2.5, "wakeups"), (-0.1, 0.1, 10, "graph_late"),
    (0.1, 1.5, 10, "bare_late"), (float("nan"), 0.1, 10, "graph_late"),
])
def test_late_ratio_refuses_bad_input(soak, graph, bare, wakeups, match):
    with pytest.raises(ValueError, match=match):
        soak.late_ratio(graph, bare, wakeups=wakeups)


@pytest.mark.parametrize("argv", [["--duration", "10"], ["--duration", "nan"], ["--rss-period", "0"],
                                  ["--rss-period", "-5"]])
def test_bad_arguments_exit_2_before_any_run(soak, argv, capsys):
    assert soak.main(argv) == 2 and "error" in capsys.readouterr().err


# --- the host's speed per window ----------------------------------------------------------------
@pytest.mark.parametrize("rows, duration, windows, want", [
    ([(1.0, 2.0), (2.0, 4.0), (6.0, 5.0)], 10.0, 2, [3.0, 5.0]),  # median per half
    ([(1.0, 2.0)], 10.0, 2, [2.0, math.nan]),  # a window without a timing
    ([(12.0, 3.0)], 10.0, 2, [math.nan, 3.0]),  # after the run: the last window
    ([], 10.0, 1, [math.nan]),
])
def test_probe_windows(soak, rows, duration, windows, want):
    got = soak.probe_windows(rows, duration, windows)
    assert len(got) == len(want)
    assert all((math.isnan(g) and math.isnan(w)) or g == w for g, w in zip(got, want))


@pytest.mark.parametrize("duration, windows", [(0.0, 2), (-1.0, 2), (10.0, 0)])
def test_probe_windows_refuses_bad_input(soak, duration, windows):
    with pytest.raises(ValueError, match="need duration > 0 s and windows >= 1"):
        soak.probe_windows([], duration, windows)


def test_speed_probe_times_its_work_in_a_child_process(soak):
    import time
    probe = soak.SpeedProbe(period=0.05)
    try:
        deadline = time.monotonic() + 30.0
        while len(probe.rows) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        probe.stop()
    assert len(probe.rows) >= 3
    times = [t for t, _ in probe.rows]
    assert times == sorted(times) and all(ms > 0.0 for _, ms in probe.rows)
    assert probe._proc.poll() is not None  # stopped
