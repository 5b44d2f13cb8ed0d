"""ESO (Eq. 12): gains, Hurwitz condition (Eq. 14), discrete stability, convergence."""
from __future__ import annotations

import os

import numpy as np
import pytest

from pneumatic_control.core.controllers import make_controller
from pneumatic_control.core.eso import (ESO, continuous_error_matrix, discrete_gains, error_matrix,
                                   chain_transition, paper_gains)
from pneumatic_control.core.model import DesignModel, r1_lower_bound
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate
from pneumatic_msgs_py.samples import Measurement
from pneumatic_sim.plant import Plant

T = 0.005


def test_table2_gains_are_bandwidth_100():
    np.testing.assert_allclose(paper_gains(100.0), (4e2, 6e4, 4e6, 1e8))


@pytest.mark.parametrize("r1", [0.0, -1e3, -1e4, -5e4, -1e5, -4e5])
def test_eq14_hurwitz_for_negative_r1(r1):
    """Eq. (14)'s A with Table 2's gains is Hurwitz for every R1 <= 0 (Routh-Hurwitz holds)."""
    eig = np.linalg.eigvals(continuous_error_matrix(paper_gains(100.0), r1, -50.0 / 1.6))
    assert eig.real.max() < 0.0


def test_eq14_not_hurwitz_for_large_positive_r1():
    """R1 > q2 breaks the Hurwitz condition: the paper's stability hinges on R1 < 0."""
    eig = np.linalg.eigvals(continuous_error_matrix(paper_gains(100.0), 2e5))
    assert eig.real.max() > 0.0


@pytest.mark.parametrize("w", [50.0, 100.0, 150.0, 300.0])
def test_discrete_gains_place_poles(w):
    L = discrete_gains(w, T)
    e = (np.eye(4) - np.outer(L, [1, 0, 0, 0])) @ chain_transition(T)
    np.testing.assert_allclose(np.poly(e), np.poly([np.exp(-w * T)] * 4), atol=1e-9)


@pytest.mark.parametrize("case", ["sim", "1", "4"])
@pytest.mark.parametrize("w, stroke_fraction", [
    (30.0, 1.0), (50.0, 1.0), (100.0, 1.0),        # anywhere, end stops included
    (150.0, 0.9), (200.0, 0.9),                    # the working range |y| <= 0.9 L/2 of every case
])
def test_discrete_observer_stable_over_operating_range(case, w, stroke_fraction):
    """Spectral radius < 1 for every R1 the plant reaches in that range (both chambers up to
    supply pressure)."""
    r1_min = r1_lower_bound(get_scenario(case).plant, stroke_fraction=stroke_fraction)
    assert r1_min < -5e4  # the range is not trivially small
    for r1 in np.linspace(r1_min, 0.0, 41):
        for r2 in (0.0, -50.0 / 1.6):
            rho = max(abs(np.linalg.eigvals(error_matrix(w, T, r1, r2))))
            assert rho < 1.0, (w, r1, rho)


def test_forward_euler_of_eq12_is_unstable_at_200hz():
    a = continuous_error_matrix(paper_gains(100.0), -1e4)
    assert max(abs(np.linalg.eigvals(np.eye(4) + T * a))) > 1.0


@pytest.mark.parametrize("case", ["sim", "1", "3"])
def test_estimates_converge_in_closed_loop(case):
    """After the start transient, velocity and the lumped disturbance force F_L (Eq. 1: friction
    + load, what Fig. 13 shows) follow the plant's true values."""
    r = simulate(get_scenario(case), "bsmc")
    m = r["t"] > 2.0
    dv = r["est_velocity"][m] - r["true_velocity"][m]
    f, fh = r["true_force"][m], r["est_force"][m]
    if case != "sim":  # the simulation plant's 1000 N stick-slip makes velocity jump by ~1 m/s
        assert np.sqrt(np.mean(dv**2)) < 0.1 * np.sqrt(np.mean(r["true_velocity"][m] ** 2))
    assert np.sqrt(np.mean((fh - f) ** 2)) < 0.2 * np.sqrt(np.mean(f**2))
    assert np.corrcoef(f, fh)[0, 1] > 0.98


@pytest.mark.parametrize("case", ["sim", "1"])
def test_disturbance_estimate_follows_xi(case):
    """z4_hat against the true compound disturbance xi of Eq. (10). The true xi carries impulses
    (-dF/dt / m at every friction reversal) that an observer of bandwidth w_o cannot follow, so
    both are compared through the same moving average of 8 / w_o (80 ms at 100 rad/s). The bench
    case runs the paper's 100 rad/s observer (``bandwidth-100``): the default ``200hz`` preset's
    40 rad/s observer is chosen for robustness (docs/ROBUSTNESS.md) and follows xi more slowly."""
    r = simulate(get_scenario(case), "bsmc", preset=None if case == "sim" else "bandwidth-100")
    m = r["t"] > 5.0
    n = max(1, round(8.0 / r.eso_bandwidth / get_scenario(case).dt))
    k = np.ones(n) / n
    xi = np.convolve(r["true_disturbance"], k, mode="same")[m]
    z4 = np.convolve(r["est_disturbance"], k, mode="same")[m]
    assert np.corrcoef(xi, z4)[0, 1] > 0.45
    assert np.sqrt(np.mean((z4 - xi) ** 2)) < np.sqrt(np.mean(xi**2))


def test_class_matches_compiled_loop():
    """Plant + ESO + BSMC objects step by step give the offline simulator's numbers exactly."""
    sc = get_scenario("1").with_duration(2.0)
    off = simulate(sc, "bsmc", seed=3, adaptation=False)  # (the bare classes: no flow-gain estimate)
    model = DesignModel.from_plant(sc.plant)
    plant = Plant(sc.plant, seed=3)
    from pneumatic_control.core.controllers import ESO_BANDWIDTH_PRESETS

    eso = ESO(model, bandwidth=ESO_BANDWIDTH_PRESETS[sc.controller_preset])
    ctl = make_controller("bsmc", model=model, preset=sc.controller_preset)
    meas = plant.reset()
    est = eso.reset(meas)
    us = []
    for k in range(sc.n_samples):
        out = ctl.step(sc.reference.sample(k * sc.dt), meas, est, sc.dt)
        us.append(out.voltage)
        meas = plant.step(out.voltage, sc.dt)
        est = eso.update(meas, sc.dt)
    np.testing.assert_allclose(us, off["voltage"], rtol=0, atol=1e-9)


@pytest.mark.parametrize("meas, dt, match", [
    (Measurement(float("nan"), 1e6, 1e6, 0.0), 0.005, "finite"),
    (Measurement(0.0, float("inf"), 1e6, 0.0), 0.005, "finite"),
    (Measurement(0.0, 1e6, float("nan"), 0.0), 0.005, "finite"),
    (Measurement(0.0, 1e6, 1e6, float("nan")), 0.005, "finite"),  # the voltage is the input u
    (Measurement(0.0, 1e6, 1e6, 0.0), 0.0, "dt must be"),
    (Measurement(0.0, 1e6, 1e6, 0.0), -0.005, "dt must be"),
    (Measurement(0.0, 1e6, 1e6, 0.0), 0.01, "differs from the observer"),
])
def test_update_errors(meas, dt, match):
    eso = ESO(DesignModel.from_plant(get_scenario("1").plant))
    eso.reset(Measurement(0.0, 1e6, 1e6, 0.0))
    with pytest.raises(ValueError, match=match):
        eso.update(meas, dt)


def test_bad_bandwidth():
    with pytest.raises(ValueError, match="bandwidth"):
        discrete_gains(float("inf"), T)


def test_reset_initialises_from_measurement():
    eso = ESO(DesignModel.from_plant(get_scenario("1").plant))
    est = eso.reset(Measurement(0.012, 1e6, 1e6, 0.0))
    assert est.position == 0.012 and est.velocity == 0.0 and est.disturbance == 0.0


# --- the implemented update (eso_update), not only its design (discrete_gains) -------------------
def implemented_transition(w: float, r1: float = 0.0, r2: float = 0.0, dt: float = T):
    """One call of ``eso_update`` is affine in (z, y, bu): z+ = M z + l y + b bu. Its columns are the
    responses to unit inputs."""
    from pneumatic_control.core.eso import PREDICTION_SUBSTEPS, eso_update

    L = discrete_gains(w, dt)

    def step(z, y, bu):
        z = np.array(z, dtype=float)
        eso_update(z, y, bu, r1, r2, L, dt, PREDICTION_SUBSTEPS)
        return z

    M = np.column_stack([step(np.eye(4)[i], 0.0, 0.0) for i in range(4)])
    return M, step(np.zeros(4), 1.0, 0.0), step(np.zeros(4), 0.0, 1.0), L


@pytest.mark.parametrize("w", [30.0, 92.3, 100.0, 200.0])
def test_implemented_update_has_its_poles_at_exp_minus_w_t(w):
    """The transition matrix of the code that runs (RK4 prediction + correction), R1 = R2 = 0: its
    characteristic polynomial is (l - exp(-w T))^4 (a four-fold pole is ill-conditioned as
    eigenvalues, its polynomial coefficients are not), and its eigenvalues are there too."""
    M, _, _, _ = implemented_transition(w)
    pole = np.exp(-w * T)
    np.testing.assert_allclose(np.poly(M), np.poly([pole] * 4), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(M) - pole), 0.0, atol=2e-3 * pole)


@pytest.mark.parametrize("w", [50.0, 100.0])
@pytest.mark.parametrize("r1, r2", [(0.0, 0.0), (-1e4, -31.25), (-1e5, 0.0)])
def test_implemented_update_is_predict_then_correct(w, r1, r2):
    """Column by column: z+ = (I - L C)(Phi z + Gamma bu) + L y, with Phi = expm(A(R1, R2) T),
    Gamma = int_0^T expm(A s) ds e3 (the input enters dz3/dt, Eq. 12), C = e1."""
    import scipy.linalg

    M, l_col, b_col, L = implemented_transition(w, r1, r2)
    a = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, r1, r2, 1], [0, 0, 0, 0]], dtype=float)
    # Van Loan: expm([[A, e3], [0, 0]] T) holds Phi and Gamma
    big = np.zeros((5, 5))
    big[:4, :4] = a
    big[2, 4] = 1.0
    e = scipy.linalg.expm(big * T)
    phi, gamma = e[:4, :4], e[:4, 4]
    corr = np.eye(4) - np.outer(L, [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(l_col, L)
    # the prediction the code integrates (RK4, 4 sub-steps) is exact for R1 = R2 = 0 (the chain is
    # nilpotent), else within RK4's error for the pneumatic spring sqrt(-R1) <= 316 rad/s
    want_m, want_b = corr @ phi, corr @ gamma
    tol = 1e-12 if r1 == r2 == 0.0 else 1e-3  # RK4: 4 (h sqrt(-R1))^5 / 120 <= 4e-4
    row_scale = np.abs(want_m).max(axis=1, keepdims=True)
    assert (np.abs(M - want_m) <= tol * row_scale).all(), (M - want_m) / row_scale
    assert (np.abs(b_col - want_b) <= tol * np.abs(want_b).max()).all()
    assert (np.abs(error_matrix(w, T, r1, r2) - want_m) <= 1e-9 * row_scale).all()


def test_implemented_update_gains_are_the_designed_ones():
    """A measurement innovation of 1 m moves the estimate by exactly L (all four states)."""
    from pneumatic_control.core.eso import PREDICTION_SUBSTEPS, eso_update

    L = discrete_gains(100.0, T)
    z = np.zeros(4)
    eso_update(z, 1.0, 0.0, -2e4, -30.0, L, T, PREDICTION_SUBSTEPS)
    np.testing.assert_array_equal(z, L)


def test_eso_class_is_the_kernel_with_the_previous_samples_model_terms():
    """ESO.update = input_term at the previous measurement (R1, R2, R3(sign u) u) + eso_update."""
    from pneumatic_control.core.eso import PREDICTION_SUBSTEPS, eso_update, input_term

    model = DesignModel.from_plant(get_scenario("1").plant)
    eso = ESO(model, bandwidth=80.0)
    m0 = Measurement(0.01, 4.1e5, 3.3e5, 0.0)
    eso.reset(m0)
    z = np.array([0.01, 0.0, 0.0, 0.0])
    for m in (Measurement(0.0102, 4.2e5, 3.2e5, 2.5), Measurement(0.0104, 4.4e5, 3.1e5, -1.5),
              Measurement(0.0105, 4.5e5, 3.0e5, -0.25), Measurement(0.0105, 4.5e5, 3.0e5, 0.0),
              Measurement(0.0106, 4.5e5, 3.0e5, 0.5)):  # a small positive voltage: R3 of u >= 0
        est = eso.update(m, T)
        r1, r2, bu = input_term(model.array, m0.position, m0.pressure_1, m0.pressure_2, m.applied_voltage)
        _, _, r3p, r3n = model.r_terms(m0.position, m0.pressure_1, m0.pressure_2)
        assert bu == (r3p if m.applied_voltage >= 0 else r3n) * m.applied_voltage
        assert r3p != r3n  # the branch matters: R3 of u >= 0 (Eq. 8) or of u < 0 (Eq. 9)
        eso_update(z, m.position, bu, r1, r2, discrete_gains(80.0, T), T, 4)  # 4 RK4 sub-steps, as designed
        np.testing.assert_array_equal(est[:4], z)
        m0 = m
    assert PREDICTION_SUBSTEPS == 4


def test_default_bandwidth_is_the_default_presets():
    """``ESO(model)`` is the observer the default gains go with (the ``200hz`` preset's 40 rad/s,
    what simulate() and eso_node use), not Table 2's 100 rad/s (q = (4e2, 6e4, 4e6, 1e8))."""
    from pneumatic_control.core.controllers import DEFAULT_PRESET, ESO_BANDWIDTH_PRESETS

    eso = ESO(DesignModel.from_plant(get_scenario("1").plant))
    assert eso.bandwidth == ESO_BANDWIDTH_PRESETS[DEFAULT_PRESET] == 40.0 and eso.dt == T
    np.testing.assert_array_equal(eso.L, discrete_gains(40.0, T))
    assert paper_gains(100.0) == (4e2, 6e4, 4e6, 1e8)


# --- inputs and the small formulas (mutation testing found these unpinned) ------------------------
@pytest.mark.parametrize("w, dt", [(0.0, T), (-100.0, T), (float("nan"), T), (100.0, 0.0), (100.0, -T),
                                   (100.0, float("inf"))])
def test_discrete_gains_refuse_bad_bandwidth_or_dt(w, dt):
    with pytest.raises(ValueError, match="must be finite and > 0"):
        discrete_gains(w, dt)


def test_discrete_gains_accept_a_slow_observer():
    """Any bandwidth > 0 rad/s is valid, below 1 rad/s too (all poles at exp(-w T) < 1)."""
    L = discrete_gains(0.5, T)
    assert np.all(np.isfinite(L)) and 0.0 < L[0] < 1.0


def test_eq14_matrix_entry_by_entry():
    """A of Eq. (14) with R2 on the diagonal (Eq. 14 omits it), R2 defaulting to 0."""
    q = (1.0, 2.0, 3.0, 4.0)
    want = np.array([[-1.0, 1, 0, 0], [-2.0, 0, 1, 0], [-3.0, -7.0, -0.5, 1], [-4.0, 0, 0, 0]])
    np.testing.assert_array_equal(continuous_error_matrix(q, -7.0, -0.5), want)
    want[2, 2] = 0.0
    np.testing.assert_array_equal(continuous_error_matrix(q, -7.0), want)


def test_estimate_force_is_eq1_with_the_estimated_motion():
    """F_L = p1 A1 - p2 A2 - m a - b v - pa (A1 - A2) (gas model) with the ESO's v = z2, a = z3."""
    p = get_scenario("1").plant
    eso = ESO(DesignModel.from_plant(p), bandwidth=100.0)
    eso.reset(Measurement(0.0, 5e5, 4e5, 0.0))
    est = eso.update(Measurement(0.001, 5e5, 4e5, 3.0), T)
    a = p.to_array()
    from pneumatic_sim.params import IDX

    a1, a2 = a[IDX["_area_1"]], a[IDX["_area_2"]]
    want = (5e5 * a1 - 4e5 * a2 - p.mass * est.acceleration - p.viscous_friction * est.velocity
            - p.ambient_pressure * (a1 - a2))
    assert est.velocity != 0.0 and est.acceleration != 0.0
    np.testing.assert_allclose(est.disturbance_force, want, rtol=1e-12)


def test_eso_options_are_keyword_only():
    with pytest.raises(TypeError):
        ESO(DesignModel.from_plant(get_scenario("1").plant), 100.0)


# --- the divergence guard, rule by rule (its closed-loop margins: test_observing.py) ---------------
_TH = 0.005  # m: IMMEDIATE_FACTOR x this = 0.05 m exactly in floats


@pytest.mark.parametrize("rule, residuals, fired_at", [
    ("within: exactly the threshold does not count", [_TH] * 40, []),
    ("above, either sign: the 20th sample resets", [-0.006] * 25, [19]),
    ("the count restarts after a reset", [0.006] * 45, [19, 39]),
    ("a sample back within restarts the count", [0.006] * 19 + [0.0] + [0.006] * 20, [39]),
    ("exactly 10x the threshold is not at once", [10.0 * _TH] * 20, [19]),
    ("beyond 10x the threshold: at once", [0.006, 0.0501], [1]),
    ("beyond 10x, negative: at once", [-0.0501, 0.0], [0]),
    ("non-finite: at once", [0.0, float("nan"), float("inf"), -float("inf")], [1, 2, 3]),
])
def test_divergence_guard_rules(rule, residuals, fired_at):
    from pneumatic_control.core.eso import DivergenceGuard

    guard = DivergenceGuard(threshold=_TH, samples=20)
    fired = [k for k, r in enumerate(residuals) if guard.update(r)]
    assert fired == fired_at
    assert guard.episodes == len(fired_at)


def test_divergence_guard_reset_forgets_the_run_and_samples_1_fires_at_once():
    from pneumatic_control.core.eso import DivergenceGuard

    guard = DivergenceGuard(threshold=_TH, samples=20)
    assert not any(guard.update(0.006) for _ in range(19))
    guard.reset()
    assert guard.over == 0 and not any(guard.update(0.006) for _ in range(19)) and guard.update(0.006)
    one = DivergenceGuard(threshold=_TH, samples=1)
    assert not one.update(_TH) and one.update(0.006) and one.episodes == 1


def test_divergence_guard_defaults():
    """5 mm held for 20 samples (docs/ROS.md, eso_node's parameters), 10x the threshold at once."""
    from pneumatic_control.core.eso import DIVERGENCE_SAMPLES, DIVERGENCE_THRESHOLD, DivergenceGuard

    guard = DivergenceGuard()
    assert (guard.threshold, guard.samples, guard.episodes, guard.over) == (0.005, 20, 0, 0)
    assert (DIVERGENCE_THRESHOLD, DIVERGENCE_SAMPLES, DivergenceGuard.IMMEDIATE_FACTOR) == (0.005, 20, 10.0)
    with pytest.raises(TypeError):
        DivergenceGuard(0.005, 20)  # keyword-only options


@pytest.mark.parametrize("kwargs, match", [
    ({"threshold": 0.0}, "threshold must be finite and > 0 m"), ({"threshold": -_TH}, "threshold must be"),
    ({"threshold": float("inf")}, "threshold must be finite"), ({"samples": 0}, "samples must be >= 1"),
    ({"samples": -3}, "samples must be >= 1")])
def test_divergence_guard_refuses_bad_settings(kwargs, match):
    from pneumatic_control.core.eso import DivergenceGuard

    with pytest.raises(ValueError, match=match):
        DivergenceGuard(**kwargs)


def test_update_takes_an_unmeasured_supply():
    """The supply pressure may be NaN (not measured): the update goes on."""
    eso = ESO(DesignModel.from_plant(get_scenario("1").plant))
    eso.reset(Measurement(0.0, 1e6, 1e6, 0.0, float("nan")))
    assert np.isfinite(eso.update(Measurement(1e-4, 1e6, 1e6, 0.5, float("nan")), 0.005).velocity)


@pytest.mark.parametrize("coretype", ["Sandybridge", "Prescott"])
def test_discrete_gains_do_not_depend_on_the_blas_kernel(coretype):
    """The gains are computed in plain floats: an OpenBLAS kernel of another CPU gives the same
    bits (with numpy.linalg these two kernels gave last bits of their own, and the saturating
    closed loops of the golden table other figures)."""
    import subprocess
    import sys
    code = ("from pneumatic_control.core.eso import discrete_gains; "
            "print([float(x).hex() for x in discrete_gains(100.0, 0.005)])")
    env = dict(os.environ, OPENBLAS_CORETYPE=coretype)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120, check=True).stdout.strip()
    assert out == str([float(x).hex() for x in discrete_gains(100.0, 0.005)])
