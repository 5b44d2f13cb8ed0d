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


@pytest.mark.parametrize("amplitude", [500.0, -500.0, 1.0, -1.0])
@pytest.mark.parametrize("t", [0.125, 0.03, 0.4])
def test_load_force_sinusoid(amplitude, t):
    p = PlantParams(load_force=40.0, disturbance_amplitude=amplitude, disturbance_frequency=2.0).to_array()
    np.testing.assert_allclose(dyn.load_force(t, p), 40.0 + amplitude * math.sin(4 * math.pi * t),
                               rtol=1e-12)


@pytest.mark.parametrize("step", [200.0, -200.0, 1.0, -1.0])
@pytest.mark.parametrize("t, after", [(0.0, False), (2.0, False), (2.0 + 1e-9, True), (5.0, True)])
def test_load_step_acts_after_its_time(t, after, step):
    p = PlantParams(load_force=40.0, load_step_force=step, load_step_time=2.0).to_array()
    assert dyn.load_force(t, p) == 40.0 + (step if after else 0.0)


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
def _ivp(x0, u, dt, p, t0=0.0):
    from scipy.integrate import solve_ivp

    def f(t, x):
        dx = np.zeros(dyn.N_STATES)
        dyn.dynamics(t, x, u, p, dx)
        return dx
    return solve_ivp(f, (t0, t0 + dt), x0, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]


@pytest.mark.parametrize("u, v0, p1, p2", [(6.0, 0.12, 0.55, 0.45), (-4.0, -0.15, 0.2, 0.9)])
@pytest.mark.parametrize("plant", ["paper-experiment", "paper-sim"])
def test_rk4_sample_is_fourth_order_accurate_while_sliding(plant, u, v0, p1, p2):
    """One 5 ms sample with the piston sliding (no reversal, no stop) under a 30 Hz load
    disturbance: RK4 with 8 sub-steps
    agrees with a tight DOP853 solution to < 1e-4 of each state's change (a wrong RK4
    coefficient is ~1e-1); halving the sub-step makes it over 8x closer (RK4: O(h^4))."""
    p = plant_preset(plant).replace(load_force=40.0, disturbance_amplitude=400.0,
                                    disturbance_frequency=30.0).to_array()
    ps = p[dyn._PS]
    x0 = np.array([0.01, v0, p1 * ps, p2 * ps, u, 0.0])
    t0 = 0.0123  # the load varies within the sample: each stage's time counts
    want = _ivp(x0, u, 0.005, p, t0)
    errs = []
    for n in (8, 16):
        x = x0.copy()
        dyn.rk4_sample(t0, x, u, 0.005, n, p, np.zeros((6, 6)))
        errs.append(np.abs(x - want) / np.maximum(np.abs(want - x0), 1e-12))
    assert x[1] * v0 > 0  # still sliding the same way
    assert errs[0].max() < 1e-4, errs[0]
    assert errs[1].max() < errs[0].max() / 8 or errs[1].max() < 1e-11



# --- each branch of the helpers, the stops and the friction events (mutation testing of
# dynamics.py found them unpinned by the tests above) ---
K_FLOW = RHO_ANR * math.sqrt(T_ANR / P.temperature)  # kg/(s Pa) per m^3/(s Pa) of conductance


def test_iso6358_laminar_end_is_linear_to_zero():
    b, rl = P.critical_pressure_ratio, P.laminar_pressure_ratio
    phi_rl = math.sqrt(1 - ((rl - b) / (1 - b)) ** 2)
    pu, c = 1e6, 1e-8
    r = 0.5 * (1 + rl)
    np.testing.assert_allclose(dyn.iso6358_flow(pu, r * pu, c, PA), c * K_FLOW * pu * phi_rl * 0.5,
                               rtol=1e-9)


@pytest.mark.parametrize("pu, pd, c", [(1e6, 0.0, 0.0), (1e6, 5e5, -1e-8), (0.0, 0.0, 1e-8),
                                       (-1.0, -2.0, 1e-8), (-0.5, -2.0, 1e-8)])
def test_iso6358_no_flow_without_conductance_or_pressure(pu, pd, c):
    assert dyn.iso6358_flow(pu, pd, c, PA) == 0.0


def test_iso6358_at_one_pascal():
    np.testing.assert_allclose(dyn.iso6358_flow(1.0, 0.0, 1e-8, PA), 1e-8 * K_FLOW, rtol=1e-12)


@pytest.mark.parametrize("dp, want", [(-5.0, 0.0), (-0.5, 0.0), (0.0, 0.0), (0.25, 0.25 / 2.0), (4.0, 2.0),
                                      (9.0, 3.0)])
def test_sqrt_reg_branches(dp, want):
    assert dyn.sqrt_reg(dp, 4.0) == pytest.approx(want, rel=1e-15)


@pytest.mark.parametrize("xv, want", [(0.0, 0.0), (0.5, 0.0), (-0.5, 0.0), (0.75, 0.25 / 9.5),
                                      (-0.75, -0.25 / 9.5), (10.0, 1.0), (12.0, 1.0), (-12.0, -1.0)])
def test_valve_opening_dead_zone_and_travel(xv, want):
    a = PlantParams(dead_zone=0.5).to_array()
    assert dyn.valve_opening(xv, a) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("y, y_c", [(0.1, 0.1), (-0.1, -0.1), (0.3, 0.25), (-0.3, -0.25)])
def test_chamber_volumes_clamped_to_the_stroke(y, y_c):
    v1, v2 = dyn.chamber_volumes(y, PA)
    np.testing.assert_allclose(v1, P.dead_volume_1 + P.area_1 * (0.25 + y_c), rtol=1e-12)
    np.testing.assert_allclose(v2, P.dead_volume_2 + P.area_2 * (0.25 - y_c), rtol=1e-12)


@pytest.mark.parametrize("xv", [4.0, -4.0, 0.0])
def test_gas_mass_flows_edges(xv):
    """xv > 0 opens supply -> 1 and 2 -> exhaust, xv < 0 the other two; each edge leaks too."""
    p1, p2, c, leak = 1.5e6, 2.5e6, P.sonic_conductance, P.leakage_fraction
    o = xv / P.u_max
    pos, neg = max(o, 0.0), max(-o, 0.0)
    f = dyn.iso6358_flow
    qm1 = f(P.supply_pressure, p1, c * (leak + pos), PA) - f(p1, P.exhaust_pressure, c * (leak + neg), PA)
    qm2 = f(P.supply_pressure, p2, c * (leak + neg), PA) - f(p2, P.exhaust_pressure, c * (leak + pos), PA)
    got = dyn.gas_mass_flows(p1, p2, xv, PA)
    np.testing.assert_allclose(got, (qm1, qm2), rtol=1e-12)
    if xv > 0:
        assert got[0] > 0 > got[1]
    elif xv < 0:
        assert got[0] < 0 < got[1]


def test_paper_flows_linear_near_the_supply():
    """Within 0.1 % of ps of the supply the square root is linearised (finite slope)."""
    pp = PlantParams(model="paper")
    a = pp.to_array()
    ps, g = pp.supply_pressure, pp.paper_flow_gain
    delta = 1e-3 * ps
    q1, _ = dyn.paper_volume_flows(ps - 0.5 * delta, 2.5e6, 2.0, a)
    np.testing.assert_allclose(q1, g * 0.5 * delta / math.sqrt(delta) * 2.0, rtol=1e-12)
    assert dyn.paper_volume_flows(1.5e6, 2.5e6, 0.0, a) == (0.0, 0.0)


@pytest.mark.parametrize("xv", [0.5, -0.5])
def test_paper_flows_small_openings_use_their_side(xv):
    """Below 1 V either way the metering edges are still those of the opening's sign."""
    pp = PlantParams(model="paper")
    a = pp.to_array()
    ps, pr, g = pp.supply_pressure, pp.exhaust_pressure, pp.paper_flow_gain
    q1, q2 = dyn.paper_volume_flows(1.5e6, 2.5e6, xv, a)
    r11, r22 = (ps - 1.5e6, 2.5e6 - pr) if xv > 0 else (1.5e6 - pr, ps - 2.5e6)
    np.testing.assert_allclose((q1, q2), (g * math.sqrt(r11) * xv, g * math.sqrt(r22) * xv), rtol=1e-12)


@pytest.mark.parametrize("model, ambient", [("gas", True), ("paper", False)])
def test_pressure_force_ambient_on_the_rod_in_the_gas_model_only(model, ambient):
    pp = PlantParams(model=model)
    f = 2e6 * pp.area_1 - 1e6 * pp.area_2
    if ambient:
        f -= pp.ambient_pressure * (pp.area_1 - pp.area_2)
    np.testing.assert_allclose(dyn.pressure_force(2e6, 1e6, pp.to_array()), f, rtol=1e-12)


def test_paper_modulus_kappa_p():
    """``modulus="kappa_p"``: beta_i = kappa p_i (Eq. 4 with the polytropic modulus)."""
    pp = PlantParams(model="paper", modulus="kappa_p")
    a = pp.to_array()
    x = np.array([0.0, 0.2, 1.5e6, 2.5e6, 3.0, 0.0])
    dx = np.zeros(6)
    dyn.dynamics(0.0, x, 3.0, a, dx)
    q1, q2 = dyn.paper_volume_flows(1.5e6, 2.5e6, 3.0, a)
    np.testing.assert_allclose(dx[2], pp.kappa * 1.5e6 / pp.v01 * (-pp.area_1 * 0.2 + q1), rtol=1e-12)
    np.testing.assert_allclose(dx[3], pp.kappa * 2.5e6 / pp.v02 * (pp.area_2 * 0.2 - q2), rtol=1e-12)
    assert dx[0] == 0.2 and dx[4] == 0.0


@pytest.mark.parametrize("v", [0.05, -0.05, 0.3, -0.3])
def test_sliding_friction_opposes_motion(v):
    level = P.coulomb_friction + (P.static_friction - P.coulomb_friction) * math.exp(-(v / P.stribeck_velocity) ** 2)
    ff, a = dyn.friction_and_accel(v, 10.0, PA)
    np.testing.assert_allclose(ff, math.copysign(level, v) + P.viscous_friction * v, rtol=1e-12)
    np.testing.assert_allclose(a, (10.0 - ff) / P.mass, rtol=1e-12)


@pytest.mark.parametrize("fs", [40.0, 30.0])
def test_stribeck_level_with_static_at_or_below_coulomb(fs):
    a = PlantParams(static_friction=fs).to_array()
    ff, _ = dyn.friction_and_accel(0.01, 0.0, a)
    level = 40.0 + (fs - 40.0) * math.exp(-(0.01 / P.stribeck_velocity) ** 2)
    np.testing.assert_allclose(ff, level + P.viscous_friction * 0.01, rtol=1e-12)


@pytest.mark.parametrize("v, f_ext", [(0.5e-4, 20.0), (-0.5e-4, -48.0), (0.0, 48.0)])
def test_stick_band_decays_a_residual_velocity(v, f_ext):
    ff, a = dyn.friction_and_accel(v, f_ext, PA)
    assert a == pytest.approx(-v / dyn.STICK_TIME_CONSTANT, abs=1e-15)
    assert ff == pytest.approx(f_ext - P.mass * a, rel=1e-12)


def test_stick_band_with_a_small_static_friction():
    """0.5 N of static friction: a 0.8 N force breaks the piston loose in its own direction."""
    a = PlantParams(static_friction=0.5, coulomb_friction=0.4).to_array()
    for f in (0.8, -0.8):
        ff, acc = dyn.friction_and_accel(0.0, f, a)
        assert ff == math.copysign(0.5, f) and acc == pytest.approx((f - ff) / P.mass)


def test_residual_velocity_decays_with_the_stick_time_constant():
    """Inside the stick band the velocity decays as exp(-t / 2 ms) (the documented numerical
    assumption) until the sub-step's stick check sets it to 0: the piston moves v0 tau (1 - exp(-h/tau))."""
    v0, h, tau = 0.5e-4, 0.005 / 8, 2.0e-3
    x = np.array([0.0, v0, _p1_for(0.0), 1.0e6, 0.0, 0.0])
    dyn.rk4_sample(0.0, x, 0.0, 0.005, 8, PA, np.zeros((6, 6)))
    assert x[1] == 0.0
    np.testing.assert_allclose(x[0], v0 * tau * (1 - math.exp(-h / tau)), rtol=1e-3)


@pytest.mark.parametrize("v", [1e-4, -1e-4])
def test_stick_band_edge_slides(v):
    """At |v| = stick_velocity the piston slides (the band is open)."""
    ff, _ = dyn.friction_and_accel(v, 0.0, PA)
    assert abs(ff) > P.coulomb_friction


def _p1_for(f_ext: float, p2: float = 1.0e6) -> float:
    """Chamber-1 pressure that makes the pneumatic force minus the load equal ``f_ext`` N."""
    return (p2 * P.area_2 + P.ambient_pressure * (P.area_1 - P.area_2) + f_ext) / P.area_1


@pytest.mark.parametrize("load", [0.0, 30.0])
@pytest.mark.parametrize("v, f_ext, stuck", [(0.5e-4, 30.0, True), (-0.5e-4, -47.0, True),
                                             (0.5e-4, 49.0, False), (2e-4, 0.0, False),
                                             (1e-4, 0.0, False)])
def test_stick_check(v, f_ext, stuck, load):
    """``f_ext``: pneumatic force minus the load; at |v| = stick_velocity the band is open."""
    x = np.array([0.0, v, _p1_for(f_ext + load), 1.0e6, 0.0, 0.0])
    dyn.stick_check(0.0, x, PlantParams(load_force=load).to_array())
    assert x[1] == (0.0 if stuck else v)


@pytest.mark.parametrize("x, want", [
    ([0.26, 0.3, 1e6, 1e6, 0.0, 0.0], [0.25, 0.0]),      # outward velocity removed
    ([0.25, -0.3, 1e6, 1e6, 0.0, 0.0], [0.25, -0.3]),    # inward velocity kept
    ([-0.26, -0.3, 1e6, 1e6, 0.0, 0.0], [-0.25, 0.0]),
    ([-0.25, 0.3, 1e6, 1e6, 0.0, 0.0], [-0.25, 0.3]),
    ([0.25, 0.3, 1e6, 1e6, 0.0, 0.0], [0.25, 0.0]),      # at the stop, moving out: removed
    ([-0.25, -0.3, 1e6, 1e6, 0.0, 0.0], [-0.25, 0.0]),
    ([0.1, 0.3, 1e6, 1e6, 0.0, 0.0], [0.1, 0.3]),
])
def test_end_stops_both_sides(x, want):
    x = np.array(x)
    dyn.project(x, PA)
    assert list(x[:2]) == want


@pytest.mark.parametrize("xv, dxv, want", [(11.0, 1.0, (10.0, 0.0)), (10.0, -1.0, (10.0, -1.0)),
                                           (-11.0, -1.0, (-10.0, 0.0)), (-10.0, 1.0, (-10.0, 1.0)),
                                           (11.0, -0.5, (10.0, -0.5)), (-11.0, 0.5, (-10.0, 0.5)),
                                           (3.0, 1.0, (3.0, 1.0))])
def test_spool_travel_limits_both_sides(xv, dxv, want):
    x = np.array([0.0, 0.0, 1e6, 1e6, xv, dxv])
    dyn.project(x, PA)
    assert (x[4], x[5]) == want


def test_pressures_projected_onto_exhaust_supply():
    x = np.array([0.0, 0.0, 1e3, 5e6, 0.0, 0.0])
    dyn.project(x, PA)
    assert (x[2], x[3]) == (P.exhaust_pressure, P.supply_pressure)


def _one_sample(v0: float, f_ext: float, substeps: int) -> np.ndarray:
    x = np.array([0.0, v0, _p1_for(f_ext), 1.0e6, 0.0, 0.0])
    dyn.rk4_sample(0.0, x, 0.0, 0.005, substeps, PA, np.zeros((6, 6)))
    return x


@pytest.mark.parametrize("v0, f_ext, substeps, stops", [
    (0.0125, 0.0, 8, True),     # reversal predicted by the Euler step: stops, sticks
    (-0.0125, 0.0, 8, True),
    (0.0135, 0.0, 8, True),     # reversal found only after the RK4 step (friction rises as v falls)
    (0.002, 0.0, 1, True),
    (0.01, -200.0, 8, False),   # reverses and slides back (200 N > static friction)
    (-0.01, 200.0, 8, False),
    (0.01, -200.0, 1, False),
])
def test_velocity_reversal_located_within_the_sample(v0, f_ext, substeps, stops):
    """A sliding piston that stops or reverses within a 5 ms sample: the reversal is an event
    (the friction jumps there), so the end state agrees with 2000 sub-steps to a few per cent
    of the motion whatever the sub-step (2000 sub-steps
    are within 0.03 % of 20000); a stuck piston ends at exactly v = 0."""
    got, ref = _one_sample(v0, f_ext, substeps), _one_sample(v0, f_ext, 2000)
    np.testing.assert_allclose(got[0], ref[0], rtol=0.05)
    if stops:
        assert got[1] == 0.0 == ref[1]
    else:
        np.testing.assert_allclose(got[1], ref[1], rtol=0.01)
        assert got[1] * v0 < 0


@pytest.mark.parametrize("model, model_code", [("gas", 0.0), ("paper", 1.0)])
def test_equilibrium_chamber_2_at_the_valves_centre(model, model_code):
    p = PlantParams(model=model)
    a = p.to_array()
    assert a[dyn._MODEL] == model_code
    _, p2 = dyn.equilibrium_pressures(a, 0.0)
    if p.model == "paper":
        assert p2 == 0.5 * (p.supply_pressure + p.exhaust_pressure)
    else:  # leakage in from supply = leakage out to exhaust
        c = p.sonic_conductance * p.leakage_fraction
        q_in = dyn.iso6358_flow(p.supply_pressure, p2, c, a)
        assert abs(q_in - dyn.iso6358_flow(p2, p.exhaust_pressure, c, a)) < 1e-9 * q_in
        assert p.exhaust_pressure < p2 < p.supply_pressure


def test_equilibrium_force_balance_of_the_paper_model_has_no_ambient_term():
    p = PlantParams(model="paper", load_force=40.0)
    p1, p2 = dyn.equilibrium_pressures(p.to_array(), 0.0)
    np.testing.assert_allclose(p1 * p.area_1, p2 * p.area_2 + 40.0, rtol=1e-12)


@pytest.mark.parametrize("kw", [{"load_step_force": 500.0, "load_step_time": 0.5},
                                {"disturbance_amplitude": 300.0, "disturbance_frequency": 0.3}])
def test_equilibrium_uses_the_load_at_t_0(kw):
    a = PlantParams(load_force=40.0, **kw).to_array()
    assert dyn.equilibrium_pressures(a, 0.0) == dyn.equilibrium_pressures(PlantParams(load_force=40.0).to_array(), 0.0)


@pytest.mark.parametrize("load, p1", [(1e5, "supply"), (-1e5, "exhaust")])
def test_equilibrium_chamber_1_clamped(load, p1):
    p = PlantParams(load_force=load)
    got, _ = dyn.equilibrium_pressures(p.to_array(), 0.0)
    assert got == (p.supply_pressure if p1 == "supply" else p.exhaust_pressure)


def test_stick_check_at_the_end_of_the_sub_step():
    """A load step of 49 N (just over the 48 N of static friction) 1 us before the sample's end:
    at the end of the last sub-step the force exceeds static friction, so the small velocity it
    gave the piston (inside the stick band) is kept; the load before the step would stick it."""
    p = PlantParams(load_step_force=49.0, load_step_time=0.005 - 1e-6)
    x = np.array([0.0, 0.0, _p1_for(0.0), 1.0e6, 0.0, 0.0])
    dyn.rk4_sample(0.0, x, 0.0, 0.005, 8, p.to_array(), np.zeros((6, 6)))
    assert -p.stick_velocity < x[1] < 0.0


@pytest.mark.parametrize("v0, amplitude", [(0.03, 1500.0), (-0.03, -1500.0)])
def test_reversal_found_after_the_rk4_step(v0, amplitude):
    """A reversal the Euler prediction misses (the load rises within the sub-step: 1500 N at
    100 Hz from t = 0) and RK4 finds: the step is redone to the interpolated reversal instant and
    from rest after it. The end state agrees with 2000 sub-steps to 1 % (0.94 % and 0.46 % here,
    2026-12-18); a wrong instant, a start state not restored or a wrong time after the event
    is 1.3-90 % off."""
    p = PlantParams(disturbance_amplitude=amplitude, disturbance_frequency=100.0).to_array()
    got, ref = [np.array([0.0, v0, _p1_for(0.0), 1.0e6, 0.0, 0.0]) for _ in range(2)]
    dyn.rk4_sample(0.0, got, 0.0, 0.005, 8, p, np.zeros((6, 6)))
    dyn.rk4_sample(0.0, ref, 0.0, 0.005, 2000, p, np.zeros((6, 6)))
    assert got[1] * v0 < 0  # slides back
    np.testing.assert_allclose(got[0], ref[0], rtol=0.011)
    np.testing.assert_allclose(got[1], ref[1], rtol=0.01)
