"""The plant's stamp gate (pure): a valve command must answer one of the last published samples."""
from __future__ import annotations

import pytest

from pneumatic_sim.nodes.sampling import PublishedSamples, SampleGrid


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
