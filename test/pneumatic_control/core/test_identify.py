"""Identification (core/identify.py): the pieces on exact signals, the whole fit on simulated
identification runs of changed plants (deterministic: seed 0), and each failure mode."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pneumatic_control.core import identify as idf
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate
from pneumatic_msgs_py.samples import Measurement
from pneumatic_sim.params import P_ATM

IDENT = get_scenario("ident")
BASE = IDENT.plant
DT = IDENT.dt

CHANGED = {
    "mass x4": {"mass": 4.0 * BASE.mass},
    "supply 5 MPa": {"supply_pressure": 5.0e6 + P_ATM},
    "conductance x0.7": {"sonic_conductance": 0.7 * BASE.sonic_conductance},
    "all three": {"mass": 4.0 * BASE.mass, "supply_pressure": 5.0e6 + P_ATM,
                  "sonic_conductance": 0.7 * BASE.sonic_conductance},
}
#: Largest error (fraction of the truth) each parameter may have on these runs. The acceptance
#: asks 10 %; the bounds are what the method gets here with margin (a regression would show).
BOUNDS = {"mass": 0.05, "viscous_friction": 0.02, "coulomb_friction": 0.02,
          "sonic_conductance": 0.005, "supply_pressure": 0.002, "dead_volume_2": 0.08}


def ident_run(plant, **kw):
    r = simulate(IDENT, "pid", plant=plant, model=DesignModel(BASE), **kw)
    return r, idf.IdentData(DT, r["position"], r["pressure_1"], r["pressure_2"], r["voltage"])


@pytest.fixture(scope="module", params=sorted(CHANGED))
def identified(request):
    true = BASE.replace(**CHANGED[request.param])
    _, data = ident_run(true)
    return true, idf.identify(data, BASE)


# --- pieces ---------------------------------------------------------------------------------

def test_kernel_has_unit_area_and_exact_derivatives_of_polynomials():
    h0, h1, h2 = idf.kernel(12, DT)
    assert h0.sum() * DT == pytest.approx(1.0, rel=1e-12)
    t = np.arange(200) * DT
    centres = np.arange(12, 188)
    y = 0.3 * t ** 2 - 0.1 * t + 0.02
    # h' * y = (h * y)' and h'' * y = (h * y)'': exact for a quadratic (by parts, ends vanish)
    np.testing.assert_allclose(idf._filtered(y, h2, DT, centres), 0.6, rtol=1e-9)
    # the smoothed quadratic is a quadratic with the same curvature: its slope at t is exact too
    smooth = idf._filtered(y, h0, DT, centres)
    slope = 0.6 * t[centres] - 0.1
    np.testing.assert_allclose(idf._filtered(y, h1, DT, centres), slope, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.diff(smooth, 2) / DT ** 2, 0.6, rtol=1e-6)


def test_force_rows_recover_exact_parameters_from_synthetic_motion():
    """Synthetic run: y(t) a smooth sweep, F_p from the force law exactly -> exact (m, b, Fc, FL)."""
    t = np.arange(4000) * DT
    y = 0.1 * np.sin(2 * np.pi * 0.7 * t) + 0.03 * np.sin(2 * np.pi * 1.9 * t)
    v = np.gradient(y, DT, edge_order=2)
    a = np.gradient(v, DT, edge_order=2)
    m, b, fc, fl = 3.0, 80.0, 25.0, 12.0
    fp = m * a + b * v + fc * np.sign(v) + fl
    # pressures giving that net force (gas model: p1 A1 - p2 A2 - p_atm (A1 - A2) = fp)
    p2 = np.full_like(t, 2.0e6)
    p1 = (fp + p2 * BASE.area_2 + BASE.ambient_pressure * (BASE.area_1 - BASE.area_2)) / BASE.area_1
    d = idf.IdentData(DT, y, p1, p2, np.zeros_like(t))
    rows, target, _, _ = idf.force_rows(d, BASE, idf.IdentOptions())
    fit = idf.scaled_lstsq(rows, target)
    np.testing.assert_allclose(fit.x, [m, b, fc, fl], rtol=2e-3, atol=0.05)


def test_spool_follows_a_step_to_its_value_and_stops_at_full_travel():
    xv = idf.spool_positions(np.full(100, 4.0), DT, BASE, 8)
    assert xv.shape == (100, 8)
    assert xv[-1, -1] == pytest.approx(4.0, rel=1e-6)
    assert xv[0, 0] < 0.1  # 80 Hz: barely moved after 0.3 ms
    big = idf.spool_positions(np.full(50, 30.0), DT, BASE, 8)  # saturated to u_max, no overshoot past it
    assert big.max() <= BASE.u_max


def test_pressure_force_matches_the_plant():
    from pneumatic_sim.dynamics import pressure_force
    p1, p2 = np.array([1.5e6, 3e6]), np.array([3.9e6, 1e6])
    P = BASE.to_array()
    np.testing.assert_allclose(idf.pressure_force(BASE, p1, p2),
                               [pressure_force(a, b, P) for a, b in zip(p1, p2)], rtol=1e-12)


# --- whole identification on simulated runs ---------------------------------------------------

def test_every_identified_parameter_within_its_bound(identified):
    true, res = identified
    for name, bound in BOUNDS.items():
        e = res.estimates[name]
        truth = getattr(true, name)
        assert e.adopted, (name, e.note)
        assert abs(e.value - truth) <= bound * truth, (name, e.value, truth)
    assert abs(res.estimates["load_force"].value) < 1.0  # no load in case ident, N


def test_every_adopted_parameter_within_ten_percent_and_three_std(identified):
    true, res = identified
    for name, e in res.estimates.items():
        truth = getattr(true, name)
        if e.adopted and truth:
            assert abs(e.value - truth) <= 0.10 * abs(truth), name
            assert abs(e.value - truth) <= 3.0 * e.std + 1e-9 * abs(truth), (name, e.value, e.std)


def test_model_carries_the_estimates_and_keeps_the_rest(identified):
    true, res = identified
    p = res.params
    assert p.mass == res.estimates["mass"].value
    assert p.static_friction == pytest.approx(p.coulomb_friction * BASE.static_friction / BASE.coulomb_friction)
    assert p.dead_volume_1 == (res.estimates["dead_volume_1"].value if res.estimates["dead_volume_1"].adopted
                               else BASE.dead_volume_1)
    for f in ("piston_diameter", "rod_diameter", "stroke", "kappa", "valve_natural_frequency"):
        assert getattr(p, f) == getattr(BASE, f)


def test_fit_reports_say_how_well_the_model_explains_the_data(identified):
    _, res = identified
    f, w = res.fits["force"], res.fits["flow"]
    assert 50 <= f.rows <= f.rows_total and w.rows > 500
    assert f.nrmse_percent < 3.0 and w.nrmse_percent < 3.0
    assert 1.0 <= f.condition < 20 and 1.0 <= w.condition < 20
    assert len(f.measured) == len(f.predicted) == len(f.t) == f.rows
    assert set(w.groups) == {"chamber 1", "chamber 2"}


def test_dead_volume_of_the_cap_chamber_is_reported_not_identifiable(identified):
    """Chamber 1 stays near 1.6 MPa: its dead volume barely shows; it must not be adopted blindly."""
    _, res = identified
    e = res.estimates["dead_volume_1"]
    assert e.adopted == (e.rel_std <= idf.IdentOptions().max_rel_std)
    if not e.adopted:
        assert "not identifiable" in e.note


def test_identification_is_deterministic():
    true = BASE.replace(**CHANGED["all three"])
    _, data = ident_run(true)
    a, b = idf.identify(data, BASE), idf.identify(data, BASE)
    assert {k: e.value for k, e in a.estimates.items()} == {k: e.value for k, e in b.estimates.items()}


def test_known_supply_pressure_is_kept_and_the_rest_still_fits():
    true = BASE.replace(**CHANGED["supply 5 MPa"])
    _, data = ident_run(true)
    res = idf.identify(data, BASE, options=idf.IdentOptions(supply_pressure=true.supply_pressure))
    e = res.estimates["supply_pressure"]
    assert e.value == true.supply_pressure and e.std == 0.0 and "given" in e.note
    assert res.estimates["sonic_conductance"].value == pytest.approx(true.sonic_conductance, rel=0.005)


def test_a_recording_split_by_a_gap_still_identifies():
    true = BASE.replace(**CHANGED["mass x4"])
    _, d = ident_run(true)
    cut = slice(0, 2500), slice(2600, len(d))
    parts = [idf.IdentData(DT, d.position[s], d.pressure_1[s], d.pressure_2[s], d.voltage[s]) for s in cut]
    res = idf.identify(parts, BASE)
    assert res.samples == len(d) - 100
    assert res.estimates["mass"].value == pytest.approx(true.mass, rel=0.05)
    assert res.estimates["sonic_conductance"].value == pytest.approx(true.sonic_conductance, rel=0.01)


# --- the identification run is safe on the whole envelope --------------------------------------

@pytest.mark.parametrize("changes", [
    {"mass": 0.5 * BASE.mass}, {"mass": 4.0 * BASE.mass}, {"supply_pressure": 3.0e6 + P_ATM},
    {"supply_pressure": 5.0e6 + P_ATM}, {"sonic_conductance": 0.7 * BASE.sonic_conductance},
    {"sonic_conductance": 1.3 * BASE.sonic_conductance},
    {"coulomb_friction": 120.0, "static_friction": 144.0}, {"valve_natural_frequency": 40.0},
    {"mass": 4.0 * BASE.mass, "supply_pressure": 5.0e6 + P_ATM, "sonic_conductance": 1.3 * BASE.sonic_conductance},
], ids=lambda c: ",".join(f"{k}={v:g}" for k, v in c.items()))
def test_ident_run_stays_inside_the_stroke_without_saturating(changes):
    r, _ = ident_run(BASE.replace(**changes))
    assert np.abs(r["true_position"]).max() < 0.9 * BASE.half_stroke
    assert r.metrics["saturation_fraction"] == 0.0
    # no sustained oscillation: in the last second (after the chirp) the piston creeps at most
    tail = r["true_velocity"][-200:]
    assert np.abs(tail).max() < 0.01


# --- failure modes ----------------------------------------------------------------------------

def _still(n=1000):
    z = np.zeros(n)
    return idf.IdentData(DT, z, np.full(n, 1.5e6), np.full(n, 3.9e6), z)


@pytest.mark.parametrize("make, match", [
    (lambda: idf.IdentData(0.0, [0.0] * 300, [1e6] * 300, [1e6] * 300, [0.0] * 300), "dt must be finite"),
    (lambda: idf.IdentData(DT, [0.0] * 300, [1e6] * 299, [1e6] * 300, [0.0] * 300), "differ in length"),
    (lambda: idf.IdentData(DT, [0.0] * 299 + [math.nan], [1e6] * 300, [1e6] * 300, [0.0] * 300),
     "position has 1 non-finite"),
    (lambda: idf.IdentOptions(kernel_half_width=0.0), "kernel_half_width must be finite and > 0"),
    (lambda: idf.IdentOptions(min_speed=math.inf), "min_speed must be finite"),
    (lambda: idf.IdentOptions(substeps=0), "substeps must be >= 1"),
    (lambda: idf.IdentOptions(supply_pressure=-1.0), "supply_pressure must be finite and > 0 Pa"),
    (lambda: idf.IdentOptions(supply_range=(2.0, 1.0)), "supply_range"),
    (lambda: idf.identify(_still(100), BASE), "no stretch of at least 200 contiguous samples"),
    (lambda: idf.identify(_still(), BASE), "force balance: 0 of 82 windows move at >= 0.05 m/s"),
    (lambda: idf.identify(_still(), BASE.replace(model="paper")), "gas"),
    (lambda: idf.kernel(1, DT), "half-width must be >= 2"),
])
def test_bad_input_is_refused(make, match):
    with pytest.raises(ValueError, match=match):
        make()


# --- the fit checks itself ----------------------------------------------------------------------

@pytest.mark.parametrize("plant, options, reasons", [
    # a valve 10x the model's: the ident run slams into the stops, few force windows survive
    (BASE.replace(sonic_conductance=10 * BASE.sonic_conductance), {},
     ("force balance: 7 usable windows", "end-stop contact", "chamber flow: the fit leaves")),
    # the paper's valve law: a flow law the fit does not have
    (BASE.replace(model="paper"), {}, ("chamber flow: the fit leaves 4",)),
    # a supply "known" at 12 MPa absolute: outside 0.2-10 MPa
    (BASE, {"supply_pressure": 12.0e6}, ("supply pressure 1.2e+07 Pa outside",)),
], ids=["valve x10 (end stops)", "paper valve law", "supply 12 MPa"])
def test_a_failed_excitation_is_refused_and_nothing_adopted(plant, options, reasons):
    _, data = ident_run(plant)
    res = idf.identify(data, BASE, options=idf.IdentOptions(**options))
    assert not res.accepted
    for want in reasons:
        assert any(r.startswith(want) for r in res.refused), (want, res.refused)
    assert res.params == BASE
    assert not any(e.adopted for e in res.estimates.values())
    assert any(e.note.startswith("fit refused") for e in res.estimates.values())  # (the others
    # keep their own reason: not identifiable, given)


def test_the_nominal_run_is_accepted():
    _, data = ident_run(BASE)
    res = idf.identify(data, BASE)
    assert res.accepted and res.refused == ()


class _Fit:
    def __init__(self, values, stds):
        self.x = np.array(values)
        self.cov = np.diag(np.square(stds))


@pytest.mark.parametrize("name, value, std, adopted", [
    ("coulomb_friction", 832.0, 815.0, False),  # a force with a 98 % error: no longer adopted
    ("coulomb_friction", 40.0, 0.5, True),
    ("load_force", 0.2, 3.0, True),  # a force near 0: within the 5 N floor
    ("load_force", -76.0, 40.0, False),
    ("mass", 2.2, 0.5, False),
])
def test_no_parameter_bypasses_the_uncertainty_check(name, value, std, adopted):
    est = idf._estimates([name], _Fit([value], [std]), BASE, idf.IdentOptions())
    assert est[name].adopted is adopted


def _measured_run(true):
    """The ident run's measurements as a plant reports them: Plant driven by the run's voltages."""
    from pneumatic_sim.plant import Plant

    r, direct = ident_run(true)
    plant = Plant(true)
    meas = [plant.reset()] + [plant.step(u, DT) for u in r["voltage"][:-1]]
    return r, direct, meas


def test_ident_data_from_measurements_aligns_the_held_voltage():
    """``applied_voltage`` of sample k+1 is the voltage held over [t_k, t_k+1): from_measurements
    gives exactly the data of the run's own columns; pairing each sample with its own
    ``applied_voltage`` (one sample late) is caught: a worse flow fit, a wrong conductance."""
    true = BASE.replace(**CHANGED["conductance x0.7"])
    r, direct, meas = _measured_run(true)
    data = idf.IdentData.from_measurements(meas, DT)
    for name in ("position", "pressure_1", "pressure_2"):
        np.testing.assert_array_equal(getattr(data, name), getattr(direct, name))
    np.testing.assert_array_equal(data.voltage[:-1], direct.voltage[:-1])
    shifted = idf.IdentData(DT, data.position, data.pressure_1, data.pressure_2,
                            np.array([m.applied_voltage for m in meas]))
    assert not np.array_equal(shifted.voltage[:-1], direct.voltage[:-1])
    good, bad = idf.identify(data, BASE), idf.identify(shifted, BASE)
    err = {k: abs(res.estimates["sonic_conductance"].value / true.sonic_conductance - 1.0)
           for k, res in (("good", good), ("bad", bad))}
    assert err["good"] < BOUNDS["sonic_conductance"] < err["bad"], err
    assert good.fits["flow"].nrmse_percent < bad.fits["flow"].nrmse_percent


@pytest.mark.parametrize("meas, dt, match", [
    ([Measurement(0.0, 1e6, 1e6, 0.0)], 0.005, "at least 2"),
    ([Measurement(0.0, 1e6, 1e6, 0.0)] * 3, 0.0, "dt must be finite"),
    ([Measurement(0.0, 1e6, 1e6, 0.0), Measurement(0.0, 1e6, 1e6, math.nan)], 0.005, "voltage has 1"),
])
def test_ident_data_from_bad_measurements_is_refused(meas, dt, match):
    with pytest.raises(ValueError, match=match):
        idf.IdentData.from_measurements(meas, dt)
