"""The closed-loop comparison (issue: must show) and the simulator's API."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pneumatic_control.cli.sim import PAPER_REDUCTION, run_comparison
from pneumatic_control.errors import UsageError
from pneumatic_control.core.scenarios import EXPERIMENT_CASES, get_scenario
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.simulate import COLUMNS, MATCHED, NOMINAL, simulate, simulate_batch
from pneumatic_msgs_py.samples import Measurement


@pytest.fixture(scope="module")
def comparison():
    return run_comparison(["sim", *EXPERIMENT_CASES], seed=0)


def _row(cmp, case, ctl, paper=False):
    return next(r for r in cmp["rows"] if r["case"] == case and r["controller"] == ctl
                and r["preset"].startswith("paper") == paper)


@pytest.mark.parametrize("case", ["sim", *EXPERIMENT_CASES])
def test_bsmc_beats_pid_in_every_case(comparison, case):
    b = _row(comparison, case, "bsmc")["metrics"]
    p = _row(comparison, case, "pid")["metrics"]
    assert b["rmse_m"] < p["rmse_m"]
    assert b["saturation_fraction"] < 0.1 and p["saturation_fraction"] < 0.1


def test_average_reduction_at_least_the_papers(comparison):
    s = comparison["average_over_experiment_cases"]["rmse_m"]
    assert s["reduction_of_averages_percent"] >= PAPER_REDUCTION


def test_case1_rmse_under_four_encoder_lines(comparison):
    assert _row(comparison, "1", "bsmc")["metrics"]["rmse_m"] < 0.5e-3


@pytest.mark.parametrize("case", ["sim", *EXPERIMENT_CASES])
def test_tuned_bsmc_survives_every_command_one_sample_late(comparison, case):
    """The presets keep a delay margin (tuning.DEFAULT_LATENCIES): a command a whole sample late,
    every sample, costs accuracy (< 1.6x the RMSE) but never stability, and still beats the PID."""
    b, p = _row(comparison, case, "bsmc"), _row(comparison, case, "pid")
    assert b["rmse_one_sample_late_m"] < 1.6 * b["metrics"]["rmse_m"]
    assert b["rmse_one_sample_late_m"] < p["rmse_one_sample_late_m"]


@pytest.mark.parametrize("case", ["sim", *EXPERIMENT_CASES])
def test_papers_gains_saturate_the_valve_at_200hz(comparison, case):
    """READING_NOTES: Table 2/5 BSMC gains drive the valve into saturation nearly all the time."""
    assert _row(comparison, case, "bsmc", paper=True)["metrics"]["saturation_fraction"] > 0.5


def test_deterministic_for_a_seed():
    sc = get_scenario("1").with_duration(3.0)
    a, b, c = simulate(sc, "bsmc", seed=4), simulate(sc, "bsmc", seed=4), simulate(sc, "bsmc", seed=5)
    np.testing.assert_array_equal(a.data, b.data)
    assert not np.array_equal(a["pressure_1"], c["pressure_1"])


@pytest.mark.parametrize("ctl", ["bsmc", "pid"])
@pytest.mark.parametrize("choice", [NOMINAL, MATCHED])
def test_batch_equals_single_runs(ctl, choice):
    sc = get_scenario("2").with_duration(4.0)
    plants = [sc.plant, sc.plant.replace(mass=2.0), sc.plant.replace(load_force=30.0)]
    kw = {} if choice == NOMINAL else {"models": choice}  # NOMINAL is the default
    b = simulate_batch(sc, ctl, plants=plants, seed=2, **kw)
    for i, p in enumerate(plants):
        m = simulate(sc, ctl, plant=p, seed=2, model=choice).metrics
        np.testing.assert_allclose(b["rmse_m"][i], m["rmse_m"], rtol=1e-12)
        np.testing.assert_allclose(b["paper_rmse_m"][i], m["paper_rmse_m"], rtol=1e-9)


SUPPLY_5MPA = {"supply_pressure": 5.0e6 + 101_325.0}


def test_changed_plant_keeps_the_nominal_design_model():
    """A changed plant is a mismatch run unless a matched model is asked for (issue 8, point 2)."""
    sc = get_scenario("1").with_duration(6.0)
    changed = sc.plant.replace(**SUPPLY_5MPA)
    default = simulate(sc, "bsmc", plant=changed, measured_supply=False)
    assert default.plant == changed and default.model.params == sc.plant
    explicit = simulate(sc, "bsmc", plant=changed, model=DesignModel.from_plant(sc.plant), measured_supply=False)
    np.testing.assert_array_equal(default.data, explicit.data)
    matched = simulate(sc, "bsmc", plant=changed, model=MATCHED)
    assert matched.model.params == changed
    # the 5 MPa plant against a 4 MPa model tracks measurably worse than with the matched model
    assert default.metrics["rmse_m"] > 2.0 * matched.metrics["rmse_m"]


def test_batch_changed_plants_keep_the_nominal_design_model():
    sc = get_scenario("1").with_duration(6.0)
    plants = [sc.plant.replace(**SUPPLY_5MPA)] * 2
    nominal = simulate_batch(sc, "bsmc", plants=plants, measured_supply=False)
    given = simulate_batch(sc, "bsmc", plants=plants, models=[DesignModel.from_plant(sc.plant),
                                                               DesignModel.from_plant(plants[0])],
                           measured_supply=False)
    matched = simulate_batch(sc, "bsmc", plants=plants, models=MATCHED, measured_supply=False)
    np.testing.assert_array_equal(nominal["rmse_m"], given["rmse_m"][[0, 0]])
    np.testing.assert_array_equal(matched["rmse_m"], given["rmse_m"][[1, 1]])
    assert nominal["rmse_m"][0] > 2.0 * matched["rmse_m"][0]


SUPPLY_3MPA = {"supply_pressure": 3.0e6 + 101_325.0}


@pytest.mark.parametrize("measured, want", [(True, 3.0e6 + 101_325.0), (False, 4.0e6 + 101_325.0)])
def test_the_design_model_takes_the_measured_supply(measured, want):
    """Offline as on the graph: the design model's supply is the plant's (a supply sensor) unless
    turned off; every other model parameter stays nominal (no trap: the mass is not the plant's)."""
    sc = get_scenario("1").with_duration(4.0)
    changed = sc.plant.replace(mass=2.0 * sc.plant.mass, **SUPPLY_3MPA)
    res = simulate(sc, "bsmc", plant=changed, measured_supply=measured)
    assert res.model.params.supply_pressure == want
    assert res.model.params == sc.plant.replace(supply_pressure=want)  # the mass stays nominal
    given = simulate(sc, "bsmc", plant=changed, model=DesignModel(sc.plant.replace(supply_pressure=want)),
                     measured_supply=False)
    np.testing.assert_array_equal(res.data, given.data)
    batch = simulate_batch(sc, "bsmc", plants=[changed], measured_supply=measured)
    np.testing.assert_allclose(batch["rmse_m"][0], res.metrics["rmse_m"], rtol=1e-12)


def test_the_measured_supply_removes_the_supply_mismatch():
    sc = get_scenario("1").with_duration(6.0)
    changed = sc.plant.replace(**SUPPLY_3MPA)
    measured = simulate(sc, "bsmc", plant=changed).metrics["rmse_m"]
    assumed = simulate(sc, "bsmc", plant=changed, measured_supply=False).metrics["rmse_m"]
    matched = simulate(sc, "bsmc", plant=changed, model=MATCHED).metrics["rmse_m"]
    assert measured == matched and assumed > 2.0 * measured


def test_a_nominal_plant_is_unchanged_by_the_measured_supply():
    sc = get_scenario("4").with_duration(2.0)  # (case 4: a 3 MPa supply in plant and model)
    a, b = simulate(sc, "bsmc"), simulate(sc, "bsmc", measured_supply=False)
    assert a.model is not None and a.model.params == sc.plant
    np.testing.assert_array_equal(a.data, b.data)


@pytest.mark.parametrize("model, match", [
    ("exact", "design model must be 'nominal', 'matched' or a DesignModel, got 'exact'"),
    (get_scenario("1").plant, "got PlantParams"),
])
def test_design_model_choice_errors(model, match):
    sc = get_scenario("1").with_duration(1.0)
    with pytest.raises(UsageError, match=match):
        simulate(sc, "bsmc", model=model)
    with pytest.raises(UsageError, match=match):
        simulate_batch(sc, "bsmc", models=[model])


@pytest.mark.parametrize("ctl", ["bsmc", "pid"])
def test_latency_is_continuous_at_both_ends(ctl):
    """A latency of a few ns is the instantaneous loop; one just under a sample is a late command.
    (The flow-gain estimate is off: its gates are thresholds, so a last-bit change can move one
    sample across a gate and the estimate by a little; with it, the runs differ by up to 0.3 mm.)"""
    sc = get_scenario("1").with_duration(3.0)
    kw = dict(adaptation=False)
    r0, r_eps = simulate(sc, ctl, latency=0.0, **kw), simulate(sc, ctl, latency=1e-9, **kw)
    r_dt, r_dt_eps = simulate(sc, ctl, latency=sc.dt, **kw), simulate(sc, ctl, latency=sc.dt - 1e-9, **kw)
    # (the first split sub-step is 1 of 8, and one encoder line flipped by that moves the loop a
    # little: 0.03 mm for the PID, 0.0002 mm for the BSMC; a late command moves it 1-9 mm)
    np.testing.assert_allclose(r_eps["true_position"], r0["true_position"], atol=5e-5)
    np.testing.assert_allclose(r_dt_eps["true_position"], r_dt["true_position"], atol=5e-5)
    assert np.abs(r0["true_position"] - r_dt["true_position"]).max() > 5e-4


def test_latency_one_sample_applies_the_previous_command():
    """With latency = dt the plant holds u_(k-1) over [t_k, t_k+1]: replaying the recorded commands
    delayed by one sample open loop gives the same trajectory."""
    from pneumatic_sim.plant import DEFAULT_SUBSTEPS
    from test.pneumatic_sim.test_dynamics import replay

    sc = get_scenario("1").with_duration(2.0)
    r = simulate(sc, "pid", latency=sc.dt)
    u = np.concatenate([[0.0], r["voltage"][:-1]])  # u_(k-1) held over [t_k, t_k+1]
    y = replay(sc.plant.to_array(), u, DEFAULT_SUBSTEPS)  # y[k]: position at t_(k+1)
    np.testing.assert_allclose(y[:-1], r["true_position"][1:], atol=1e-12)


@pytest.mark.parametrize("kw, match", [
    ({"duration": -1.0}, "duration must be > 0"),
    ({"latency": -0.001}, "latency must be within 0 .. 0.005 s"),
    ({"latency": 0.006}, "latency must be within"),
    ({"latency": float("nan")}, "latency must be within"),
    ({"eso_bandwidth": float("nan")}, "bandwidth"),
    ({"gains": {"k3": float("inf")}}, "finite"),
    ({"preset": "nope"}, "unknown bsmc preset"),
])
def test_simulate_usage_errors(kw, match):
    with pytest.raises(UsageError, match=match):
        simulate(get_scenario("1"), "bsmc", **kw)


def test_unknown_case():
    with pytest.raises(UsageError, match="unknown case"):
        get_scenario("7")


def test_batch_length_mismatch():
    sc = get_scenario("1")
    with pytest.raises(UsageError, match="differ in length"):
        simulate_batch(sc, "pid", plants=[sc.plant], gains=[{}, {}])


@pytest.mark.parametrize("modulus", ["kappa_p", "constant"])
def test_paper_plant_model_tracks(modulus):
    """The paper's own model (Eqs. 1-9) as the plant, with the matching design model."""
    from dataclasses import replace

    sc = get_scenario("1").with_duration(6.0)
    sc = replace(sc, plant=sc.plant.replace(model="paper", modulus=modulus))
    assert simulate(sc, "bsmc").metrics["rmse_m"] < 1e-3


def test_tune_objective_is_the_mean_over_cases_and_latencies():
    from pneumatic_control.core.tuning import evaluate, tune

    r = tune("pid", ["1", "4"], samples=6, refine=4, latencies=(0.0, 0.005), seed=3)
    assert list(r.rmse_per_case) == ["1@0ms", "1@5ms", "4@0ms", "4@5ms"]
    np.testing.assert_allclose(r.mean_rmse, np.mean(list(r.rmse_per_case.values())), rtol=1e-12)
    mean, sat, per, env = evaluate("pid", ["1", "4"], [(r.gains, 100.0)], latencies=(0.0, 0.005))
    np.testing.assert_allclose(per[:, 0], list(r.rmse_per_case.values()), rtol=1e-12)
    assert sat[0] <= 0.08 and np.isnan(env).all() and r.objective == r.mean_rmse


def test_robust_tune_objective_weighs_nominal_and_envelope():
    """tune --robust: objective = mean over runs of w nominal + (1 - w) mean over the envelope's
    plants (issue 8, point 3), the plants being the one-at-a-time rows then the joint draws."""
    from pneumatic_control.core import robustness as rb
    from pneumatic_control.core.tuning import RobustObjective, evaluate, tune

    obj = RobustObjective(rb.Envelope({"mass": (2.0,)}, {"friction": (1.0, 3.0)}), draws=1, seed=5,
                          nominal_weight=0.25)
    sc = get_scenario("1").with_duration(2.0)
    plants = obj.plants(sc)
    assert len(plants) == 2 and plants[0] == sc.plant.replace(mass=3.2)
    f = rb.draw_factors(obj.envelope, 1, 5)["friction"][0]
    assert plants[1].coulomb_friction == pytest.approx(40.0 * f)
    r = tune("pid", ["1"], samples=3, refine=0, latencies=(0.0,), robust=obj, seed=2)
    g = r.gains
    nominal = simulate(get_scenario("1"), "pid", gains=g).metrics["rmse_m"]
    env = [simulate(get_scenario("1"), "pid", gains=g, plant=p).metrics["rmse_m"]
           for p in obj.plants(get_scenario("1"))]
    assert r.rmse_per_case["1@0ms"] == pytest.approx(nominal, rel=1e-12)
    assert r.envelope_rmse_per_case["1@0ms"] == pytest.approx(np.mean(env), rel=1e-12)
    assert r.objective == pytest.approx(0.25 * nominal + 0.75 * np.mean(env), rel=1e-12)


@pytest.mark.parametrize("kw, match", [({"nominal_weight": 1.5}, "nominal weight must be within 0 .. 1"),
                                       ({"draws": -1}, "robust draws must be >= 0")])
def test_robust_objective_refuses_bad_settings(kw, match):
    from pneumatic_control.core.tuning import RobustObjective

    with pytest.raises(UsageError, match=match):
        RobustObjective(**kw)


# --- any plant: simulate(plant=<an object of the plant contract>) ---------------------------------
class DoubleIntegrator:
    """A user's own plant in a few lines: ``y'' = gain u`` (m/s^2 per V), the valve clipped to
    +-10 V, chamber pressures that follow the piston, no supply sensor (NaN)."""

    def __init__(self, gain: float = 2.0) -> None:
        self.gain = gain
        self.safe_calls = 0

    def reset(self) -> Measurement:
        self.y = self.v = self.u = 0.0
        return self._measure()

    def step(self, u: float, dt: float) -> Measurement:
        self.u = min(max(u, -10.0), 10.0)
        a = self.gain * self.u
        self.y, self.v = self.y + self.v * dt + 0.5 * a * dt * dt, self.v + a * dt
        return self._measure()

    def safe(self) -> None:
        self.safe_calls += 1

    def _measure(self) -> Measurement:
        return Measurement(self.y, 1.5e6 + 1e6 * self.y, 1.5e6 - 1e6 * self.y, self.u, math.nan)


#: PD for the double integrator of gain 2: both closed-loop poles at -20 rad/s.
PD = {"kp": 200.0, "ki": 0.0, "kd": 20.0, "derivative_filter": 0.002, "tracking_time": 0.1}


def test_a_users_own_plant_runs_through_the_contract():
    """Case 1's reference (0.2 m sine at 0.25 Hz) on a double integrator: the PD's tracking error
    is ``r'' / (g kp)`` to first order, 1.2 mm amplitude (0.9 mm RMS), plus one sample of delay."""
    from pneumatic_control.plant.contract import PlantInterface

    sc = get_scenario("1").with_duration(10.0)
    plant = DoubleIntegrator()
    assert isinstance(plant, PlantInterface)
    res = simulate(sc, "pid", gains=PD, plant=plant)
    assert res.plant_object is plant and res.data.shape == (sc.n_samples, len(COLUMNS))
    assert set(res.metrics) == set(simulate(sc.with_duration(1.0), "pid").metrics)
    assert 0.5e-3 < res.metrics["rmse_m"] < 1.5e-3 and res.metrics["saturation_fraction"] == 0.0
    np.testing.assert_array_equal(res["true_position"], res["position"])  # (no truth: measured)
    assert plant.safe_calls == 0


@pytest.mark.parametrize("controller, case, adaptation", [
    ("bsmc", "1", False), ("pid", "1", False), ("bsmc", "3", True), ("bsmc", "sim", False)])
def test_the_packages_plant_through_the_contract_is_the_compiled_run_to_the_bit(controller, case, adaptation):
    """pneumatic_sim's Plant driven by the Python ControlStack = the compiled closed_loop: every
    column both record (the true jerk, disturbance and force are the compiled loop's only; the
    PID's observer columns too), and the metrics, exactly."""
    from pneumatic_sim.plant import Plant

    sc = get_scenario(case).with_duration(5.0)
    compiled = simulate(sc, controller, adaptation=adaptation)
    python = simulate(sc, controller, plant=Plant(sc.plant), adaptation=adaptation)
    skip = {"true_jerk", "true_disturbance", "true_force"}
    skip |= {c for c in COLUMNS if c.startswith("est_")} if controller == "pid" else set()
    for name in set(COLUMNS) - skip:
        np.testing.assert_array_equal(python[name], compiled[name], err_msg=name)
    assert python.metrics == compiled.metrics
    assert python.model.params == compiled.model.params


class FailingPlant(DoubleIntegrator):
    def step(self, u: float, dt: float) -> Measurement:
        from pneumatic_control.plant.contract import PlantIOError

        if self.y != 0.0 or u != 0.0:
            raise PlantIOError("timeout", "no frame in 20 ms")
        return super().step(u, dt)


def test_a_failing_plant_is_made_safe_and_the_error_goes_on():
    from pneumatic_control.plant.contract import PlantIOError

    plant = FailingPlant()
    with pytest.raises(PlantIOError, match="timeout"):
        simulate(get_scenario("1").with_duration(1.0), "pid", gains=PD, plant=plant)
    assert plant.safe_calls == 1


@pytest.mark.parametrize("plant, kw, match", [
    (object(), {}, "reset\\(\\) and step"),
    (DoubleIntegrator(), {"latency": 0.001}, "without simulated latency"),
    (DoubleIntegrator(), {"model": "matched"}, "needs the plant object's params"),
])
def test_plant_object_usage_errors(plant, kw, match):
    with pytest.raises(UsageError, match=match):
        simulate(get_scenario("1").with_duration(1.0), "pid", plant=plant, **kw)


def test_batch_rows_on_plant_objects_equal_the_compiled_batch():
    from pneumatic_sim.plant import Plant

    sc = get_scenario("1").with_duration(3.0)
    params = [sc.plant, sc.plant.replace(mass=1.5 * sc.plant.mass)]
    compiled = simulate_batch(sc, "bsmc", plants=params)
    objects = simulate_batch(sc, "bsmc", plants=[Plant(p) for p in params])
    assert compiled.keys() == objects.keys()
    for name in compiled:
        np.testing.assert_array_equal(objects[name], compiled[name], err_msg=name)
    user = simulate_batch(sc, "pid", plants=[DoubleIntegrator(2.0), DoubleIntegrator(4.0)], gains=[PD, PD])
    assert np.all(user["rmse_m"] < 2e-3) and user["rmse_m"][1] < user["rmse_m"][0]
