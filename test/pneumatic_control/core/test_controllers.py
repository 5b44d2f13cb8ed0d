"""BSMC (Eq. 25) and PID: the law against its derivation, poles, saturation, errors."""
from __future__ import annotations

import operator

import numpy as np
import pytest

from pneumatic_control.core.controllers import (BSMC, BSMC_GAIN_NAMES, BSMC_PRESETS, ESO_BANDWIDTH_PRESETS, PID, PID_PRESETS, PRESETS,
                                           bsmc_gains_for_bandwidth, bsmc_law,
                                           bsmc_poles, make_controller, resolve_gains)
from pneumatic_control.errors import UsageError
from pneumatic_control.core.model import DesignModel
from pneumatic_msgs_py.samples import Estimate, Measurement, Reference
from pneumatic_sim.params import PlantParams

MODEL = DesignModel.from_plant(PlantParams())
G = BSMC_PRESETS["paper-experiment"]
GA = np.array([G[k] for k in ("k1", "k2", "k3", "c1", "c2")])


@pytest.mark.parametrize("seed", range(5))
def test_eq25_is_ds_dt_equals_minus_k3_s(seed):
    """u of Eq. (25) makes ds/dt = -k3 s, with s = e1'' + a1 e1' + a0 e1 (notes on Eq. 25)."""
    rng = np.random.default_rng(seed)
    y, z2, z3, z4 = rng.normal(0, 0.01), rng.normal(0, 0.1), rng.normal(0, 1), rng.normal(0, 100)
    r0, r1d, r2d, r3d = rng.normal(0, 0.01), rng.normal(0, 0.1), rng.normal(0, 1), rng.normal(0, 10)
    p1, p2 = 2.0e6, 2.2e6
    us, u, e1, e2, e3, s = bsmc_law(MODEL.array, GA, y, p1, p2, z2, z3, z4, r0, r1d, r2d, r3d, 1e9)
    R1, R2, r3p, r3n = MODEL.r_terms(y, p1, p2)
    k1, k2, k3, c1, c2 = GA
    a1, a0 = k1 + k2 + c2, c1 + 1 + k1 * (k2 + c2)
    de1, dde1 = z2 - r1d, z3 - r2d
    np.testing.assert_allclose(s, dde1 + a1 * de1 + a0 * (y - r0), rtol=1e-9)
    dddde = R1 * z2 + R2 * z3 + (r3p if u >= 0 else r3n) * u + z4 - r3d  # e1''' with this u
    np.testing.assert_allclose(dddde + a1 * dde1 + a0 * de1, -k3 * s, rtol=1e-7, atol=1e-9)
    assert us == u


def test_r3_branch_follows_sign_of_u():
    _, _, r3p, r3n = MODEL.r_terms(0.0, 2e6, 2e6)
    assert r3p != r3n
    for r0 in (-0.01, 0.01):
        us, u, *_ = bsmc_law(MODEL.array, GA, 0.0, 2e6, 2e6, 0, 0, 0, r0, 0, 0, 0, 1e9)
        assert np.sign(u) == np.sign(r0)


def test_saturation():
    us, u, *_ = bsmc_law(MODEL.array, GA, 0.0, 2e6, 2e6, 0, 0, 0, 0.1, 0, 0, 0, 10.0)
    assert us == 10.0 and u > 10.0


def test_bandwidth_gains_put_all_poles_at_minus_lambda():
    np.testing.assert_allclose(bsmc_poles(bsmc_gains_for_bandwidth(60.0)), [-60.0] * 3, rtol=2e-3)


def test_table2_poles_are_too_fast_for_200hz():
    p = bsmc_poles(BSMC_PRESETS["paper-sim"])
    np.testing.assert_allclose(p, [-1009.9, -1000.0, -10.1], atol=0.1)
    assert not p.imag.any() and p.real.min() < -628.0  # beyond the Nyquist frequency of a 5 ms sample (rad/s)


def test_pid_p_i_d_and_units():
    pid = PID({"kp": 100.0, "ki": 1000.0, "kd": 2.0, "derivative_filter": 0.01, "tracking_time": 0.1})
    ref = Reference(0.01, 0.0, 0.0, 0.0)
    meas = Measurement(0.0, 1e6, 1e6, 0.0)
    out = pid.step(ref, meas, None, 0.005)
    e, p, i, d, u, sat = out.diagnostics
    np.testing.assert_allclose((e, p, i, d), (0.01, 1.0, 0.0, 0.0))  # first sample: I = 0, no D kick
    out = pid.step(Reference(0.02, 0, 0, 0), meas, None, 0.005)
    e, p, i, d, u, sat = out.diagnostics
    np.testing.assert_allclose(i, 1000.0 * 0.01 * 0.005)
    np.testing.assert_allclose(d, 2.0 * (0.005 / 0.015) * (0.01 / 0.005))


def test_pid_anti_windup_keeps_integral_bounded():
    pid = PID({"kp": 100.0, "ki": 5000.0, "kd": 0.0, "derivative_filter": 0.01, "tracking_time": 0.05})
    meas = Measurement(0.0, 1e6, 1e6, 0.0)
    for _ in range(2000):  # 10 s saturated at +10 V with a 0.2 m error
        out = pid.step(Reference(0.2, 0, 0, 0), meas, None, 0.005)
    assert out.voltage == 10.0
    assert out.diagnostics[2] < 40.0  # without anti-windup the integral would be 5000 * 0.2 * 10 = 1e4 V
    pid.reset()
    assert pid.step(Reference(0.0, 0, 0, 0), meas, None, 0.005).voltage == 0.0


@pytest.mark.parametrize("name, preset, gains, match", [
    ("lqr", None, None, "unknown controller"),
    ("bsmc", "fast", None, "unknown bsmc preset"),
    ("pid", None, {"kx": 1.0}, "unknown pid gain"),
    ("bsmc", None, {"k3": float("nan")}, "must be finite"),
    ("bsmc", None, {"k1": -1.0}, "must be > 0"),
    ("pid", None, {"tracking_time": 0.0}, "must be > 0"),
])
def test_bad_gains(name, preset, gains, match):
    with pytest.raises(UsageError, match=match):
        resolve_gains(name, preset, gains)


@pytest.mark.parametrize("name", ["bsmc", "pid"])
def test_step_errors(name):
    ctl = make_controller(name, model=MODEL)
    ref, meas, est = Reference(0, 0, 0, 0), Measurement(0, 1e6, 1e6, 0), Estimate(0, 0, 0, 0, 0)
    with pytest.raises(ValueError, match="dt must be"):
        ctl.step(ref, meas, est, 0.0)
    with pytest.raises(ValueError, match="finite"):
        ctl.step(Reference(float("nan"), 0, 0, 0), meas, est, 0.005)


def test_bsmc_needs_estimate():
    with pytest.raises(ValueError, match="estimate"):
        make_controller("bsmc", model=MODEL).step(Reference(0, 0, 0, 0), Measurement(0, 1e6, 1e6, 0), None, 0.005)


def test_pid_set_gains_keeps_the_integrator():
    pid = PID({"kp": 100.0, "ki": 1000.0, "kd": 0.0, "derivative_filter": 0.01, "tracking_time": 0.1})
    meas = Measurement(0.0, 1e6, 1e6, 0.0)
    for _ in range(3):
        pid.step(Reference(0.01, 0, 0, 0), meas, None, 0.005)
    i_before = pid.step(Reference(0.01, 0, 0, 0), meas, None, 0.005).diagnostics[2]
    pid.set_gains({"kp": 300.0})
    e, p, i, d, u, sat = pid.step(Reference(0.01, 0, 0, 0), meas, None, 0.005).diagnostics
    np.testing.assert_allclose(p, 300.0 * 0.01)
    np.testing.assert_allclose(i, i_before + 1000.0 * 0.01 * 0.005)  # integral carried over
    assert pid.gains["kp"] == 300.0 and pid.gains["ki"] == 1000.0


@pytest.mark.parametrize("name, bad, match", [("bsmc", {"k3": -1.0}, "must be > 0"),
                                              ("pid", {"kq": 1.0}, "unknown pid gain"),
                                              ("pid", {"ki": float("inf")}, "must be finite")])
def test_set_gains_refused_changes_nothing(name, bad, match):
    ctl = make_controller(name, model=MODEL)
    before = dict(ctl.gains)
    with pytest.raises(UsageError, match=match):
        ctl.set_gains(bad)
    assert ctl.gains == before


def test_bsmc_set_gains_changes_the_law():
    ctl = make_controller("bsmc", model=MODEL)
    args = (Reference(0.01, 0.0, 0.0, 0.0), Measurement(0.0, 4e5, 3e5, 0.0), Estimate(0.0, 0.0, 0.0, 0.0, 0.0), 0.005)
    u0 = ctl.step(*args).unsaturated_voltage
    ctl.set_gains({"c1": 2.0 * ctl.gains["c1"]})
    assert ctl.step(*args).unsaturated_voltage != u0


# --- Eq. (25) as written in Sec. 3.3, independently of bsmc_law's algebra -------------------------
def eq25_by_hand(R, g, y, z2, z3, z4, r0, r1d, r2d, r3d):
    """Eqs. (15)-(25) step by step in the paper's variables (virtual controls z2d, z3d and their
    derivatives along the estimate) with ``R = (R1, R2, R3+, R3-)``; returns (numerator, R3 used,
    u, (e1, e2, e3, s))."""
    k1, k2, k3, c1, c2 = g
    R1, R2, r3p, r3n = R
    e1 = y - r0
    z2d = -k1 * e1 + r1d                     # Eq. (16)
    e2 = z2 - z2d                            # Eq. (17)
    dz2d = -k1 * (z2 - r1d) + r2d            # d/dt of z2d with dz1 = z2
    z3d = -k2 * e2 + dz2d - e1               # Eq. (20)
    e3 = z3 - z3d                            # Eq. (21)
    s = c1 * e1 + c2 * e2 + e3               # Eq. (22)
    de1 = z2 - r1d
    de2 = z3 - dz2d
    ddz2d = -k1 * (z3 - r2d) + r3d
    dz3d = -k2 * de2 + ddz2d - de1
    num = c1 * de1 + c2 * de2 + R1 * z2 + R2 * z3 + z4 - dz3d + k3 * s  # Eq. (25) times -R3
    r3 = r3n if num > 0 else r3p             # u = -num / R3 has the sign of -num; R3 > 0 both ways
    return num, r3, -num / r3, (e1, e2, e3, s)


STATE = dict(y=0.012, p1=3.69e6, p2=1.23e6, z2=0.03, z3=-0.4, z4=35.0)  # R3(u >= 0) / R3(u < 0) = 0.43


@pytest.mark.parametrize("branch, r0", [("u >= 0: R3 of Eq. (8)", 0.02), ("u < 0: R3 of Eq. (9)", 0.004)])
def test_eq25_term_by_term_on_each_r3_branch(branch, r0):
    """bsmc_law equals Eq. (25) evaluated by hand, with the R3 of the sign the law produces; the
    two R3 differ by > 50 % here, so taking the other branch fails this test."""
    g = np.array([40.0, 30.0, 60.0, 9.0e3, 35.0])
    st = STATE
    R = MODEL.r_terms(st["y"], st["p1"], st["p2"])
    assert abs(R[2] - R[3]) > 0.5 * max(R[2], R[3])
    ref = (r0, 0.05, -0.2, 1.5)
    us, u, e1, e2, e3, s = bsmc_law(MODEL.array, g, st["y"], st["p1"], st["p2"], st["z2"], st["z3"], st["z4"],
                                    *ref, 1e9)
    num, r3, u_hand, errs = eq25_by_hand(R, g, st["y"], st["z2"], st["z3"], st["z4"], *ref)
    assert (u >= 0) == branch.startswith("u >= 0")
    assert r3 == (R[2] if u >= 0 else R[3])
    np.testing.assert_allclose(u, u_hand, rtol=1e-12)
    np.testing.assert_allclose((e1, e2, e3, s), errs, rtol=1e-12)
    assert us == u  # no saturation at u_max = 1e9 V


@pytest.mark.parametrize("term, delta, coefficient", [
    # d u / d (input) within one branch: each term of Eq. (25) with its sign
    ("z4", 10.0, lambda g, R: -1.0),                       # + z4 in the numerator
    ("z2", 1e-3, None),                                    # R1 z2 and the error terms
    ("z3", 1e-2, None),
    ("r3d", 0.5, lambda g, R: 1.0),                        # - dz3d contains + dddz1d
])
def test_eq25_sensitivity_to_each_input(term, delta, coefficient):
    """Moving one input moves u by (minus) its coefficient in the numerator over R3: the
    disturbance estimate z4 enters with +1 (u falls by delta / R3), the reference's jerk with -1."""
    g = np.array([40.0, 30.0, 60.0, 9.0e3, 35.0])
    st = dict(STATE)
    ref = dict(r0=0.02, r1d=0.05, r2d=-0.2, r3d=1.5)
    R = MODEL.r_terms(st["y"], st["p1"], st["p2"])

    def law(**kw):
        v = {**st, **ref, **kw}
        return bsmc_law(MODEL.array, g, v["y"], v["p1"], v["p2"], v["z2"], v["z3"], v["z4"],
                        v["r0"], v["r1d"], v["r2d"], v["r3d"], 1e9)[1]

    base = {**st, **ref}
    u0, u1 = law(), law(**{term: base[term] + delta})
    assert (u0 >= 0) == (u1 >= 0)  # same branch
    r3 = R[2] if u0 >= 0 else R[3]
    k1, k2, k3, c1, c2 = g
    if coefficient is None:  # d num / d z2, d num / d z3 from Eq. (25) expanded
        a1, a0 = k1 + k2 + c2, c1 + 1 + k1 * (k2 + c2)
        c = {"z2": R[0] + a0 + k3 * a1, "z3": R[1] + a1 + k3}[term]
    else:
        c = -coefficient(g, R)
    np.testing.assert_allclose((u1 - u0) / delta, -c / r3, rtol=1e-6)


# --- PID: u = p + i + d, both saturation sides, anti-windup, gain changes -------------------------
def pid_by_hand(gain_schedule, errors, dt, u_max):
    """The PID of the module docstring, one sample at a time, with the gains of each sample."""
    integral, prev, dfilt, out = 0.0, None, 0.0, []
    for g, e in zip(gain_schedule, errors):
        prev = e if prev is None else prev
        alpha = dt / (g["derivative_filter"] + dt)
        dfilt += alpha * ((e - prev) / dt - dfilt)
        prev = e
        p, i, d = g["kp"] * e, integral, g["kd"] * dfilt
        u = p + i + d
        us = min(max(u, -u_max), u_max)
        integral = i + dt * (g["ki"] * e + (us - u) / g["tracking_time"])
        out.append((us, u, p, i, d))
    return out


G1 = {"kp": 300.0, "ki": 2000.0, "kd": 4.0, "derivative_filter": 0.01, "tracking_time": 0.05}
G2 = {"kp": 120.0, "ki": 900.0, "kd": 9.0, "derivative_filter": 0.002, "tracking_time": 0.2}


def _pid_errors(n=400):
    t = np.arange(n) * 0.005
    return 0.06 * np.sin(2 * np.pi * 0.7 * t) + 0.02 * np.sign(np.sin(2 * np.pi * 2.1 * t))  # saturates


def test_pid_is_p_plus_i_plus_d_with_both_saturation_sides():
    """Every sample: u = p + i + d, u_sat = clamp(u, -10, 10) and the integral update of the
    back-calculation, against the law written out by hand; the run saturates on both sides."""
    pid, errors = PID(G1, u_max=10.0), _pid_errors()
    hand = pid_by_hand([G1] * len(errors), errors, 0.005, 10.0)
    got = []
    for e in errors:
        out = pid.step(Reference(float(e), 0, 0, 0), Measurement(0.0, 1e6, 1e6, 0.0), None, 0.005)
        er, p, i, d, u, sat = out.diagnostics
        assert u == p + i + d and er == e
        assert sat == float(out.voltage != u)
        got.append((out.voltage, u, p, i, d))
    np.testing.assert_allclose(got, hand, rtol=1e-12, atol=1e-12)
    us = np.array([g[0] for g in got])
    assert (us == 10.0).sum() > 10 and (us == -10.0).sum() > 10  # both sides exercised


def test_pid_anti_windup_is_back_calculation():
    """Saturated at +10 V with a constant error the integral settles where the back-calculation
    term cancels Ki e: i* = (u_sat - p - d) + Ki e tau_t, i.e. u - u_sat = Ki e tau_t."""
    g = {"kp": 100.0, "ki": 5000.0, "kd": 0.0, "derivative_filter": 0.01, "tracking_time": 0.05}
    for sign in (1.0, -1.0):
        pid = PID(g, u_max=10.0)
        e = sign * 0.2
        for _ in range(3000):
            out = pid.step(Reference(e, 0, 0, 0), Measurement(0.0, 1e6, 1e6, 0.0), None, 0.005)
        er, p, i, d, u, sat = out.diagnostics
        assert out.voltage == sign * 10.0
        np.testing.assert_allclose(u - out.voltage, g["ki"] * e * g["tracking_time"], rtol=1e-9)


def test_pid_gain_change_is_the_law_with_the_new_gains():
    """set_gains at sample 150: from then on every output is the hand law with G2, continuing
    from the state (integral, previous error, filtered derivative) that G1 left."""
    errors = _pid_errors()
    pid = PID(G1, u_max=10.0)
    got = []
    for k, e in enumerate(errors):
        if k == 150:
            pid.set_gains(G2)
        out = pid.step(Reference(float(e), 0, 0, 0), Measurement(0.0, 1e6, 1e6, 0.0), None, 0.005)
        got.append((out.voltage, *out.diagnostics[4:5], *out.diagnostics[1:4]))
    hand = pid_by_hand([G1] * 150 + [G2] * (len(errors) - 150), errors, 0.005, 10.0)
    got = [(v, u, p, i, d) for v, u, p, i, d in got]
    np.testing.assert_allclose(got, hand, rtol=1e-12, atol=1e-12)


def test_bsmc_gain_change_is_the_law_with_the_new_gains():
    ctl = make_controller("bsmc", model=MODEL)
    ref, meas = Reference(0.01, 0.02, -0.1, 0.3), Measurement(0.004, 4e5, 3e5, 1.0)
    est = Estimate(0.004, 0.01, 0.2, 15.0, 0.0)
    new = {"k1": 20.0, "k2": 15.0, "k3": 40.0, "c1": 3.0e3, "c2": 25.0}
    ctl.set_gains(new)
    got = ctl.step(ref, meas, est, 0.005)
    assert ctl.gains["friction_velocity"] > 0.0  # (kept from the preset: the law's feedforward on)
    want = bsmc_law(MODEL.array, np.array([ctl.gains[k] for k in BSMC_GAIN_NAMES]),
                    meas.position, meas.pressure_1, meas.pressure_2, est.velocity, est.acceleration,
                    est.disturbance, *ref, MODEL.u_max)
    assert (got.voltage, got.unsaturated_voltage) == want[:2]
    assert got.diagnostics[:4] == want[2:]


def test_pid_resume_keeps_the_integral_and_restarts_the_derivative():
    from pneumatic_control.core.controllers import PID, PID_PRESETS
    from pneumatic_msgs_py.samples import Measurement, Reference

    pid = PID(PID_PRESETS["200hz-sim"])
    ref, dt = Reference(0.01, 0.0, 0.0, 0.0), 0.005
    for _ in range(50):
        pid.step(ref, Measurement(0.0, 3e5, 3e5, 0.0), None, dt)
    integral = pid._state[0]
    pid.resume()
    out = pid.step(ref, Measurement(-0.02, 3e5, 3e5, 0.0), None, dt)  # the piston moved during the gap
    _, p, i, d, *_ = out.diagnostics
    assert i == integral  # bumpless: the integral term carries on
    assert d == 0.0  # no derivative of the jump across the gap


# --- pinned after mutation testing (bench/mutate.py) ----------------------------------------------
@pytest.mark.parametrize("preset", sorted(BSMC_PRESETS))
def test_bsmc_poles_are_the_roots_by_hand(preset):
    """(l + k3)(l^2 + a1 l + a0), a1 = k1 + k2 + c2, a0 = c1 + 1 + k1 (k2 + c2), by the quadratic
    formula (Table 5: -50.5, -1000, -1049.5 rad/s), complex parts included (200hz: -46.4 +- 56.2j)."""
    g = BSMC_PRESETS[preset]
    a1 = g["k1"] + g["k2"] + g["c2"]
    a0 = g["c1"] + 1.0 + g["k1"] * (g["k2"] + g["c2"])
    disc = complex(a1 * a1 - 4.0 * a0) ** 0.5
    want = np.sort_complex([-g["k3"], (-a1 + disc) / 2, (-a1 - disc) / 2])
    np.testing.assert_allclose(bsmc_poles(g), want, rtol=1e-9, atol=1e-6 * abs(want).max())
    np.testing.assert_allclose(np.poly(bsmc_poles(g)).real, np.polymul([1.0, g["k3"]], [1.0, a1, a0]), rtol=1e-9)


def test_tuned_presets_have_a_complex_pair():
    """The pair's imaginary parts are reported (bsmc_poles gave only the real parts, so the 200hz
    design read as -46.4, -46.4, -98.8 rad/s)."""
    p = bsmc_poles(BSMC_PRESETS["200hz"])
    # a1 = 92.77 1/s, a0 = 5307.976 1/s^2: -a1/2 +- j sqrt(a0 - a1^2/4) = -46.385 +- 56.1819j
    np.testing.assert_allclose(p, [-98.8, -46.385 - 56.1819j, -46.385 + 56.1819j], atol=1e-4)


def test_controller_spec_array_is_in_the_law_order():
    from pneumatic_control.core.controllers import BSMC_GAIN_NAMES, PID_GAIN_NAMES, ControllerSpec

    for name, names in (("bsmc", BSMC_GAIN_NAMES), ("pid", PID_GAIN_NAMES)):
        spec = ControllerSpec.resolve(name, "200hz")
        np.testing.assert_array_equal(spec.array(), [spec.gains[n] for n in names])


def test_pid_error_is_reference_minus_measured_position():
    pid = PID({"kp": 100.0, "ki": 0.0, "kd": 0.0, "derivative_filter": 0.01, "tracking_time": 0.1})
    out = pid.step(Reference(0.03, 0, 0, 0), Measurement(0.01, 1e6, 1e6, 0.0), None, 0.005)
    e, p, *_ = out.diagnostics
    assert e == pytest.approx(0.02) and p == pytest.approx(2.0)


@pytest.mark.parametrize("side, r0, voltage, saturated", [
    ("above +u_max", 0.1, 10.0, 1.0),     # u = +18.7 V
    ("below -u_max", -0.1, -10.0, 1.0),   # u = -18.9 V: the flag is us != u, not us < u
    ("inside", 0.0005, None, 0.0),        # u = +0.094 V
    ("inside, negative", -0.0005, None, 0.0),
])
def test_bsmc_saturated_flag(side, r0, voltage, saturated):
    ctl = make_controller("bsmc", model=MODEL)
    out = ctl.step(Reference(r0, 0, 0, 0), Measurement(0.0, 2e6, 2e6, 0.0), Estimate(0.0, 0, 0, 0, 0), 0.005)
    assert out.diagnostics[5] == saturated and (out.voltage != out.unsaturated_voltage) == bool(saturated)
    assert out.voltage == (out.unsaturated_voltage if voltage is None else voltage)
    assert out.diagnostics[4] == out.unsaturated_voltage


def test_which_controller_needs_the_estimate():
    assert make_controller("bsmc", model=MODEL).needs_estimate is True
    assert make_controller("pid", model=MODEL).needs_estimate is False


def test_options_are_keyword_only():
    with pytest.raises(TypeError):
        make_controller("pid", MODEL)
    with pytest.raises(TypeError):
        PID(resolve_gains("pid"), 10.0)


@pytest.mark.parametrize("lam, ok", [(2.0, False), (1.5, False), (float("nan"), False), (2.5, True)])
def test_bandwidth_design_needs_more_than_2_rad_s(lam, ok):
    if ok:
        assert bsmc_gains_for_bandwidth(lam)["k3"] == lam
    else:
        with pytest.raises(UsageError, match="finite and > 2 rad/s"):
            bsmc_gains_for_bandwidth(lam)


@pytest.mark.parametrize("name", ["bsmc", "pid"])
def test_negative_dt_refused(name):
    ctl = make_controller(name, model=MODEL)
    with pytest.raises(ValueError, match="dt must be"):
        ctl.step(Reference(0, 0, 0, 0), Measurement(0, 1e6, 1e6, 0), Estimate(0, 0, 0, 0, 0), -0.005)


def test_bsmc_checks_the_estimate_it_uses_only():
    """z2..z4 must be finite; the lumped force (not used by the law) may be NaN."""
    ctl = make_controller("bsmc", model=MODEL)
    ref, meas = Reference(0.01, 0, 0, 0), Measurement(0.0, 2e6, 2e6, 0.0)
    ctl.step(ref, meas, Estimate(0.0, 0.0, 0.0, 0.0, float("nan")), 0.005)
    with pytest.raises(ValueError, match="estimate must be finite"):
        ctl.step(ref, meas, Estimate(0.0, 0.0, 0.0, float("nan"), 0.0), 0.005)


@pytest.mark.parametrize("num, branch", [(0.5, "R3 of u < 0 (Eq. 9)"), (-0.5, "R3 of u >= 0 (Eq. 8)")])
def test_r3_branch_for_a_small_numerator(num, branch):
    """A numerator of +-0.5 (|u| tiny) still takes the R3 of the sign of u = -num / R3: the
    branch follows the sign, not a threshold on either side of 0."""
    g = np.array([40.0, 30.0, 60.0, 9.0e3, 35.0])
    st = dict(y=0.012, p1=3.69e6, p2=1.23e6, z2=0.03, z3=-0.4)
    R = MODEL.r_terms(st["y"], st["p1"], st["p2"])

    def u_of(z4):
        return bsmc_law(MODEL.array, g, st["y"], st["p1"], st["p2"], st["z2"], st["z3"], z4,
                        0.01, 0.0, 0.0, 0.0, 1e9)[1]
    u0 = u_of(0.0)
    num0 = -u0 * (R[2] if u0 >= 0 else R[3])
    u = u_of(num - num0)  # the numerator is z4 plus the rest: num
    r3 = R[3] if branch.endswith("(Eq. 9)") else R[2]
    assert abs(R[2] - R[3]) > 0.5 * max(R[2], R[3])  # the wrong branch is far off
    np.testing.assert_allclose(u, -num / r3, rtol=1e-6)


@pytest.mark.parametrize("name", ["abc", "BSMC", ""])
def test_controller_spec_refuses_an_unknown_name(name):
    """Built directly (not by resolve), a spec with another name would have handed the law its
    gains in the PID order."""
    from pneumatic_control.core.controllers import ControllerSpec

    with pytest.raises(UsageError, match="unknown controller"):
        ControllerSpec(name, dict(BSMC_PRESETS["200hz"]))


def test_controller_spec_is_frozen():
    import dataclasses

    from pneumatic_control.core.controllers import ControllerSpec

    with pytest.raises(dataclasses.FrozenInstanceError):
        ControllerSpec.resolve("pid").name = "bsmc"


# --- pinned after the mutation run at 0a92bc4 (docs/TESTING.md lists each survivor) ----------------
@pytest.mark.parametrize("lam", [2.5, 60.0, 100.0, 333.0])
def test_bandwidth_design_is_a_triple_pole_at_minus_lambda(lam):
    """What bsmc_gains_for_bandwidth promises, exactly: (l + k3)(l^2 + a1 l + a0) = (l + L)^3,
    with a1, a0 by hand from the gains, and through the law itself s = e1'' + 2L e1' + L^2 e1.
    (A larger a0 splits the double root into a complex pair with the same real part -L, which
    bsmc_poles reported alone before it gave complex poles.)"""
    g = bsmc_gains_for_bandwidth(lam)
    a1 = g["k1"] + g["k2"] + g["c2"]
    a0 = g["c1"] + 1.0 + g["k1"] * (g["k2"] + g["c2"])
    np.testing.assert_allclose(np.polymul([1.0, g["k3"]], [1.0, a1, a0]),
                               [1.0, 3.0 * lam, 3.0 * lam ** 2, lam ** 3], rtol=1e-12)
    ga = np.array([g[k] for k in BSMC_GAIN_NAMES])
    y, z2, z3, r0, r1d, r2d = 0.004, 0.03, -0.4, 0.01, 0.05, -0.2  # e1, e1', e1'' all < 0: no cancelling
    s = bsmc_law(MODEL.array, ga, y, 3.69e6, 1.23e6, z2, z3, 35.0, r0, r1d, r2d, 1.5, 1e9)[5]
    np.testing.assert_allclose(s, (z3 - r2d) + 2.0 * lam * (z2 - r1d) + lam ** 2 * (y - r0), rtol=1e-12)


def test_bandwidth_100_gains():
    """The module docstring's formula at L = 100 rad/s: k1 = k2 = L/2, k3 = c2 = L, c1 = L^2/4 - 1."""
    assert bsmc_gains_for_bandwidth(100.0) == {"k1": 50.0, "k2": 50.0, "k3": 100.0, "c1": 2499.0, "c2": 100.0,
                                               "friction_velocity": 0.0}


#: Presets that have no row in the golden table (test_golden.py pins those: paper-sim,
#: paper-experiment, 200hz, 200hz-sim), with where each number comes from. A string names the
#: preset whose gains it copies. A retune changes this table, and the docs that quote it, in the
#: same commit.
PINNED_HERE = {
    # `pneumatic tune bsmc|pid --cases 1,2,3,4` on the nominal plant (docs/RESULTS.md), 3 digits
    # with the friction feedforward of the tuned presets (controllers.FRICTION_VELOCITY, m/s)
    ("bsmc", "200hz-nominal"): {"k1": 38.0, "k2": 50.3, "k3": 53.8, "c1": 1.21e4, "c2": 25.7,
                                "friction_velocity": 0.003},
    ("pid", "200hz-nominal"): {"kp": 92.5, "ki": 2180.0, "kd": 0.0, "derivative_filter": 0.0307,
                               "tracking_time": 0.0621},
    # all three poles at -100 rad/s (test_bandwidth_100_gains); a PID asked for it gets 200hz
    ("bsmc", "bandwidth-100"): {"k1": 50.0, "k2": 50.0, "k3": 100.0, "c1": 2499.0, "c2": 100.0,
                                "friction_velocity": 0.0},
    ("pid", "bandwidth-100"): "200hz",
    # the identification run: proportional only, 40 V/m; the BSMC names its 200hz design
    ("pid", "ident"): {"kp": 40.0, "ki": 0.0, "kd": 0.0, "derivative_filter": 0.01, "tracking_time": 0.1},
    ("bsmc", "ident"): "200hz",
}
ESO_PINNED_HERE = {"200hz-nominal": 72.4, "bandwidth-100": 100.0, "ident": "200hz"}


def _golden_presets() -> set[tuple[str, str]]:
    from test.pneumatic_control.core import golden

    rows = (line.split() for line in golden.GOLDEN.read_text().splitlines() if not line.startswith(("#", "-")))
    return {(p[1], p[2]) for p in rows if len(p) == 5 and p[1] in PRESETS}


@pytest.mark.parametrize("controller, preset", sorted(PINNED_HERE))
def test_preset_outside_the_golden_table(controller, preset):
    want = PINNED_HERE[controller, preset]
    want = PRESETS[controller][want] if isinstance(want, str) else want
    assert resolve_gains(controller, preset) == want
    if controller == "bsmc":
        eso = ESO_PINNED_HERE[preset]
        assert ESO_BANDWIDTH_PRESETS[preset] == (ESO_BANDWIDTH_PRESETS[eso] if isinstance(eso, str) else eso)


def test_every_preset_is_pinned_by_the_golden_table_or_here():
    """A new preset gets a golden row or a PINNED_HERE entry; an alias names a golden preset."""
    golden_rows = _golden_presets()
    assert golden_rows and not golden_rows & set(PINNED_HERE)
    for controller, table in PRESETS.items():
        for preset in table:
            assert (controller, preset) in golden_rows | set(PINNED_HERE), (controller, preset)
    assert set(ESO_BANDWIDTH_PRESETS) == {p for c, p in golden_rows | set(PINNED_HERE) if c == "bsmc"}
    assert set(ESO_PINNED_HERE) == {p for c, p in PINNED_HERE if c == "bsmc"}
    for (controller, _), alias in PINNED_HERE.items():
        assert not isinstance(alias, str) or (controller, alias) in golden_rows


@pytest.mark.parametrize("name", ["bsmc", "pid"])
@pytest.mark.parametrize("field", range(4))
def test_measurement_fields_must_be_finite_the_supply_may_be_nan(name, field):
    """Position, both pressures and the applied voltage are checked; the supply (NaN = not
    measured) is not."""
    ctl = make_controller(name, model=MODEL)
    ref, est = Reference(0.01, 0, 0, 0), Estimate(0.0, 0.0, 0.0, 0.0, 0.0)
    ctl.step(ref, Measurement(0.0, 2e6, 2e6, 0.0, float("nan")), est, 0.005)
    bad = [0.0, 2e6, 2e6, 0.0]
    bad[field] = float("nan")
    with pytest.raises(ValueError, match="measurement must be finite"):
        ctl.step(ref, Measurement(*bad), est, 0.005)


@pytest.mark.parametrize("mutate", [
    lambda: operator.setitem(BSMC_PRESETS, "mine", {"k1": 1.0}),
    lambda: operator.setitem(BSMC_PRESETS["200hz"], "k1", 1.0),
    lambda: operator.setitem(PID_PRESETS["200hz"], "kp", 1.0),
    lambda: operator.setitem(PRESETS, "pid", {}),
    lambda: operator.setitem(PRESETS["bsmc"]["200hz"], "k3", 0.5),
    lambda: operator.setitem(ESO_BANDWIDTH_PRESETS, "200hz", 100.0),
    lambda: operator.delitem(BSMC_PRESETS, "200hz"),
])
def test_presets_are_read_only(mutate):
    """A script cannot change the package's defaults for every later run in the process."""
    before = resolve_gains("bsmc"), resolve_gains("pid"), dict(ESO_BANDWIDTH_PRESETS)
    with pytest.raises(TypeError, match="does not support item"):
        mutate()
    assert (resolve_gains("bsmc"), resolve_gains("pid"), dict(ESO_BANDWIDTH_PRESETS)) == before


def test_resolved_gains_are_a_copy():
    g = resolve_gains("bsmc", "200hz")
    g["k1"] = 1.0
    assert BSMC_PRESETS["200hz"]["k1"] == 20.8 and resolve_gains("bsmc", "200hz")["k1"] == 20.8


# --- the friction feedforward (gain friction_velocity; module docstring) ------------------------

FF_STATE = dict(y=0.012, p1=3.69e6, p2=1.23e6, z2=0.03, z3=-0.4, z4=35.0)


def _law(g: np.ndarray, z4: float, r1d: float, r2d: float) -> tuple:
    st = FF_STATE
    return bsmc_law(MODEL.array, g, st["y"], st["p1"], st["p2"], st["z2"], st["z3"], z4,
                    0.01, r1d, r2d, 1.5, 1e9)


@pytest.mark.parametrize("vs, r1d, r2d", [(0.003, 0.0, 0.5), (0.003, 0.002, -0.3), (0.01, -0.004, 0.8),
                                          (0.003, 0.2, 0.5)])  # (far from a reversal: almost nothing)
def test_friction_feedforward_is_the_predicted_friction_jerk_added_to_z4(vs, r1d, r2d):
    """With friction_velocity v_s the law is Eq. (25) with z4 + xi_f, xi_f = -(F_c/m)
    (1 - tanh(dz1d/v_s)^2) ddz1d / v_s (F_c and m of the design model)."""
    g0 = np.array([40.0, 30.0, 60.0, 9.0e3, 35.0, 0.0])
    g = g0.copy()
    g[5] = vs
    p = MODEL.params
    xi_f = -(p.coulomb_friction / p.mass) * (1.0 - np.tanh(r1d / vs) ** 2) * r2d / vs
    np.testing.assert_allclose(_law(g, 35.0, r1d, r2d), _law(g0, 35.0 + xi_f, r1d, r2d), rtol=1e-12, atol=1e-15)


def test_friction_feedforward_off_is_eq25_and_five_gains_mean_off():
    g5 = np.array([40.0, 30.0, 60.0, 9.0e3, 35.0])
    g6 = np.append(g5, 0.0)
    assert _law(g5, 35.0, 0.0, 0.5) == _law(g6, 35.0, 0.0, 0.5)
    on = np.append(g5, 0.003)
    assert _law(on, 35.0, 0.0, 0.5)[1] != _law(g6, 35.0, 0.0, 0.5)[1]  # (at a reversal it acts)


def test_friction_feedforward_scales_with_the_models_coulomb_friction():
    """A design model without Coulomb friction has nothing to feed forward."""
    frictionless = DesignModel.from_plant(PlantParams(coulomb_friction=0.0, static_friction=0.0))
    g5 = np.array([40.0, 30.0, 60.0, 9.0e3, 35.0])
    st = FF_STATE
    args = (st["y"], st["p1"], st["p2"], st["z2"], st["z3"], 35.0, 0.01, 0.0, 0.5, 1.5, 1e9)
    assert bsmc_law(frictionless.array, np.append(g5, 0.003), *args) == bsmc_law(frictionless.array, g5, *args)


@pytest.mark.parametrize("value, match", [(-0.001, "friction_velocity must be > 0 m/s"),
                                          (float("nan"), "friction_velocity must be finite")])
def test_friction_velocity_rejects_bad_values(value, match):
    with pytest.raises(UsageError, match=match):
        resolve_gains("bsmc", "200hz", {"friction_velocity": value})


def test_a_gain_set_without_friction_velocity_has_the_feedforward_off():
    ctl = BSMC(MODEL, {"k1": 20.0, "k2": 15.0, "k3": 40.0, "c1": 3.0e3, "c2": 25.0})
    assert ctl._g[5] == 0.0
    with pytest.raises(UsageError, match=r"missing bsmc gain\(s\) \['c2'\]"):
        BSMC(MODEL, {"k1": 20.0, "k2": 15.0, "k3": 40.0, "c1": 3.0e3})


@pytest.mark.parametrize("case", ["1", "4"])
def test_friction_feedforward_cuts_the_sine_cases_error(case):
    """On the sine cases the piston sticks at every reversal without it: the feedforward (the
    default presets') cuts the RMSE by more than 40 %, on time and with every command one sample
    late."""
    from pneumatic_control.core.scenarios import get_scenario
    from pneumatic_control.core.simulate import simulate

    sc = get_scenario(case).with_duration(8.0)
    for latency in (0.0, sc.dt):
        on = simulate(sc, "bsmc", latency=latency, adaptation=False).metrics["rmse_m"]
        off = simulate(sc, "bsmc", latency=latency, adaptation=False,
                       gains={"friction_velocity": 0.0}).metrics["rmse_m"]
        assert on < 0.6 * off, (latency, on, off)


@pytest.mark.parametrize("preset", sorted(BSMC_PRESETS))
def test_every_bsmc_preset_names_its_friction_velocity(preset):
    """Gains merged onto a preset keep that preset's feedforward (a preset without the entry
    would take the default preset's when its gains are given to another call)."""
    assert set(BSMC_PRESETS[preset]) == set(BSMC_GAIN_NAMES)
    assert resolve_gains("bsmc", None, dict(BSMC_PRESETS[preset])) == dict(BSMC_PRESETS[preset])


def test_bsmc_step_without_the_feedforward_for_one_sample():
    """``friction_feedforward=False`` (controller_node during its resume blend) is the law with
    friction_velocity 0 for that sample only; the gains keep theirs."""
    ctl = make_controller("bsmc", model=MODEL)  # 200hz: the feedforward on
    ref, meas = Reference(0.01, 0.0, 0.5, 0.3), Measurement(0.004, 4e5, 3e5, 1.0)  # at a reversal
    est = Estimate(0.004, 0.01, 0.2, 15.0, 0.0)
    off = make_controller("bsmc", model=MODEL, gains={"friction_velocity": 0.0})
    assert ctl.step(ref, meas, est, 0.005, friction_feedforward=False) == off.step(ref, meas, est, 0.005)
    assert ctl.step(ref, meas, est, 0.005).voltage != off.step(ref, meas, est, 0.005).voltage
    assert ctl.gains["friction_velocity"] > 0.0
