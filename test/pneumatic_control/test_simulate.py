"""The closed-loop comparison (issue: must show) and the simulator's API."""
from __future__ import annotations

import numpy as np
import pytest

from pneumatic_control.cli_sim import PAPER_REDUCTION, run_comparison
from pneumatic_control.errors import UsageError
from pneumatic_control.scenarios import EXPERIMENT_CASES, get_scenario
from pneumatic_control.simulate import simulate, simulate_batch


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
def test_papers_gains_saturate_the_valve_at_200hz(comparison, case):
    """READING_NOTES: Table 2/5 BSMC gains drive the valve into saturation nearly all the time."""
    assert _row(comparison, case, "bsmc", paper=True)["metrics"]["saturation_fraction"] > 0.5


def test_deterministic_for_a_seed():
    sc = get_scenario("1").with_duration(3.0)
    a, b, c = simulate(sc, "bsmc", seed=4), simulate(sc, "bsmc", seed=4), simulate(sc, "bsmc", seed=5)
    np.testing.assert_array_equal(a.data, b.data)
    assert not np.array_equal(a["pressure_1"], c["pressure_1"])


@pytest.mark.parametrize("ctl", ["bsmc", "pid"])
def test_batch_equals_single_runs(ctl):
    sc = get_scenario("2").with_duration(4.0)
    plants = [sc.plant, sc.plant.replace(mass=2.0), sc.plant.replace(load_force=30.0)]
    b = simulate_batch(sc, ctl, plants=plants, seed=2)
    for i, p in enumerate(plants):
        m = simulate(sc, ctl, plant=p, seed=2).metrics
        np.testing.assert_allclose(b["rmse_m"][i], m["rmse_m"], rtol=1e-12)
        np.testing.assert_allclose(b["paper_rmse_m"][i], m["paper_rmse_m"], rtol=1e-9)


@pytest.mark.parametrize("kw, match", [
    ({"duration": -1.0}, "duration must be > 0"),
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
