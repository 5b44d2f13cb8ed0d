"""The controller's sample matcher: reset after a restart, the extrapolation limit, releasing the
samples that waited for a reference."""
from __future__ import annotations

import pytest

from pneumatic_control.nodes.matching import ReferenceBuffer, SampleMatcher
from pneumatic_msgs_py.samples import Estimate, Measurement, Reference

TS = 5_000_000
M = Measurement(0.0, 3e5, 3e5, 0.0)
R = Reference(0.0, 1.0, 0.0, 0.0)


def test_reset_forgets_the_last_answered_stamp():
    """A bogus sample far ahead, once answered, must not make the real stream stale forever."""
    m = SampleMatcher(needs_estimate=False)
    m.reference(10**15, R)
    assert len(m.measurement(10**15, M)) == 1
    assert m.measurement(TS, M) == [] and m.stale == 1
    m.reset()
    m.reference(TS, R)
    assert [r.stamp_ns for r in m.measurement(TS, M)] == [TS]


@pytest.mark.parametrize("behind, answered", [(1, True), (10, True), (11, False), (1000, False)])
def test_the_reference_is_carried_at_most_max_extrapolation(behind, answered):
    m = SampleMatcher(needs_estimate=False)  # default limit 0.05 s = 10 samples
    m.reference(0, R)
    out = m.measurement(behind * TS, M)
    assert bool(out) == answered
    if not answered:  # waits for a fresh reference, then goes
        assert m.waiting == 1
        (r,) = m.reference(behind * TS, R)
        assert r.exact_reference and m.waited == 1


def test_reference_buffer_refuses_a_negative_limit():
    with pytest.raises(ValueError, match="max_extrapolation must be >= 0"):
        ReferenceBuffer(4, max_extrapolation=-1.0)


def test_bsmc_sample_waits_for_its_estimate_not_released_by_a_reference():
    m = SampleMatcher(needs_estimate=True)
    m.reference(0, R)
    assert m.measurement(TS, M) == []
    assert m.reference(TS, R) == []  # still no estimate
    (r,) = m.estimate(TS, Estimate(0.0, 0.0, 0.0, 0.0, 0.0))
    assert r.stamp_ns == TS and r.exact_reference
