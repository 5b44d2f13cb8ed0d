"""The plant's stamp gate (pure): a valve command must answer one of the last published samples;
the command latency histogram (bounded memory, percentiles within its resolution)."""
from __future__ import annotations

import math
import sys
from collections import deque

import numpy as np
import pytest

from pneumatic_sim.nodes.sampling import CommandTracker, LatencyHistogram, PublishedSamples, SampleGrid


def test_stamp_gate_reasons():
    grid = SampleGrid(1_000, 200.0)
    gate = PublishedSamples(grid, window=20)
    for k in range(100):
        gate.published(k, 10 * k)
    assert gate.check(grid.stamp(99)) == (99, 990) and gate.check(grid.stamp(79)) == (79, 790)
    assert gate.check(grid.stamp(78)) == "past"
    assert gate.check(grid.stamp(100)) == "future" and gate.check(grid.stamp(101)) == "future" and gate.check(grid.stamp(99 + 10**6)) == "future"
    assert gate.check(grid.stamp(99) + 1) == "off_grid" and gate.check(-(10**18)) == "off_grid"
    assert gate.check(grid.stamp(0) - 5 * grid.period_ns) == "past"  # on the grid, before sample 0
    assert PublishedSamples(grid, window=5).check(grid.stamp(0)) == "future"  # nothing published
    gate2 = PublishedSamples(grid, window=5)
    gate2.published(0, 0)
    gate2.published(2, 20)  # sample 1 was not published (an encoder dropout)
    assert gate2.check(grid.stamp(1)) == "unpublished"
    with pytest.raises(ValueError, match=">= 1 sample"):
        PublishedSamples(grid, window=0)


def test_stamp_gate_of_one_sample_and_its_memory():
    """window = 1: the newest sample and the one before it; only the window is remembered."""
    grid = SampleGrid(0, 200.0)
    gate = PublishedSamples(grid, window=1)
    assert gate.newest == -1 and gate.check(grid.stamp(0)) == "future"
    assert gate.check(grid.stamp(-1)) == "future" == gate.check(grid.stamp(-3))  # nothing published yet
    gate.published(0, 5)
    assert gate.check(grid.stamp(0)) == (0, 5) and gate.check(grid.stamp(1)) == "future"
    for k in range(1, 50):
        gate.published(k, 10 * k)
    assert gate.check(grid.stamp(49)) == (49, 490) and gate.check(grid.stamp(48)) == (48, 480)
    assert gate.check(grid.stamp(47)) == "past"
    assert sorted(gate._at) == [48, 49]  # memory: the window and the newest, nothing older


def test_stamp_gate_before_the_first_window_is_full():
    """Samples 0-2 published with a window of 20: sample 0 is still answerable, -1 is not."""
    grid = SampleGrid(0, 200.0)
    gate = PublishedSamples(grid, window=20)
    for k in range(3):
        gate.published(k, k)
    assert gate.check(grid.stamp(0)) == (0, 0) and gate.check(grid.stamp(2)) == (2, 2)
    assert gate.check(grid.stamp(-1)) == "past"


@pytest.mark.parametrize("rate, period_ns", [(200.0, 5_000_000), (1.0, 1_000_000_000), (0.5, 2_000_000_000),
                                             (3.0, 333_333_333)])
def test_grid_period_is_the_rate_in_whole_ns(rate, period_ns):
    g = SampleGrid(7, rate)
    assert g.period_ns == period_ns and g.stamp(2) == 7 + 2 * period_ns
    assert g.index(7 + 2 * period_ns) == 2 and g.index(8 + 2 * period_ns) is None


# --- the command latency histogram (bounded memory) ---------------------------------------------
def _nearest_rank(x, q):
    s = sorted(x)
    return s[max(0, min(len(s) - 1, int(math.ceil(q * len(s))) - 1))]


@pytest.mark.parametrize("draw, n", [
    (lambda rng, n: rng.lognormal(math.log(1e-3), 0.5, n), 10_000),  # ~1 ms, the graph's latencies
    (lambda rng, n: rng.uniform(0.5e-3, 5e-3, n), 2_000),
    (lambda rng, n: 2e-3 + rng.exponential(5e-3, n), 5_000),  # a long tail
    (lambda rng, n: rng.lognormal(math.log(0.01), 1.5, n), 3_000),  # 50 us .. 2 s
    (lambda rng, n: rng.uniform(1e-3, 2e-3, n), 1),
    (lambda rng, n: rng.uniform(1e-3, 2e-3, n), 2),
])
@pytest.mark.parametrize("seed", [0, 1])
def test_histogram_percentiles_within_the_resolution(draw, n, seed):
    rng = np.random.default_rng(seed)
    x = [float(v) for v in draw(rng, n)]
    h = LatencyHistogram()
    for v in x:
        h.add(v)
    assert h.count == n and h.min == min(x) and h.max == max(x)
    for q in (0.0, 0.01, 0.5, 0.9, 0.99, 0.999):
        exact = _nearest_rank(x, q)
        assert h.quantile(q) == pytest.approx(exact, rel=h.resolution), q
    assert h.quantile(1.0) == max(x) and h.quantile(0.0) == min(x)  # exact


def test_histogram_resolution_is_half_a_bin():
    h = LatencyHistogram()
    assert h.resolution == pytest.approx(10 ** (1 / 400) - 1) and 0.0057 < h.resolution < 0.0058
    coarse = LatencyHistogram(bins_per_decade=10)
    assert coarse.resolution == pytest.approx(10 ** 0.05 - 1)
    # a sample on a bin's lower edge is the worst case (the bound is reached), one just under its
    # upper edge is read 1 - 1 / (1 + resolution) low
    for x, err in ((1e-3, coarse.resolution), (1e-3 * 10 ** (0.1 - 1e-9), 1 - 1 / (1 + coarse.resolution))):
        one = LatencyHistogram(bins_per_decade=10)
        for v in (x, x, x, 1.0, 1e-4):  # (1 s and 0.1 ms: the exact max and min do not bound the median)
            one.add(v)
        assert one.quantile(0.5) == pytest.approx(x * (1 + err) if x == 1e-3 else x * (1 - err), rel=1e-6)
        assert abs(one.quantile(0.5) - x) <= coarse.resolution * x * (1 + 1e-9)


@pytest.mark.parametrize("x, p50", [
    (2e-7, 2e-7),  # below 1 us: the underflow bin, bounded by the exact min and max
    (-1e-6, -1e-6),  # (a negative latency too)
    (20.0, 20.0),  # at or above 10 s: the overflow bin reads as the exact max
])
def test_histogram_outside_its_range(x, p50):
    h = LatencyHistogram()
    h.add(x)
    assert h.quantile(0.5) == p50 and h.max == x and h.min == x


def test_histogram_underflow_reads_as_its_upper_edge_within_the_min_and_max():
    h = LatencyHistogram()
    for x in (1e-7, 2e-7, 5e-7, 1.0):
        h.add(x)
    assert h.quantile(0.5) == 1e-6  # (below 1 us: within 1 us absolute)
    assert h.quantile(1.0) == 1.0 and h.quantile(0.0) == 1e-7  # q = 0: the first rank, at the min


def test_histogram_empty_is_nan_and_bad_input_is_refused():
    h = LatencyHistogram()
    assert math.isnan(h.quantile(0.5)) and math.isnan(h.quantile(1.0)) and h.count == 0
    assert all(math.isnan(v) for v in CommandTracker().latency_percentiles())
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="finite"):
            h.add(bad)
    for q in (-0.1, 1.5, math.nan):
        with pytest.raises(ValueError, match="q must be in"):
            h.quantile(q)
    for kw in ({"low": 0.0}, {"low": 1.0, "high": 1.0}, {"high": math.inf}, {"low": math.nan}):
        with pytest.raises(ValueError, match="low < high"):
            LatencyHistogram(**kw)
    for bpd in (0, 2.5, -3):
        with pytest.raises(ValueError, match="bins_per_decade"):
            LatencyHistogram(bins_per_decade=bpd)
    with pytest.raises(TypeError):
        LatencyHistogram(1e-6)  # keyword-only


@pytest.mark.parametrize("low, high, bpd, bins", [(1e-6, 10.0, 200, 1400), (1e-3, 1.0, 10, 30), (1.0, 2.0, 1, 1)])
def test_histogram_size_is_fixed_by_its_range(low, high, bpd, bins):
    assert LatencyHistogram(low=low, high=high, bins_per_decade=bpd).nbytes == 8 * (bins + 2)


def _state_bytes(obj) -> int:
    """sys.getsizeof of an object's attributes and of the items of its containers (one level)."""
    total = 0
    for v in vars(obj).values():
        total += sys.getsizeof(v)
        if isinstance(v, dict):
            total += sum(sys.getsizeof(k) + sys.getsizeof(x) for k, x in v.items())
        elif isinstance(v, (list, tuple, set, deque)):
            total += sum(sys.getsizeof(x) for x in v)
    return total


def test_tracker_memory_does_not_grow_with_the_commands():
    """10^3 and 10^5 commands answered (latencies 0.1-10 ms, some lost): the tracker's state,
    the histogram's included, is the same size (a structure that kept one entry per command
    would be 100x larger)."""
    t = CommandTracker()
    sizes = {}
    for k in range(100_000):
        t.published(k, 0, lateness=0.0, period=0.005)
        if k % 97:
            t.received(k, 100_000 + (k * 7919) % 10_000_000)
        t.tick(k + 1)
        if k + 1 in (1_000, 100_000):
            sizes[k + 1] = (_state_bytes(t), _state_bytes(t.latency), t.pending)
    assert t.answered == 100_000 - len(range(0, 100_000, 97)) and t.lost > 0
    assert sizes[1_000] == sizes[100_000], sizes
