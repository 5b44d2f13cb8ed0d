"""Reference trajectories: analytic derivatives against finite differences, C3 shaping."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pneumatic_control.core import trajectories as tr
from pneumatic_control.core.scenarios import SCENARIOS

TRAJS = {
    "paper-sim": tr.paper_sim(0.2, 2.0, 0.01),
    "sine": tr.sine(0.2, 0.25, 1.0),
    "ramps": tr.ramps((0.5, 10.5, 20.5), (0.02, -0.02, 0.0), 1.0),
    "steps": tr.steps(0.0, 0.2, 0.25, 0.4, 0.5),
    "ident": tr.ident(),
    "ident-chirp": tr.ident(times=(0.5,), levels=(0.1,), chirp_start=1.5, chirp_duration=10.0, f1=3.0),
    # parameters off the cases' (whose fade-in and blend of 1 s hide a wrong power of them)
    "sine-fade-0.4": tr.sine(0.1, 0.5, 0.4),
    "ramps-blend-0.3": tr.ramps((0.5, 4.0), (0.05, -0.03), 0.3),
    "steps-1hz": tr.steps(0.05, 0.15, 1.0, 0.2, 0.333),  # (grid points off the edges)
    # a chirp with a fade of 0.4 s (a fade of 1 s hides a wrong power of it), wholly inside the
    # window of the finite-difference test, fade-out included
    "ident-chirp-fade-0.4": tr.ident(times=(0.2, 0.5), levels=(0.03, -0.05), edge=0.3, chirp_start=1.0,
                                     chirp_duration=9.0, amplitude=0.02, f0=0.5, f1=2.5, fade=0.4),
}


@pytest.mark.parametrize("name", list(TRAJS))
def test_derivatives_match_finite_differences(name):
    traj = TRAJS[name]
    h = 1e-6
    for t in np.linspace(0.01, 11.97, 157):
        r = traj.sample(t)
        rp, rm = traj.sample(t + h), traj.sample(t - h)
        np.testing.assert_allclose((rp.position - rm.position) / (2 * h), r.velocity, atol=1e-6)
        np.testing.assert_allclose((rp.velocity - rm.velocity) / (2 * h), r.acceleration, atol=1e-5)
        np.testing.assert_allclose((rp.acceleration - rm.acceleration) / (2 * h), r.jerk, atol=2e-4 * (1 + abs(r.jerk)))


def test_paper_sim_formula():
    r = TRAJS["paper-sim"].sample(3.0)
    np.testing.assert_allclose(r.position, 0.2 * math.sin(6.0) * (1 - math.exp(-0.27)))


def test_sine_after_fade_in_is_the_papers_case1():
    r = TRAJS["sine"].sample(1.7)
    np.testing.assert_allclose(r.position, 0.2 * math.sin(0.5 * math.pi * 1.7))
    np.testing.assert_allclose(r.velocity, 0.2 * 0.5 * math.pi * math.cos(0.5 * math.pi * 1.7))


def test_ramps_slope_20mm_per_s():
    r = TRAJS["ramps"].sample(5.0)
    np.testing.assert_allclose(r.velocity, 0.02)
    np.testing.assert_allclose(TRAJS["ramps"].sample(15.0).velocity, -0.02)


def test_steps_levels_and_period():
    s = TRAJS["steps"]
    assert s.sample(0.2).position == 0.0
    np.testing.assert_allclose(s.sample(1.5).position, 0.2)
    np.testing.assert_allclose(s.sample(3.5).position, 0.0, atol=1e-15)
    np.testing.assert_allclose(s.sample(5.5).position, 0.2)


def test_ident_levels_then_chirp():
    s = tr.ident()
    assert s.sample(0.4).position == 0.0
    np.testing.assert_allclose(s.sample(1.5).position, 0.08)
    np.testing.assert_allclose(s.sample(4.5).position, 0.2)
    np.testing.assert_allclose(s.sample(9.0).position, -0.2)
    np.testing.assert_allclose(s.sample(11.0).position, 0.0, atol=1e-15)
    # chirp (faded in over 1 s from 11.5 s): 30 mm, instantaneous frequency 0.3 -> 4 Hz over 15 s
    tau = 7.5
    ph = 2 * math.pi * (0.3 * tau + 0.5 * 3.7 * tau ** 2 / 15.0)
    np.testing.assert_allclose(s.sample(11.5 + tau).position, 0.03 * math.sin(ph), atol=1e-12)
    assert s.sample(26.6).position == 0.0 and s.sample(26.6).jerk == 0.0


@pytest.mark.parametrize("kwargs, match", [
    ({"times": (0.5, 1.0), "levels": (0.1,)}, "same length"),
    ({"times": (0.5, 0.7), "levels": (0.1, 0.2)}, "must not overlap"),
    ({"fade": 8.0}, "chirp_duration > 2 fade"),
    ({"f0": 5.0}, "0 < f0 < f1"),
    ({"chirp_start": 9.0}, "after the last move"),
])
def test_ident_refuses_inconsistent_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        tr.ident(**kwargs)


def test_smoothstep_is_c3_at_both_ends():
    for x in (0.0, 1.0):
        for side in (-1e-9, 1e-9):
            s = tr.smoothstep(x + side)
            np.testing.assert_allclose(s[1:], 0.0, atol=1e-5)
    np.testing.assert_allclose(tr.smoothstep_integral(1.0), 0.5)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_scenario_stays_inside_the_stroke(name):
    sc = SCENARIOS[name]
    assert sc.reference.peak(sc.duration) <= sc.plant.half_stroke * 0.9


@pytest.mark.parametrize("kw, match", [
    ({"kind": "spiral", "params": ()}, "unknown trajectory kind"),
    ({"kind": "sine", "params": (float("nan"), 1.0, 1.0)}, "finite"),
])
def test_bad_trajectory(kw, match):
    with pytest.raises(ValueError, match=match):
        tr.Trajectory(**kw)


def test_sample_rejects_nan_time():
    with pytest.raises(ValueError, match="finite"):
        TRAJS["sine"].sample(float("nan"))



# --- pinned after mutation testing (bench/mutate.py) ----------------------------------------------
def test_factory_defaults_are_the_papers_cases():
    assert tr.paper_sim() == TRAJS["paper-sim"]
    assert tr.sine() == TRAJS["sine"]
    assert tr.ramps() == TRAJS["ramps"]
    assert tr.steps() == TRAJS["steps"]


@pytest.mark.parametrize("traj, title", [
    (tr.paper_sim(), "200 mm sin(2 t)(1 - exp(-0.01 t^3))"),
    (tr.sine(), "200 mm sin(2 pi 0.25 t), 1 s fade-in"),
    (tr.ramps(), "ramps +20 mm/s from 0.5 s, -20 mm/s from 10.5 s, +0 mm/s from 20.5 s"),
    (tr.steps(), "steps 0 <-> 200 mm at 0.25 Hz, 0.4 s edges"),
    (tr.steps(0.05, 0.15, 1.0, 0.2, 0.333), "steps 50 <-> 150 mm at 1 Hz, 0.2 s edges"),
])
def test_titles_say_the_trajectory_in_mm(traj, title):
    assert title in traj.description


def test_step_edges_are_shaped_both_ways():
    """Half-way through the rising and the falling edge (0.4 s each) the level is half-way."""
    st = tr.steps(0.0, 0.2, 0.25, 0.4, 0.5)
    for t_mid, v_sign in ((0.5 + 0.2, 1.0), (0.5 + 2.0 + 0.2, -1.0)):
        r = st.sample(t_mid)
        np.testing.assert_allclose(r.position, 0.1, rtol=1e-12)
        assert np.sign(r.velocity) == v_sign and abs(r.velocity) > 0.2
    assert st.sample(0.5 + 2.0 + 0.45).position == 0.0  # low again after the falling edge


@pytest.mark.parametrize("edge", [0.0, -0.1, 2.0, 2.5])
def test_steps_edge_must_fit_half_a_period(edge):
    with pytest.raises(Exception, match="edge"):
        tr.steps(0.0, 0.2, 0.25, edge, 0.5)


def test_sine_without_fade_in_is_the_plain_sine():
    r = tr.sine(0.2, 0.25, 0.0).sample(0.3)
    w = 2 * math.pi * 0.25
    np.testing.assert_allclose(tuple(r), (0.2 * math.sin(w * 0.3), 0.2 * w * math.cos(w * 0.3),
                                          -0.2 * w * w * math.sin(w * 0.3), -0.2 * w**3 * math.cos(w * 0.3)))


@pytest.mark.parametrize("make, match", [
    (lambda: tr.ramps((0.5, 2.0), (0.02,)), "same length"),
    (lambda: tr.ramps((0.5,), (0.02, 0.0)), "same length"),
    (lambda: tr.ident(times=(0.5, 2.0), levels=(0.1,)), "same length"),
    (lambda: tr.ident(times=(0.5,), levels=(0.1, 0.2)), "same length"),
    (lambda: tr.ident(edge=-0.5), "edge must be > 0"),
    (lambda: tr.ident(fade=0.0), "chirp_duration > 2 fade > 0"),
])
def test_factories_refuse_inconsistent_arguments(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_trajectory_is_frozen_and_peak_covers_the_whole_duration():
    import dataclasses

    t = tr.sine(0.2, 0.25, 0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        t.kind = "steps"
    ramp = tr.ramps((0.0,), (0.02,), 0.1)  # rises all the time: the peak is at the end
    np.testing.assert_allclose(ramp.peak(2.0), ramp.sample(2.0).position, rtol=1e-12)


def test_steps_between_two_nonzero_levels():
    """low = 50 mm, high = 150 mm: half-way up the rising edge is 100 mm, and high, then low."""
    st = tr.steps(0.05, 0.15, 1.0, 0.2, 0.333)
    np.testing.assert_allclose(st.sample(0.333 + 0.1).position, 0.1, rtol=1e-12)
    np.testing.assert_allclose(st.sample(0.333 + 0.4).position, 0.15, rtol=1e-12)
    np.testing.assert_allclose(st.sample(0.333 + 0.9).position, 0.05, rtol=1e-12)


# --- the identification excitation (case ``ident``), pinned after mutation testing -------------
IDENT_DEFAULT = ((0.5, 2.0, 3.5, 5.0, 6.5, 8.0, 9.5), (0.08, -0.08, 0.2, -0.12, 0.12, -0.2, 0.0),
                 0.5, 11.5, 15.0, 0.03, 0.3, 4.0, 1.0)


def test_ident_defaults_are_the_documented_excitation():
    """Seven moves (0.5 s edges) to +-80, +-120, +-200 and 0 mm, then a 30 mm chirp 0.3-4 Hz over
    15 s from 11.5 s, faded over 1 s (docs/ROBUSTNESS.md, identification)."""
    times, levels, edge, start, dur, amp, f0, f1, fade = IDENT_DEFAULT
    assert tr.ident() == tr.ident(times, levels, edge, start, dur, amp, f0, f1, fade)
    assert tr.ident().params == (edge, 7.0, *times, *levels, start, dur, amp, f0, f1, fade)
    assert tr.ident().description == ("7 moves to 80, -80, 200, -120, 120, -200, 0 mm (0.5 s each), "
                                      "then a 30 mm chirp 0.3-4 Hz over 15 s")


def test_ident_chirp_fades_in_and_out_over_fade():
    """Half-way through the fade-in and the fade-out the envelope is S(1/2) = 1/2 of the chirp."""
    s = TRAJS["ident-chirp-fade-0.4"]
    for tau in (0.2, 9.0 - 0.2):
        ph = 2 * math.pi * (0.5 * tau + 0.5 * 2.0 * tau ** 2 / 9.0)
        np.testing.assert_allclose(s.sample(1.0 + tau).position, -0.05 + 0.5 * 0.02 * math.sin(ph),
                                   rtol=1e-12)
    assert s.sample(1.0).position == -0.05 == s.sample(10.0).position


@pytest.mark.parametrize("kwargs", [
    {"times": (0.5, 1.0), "levels": (0.1, 0.2)},               # moves that just touch (edge 0.5 s)
    {"times": (0.5,), "levels": (0.1,), "chirp_start": 1.0},  # the chirp right after the last move
    {"chirp_duration": 2.0 + 1e-9},
])
def test_ident_accepts_its_boundaries(kwargs):
    tr.ident(**kwargs)


@pytest.mark.parametrize("kwargs, match", [
    ({"edge": 0.0}, "edge must be > 0"),
    ({"chirp_duration": 2.0}, "chirp_duration > 2 fade"),
    ({"fade": -1.0, "chirp_duration": 1.0}, "2 fade > 0"),
    ({"f0": 0.0}, "0 < f0 < f1"),
    ({"f0": -1.0}, "0 < f0 < f1"),
    ({"f0": 4.0}, "0 < f0 < f1"),
    ({"times": (0.5,), "levels": (0.1,), "chirp_start": 1.0 - 1e-9}, "after the last move"),
    ({"times": (), "levels": ()}, "non-empty"),
])
def test_ident_refuses_each_boundary(kwargs, match):
    with pytest.raises(ValueError, match=match):
        tr.ident(**kwargs)


@pytest.mark.parametrize("t, position", [(0.2, 0.0), (0.5, 0.0), (5.0, 0.02 * (5.0 - 0.5 - 0.5)),
                                         (10.0, 0.02 * 9.0)])
def test_ramps_position(t, position):
    """Before the first ramp the position is 0; after a blended corner it trails the sharp ramp
    by half the blend time (integral of the smoothstep: x - 1/2 past the corner)."""
    np.testing.assert_allclose(TRAJS["ramps"].sample(t).position, position, atol=1e-15)


def test_sine_fade_in_position():
    """Half-way through a 0.4 s fade-in the envelope is S(1/2) = 1/2; a fade-in <= 0 is none."""
    w = 2 * math.pi * 0.5
    np.testing.assert_allclose(TRAJS["sine-fade-0.4"].sample(0.2).position, 0.5 * 0.1 * math.sin(w * 0.2),
                               rtol=1e-12)
    np.testing.assert_allclose(tr.sine(0.1, 0.5, -1.0).sample(0.2).position, 0.1 * math.sin(w * 0.2),
                               rtol=1e-12)


def test_steps_before_a_late_first_edge():
    """First edge at 3 s of a 4 s period: the level is low until then."""
    st = tr.steps(0.05, 0.15, 0.25, 0.4, 3.0)
    for t in (0.1, 1.5, 2.9):
        assert st.sample(t).position == 0.05 and st.sample(t).velocity == 0.0


def test_ident_moves_take_edge_seconds():
    """Half-way through a 0.5 s move the level is half-way (the default excitation)."""
    s = tr.ident()
    np.testing.assert_allclose(s.sample(0.75).position, 0.04, rtol=1e-12)
    np.testing.assert_allclose(s.sample(2.25).position, 0.0, atol=1e-15)
    np.testing.assert_allclose(s.sample(1.0).position, 0.08, rtol=1e-12)
