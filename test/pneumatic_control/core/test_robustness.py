"""The mismatch study (issue 8, point 1): flags, envelopes, plants, and the study against simulate."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pneumatic_control.core import robustness as rb
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import (MATCHED, N_COLS, OSCILLATION_AMPLITUDE, end_stop_margin,
                                             oscillation_rate, simulate)
from pneumatic_control.errors import UsageError
from pneumatic_sim.params import P_ATM

DT = 0.005


def _errors(e: np.ndarray, true_position: np.ndarray | None = None) -> np.ndarray:
    """An ``out`` array whose tracking error is ``e`` (m) and true position ``true_position``."""
    out = np.zeros((e.size, N_COLS))
    out[:, 1] = e
    if true_position is not None:
        out[:, 15] = true_position
    return out


def _sine(amplitude: float, hz: float, seconds: float = 4.0) -> np.ndarray:
    t = np.arange(int(round(seconds / DT))) * DT
    return amplitude * np.sin(2 * math.pi * hz * t + 0.3)


@pytest.mark.parametrize("amplitude, hz, want", [
    (2e-3, 5.0, 5.0),    # five full cycles in every 1 s window
    (2e-3, 1.0, 1.0),
    (0.9e-3, 5.0, 0.0),  # inside the +-1 mm band: no cycle
    (2e-3, 0.25, 0.0),   # a reference-rate error (0.25 Hz) leaves windows without a cycle
])
def test_oscillation_rate_counts_full_cycles_across_the_band(amplitude, hz, want):
    e = _sine(amplitude, hz)
    got = oscillation_rate(_errors(e), 0, e.size, DT, OSCILLATION_AMPLITUDE, 1.0)
    assert abs(got - want) <= 0.5  # a window may hold one half cycle more or less


def test_oscillation_that_stops_is_not_sustained():
    e = _sine(3e-3, 6.0)
    e[e.size // 2 + 100:] = 0.0  # the second half (2 s) rings for 0.5 s, then rests
    assert oscillation_rate(_errors(e), e.size // 2, e.size, DT, OSCILLATION_AMPLITUDE, 1.0) == 0.0


def test_end_stop_margin():
    y = np.array([0.0, 0.1, -0.2495, 0.2])
    assert end_stop_margin(_errors(np.zeros(4), y), 4, 0.25) == pytest.approx(0.0005)
    assert end_stop_margin(_errors(np.zeros(1), np.array([0.26])), 1, 0.25) == 0.0


@pytest.mark.parametrize("metrics, raised", [
    ({}, set()),
    ({"oscillation_hz": 1.0}, {"osc"}),
    ({"oscillation_hz": 0.99}, set()),
    ({"end_stop_margin_m": 1e-3}, {"stop"}),
    ({"end_stop_margin_m": 1.01e-3}, set()),
    ({"saturation_fraction": 0.0501}, {"sat"}),
    ({"saturation_fraction": 0.05}, set()),
    ({"rmse_m": math.inf}, {"unstable"}),
])
def test_flags_at_their_thresholds(metrics, raised):
    m = {"oscillation_hz": 0.0, "end_stop_margin_m": 0.05, "saturation_fraction": 0.0, "rmse_m": 1e-3}
    m.update(metrics)
    f = rb.flags({k: np.array([v]) for k, v in m.items()})
    assert {k for k, v in f.items() if v[0] and k != "unstable"} == raised - {"unstable"}
    assert bool(f["unstable"][0]) == bool(raised)


@pytest.mark.parametrize("data, match", [
    ([1, 2], "expected a mapping"),
    ({"rows": {}}, r"unknown key\(s\) \['rows'\]"),
    ({"one_at_a_time": {"payload": [2]}}, "unknown factor 'payload'; known: mass, supply_pressure"),
    ({"one_at_a_time": {"mass": ["heavy"]}}, "one_at_a_time.mass: 'heavy' is not a finite number"),
    ({"one_at_a_time": {"mass": [True]}}, "True is not a finite number"),
    ({"one_at_a_time": {"mass": [float("nan")]}}, "nan is not a finite number"),
    ({"one_at_a_time": {"mass": [50]}}, r"50 is outside 0.05 .. 20 \(x the case's value\)"),
    ({"one_at_a_time": {"supply_pressure": [40]}}, r"outside 0.2 .. 10 \(MPa gauge\)"),
    ({"one_at_a_time": [1]}, "one_at_a_time must be a mapping of factor names, got list"),
    ({"monte_carlo": {"mass": [1]}}, r"monte_carlo.mass: expected \[low, high\], got \[1\]"),
    ({"monte_carlo": {"mass": 2}}, r"expected \[low, high\]"),
    ({"monte_carlo": {"mass": [2, 1]}}, "low 2 > high 1"),
    ({"one_at_a_time": {}}, "the envelope is empty"),
])
def test_bad_envelopes_are_refused_in_one_line(data, match):
    with pytest.raises(UsageError, match=match) as exc:
        rb.parse_envelope(data, source="env.yaml")
    assert str(exc.value).startswith("env.yaml: ") and "\n" not in str(exc.value)


def test_envelope_file_round_trip_and_file_errors(tmp_path):
    f = tmp_path / "env.yaml"
    f.write_text("one_at_a_time:\n  mass: [0.5, 2]\n  valve_frequency: 40\nmonte_carlo:\n  friction: [1, 3]\n")
    env = rb.load_envelope(f)
    assert env.rows() == [("mass", 0.5), ("mass", 2.0), ("valve_frequency", 40.0)]
    assert env.monte_carlo == {"friction": (1.0, 3.0)}
    assert rb.parse_envelope(env.to_dict()) == env
    with pytest.raises(UsageError, match="cannot read envelope file .*nope.yaml"):
        rb.load_envelope(tmp_path / "nope.yaml")
    f.write_text("one_at_a_time:\n  mass: [0.5\n")
    with pytest.raises(UsageError, match=r"env.yaml: not valid YAML at line \d"):
        rb.load_envelope(f)


def test_draws_are_seeded_and_within_their_ranges():
    env = rb.DEFAULT_ENVELOPE
    a, b, c = rb.draw_factors(env, 500, 3), rb.draw_factors(env, 500, 3), rb.draw_factors(env, 500, 4)
    for name, (lo, hi) in env.monte_carlo.items():
        np.testing.assert_array_equal(a[name], b[name])
        assert not np.array_equal(a[name], c[name])
        assert lo <= a[name].min() and a[name].max() <= hi
    # log-uniform for factors: the median of mass x0.5..x2 is near x1, not near the mean x1.25
    assert abs(np.median(a["mass"]) - 1.0) < 0.1


@pytest.mark.parametrize("name, value, fields", [
    ("mass", 2.0, {"mass": 3.2}),
    ("supply_pressure", 5.0, {"supply_pressure": 5.0e6 + P_ATM}),
    ("sonic_conductance", 0.7, {"sonic_conductance": 1.4e-8}),
    ("friction", 3.0, {"coulomb_friction": 120.0, "static_friction": 144.0}),
    ("viscous_friction", 2.0, {"viscous_friction": 100.0}),
    ("valve_frequency", 40.0, {"valve_natural_frequency": 40.0}),
    ("load_step", 200.0, {"load_step_force": 200.0, "load_step_time": 10.0}),
    ("encoder_coarser", 4.0, {"encoder_lines_per_m": 200.0 / 0.0254 / 4.0}),
    ("pressure_noise", 10.0, {"pressure_noise_std": 2.0e4}),
])
def test_each_factor_changes_its_fields_only(name, value, fields):
    base = get_scenario("1").plant
    changed = rb.changed_plant(base, {name: value}, 20.0)
    diff = {k: v for k, v in changed.to_dict().items() if v != base.to_dict()[k]}
    assert diff.keys() == fields.keys()
    for k, v in fields.items():
        assert diff[k] == pytest.approx(v, rel=1e-12)
    assert rb.FACTORS[name].nominal(base) == pytest.approx({"supply_pressure": 4.0, "valve_frequency": 80.0,
                                                           "load_step": 0.0}.get(name, 1.0))


SMALL = rb.Envelope({"mass": (2.0,), "supply_pressure": (5.0,)}, {"mass": (0.5, 2.0)})


@pytest.fixture(scope="module")
def small_study():
    return rb.run_study(["1"], ["bsmc", "pid"], SMALL, n_monte_carlo=3, seed=1, duration=3.0)


def test_study_rows_are_mismatch_runs_of_simulate(small_study):
    """Each row is simulate() with the true plant changed and the design model nominal."""
    sc = get_scenario("1").with_duration(3.0)
    table = rb.row_table(small_study)
    assert [r["row"] for r in table] == ["nominal", "mass x2", "supply 5 MPa"]
    for r in table:
        plant = rb.changed_plant(sc.plant, {r["factor"]: r["value"]} if r["factor"] else {}, 3.0)
        for ctl in ("bsmc", "pid"):
            m = simulate(sc, ctl, plant=plant, seed=1).metrics
            assert r[ctl]["rmse_m"] == pytest.approx(m["rmse_m"], rel=1e-12)
            assert r[ctl]["oscillation_hz"] == m["oscillation_hz"]
            assert r[ctl]["end_stop_margin_m"] == m["end_stop_margin_m"]
        assert r["bsmc_over_pid"] == pytest.approx(r["bsmc"]["rmse_m"] / r["pid"]["rmse_m"])


def test_study_monte_carlo_draws_every_factor_at_once(small_study):
    sc = get_scenario("1").with_duration(3.0)
    draws = rb.draw_factors(SMALL, 3, 1)
    np.testing.assert_array_equal(small_study.draws["mass"], draws["mass"])
    plant = rb.changed_plant(sc.plant, {"mass": draws["mass"][2]}, 3.0)
    m = simulate(sc, "bsmc", plant=plant, seed=1).metrics
    assert small_study.runs["1"]["bsmc"]["rmse_m"][small_study.mc_slice()][2] == pytest.approx(m["rmse_m"], rel=1e-12)
    s = rb.monte_carlo_summary(small_study)["1"]
    mc = small_study.runs["1"]["bsmc"]["rmse_m"][small_study.mc_slice()]
    assert s["bsmc"]["max_m"] == mc.max() and s["bsmc"]["median_m"] == np.median(mc)
    assert 0.0 <= s["bsmc_better_fraction"] <= 1.0


def test_study_with_matched_models():
    res = rb.run_study(["1"], ["bsmc"], rb.Envelope({"supply_pressure": (5.0,)}, {}), model=MATCHED,
                       duration=3.0)
    sc = get_scenario("1").with_duration(3.0)
    m = simulate(sc, "bsmc", plant=rb.changed_plant(sc.plant, {"supply_pressure": 5.0}, 3.0), model=MATCHED)
    assert res.runs["1"]["bsmc"]["rmse_m"][1] == pytest.approx(m.metrics["rmse_m"], rel=1e-12)


#: The PID gains tuned for the bench (the ``200hz`` preset of commit 87d05e9), pinned here.
PID_BENCH = {"kp": 92.5, "ki": 2180.0, "kd": 0.0, "derivative_filter": 0.0307, "tracking_time": 0.0621}


@pytest.mark.parametrize("case, ctl, gains, want", [
    ("3", "pid", PID_BENCH, {"osc"}),  # stick-slip hunting of +-4 mm at 3.5 Hz on each plateau
    ("1", "pid", {**PID_BENCH, "kp": 3000.0, "ki": 2.0e4}, {"stop", "sat"}),  # bang-bang to the stops
    ("1", "pid", PID_BENCH, set()),
])
def test_flags_of_real_runs(case, ctl, gains, want):
    m = simulate(get_scenario(case).with_duration(8.0), ctl, gains=gains).metrics
    f = rb.flags({k: np.array([v]) for k, v in m.items()})
    assert {k for k in rb.FLAG_NAMES if f[k][0]} == want


def test_study_refuses_a_negative_monte_carlo_size():
    with pytest.raises(UsageError, match="Monte Carlo size must be >= 0"):
        rb.run_study(["1"], ["bsmc"], SMALL, n_monte_carlo=-1)


def test_target_check_names_each_target_and_its_figure():
    env = rb.Envelope({"mass": (2.0, 4.0), "encoder_coarser": (4.0,)}, {"mass": (0.8, 1.2)})
    res = rb.run_study(["1"], ["bsmc", "pid"], env, n_monte_carlo=2, duration=3.0)
    checks = {c["target"]: c for c in rb.target_check(res)}
    assert set(checks) == {"mass x2: <= 2x nominal, < pid", "mass x4: no osc, no stop",
                           "Monte Carlo p95 <= 2x nominal"}  # encoder rows are no target
    row = next(r for r in rb.row_table(res) if r["row"] == "mass x2")
    want = row["bsmc"]["x_nominal"] <= 2.0 and row["bsmc"]["rmse_m"] < row["pid"]["rmse_m"]
    assert checks["mass x2: <= 2x nominal, < pid"]["ok"] == want
    p95 = rb.monte_carlo_summary(res)["1"]["bsmc"]["p95_over_nominal"]
    assert checks["Monte Carlo p95 <= 2x nominal"] == {"case": "1", "target": "Monte Carlo p95 <= 2x nominal",
                                                      "ok": p95 <= 2.0, "measured": f"x{p95:.2f}"}


def test_a_model_rule_gives_each_run_its_design_model():
    """A rule (case plant, true plant) -> model: here the true supply, as a supply sensor would."""
    from pneumatic_control.core.model import DesignModel

    env = rb.Envelope({"supply_pressure": (5.0,)}, {})
    rule = lambda nominal, true: DesignModel(nominal.replace(supply_pressure=true.supply_pressure))  # noqa: E731
    res = rb.run_study(["1"], ["bsmc"], env, model=rule, duration=3.0)
    assert res.model == "rule"
    sc = get_scenario("1").with_duration(3.0)
    plant = rb.changed_plant(sc.plant, {"supply_pressure": 5.0}, 3.0)
    m = simulate(sc, "bsmc", plant=plant, model=MATCHED).metrics  # only the supply differs: matched
    assert res.runs["1"]["bsmc"]["rmse_m"][1] == pytest.approx(m["rmse_m"], rel=1e-12)
