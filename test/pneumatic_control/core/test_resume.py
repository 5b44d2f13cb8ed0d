"""The reference blend after a resume (core/resume.py): starts at the measured position, ends on
the reference, its derivatives are those of the blended position, nothing changes without an
offset."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pneumatic_control.core.resume import ResumeBlend, ValveHold
from pneumatic_control.core.scenarios import get_scenario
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


@pytest.mark.parametrize("at_rest", [False, True])
def test_the_blended_derivatives_are_the_derivatives_of_the_blended_position(at_rest):
    b = ResumeBlend(duration=T)
    b.start(0.0, 0.12, _ref(0.0), at_rest=at_rest)
    h = 1e-4
    t = np.arange(0.0, T, h)
    out = np.array([b.apply(x, _ref(x)) for x in t])
    for k in range(3):  # velocity, acceleration, jerk from finite differences of the column before
        num = np.gradient(out[:, k], h)[5:-5]
        assert np.allclose(num, out[5:-5, k + 1], rtol=1e-3, atol=2e-3 * np.max(np.abs(out[:, k + 1]))), k


def test_from_rest_the_blend_starts_standing_at_the_measurement_and_ends_on_the_reference():
    b = ResumeBlend(duration=T)
    assert b.start(2.0, -0.15, _ref(2.0), at_rest=True) and b.blends == 1
    at = b.apply(2.0, _ref(2.0))  # the standing piston: its position, no velocity, no acceleration
    assert at == pytest.approx((-0.15, 0.0, 0.0, 0.0), abs=1e-12)
    assert b.apply(2.0 + T, _ref(2.0 + T)) == _ref(2.0 + T) and not b.active


@pytest.mark.parametrize("at_rest", [True, False])
def test_a_piston_standing_above_a_rising_reference_is_not_led_past_its_crest(at_rest):
    """Case 1 (a 0.2 m sine): the piston stood at 169 mm while the reference came round to 49 mm,
    rising at 0.3 m/s (an overload: commands lost for 0.85 s). From rest the blend stays between
    the two, under the crest (0.2 m); the offset carried along the reference (for a piston still
    moving) leads it more than 10 mm past the crest, towards the 0.25 m end stop."""
    ref = get_scenario("1").reference
    t_r = 16.16  # (case 1's reference at 49.7 mm, rising at 0.304 m/s)
    b = ResumeBlend(duration=0.7)
    b.start(t_r, 0.169, ref.sample(t_r), at_rest=at_rest)
    top = max(b.apply(t, ref.sample(t)).position for t in np.arange(t_r, t_r + 0.7, 0.001))
    assert (top <= 0.2) if at_rest else (top > 0.21), top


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


# -- ValveHold: the valve's safe state seen in the measured applied voltage ---------------------
def test_a_hold_starts_after_the_given_zeros_in_a_row_and_ends_with_a_voltage_applied():
    h = ValveHold(samples=3)
    assert [h.update(0.0, 2.0) for _ in range(4)] == [False, False, True, True]
    assert h.holds == 1 and h.held_samples == 2
    assert not h.update(0.4, 2.0) and not h.held  # the valve applies again: the hold ends
    assert [h.update(0.0, 2.0) for _ in range(3)] == [False, False, True] and h.holds == 2


@pytest.mark.parametrize("applied, commanded, why", [
    (0.0, 0.0, "a command of exactly 0 V is applied as 0 V"),
    (1e-9, 2.0, "any voltage applied: the valve follows"),
    (-3.0, 2.0, "a slew-limited or other voltage: the valve follows"),
])
def test_no_hold_while_the_valve_applies_what_it_is_sent(applied, commanded, why):
    h = ValveHold(samples=2)
    assert not any(h.update(applied, commanded) for _ in range(10)), why
    assert h.holds == 0 and h.held_samples == 0


def test_a_voltage_between_zeros_restarts_the_count_and_reset_forgets_it():
    h = ValveHold(samples=3)
    h.update(0.0, 1.0), h.update(0.0, 1.0), h.update(0.5, 1.0)
    assert not h.update(0.0, 1.0) and not h.update(0.0, 1.0) and h.update(0.0, 1.0)
    h.reset()
    assert not h.held and not h.update(0.0, 1.0)


def test_before_the_first_command_nan_counts_as_not_zero():
    h = ValveHold(samples=1)
    assert h.update(0.0, float("nan"))  # a controller whose commands the plant never took


@pytest.mark.parametrize("samples, match", [(0, "integer >= 1"), (-2, "integer >= 1"), (1.5, "integer"),
                                            (True, "integer"), ("5", "integer")])
def test_hold_refuses_a_bad_count(samples, match):
    with pytest.raises(ValueError, match=match):
        ValveHold(samples=samples)


@pytest.mark.parametrize("applied", [float("nan"), float("inf"), -float("inf")])
def test_hold_refuses_a_non_finite_applied_voltage(applied):
    with pytest.raises(ValueError, match="applied voltage must be finite"):
        ValveHold().update(applied, 1.0)


def test_a_blend_anchored_while_held_is_not_counted():
    b = ResumeBlend(duration=T)
    assert b.start(1.0, 0.05, _ref(1.0), count=False) and b.active and b.blends == 0
    assert b.start(1.0, 0.05, _ref(1.0)) and b.blends == 1
