"""The online flow-gain estimator (core/adaptation.py) alone and in the offline loop."""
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


def _plant(case: str, factor: float, **changes):
    sc = get_scenario(case)
    return sc, sc.plant.replace(sonic_conductance=factor * sc.plant.sonic_conductance, **changes)


@pytest.mark.parametrize("law", ["gas", "paper"])
@pytest.mark.parametrize("theta", [0.5, 1.7])
def test_set_flow_gain_scales_the_input_gain_and_nothing_else(law, theta):
    sc = get_scenario("1")
    m = DesignModel.from_plant(sc.plant.replace(model=law))
    before = m.r_terms(0.03, 1.2e6, 0.9e6)
    m.set_flow_gain(theta)
    after = m.r_terms(0.03, 1.2e6, 0.9e6)
    assert m.flow_gain == pytest.approx(theta, rel=1e-12)
    assert after[:2] == before[:2]
    assert after[2] == pytest.approx(theta * before[2], rel=1e-12)
    assert after[3] == pytest.approx(theta * before[3], rel=1e-12)
    m.set_flow_gain(1.0)
    assert m.array[IDX["sonic_conductance"]] == m.params.sonic_conductance


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_set_flow_gain_refuses_non_physical_factors(bad):
    with pytest.raises(ValueError, match="flow-gain factor"):
        DesignModel.from_plant(get_scenario("1").plant).set_flow_gain(bad)


@pytest.mark.parametrize("kw, match", [
    (dict(forgetting=0.0), "forgetting"),
    (dict(forgetting=1.5), "forgetting"),
    (dict(bounds=(1.2, 3.0)), "bounds"),
    (dict(bounds=(0.3, 0.9)), "bounds"),
    (dict(rate_max=0.0), "rate_max"),
    (dict(opening_min=1.0), "opening_min"),
    (dict(rows="ports"), "rows"),
    (dict(covariance_init=1e3, covariance_max=10.0), "covariance_init"),
    (dict(end_stop_margin=math.nan), "finite"),
    (dict(covariance_min=200.0), "covariance_min"),
    (dict(change_threshold=-0.1), "change_threshold"),
])
def test_config_validates(kw, match):
    with pytest.raises(ValueError, match=match):
        ad.config(DesignModel.from_plant(get_scenario("1").plant), **kw)


def test_simulate_refuses_unknown_adaptation_settings():
    with pytest.raises(UsageError, match="adaptation settings"):
        simulate(get_scenario("1"), "bsmc", duration=0.1, adaptation={"speed": 2.0})


# one interval from a mid-stroke state with chamber 1 filling: (y_a, p1_a, p2_a, y_b, p1_b, p2_b, u)
_GOOD = (0.0, 1.0e6, 1.0e6, 1.0e-3, 1.05e6, 0.98e6, 5.0)


@pytest.mark.parametrize("change, reason", [
    ({}, "updated"),
    ({6: 0.0}, "zero_voltage"),
    ({6: 10.0}, "saturated"),
    ({6: -10.0}, "saturated"),
    ({6: 0.2}, "valve_closed"),
    ({0: 0.247, 3: 0.248}, "end_stop"),
    ({4: math.nan}, "implausible_pressure"),
    ({4: 9.0e6}, "implausible_pressure"),
    ({1: 1.0e4}, "implausible_pressure"),
    # a chamber 3 % above the model's supply: the supply is not the model's (not measured)
    ({5: 1.03 * get_scenario("1").plant.supply_pressure}, "implausible_pressure"),
])
def test_gating(change, reason):
    """Each gate freezes the estimate and the covariance and says why; a good interval updates."""
    m = DesignModel.from_plant(get_scenario("1").plant)
    cfg = ad.config(m)
    state = ad.initial_state(cfg)
    state[ad.S_XV] = 5.0 if change.get(6, 5.0) > 1.0 else 0.0  # the spool already open (or closed)
    args = list(_GOOD)
    for i, v in change.items():
        args[i] = v
    before = state.copy()
    ad.flow_gain_update(state, cfg, m.array, *args, 0.005)
    assert ad.REASONS[int(state[ad.S_REASON])] == reason
    if reason == "updated":
        assert state[ad.S_THETA] != before[ad.S_THETA] and state[ad.S_UPDATES] == 1
    else:
        assert state[ad.S_THETA] == before[ad.S_THETA] and state[ad.S_COV] == before[ad.S_COV]
        assert m.array[IDX["sonic_conductance"]] == m.params.sonic_conductance


def test_disabled_estimator_never_writes_the_model():
    m = DesignModel.from_plant(get_scenario("1").plant)
    cfg = ad.config(m, enabled=False)
    state = ad.initial_state(cfg)
    state[ad.S_XV] = 5.0
    ad.flow_gain_update(state, cfg, m.array, *_GOOD, 0.005)
    assert ad.REASONS[int(state[ad.S_REASON])] == "off"
    assert state[ad.S_THETA] == 1.0 and m.flow_gain == 1.0


@pytest.mark.parametrize("case, factor, tol", [("1", 0.5, 0.02), ("1", 0.7, 0.02), ("1", 1.3, 0.02),
                                               ("1", 2.0, 0.05), ("3", 0.7, 0.02), ("4", 1.3, 0.02)])
def test_estimate_converges_to_the_true_factor(case, factor, tol):
    """On the gas-law plant with its conductance scaled the estimate ends within ``tol`` of the
    factor (a valve 2x the model's is run at smaller openings, where the leakage the model lacks
    weighs more: 1.925 measured), and it is within 10 % after at most 3 s and stays there."""
    sc, plant = _plant(case, factor)
    r = simulate(sc, "bsmc", plant=plant, adaptation=True)
    th = r["flow_gain"]
    assert th[-1] == pytest.approx(factor, rel=tol)
    outside = np.nonzero(np.abs(th / factor - 1.0) > 0.10)[0]
    settled = r["t"][outside[-1] + 1] if outside.size else 0.0
    assert settled <= 3.0


@pytest.mark.parametrize("factor, bounds, hit", [(1.6, (0.3, 1.4), 1.4), (0.5, (0.8, 3.0), 0.8)])
def test_projection_and_rate_bound(factor, bounds, hit):
    """A valve outside the bounds: the estimate stops at the bound it meets, stays within both,
    and never moves more than the rate bound per second."""
    sc, plant = _plant("1", factor)
    r = simulate(sc, "bsmc", plant=plant, adaptation={"bounds": bounds})
    th = r["flow_gain"]
    assert th[-1] == hit
    assert np.all((th >= bounds[0]) & (th <= bounds[1]))
    assert np.max(np.abs(np.diff(th))) <= ad.RATE_MAX * sc.dt * (1 + 1e-12)


def test_standstill_does_not_drift():
    """60 s held at mid-stroke (the valve near its centre) on a x0.7 valve: the estimate moves
    less than 2 %."""
    sc, plant = _plant("1", 0.7)
    hold = dataclasses.replace(sc, reference=ramps(slopes=(0.0, 0.0, 0.0)), duration=60.0)
    r = simulate(hold, "bsmc", plant=plant, adaptation=True)
    assert np.max(np.abs(r["flow_gain"] - 1.0)) < 0.02


def test_the_class_replays_the_compiled_loop_exactly():
    """FlowGainEstimator (what the nodes run) fed the offline run's measurements gives the
    offline run's estimate sample by sample, and writes it into its model."""
    sc, plant = _plant("1", 0.7)
    r = simulate(sc, "bsmc", plant=plant, adaptation=True, duration=4.0)
    m = DesignModel.from_plant(sc.plant)
    est = ad.FlowGainEstimator(m)
    got = []
    for k in range(len(r["t"])):
        got.append(est.value)  # in force at sample k
        if k + 1 < len(r["t"]):
            if k == 0:
                est.update(r["position"][0], r["pressure_1"][0], r["pressure_2"][0], 0.0, sc.dt)
            est.update(r["position"][k + 1], r["pressure_1"][k + 1], r["pressure_2"][k + 1],
                       r["voltage"][k], sc.dt)
    assert np.array_equal(np.array(got), r["flow_gain"])
    assert m.flow_gain == pytest.approx(est.value, rel=1e-12)
    assert est.updates > 100 and est.value < 0.8
    est.reset()
    assert est.value == 1.0 and m.flow_gain == 1.0 and est.updates == 0


@pytest.mark.parametrize("case", ["1", "3"])
def test_adaptation_is_the_default_and_costs_little_on_the_exact_model(case):
    """On by default; off is the plain loop. On the plant the model describes exactly the
    estimate's wander costs at most 20 % (case 1: 0.165 against 0.143 mm), and the default loop
    stays within 2 % of the loop with neither the estimate nor the friction feedforward."""
    sc = get_scenario(case)
    default = simulate(sc, "bsmc")
    off = simulate(sc, "bsmc", adaptation=False)
    on = simulate(sc, "bsmc", adaptation=True)
    bare = simulate(sc, "bsmc", adaptation=False, gains={"friction_velocity": 0.0})
    assert np.array_equal(default.data, on.data) and default.adaptation
    assert np.all(off["flow_gain"] == 1.0) and not np.all(on["flow_gain"] == 1.0)
    assert on.metrics["rmse_m"] <= 1.2 * off.metrics["rmse_m"]
    assert on.metrics["rmse_m"] <= 1.02 * bare.metrics["rmse_m"]
    assert on.model.flow_gain == 1.0  # the run's model is not the one it changed


@pytest.mark.parametrize("case", ["1", "3", "4"])
@pytest.mark.parametrize("factor", [0.7, 1.3])
def test_adaptation_keeps_a_mismatched_valve_near_nominal(case, factor):
    """Conductance x0.7 / x1.3: within 1.5x the nominal RMSE and below the PID's."""
    sc, plant = _plant(case, factor)
    nominal = simulate(sc, "bsmc").metrics["rmse_m"]
    on = simulate(sc, "bsmc", plant=plant, adaptation=True).metrics["rmse_m"]
    off = simulate(sc, "bsmc", plant=plant, adaptation=False).metrics["rmse_m"]
    pid = simulate(sc, "pid", plant=plant).metrics["rmse_m"]
    assert on <= 1.5 * nominal and on < pid and on < off


def test_a_covariance_floor_follows_a_changed_valve_faster():
    """The same measurements (case 1 on a x0.7 valve) with the estimate started converged at 1.0
    (the valve changed just before): with a covariance floor the estimate reaches 0.77 sooner."""
    sc, plant = _plant("1", 0.7)
    r = simulate(sc, "bsmc", plant=plant, adaptation=True, duration=8.0)
    times = []
    for floor in (0.0, 5.0):
        m = DesignModel.from_plant(sc.plant)
        est = ad.FlowGainEstimator(m, covariance_min=floor)
        est.state[ad.S_COV] = 1e-3  # as after a long converged run
        t_hit = math.inf
        for k in range(1, len(r["t"])):
            if k == 1:
                est.update(r["position"][0], r["pressure_1"][0], r["pressure_2"][0], 0.0, sc.dt)
            est.update(r["position"][k], r["pressure_1"][k], r["pressure_2"][k], r["voltage"][k - 1], sc.dt)
            if est.value <= 0.77 and t_hit == math.inf:
                t_hit = r["t"][k]
        times.append(t_hit)
    assert times[1] < times[0]


@pytest.mark.parametrize("factor", [0.7, 1.3])
def test_edges_mode_estimates_every_edge_and_writes_them(factor):
    """rows='edges': each metering edge gets its own factor (the model's four edge entries); on
    a valve scaled as a whole all four end near the factor and the model's scalar stays 1."""
    sc, plant = _plant("1", factor)
    r = simulate(sc, "bsmc", plant=plant, adaptation={"rows": "edges"})
    m = DesignModel.from_plant(sc.plant)
    est = ad.FlowGainEstimator(m, rows="edges")
    est.update(r["position"][0], r["pressure_1"][0], r["pressure_2"][0], 0.0, sc.dt)
    for k in range(1, len(r["t"])):
        est.update(r["position"][k], r["pressure_1"][k], r["pressure_2"][k], r["voltage"][k - 1], sc.dt)
    assert est.value == r["flow_gain"][-1]  # the replay is the compiled loop's estimate
    assert m.edge_gains == pytest.approx([factor] * 4, rel=0.03)
    assert m.flow_gain == 1.0
    est.reset()
    assert m.edge_gains == (1.0,) * 4


@pytest.mark.parametrize("changes", [{"sonic_conductance": 0.7}, {"sonic_conductance": 1.3},
                                     {"sonic_conductance": 1.3, "mass": 4.0}],
                         ids=lambda c: ",".join(f"{k}x{v:g}" for k, v in c.items()))
def test_the_online_estimate_agrees_with_identify_on_the_same_data(changes):
    """An ident run (PID, no adaptation in the loop): identify's conductance over the base and the
    online estimator fed the same measurements agree within 1.5 % (measured: 0.2-0.7 %)."""
    from pneumatic_control.core import identify as idf
    from pneumatic_control.core.supply import MeasuredSupply

    ident = get_scenario("ident")
    base = ident.plant
    plant = base.replace(**{k: v * getattr(base, k) for k, v in changes.items()})
    r = simulate(ident, "pid", plant=plant, model=DesignModel(base))
    data = idf.IdentData(ident.dt, r["position"], r["pressure_1"], r["pressure_2"], r["voltage"])
    identified = idf.identify(data, base).estimates["sonic_conductance"].value / base.sonic_conductance
    m = DesignModel.from_plant(base)
    MeasuredSupply(m).update(plant.supply_pressure)
    est = ad.FlowGainEstimator(m)
    est.update(data.position[0], data.pressure_1[0], data.pressure_2[0], 0.0, ident.dt)
    for k in range(1, len(data)):
        est.update(data.position[k], data.pressure_1[k], data.pressure_2[k], data.voltage[k - 1], ident.dt)
    assert identified == pytest.approx(changes["sonic_conductance"], rel=0.01)
    assert est.value == pytest.approx(identified, rel=0.015)


def test_change_detection_resets_the_covariance_when_the_valve_changes():
    """A converged estimate (covariance 1e-3) at 1.0 fed a x0.7 valve's data: with change
    detection the covariance is reset and the estimate reaches 0.77 sooner; without, no reset."""
    sc, plant = _plant("1", 0.7)
    r = simulate(sc, "bsmc", plant=plant, adaptation=True, duration=8.0)
    hit = {}
    for thr in (0.0, 0.1):
        est = ad.FlowGainEstimator(DesignModel.from_plant(sc.plant), change_threshold=thr)
        est.state[ad.S_COV] = 1e-3
        hit[thr] = math.inf
        est.update(r["position"][0], r["pressure_1"][0], r["pressure_2"][0], 0.0, sc.dt)
        for k in range(1, len(r["t"])):
            est.update(r["position"][k], r["pressure_1"][k], r["pressure_2"][k], r["voltage"][k - 1], sc.dt)
            if est.value <= 0.77 and hit[thr] == math.inf:
                hit[thr] = r["t"][k]
        assert (est.state[ad.S_CHANGES] > 0) == (thr > 0)
    assert hit[0.1] < hit[0.0]


def test_change_detection_stays_quiet_on_the_nominal_plant():
    sc = get_scenario("1")
    plain = simulate(sc, "bsmc", adaptation=True)
    detecting = simulate(sc, "bsmc", adaptation={"change_threshold": 0.1})
    assert np.array_equal(plain.data, detecting.data)  # no reset fired: the same run to the bit
