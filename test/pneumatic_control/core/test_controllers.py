"""BSMC (Eq. 25) and PID: the law against its derivation, poles, saturation, errors."""
from __future__ import annotations

import numpy as np
import pytest

from pneumatic_control.core.controllers import (BSMC_PRESETS, PID, bsmc_gains_for_bandwidth, bsmc_law,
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
    assert p.min() < -628.0  # beyond the Nyquist frequency of a 5 ms sample (rad/s)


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
