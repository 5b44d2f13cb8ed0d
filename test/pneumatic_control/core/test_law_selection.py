"""The online choice of the valve law (core/adaptation.py, "The valve's law") and the design
model's law entry (core/model.py, ``LAW``)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pneumatic_control.core import adaptation as ad
from pneumatic_control.core import robustness as rb
from pneumatic_control.core.model import LAW, VALVE_LAWS, DesignModel
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate, simulate_batch
from pneumatic_control.core.stack import ControlStack
from pneumatic_control.errors import UsageError
from pneumatic_sim.plant import Plant

OFF = {"law_selection": False}


def _paper(case: str):
    sc = get_scenario(case)
    return sc, sc.plant.replace(model="paper")


@pytest.mark.parametrize("kw, match", [
    (dict(law_ratio=0.0), "law_ratio"),
    (dict(law_ratio=1.5), "law_ratio"),
    (dict(law_forgetting=1.0), "law_forgetting"),
    (dict(law_forgetting=0.0), "law_forgetting"),
    (dict(law_samples_min=0.5), "law_samples_min"),
    (dict(law_ratio=math.nan), "finite"),
])
def test_config_validates(kw, match):
    with pytest.raises(ValueError, match=match):
        ad.config(DesignModel.from_plant(get_scenario("1").plant), **kw)


def test_simulate_refuses_bad_law_settings_with_one_line():
    with pytest.raises(UsageError, match="adaptation settings: law_ratio"):
        simulate(get_scenario("1"), "bsmc", duration=0.1, adaptation={"law_ratio": 2.0})


@pytest.mark.parametrize("adaptation, on", [
    (True, True), (False, False), (OFF, False), ({"enabled": False}, False),
    ({"rows": "edges"}, False), ({"rows": "chambers"}, False), ({"friction": False}, True),
])
def test_which_settings_select_the_law(adaptation, on):
    m = DesignModel.from_plant(get_scenario("1").plant)
    assert ad.law_selection_on(adaptation) is on
    assert bool(ad.config_for(m, adaptation)[ad.C_LAW]) is on


@pytest.mark.parametrize("args, expected", [
    ((True, True, True), True), ((False, True, True), False),
    ((True, True, False), {"law_selection": False}),
    ((True, False, False), {"friction": False, "law_selection": False}),
])
def test_choice_of_the_switches(args, expected):
    assert ad.choice(*args) == expected


def test_the_model_on_the_other_law_is_the_other_models_r_terms():
    """A gas-law design model switched to the paper law gives the R terms of the same plant
    written with the paper law (same chamber modulus kappa p); back to gas, its own."""
    p = get_scenario("1").plant
    gas, paper = DesignModel.from_plant(p), DesignModel.from_plant(p.replace(model="paper"))
    own = gas.r_terms(0.01, 1.3e6, 0.9e6)
    assert gas.valve_law == "gas" and paper.valve_law == "paper"
    gas.set_valve_law("paper")
    assert gas.array[LAW] == VALVE_LAWS.index("paper")
    assert gas.r_terms(0.01, 1.3e6, 0.9e6) == pytest.approx(paper.r_terms(0.01, 1.3e6, 0.9e6), rel=1e-12)
    gas.set_valve_law("gas")
    assert gas.r_terms(0.01, 1.3e6, 0.9e6) == own
    with pytest.raises(ValueError, match="valve law must be one of"):
        gas.set_valve_law("linear")


def test_flow_gain_is_read_on_the_law_in_use():
    m = DesignModel.from_plant(get_scenario("1").plant)
    m.set_flow_gain(0.8)
    m.set_valve_law("paper")
    assert m.flow_gain == pytest.approx(0.8)
    m.array[ad._G] = 1.1 * m.params.paper_flow_gain
    assert m.flow_gain == pytest.approx(1.1)
    m.set_valve_law("gas")
    assert m.flow_gain == pytest.approx(0.8)


@pytest.mark.parametrize("case", ["1", "3", "4"])
def test_a_paper_valve_is_recognised_and_tracked_better(case):
    """On the paper valve law (design model gas, nominal) the model takes the paper law within 3 s
    and the RMSE falls below 0.7x the flow-gain estimate's alone."""
    sc, plant = _paper(case)
    on = simulate(sc, "bsmc", plant=plant)
    off = simulate(sc, "bsmc", plant=plant, adaptation=OFF)
    assert on.valve_law == "paper" and off.valve_law == "gas"
    assert on.valve_law_selection and not off.valve_law_selection
    assert on.metrics["rmse_m"] < 0.7 * off.metrics["rmse_m"]
    early = simulate(sc, "bsmc", plant=plant, duration=3.0)
    assert early.valve_law == "paper"


@pytest.mark.parametrize("case", ["1", "2", "3", "4"])
@pytest.mark.parametrize("change", [{}, {"sonic_conductance": 0.7}, {"sonic_conductance": 1.3},
                                    {"friction": 3.0}, {"valve_frequency": 40.0},
                                    {"pressure_noise": 10.0}])
def test_the_models_own_law_is_kept(case, change):
    """On plants with the model's own law the law never switches: the run equals the one without
    law selection to the bit."""
    sc = get_scenario(case)
    plant = rb.changed_plant(sc.plant, change, sc.duration)
    on = simulate(sc, "bsmc", plant=plant)
    off = simulate(sc, "bsmc", plant=plant, adaptation=OFF)
    assert on.valve_law == "gas"
    assert np.array_equal(on.data, off.data)


def test_monte_carlo_gas_plants_never_switch():
    """60 plants drawn from the study's envelope, case 1: every RMSE equal with and without."""
    sc = get_scenario("1")
    env = rb.DEFAULT_ENVELOPE
    plants = rb.study_plants(sc, env, rb.draw_factors(env, 60, 3))
    a = simulate_batch(sc, "bsmc", plants=plants)["rmse_m"]
    b = simulate_batch(sc, "bsmc", plants=plants, adaptation=OFF)["rmse_m"]
    assert np.array_equal(a, b)


def test_a_paper_design_model_on_a_gas_valve_takes_the_gas_law():
    """The choice works both ways: a design model written with the paper law, on the gas plant,
    takes the gas law."""
    sc = get_scenario("1")
    m = DesignModel.from_plant(sc.plant.replace(model="paper"))
    on = simulate(sc, "bsmc", model=m)
    off = simulate(sc, "bsmc", model=m, adaptation=OFF)
    assert on.valve_law == "gas"
    assert on.metrics["rmse_m"] < 0.5 * off.metrics["rmse_m"]


def test_the_class_replays_the_compiled_loop_and_resets_the_law():
    """FlowGainEstimator.update (what the nodes run) fed the offline run's measurements gives
    the offline run's flow gain sample by sample across the switch; reset() gives the model its
    own law back."""
    sc, plant = _paper("1")
    r = simulate(sc, "bsmc", plant=plant, duration=4.0)
    m = DesignModel.from_plant(sc.plant)
    est = ad.FlowGainEstimator(m)
    got, laws = [], []
    for k in range(len(r["t"])):
        y, p1, p2 = r["position"][k], r["pressure_1"][k], r["pressure_2"][k]
        est.update(y, p1, p2, r["voltage"][k - 1] if k else 0.0, sc.dt)
        est.update_friction(y, p1, p2, r["est_velocity"][k], r["est_acceleration"][k],
                            r["voltage"][k - 1] if k else 0.0, sc.dt)
        got.append(est.value)
        laws.append(m.valve_law)
    assert np.array_equal(np.array(got), r["flow_gain"])
    assert laws[0] == "gas" and laws[-1] == "paper" and est.law_switches == 1
    status = est.status()
    assert status["valve law in use"] == "paper" and status["valve law switches"] == 1
    est.reset()
    assert m.valve_law == "gas" and est.valve_law == "gas" and est.law_switches == 0


def test_a_plant_object_run_equals_the_compiled_loop_across_the_switch():
    """ControlStack against Plant (Python, sample by sample) and the compiled loop: the same run
    to the bit on the paper valve, the same law at the end."""
    sc, plant = _paper("4")
    a = simulate(sc, "bsmc", plant=plant, duration=4.0)
    b = simulate(sc, "bsmc", plant=Plant(plant, seed=0), duration=4.0)
    assert np.array_equal(a["voltage"], b["voltage"])
    assert a.valve_law == b.valve_law == "paper"


def test_the_stack_halves_agree_on_the_law():
    """The observer half and the controller half of a ControlStack (eso_node and
    controller_node) switch at the same sample."""
    sc, plant = _paper("1")
    stack = ControlStack(DesignModel.from_plant(sc.plant), "bsmc", dt=sc.dt)
    pl = Plant(plant, seed=0)
    meas = pl.reset()
    for k in range(600):
        cmd = stack.step(sc.reference.sample(k * sc.dt), meas, sc.dt)
        assert stack.observer.model.valve_law == stack.controller.model.valve_law
        meas = pl.step(cmd.voltage, sc.dt)
    assert stack.valve_law == "paper"


def test_without_flow_nothing_is_compared():
    """At standstill (a held voltage near the valve's centre, 10 s) the comparison never fills a
    block and the law stays."""
    sc = get_scenario("1")
    m = DesignModel.from_plant(sc.plant)
    est = ad.FlowGainEstimator(m)
    pl = Plant(sc.plant.replace(model="paper"), seed=0)
    meas = pl.reset()
    for _ in range(2000):
        est.update(meas.position, meas.pressure_1, meas.pressure_2, meas.applied_voltage, sc.dt)
        meas = pl.step(0.01, sc.dt)
    assert est.valve_law == "gas" and est.state[ad.S_LW] == 0.0
