"""The reference blend after a resume (core/resume.py): starts at the measured position, ends on
the reference, its derivatives are those of the blended position, nothing changes without an
offset."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pneumatic_control.core.resume import ResumeBlend
from pneumatic_msgs_py.samples import Reference

T = 0.5


def _ref(t: float) -> Reference:  # a sine reference, 0.1 m at 0.5 Hz
    w = math.pi
    return Reference(0.1 * math.sin(w * t), 0.1 * w * math.cos(w * t), -0.1 * w ** 2 * math.sin(w * t),
                     -0.1 * w ** 3 * math.cos(w * t))


def test_the_blend_starts_at_the_measurement_and_ends_on_the_reference():
    b = ResumeBlend(duration=T)
    assert b.start(2.0, -0.15, _ref(2.0)) and b.active and b.blends == 1
    at = b.apply(2.0, _ref(2.0))  # the measured position, the reference's derivatives (S' = 0 there)
    assert at.position == pytest.approx(-0.15, abs=1e-12)
    assert tuple(at[1:]) == pytest.approx(tuple(_ref(2.0)[1:]), abs=1e-12)
    mid = b.apply(2.25, _ref(2.25))
    assert _ref(2.25).position > mid.position > -0.15
    assert b.apply(2.0 + T, _ref(2.0 + T)) == _ref(2.0 + T) and not b.active  # exactly the reference


def test_the_blended_derivatives_are_the_derivatives_of_the_blended_position():
    b = ResumeBlend(duration=T)
    b.start(0.0, 0.12, _ref(0.0))
    h = 1e-4
    t = np.arange(0.0, T, h)
    out = np.array([b.apply(x, _ref(x)) for x in t])
    for k in range(3):  # velocity, acceleration, jerk from finite differences of the column before
        num = np.gradient(out[:, k], h)[5:-5]
        assert np.allclose(num, out[5:-5, k + 1], rtol=1e-3, atol=2e-3 * np.max(np.abs(out[:, k + 1]))), k


def test_the_speed_it_adds_is_bounded_by_the_smoothstep_peak():
    b = ResumeBlend(duration=T)
    d = 0.19
    b.start(0.0, d, Reference(0.0, 0.0, 0.0, 0.0))
    v = [b.apply(x, Reference(0.0, 0.0, 0.0, 0.0)).velocity for x in np.linspace(0.0, T, 2001)]
    assert max(map(abs, v)) == pytest.approx(35.0 / 16.0 * d / T, rel=1e-4)


@pytest.mark.parametrize("duration, position", [(T, 0.0), (T, 0.0009), (T, -0.001), (0.0, 0.2)])
def test_no_blend_within_min_offset_or_when_off(duration, position):
    b = ResumeBlend(duration=duration)
    assert not b.start(1.0, position, Reference(0.0, 0.0, 0.0, 0.0)) and not b.active
    assert b.apply(1.1, _ref(1.1)) is not None and b.apply(1.1, _ref(1.1)) == _ref(1.1)


def test_a_new_resume_replaces_the_blend_in_progress():
    b = ResumeBlend(duration=T)
    b.start(0.0, 0.1, Reference(0.0, 0.0, 0.0, 0.0))
    b.start(0.2, -0.05, Reference(0.0, 0.0, 0.0, 0.0))
    assert b.apply(0.2, Reference(0.0, 0.0, 0.0, 0.0)).position == pytest.approx(-0.05)
    assert b.blends == 2
    b.reset()
    assert not b.active


@pytest.mark.parametrize("kwargs, match", [
    ({"duration": -0.1}, "duration must be finite and >= 0"),
    ({"duration": math.inf}, "duration must be finite"),
    ({"min_offset": -1e-3}, "min_offset must be finite and >= 0"),
    ({"min_offset": math.nan}, "min_offset must be finite"),
])
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ResumeBlend(**kwargs)


def test_a_non_finite_resume_is_refused():
    with pytest.raises(ValueError, match="must be finite"):
        ResumeBlend().start(0.0, math.nan, Reference(0.0, 0.0, 0.0, 0.0))
