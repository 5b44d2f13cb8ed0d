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
    assert gate.check(grid.stamp(101)) == "future" and gate.check(grid.stamp(99 + 10**6)) == "future"
    assert gate.check(grid.stamp(99) + 1) == "off_grid" and gate.check(-(10**18)) == "off_grid"
    assert gate.check(grid.stamp(0) - 5 * grid.period_ns) == "past"  # on the grid, before sample 0
    assert PublishedSamples(grid, window=5).check(grid.stamp(0)) == "future"  # nothing published
    gate2 = PublishedSamples(grid, window=5)
    gate2.published(0, 0)
    gate2.published(2, 20)  # sample 1 was not published (an encoder dropout)
    assert gate2.check(grid.stamp(1)) == "unpublished"
    with pytest.raises(ValueError, match=">= 1 sample"):
        PublishedSamples(grid, window=0)
