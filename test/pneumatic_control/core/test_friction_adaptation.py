"""The online Coulomb friction estimate (core/adaptation.py, "Friction") alone and in the loop."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pneumatic_control.core import adaptation as ad
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate
from pneumatic_control.core.trajectories import ramps
from pneumatic_control.errors import UsageError
from pneumatic_sim.params import IDX
from pneumatic_sim.plant import Plant

_FC = IDX["coulomb_friction"]
DT = 0.005


def _friction(case: str, factor: float):
    sc = get_scenario(case)
    p = sc.plant
    return sc, p.replace(coulomb_friction=factor * p.coulomb_friction,
                         static_friction=factor * p.static_friction)


@pytest.mark.parametrize("kw, match", [
    (dict(friction_forgetting=0.0), "friction_forgetting"),
    (dict(friction_forgetting=1.01), "friction_forgetting"),
    (dict(friction_velocity_min=0.0), "friction_velocity_min"),
    (dict(friction_acceleration_max=-1.0), "friction_acceleration_max"),
    (dict(friction_bounds=(1.2, 3.0)), "friction_bounds"),
    (dict(friction_bounds=(0.5, 0.9)), "friction_bounds"),
    (dict(friction_rate_max=0.0), "friction_rate_max"),
    (dict(friction_samples_min=0.5), "friction_samples_min"),
    (dict(friction_velocity_min=math.nan), "finite"),
])
def test_config_validates(kw, match):
    with pytest.raises(ValueError, match=match):
        ad.config(DesignModel.from_plant(get_scenario("1").plant), **kw)


def test_simulate_refuses_bad_friction_settings_with_one_line():
    with pytest.raises(UsageError, match="adaptation settings: friction_bounds"):
        simulate(get_scenario("1"), "bsmc", duration=0.1, adaptation={"friction_bounds": (2.0, 3.0)})


def _moving_state(cfg, y_now: float, *, moved: float = 2e-3) -> np.ndarray:
    """A state whose window of positions says the piston moved ``moved`` m over the window."""
    s = ad.initial_state(cfg)
    s[ad.S_FRING:ad.S_FRING + ad.FRICTION_WINDOW] = y_now - moved
    s[ad.S_FSEEN] = ad.FRICTION_WINDOW
    return s


# one sample moving out at 0.1 m/s: (y, p1, p2, velocity, acceleration, u)
_GOOD = (0.0, 1.2e6, 1.0e6, 0.1, 0.2, 3.0)


@pytest.mark.parametrize("change, moved, reason", [
    ({}, 2e-3, "updated"),
    ({5: 0.0}, 2e-3, "zero_voltage"),
    ({1: math.nan}, 2e-3, "implausible_pressure"),
    ({2: 1.0e4}, 2e-3, "implausible_pressure"),
    ({3: math.inf}, 2e-3, "implausible_pressure"),
    ({0: 0.248}, 2e-3, "end_stop"),
    ({3: 0.02}, 2e-3, "slow"),
    ({}, 0.0, "not_moving"),          # the observer says it moves, the encoder does not (sticking)
    ({}, -2e-3, "not_moving"),        # the encoder moved the other way
    ({4: 3.0}, 2e-3, "accelerating"),
])
def test_gating(change, moved, reason):
    """Each gate leaves the means and the model alone and says why; a good sample updates the
    mean of its direction only."""
    m = DesignModel.from_plant(get_scenario("1").plant)
    cfg = ad.config(m)
    args = list(_GOOD)
    for i, v in change.items():
        args[i] = v
    state = _moving_state(cfg, args[0], moved=moved)
    before = state.copy()
    ad.friction_update(state, cfg, m.array, *args, DT)
    assert ad.FRICTION_REASONS[int(state[ad.S_FREASON])] == reason
    if reason == "updated":
        assert state[ad.S_FWP] == 1.0 and state[ad.S_FWN] == 0.0 and state[ad.S_FUPDATES] == 1
    else:
        assert state[ad.S_FWP] == before[ad.S_FWP] and state[ad.S_FMP] == before[ad.S_FMP]
    assert m.array[_FC] == m.params.coulomb_friction  # (one direction seen: the model's value)


def test_one_direction_alone_leaves_the_model_value():
    """A long ramp one way: the constant force and the friction cannot be told apart, so the
    model's Coulomb friction stays."""
    sc, plant = _friction("1", 2.0)
    one_way = dataclasses.replace(sc, reference=ramps((0.5,), (0.05,), 0.5), duration=4.0)
    r = simulate(one_way, "bsmc", plant=plant)
    assert np.all(r["coulomb_friction"] == sc.plant.coulomb_friction)


def test_friction_is_off_without_adaptation_or_when_asked_or_without_model_friction():
    sc, plant = _friction("1", 2.0)
    fc0 = sc.plant.coulomb_friction
    for adaptation in (False, {"friction": False}):
        r = simulate(sc, "bsmc", plant=plant, adaptation=adaptation, duration=4.0)
        assert np.all(r["coulomb_friction"] == fc0)
    frictionless = DesignModel.from_plant(sc.plant.replace(coulomb_friction=0.0, static_friction=0.0))
    assert ad.config(frictionless)[ad.C_FRIC] == 0.0
    assert ad.friction_on(True) and not ad.friction_on(False) and not ad.friction_on({"friction": False})
    assert ad.choice(True, True) is True and ad.choice(False, True) is False
    assert ad.choice(True, False) == {"friction": False}


@pytest.mark.parametrize("case, factor", [("1", 2.0), ("1", 3.0), ("4", 2.0), ("4", 3.0), ("1", 0.5)])
def test_estimate_converges_and_cuts_the_error(case, factor):
    """Coulomb friction x0.5 .. x3: the estimate ends within 5 % of the truth, is within 10 % from
    3 s on, and the RMSE is lower than with the model's friction."""
    sc, plant = _friction(case, factor)
    on = simulate(sc, "bsmc", plant=plant)
    off = simulate(sc, "bsmc", plant=plant, adaptation={"friction": False})
    truth = plant.coulomb_friction
    fc = on["coulomb_friction"]
    assert fc[-1] == pytest.approx(truth, rel=0.05)
    assert np.all(np.abs(fc[on["t"] >= 3.0] / truth - 1.0) <= 0.10)
    assert on.metrics["rmse_m"] < off.metrics["rmse_m"]


def test_projection_and_rate_bound():
    """x3 friction with bounds 0.5 .. 1.5 x the model's: the estimate stops at 1.5x, stays within
    both bounds, and moves at most the rate bound per sample."""
    sc, plant = _friction("1", 3.0)
    r = simulate(sc, "bsmc", plant=plant, adaptation={"friction_bounds": (0.5, 1.5)})
    fc0 = sc.plant.coulomb_friction
    fc = r["coulomb_friction"]
    assert fc[-1] == 1.5 * fc0
    assert np.all((fc >= 0.5 * fc0) & (fc <= 1.5 * fc0))
    assert np.max(np.abs(np.diff(fc))) <= ad.FRICTION_RATE_MAX * fc0 * sc.dt * (1 + 1e-12)


def test_standstill_and_slow_motion_do_not_move_it():
    """60 s held at mid-stroke, then case 2's 20 mm/s ramps (below the velocity gate): the model's
    friction throughout."""
    sc, plant = _friction("1", 2.0)
    hold = dataclasses.replace(sc, reference=ramps(slopes=(0.0, 0.0, 0.0)), duration=60.0)
    assert np.all(simulate(hold, "bsmc", plant=plant)["coulomb_friction"] == sc.plant.coulomb_friction)
    sc2, plant2 = _friction("2", 3.0)
    assert np.all(simulate(sc2, "bsmc", plant=plant2)["coulomb_friction"] == sc2.plant.coulomb_friction)


def test_the_class_replays_the_compiled_loop_exactly():
    """FlowGainEstimator.update + update_friction (what the nodes run) fed the offline run's
    measurements and observer estimates give the offline run's friction sample by sample."""
    sc, plant = _friction("1", 2.0)
    r = simulate(sc, "bsmc", plant=plant, duration=6.0)
    m = DesignModel.from_plant(sc.plant)
    est = ad.FlowGainEstimator(m)
    got = []
    for k in range(len(r["t"])):
        if k == 0:
            est.update(r["position"][0], r["pressure_1"][0], r["pressure_2"][0], 0.0, sc.dt)
            est.update_friction(r["position"][0], r["pressure_1"][0], r["pressure_2"][0], 0.0, 0.0, 0.0, sc.dt)
        else:
            y, p1, p2 = r["position"][k], r["pressure_1"][k], r["pressure_2"][k]
            est.update(y, p1, p2, r["voltage"][k - 1], sc.dt)
            est.update_friction(y, p1, p2, r["est_velocity"][k], r["est_acceleration"][k],
                                r["voltage"][k - 1], sc.dt)
        got.append(m.coulomb_friction)  # in force at sample k
    assert np.array_equal(np.array(got), r["coulomb_friction"])
    assert est.friction == m.coulomb_friction and est.friction_updates > 100
    assert "coulomb friction estimate (N)" in est.status()
    est.reset()
    assert m.coulomb_friction == sc.plant.coulomb_friction and est.friction_updates == 0


def test_restart_refills_the_window():
    m = DesignModel.from_plant(get_scenario("1").plant)
    est = ad.FlowGainEstimator(m)
    est.state[ad.S_FSEEN] = 50.0
    est.restart()
    assert est.state[ad.S_FSEEN] == 0.0


def test_a_plant_object_run_equals_the_compiled_loop_with_the_estimate():
    """ControlStack against Plant (Python, sample by sample) and the compiled loop: the same
    friction column to the bit."""
    sc, plant = _friction("4", 2.0)
    a = simulate(sc, "bsmc", plant=plant, duration=6.0)
    b = simulate(sc, "bsmc", plant=Plant(plant, seed=0), duration=6.0)
    assert np.array_equal(a["coulomb_friction"], b["coulomb_friction"])
    assert a["coulomb_friction"][-1] != sc.plant.coulomb_friction


@pytest.mark.parametrize("case", ["1", "2", "3", "4"])
def test_nominal_cost(case):
    """On the nominal plant the estimate costs at most 2 % of the RMSE without it."""
    sc = get_scenario(case)
    on = simulate(sc, "bsmc").metrics["rmse_m"]
    off = simulate(sc, "bsmc", adaptation={"friction": False}).metrics["rmse_m"]
    assert on <= 1.02 * off
