"""bench_soak's latency drift (the soak's verdict rests on it): a trend moves it, one noisy
window inside the run or the start-up window barely does (one at the end does: a line's end has
leverage, so the last vs first is printed beside it)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def latency_drift():
    sys.path.insert(0, str(REPO / "bench"))
    try:
        spec = importlib.util.spec_from_file_location("bench_soak", REPO / "bench" / "bench_soak.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(REPO / "bench"))
    return mod.latency_drift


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
