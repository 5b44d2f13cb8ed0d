"""Each plant equation against hand-derived values (module docstring of dynamics.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pneumatic_sim import dynamics as dyn
from pneumatic_sim.params import RHO_ANR, T_ANR, PlantParams, plant_preset

P = PlantParams()
PA = P.to_array()


def test_iso6358_choked_flow():
    # r = 0.1 < b: qm = C rho0 pu sqrt(T0/T)
    pu, pd, c = 4e6, 4e5, 1e-8
    expected = c * RHO_ANR * pu * math.sqrt(T_ANR / P.temperature)
    np.testing.assert_allclose(dyn.iso6358_flow(pu, pd, c, PA), expected, rtol=1e-12)


def test_iso6358_subsonic_and_reverse():
    pu, pd, c = 4e6, 2.4e6, 1e-8  # r = 0.6
    b = P.critical_pressure_ratio
    phi = math.sqrt(1 - ((0.6 - b) / (1 - b)) ** 2)
    expected = c * RHO_ANR * pu * math.sqrt(T_ANR / P.temperature) * phi
    np.testing.assert_allclose(dyn.iso6358_flow(pu, pd, c, PA), expected, rtol=1e-12)
    np.testing.assert_allclose(dyn.iso6358_flow(pd, pu, c, PA), -expected, rtol=1e-12)
    assert dyn.iso6358_flow(pu, pu, c, PA) == 0.0


def test_iso6358_laminar_end_is_continuous():
    rl = P.laminar_pressure_ratio
    below = dyn.iso6358_flow(1e6, rl * 1e6 * (1 - 1e-12), 1e-8, PA)
    above = dyn.iso6358_flow(1e6, rl * 1e6 * (1 + 1e-12), 1e-8, PA)
    np.testing.assert_allclose(below, above, rtol=1e-6)


def test_paper_flows_eqs_8_9():
    pp = PlantParams(model="paper")
    a = pp.to_array()
    ps, pr, g = pp.supply_pressure, pp.exhaust_pressure, pp.paper_flow_gain
    p1, p2 = 1.5e6, 2.5e6
    q1, q2 = dyn.paper_volume_flows(p1, p2, 3.0, a)
    np.testing.assert_allclose(q1, g * math.sqrt(ps - p1) * 3.0)
    np.testing.assert_allclose(q2, g * math.sqrt(p2 - pr) * 3.0)
    q1, q2 = dyn.paper_volume_flows(p1, p2, -3.0, a)
    np.testing.assert_allclose(q1, -g * math.sqrt(p1 - pr) * 3.0)
    np.testing.assert_allclose(q2, -g * math.sqrt(ps - p2) * 3.0)


def test_paper_pressure_derivatives_eqs_2_3():
    pp = PlantParams(model="paper", modulus="constant", internal_leakage=1e-12)
    a = pp.to_array()
    x = np.array([0.05, 0.2, 1.5e6, 2.5e6, 3.0, 0.0])
    dx = np.zeros(6)
    dyn.dynamics(0.0, x, 3.0, a, dx)
    v1 = pp.v01 + pp.area_1 * 0.05
    v2 = pp.v02 - pp.area_2 * 0.05
    q1, q2 = dyn.paper_volume_flows(1.5e6, 2.5e6, 3.0, a)
    leak = 1e-12 * (1.5e6 - 2.5e6)
    np.testing.assert_allclose(dx[2], pp.beta_e / v1 * (-pp.area_1 * 0.2 - leak + q1))
    np.testing.assert_allclose(dx[3], pp.beta_e / v2 * (pp.area_2 * 0.2 + leak - q2))


def test_gas_pressure_derivative_polytropic():
    x = np.array([0.0, 0.1, 1.0e6, 1.0e6, 0.0, 0.0])
    dx = np.zeros(6)
    dyn.dynamics(0.0, x, 0.0, PA, dx)
    qm1, qm2 = dyn.gas_mass_flows(1e6, 1e6, 0.0, PA)
    n, rt = P.kappa, P.gas_constant * P.temperature
    np.testing.assert_allclose(dx[2], n / P.v01 * (rt * qm1 - 1e6 * P.area_1 * 0.1))
    np.testing.assert_allclose(dx[3], n / P.v02 * (rt * qm2 + 1e6 * P.area_2 * 0.1))


def test_newton_eq_1_and_stribeck_friction():
    v = 0.05
    x = np.array([0.0, v, 2.0e6, 1.0e6, 0.0, 0.0])
    dx = np.zeros(6)
    dyn.dynamics(0.0, x, 0.0, PA, dx)
    f_p = 2e6 * P.area_1 - 1e6 * P.area_2 - P.ambient_pressure * (P.area_1 - P.area_2)
    level = P.coulomb_friction + (P.static_friction - P.coulomb_friction) * math.exp(-(v / P.stribeck_velocity) ** 2)
    np.testing.assert_allclose(dx[1], (f_p - level - P.viscous_friction * v) / P.mass)


@pytest.mark.parametrize("f_ext, stuck", [(30.0, True), (-47.0, True), (49.0, False), (-100.0, False)])
def test_karnopp_stick_band(f_ext, stuck):
    ff, a = dyn.friction_and_accel(0.0, f_ext, PA)
    if stuck:
        assert a == 0.0 and ff == pytest.approx(f_ext)
    else:
        assert a == pytest.approx((f_ext - math.copysign(P.static_friction, f_ext)) / P.mass)


def test_valve_second_order_lag_80hz():
    x = np.array([0.0, 0.0, 1e6, 1e6, 2.0, 5.0])
    dx = np.zeros(6)
    dyn.dynamics(0.0, x, 12.0, PA, dx)  # input saturates to 10 V
    wn = 2 * math.pi * 80.0
    np.testing.assert_allclose(dx[5], wn**2 * (10.0 - 2.0) - 2 * P.valve_damping * wn * 5.0)


def test_end_stops_and_pressure_bounds():
    x = np.array([0.26, 0.3, 5e6, 1e3, 11.0, 1.0])
    dyn.project(x, PA)
    assert x[0] == 0.25 and x[1] == 0.0
    assert x[2] == P.supply_pressure and x[3] == P.exhaust_pressure
    assert x[4] == P.u_max and x[5] == 0.0


def test_piston_stays_in_cylinder_under_full_command():
    x = np.array([0.0, 0.0, 1e6, 1e6, 0.0, 0.0])
    work = np.zeros((6, 6))
    for k in range(400):
        dyn.rk4_sample(k * 0.005, x, 10.0 if k < 200 else -10.0, 0.005, 5, PA, work)
        assert -0.25 <= x[0] <= 0.25
        assert P.exhaust_pressure <= x[2] <= P.supply_pressure
        assert P.exhaust_pressure <= x[3] <= P.supply_pressure
    assert x[0] == -0.25


def test_load_force_sinusoid():
    p = PlantParams(load_force=40.0, disturbance_amplitude=500.0, disturbance_frequency=2.0).to_array()
    np.testing.assert_allclose(dyn.load_force(0.125, p), 40.0 + 500.0)  # sin(4 pi * 0.125) = 1


@pytest.mark.parametrize("t, force", [(0.0, 40.0), (2.0, 40.0), (2.0 + 1e-9, 240.0), (5.0, 240.0)])
def test_load_step_acts_after_its_time(t, force):
    p = PlantParams(load_force=40.0, load_step_force=200.0, load_step_time=2.0).to_array()
    assert dyn.load_force(t, p) == force


def test_equilibrium_balances_forces():
    p = plant_preset("paper-experiment").replace(load_force=40.0)
    a = p.to_array()
    p1, p2 = dyn.equilibrium_pressures(a, 0.0)
    f = p1 * p.area_1 - p2 * p.area_2 - p.ambient_pressure * (p.area_1 - p.area_2) - 40.0
    np.testing.assert_allclose(f, 0.0, atol=1e-6)


def test_quantize():
    res = 0.127e-3
    assert dyn.quantize(0.0, res) == 0.0
    np.testing.assert_allclose(dyn.quantize(0.00019, res), res)
    np.testing.assert_allclose(dyn.quantize(-0.0002, res), -2 * res)


#: Stated tolerances of the sub-step convergence check (m): halving the default sub-step changes
#: a 10 s trajectory by less than this. The paper's simulation plant sticks at every reversal
#: against 1000 N of Coulomb friction; each stick event is located to within a sub-step, hence the
#: looser bound there (it drops to ~0.01 mm for the next halving; docs/RESULTS.md). Case 2's
#: 20 mm/s ramps stick and slip under the ``200hz`` BSMC (small valve openings): replayed open
#: loop, with no feedback to correct it, each stick event that moves by a sub-step shifts the rest
#: of the trajectory, hence 1 mm there too (8 -> 16 -> 32 -> 64 sub-steps: 0.63, 0.29, 0.015 mm).
CONVERGENCE_TOLERANCE = {"sim": 1.0e-3, "1": 0.02e-3, "2": 1.0e-3, "3": 0.02e-3, "4": 0.02e-3}


def replay(P, u, substeps):
    """Open-loop plant driven by a recorded command sequence (one value per 5 ms sample)."""
    x = np.array([0.0, 0.0, *dyn.equilibrium_pressures(P, 0.0), 0.0, 0.0])
    work = np.zeros((6, 6))
    ys = np.empty(len(u))
    for k, uk in enumerate(u):
        dyn.rk4_sample(k * 0.005, x, uk, 0.005, substeps, P, work)
        ys[k] = x[0]
    return ys


@pytest.mark.parametrize("case", ["sim", "1", "2", "3", "4"])
def test_substep_convergence_10s(case):
    """The closed loop's 10 s command sequence replayed open loop: halving the sub-step (8 -> 16
    per 5 ms sample) moves the piston trajectory by less than CONVERGENCE_TOLERANCE[case]."""
    from pneumatic_control.core.scenarios import get_scenario
    from pneumatic_control.core.simulate import simulate
    from pneumatic_sim.plant import DEFAULT_SUBSTEPS

    sc = get_scenario(case)
    u = simulate(sc, "bsmc", duration=10.0)["voltage"]
    P = sc.plant.to_array()
    d = np.max(np.abs(replay(P, u, DEFAULT_SUBSTEPS) - replay(P, u, 2 * DEFAULT_SUBSTEPS)))
    assert d < CONVERGENCE_TOLERANCE[case], d


# --- the integrator itself (mutation testing found RK4's coefficients unpinned by fast tests) ---
def _ivp(x0, u, dt, p):
    from scipy.integrate import solve_ivp

    def f(t, x):
        dx = np.zeros(dyn.N_STATES)
        dyn.dynamics(t, x, u, p, dx)
        return dx
    return solve_ivp(f, (0.0, dt), x0, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]


@pytest.mark.parametrize("u, v0, p1, p2", [(6.0, 0.12, 0.55, 0.45), (-4.0, -0.15, 0.2, 0.9)])
@pytest.mark.parametrize("plant", ["paper-experiment", "paper-sim"])
def test_rk4_sample_is_fourth_order_accurate_while_sliding(plant, u, v0, p1, p2):
    """One 5 ms sample with the piston sliding (no reversal, no stop): RK4 with 8 sub-steps
    agrees with a tight DOP853 solution to < 1e-4 of each state's change (a wrong RK4
    coefficient is ~1e-1); halving the sub-step makes it over 8x closer (RK4: O(h^4))."""
    p = plant_preset(plant).replace(load_force=40.0).to_array()
    ps = p[dyn._PS]
    x0 = np.array([0.01, v0, p1 * ps, p2 * ps, u, 0.0])
    want = _ivp(x0, u, 0.005, p)
    errs = []
    for n in (8, 16):
        x = x0.copy()
        dyn.rk4_sample(0.0, x, u, 0.005, n, p, np.zeros((6, 6)))
        errs.append(np.abs(x - want) / np.maximum(np.abs(want - x0), 1e-12))
    assert x[1] * v0 > 0  # still sliding the same way
    assert errs[0].max() < 1e-4, errs[0]
    assert errs[1].max() < errs[0].max() / 8 or errs[1].max() < 1e-11
