"""Plant physics as pure, compiled functions: ``dynamics(t, x, u, P) -> dx/dt`` and an integrator.

State ``x = (y, v, p1, p2, xv, dxv)``: piston position (m) and velocity (m/s), absolute chamber
pressures (Pa), valve spool position in volt-equivalent (V) and its rate (V/s). ``u`` is the valve
voltage (V), held over a sample (zero-order hold). ``P`` is :meth:`PlantParams.to_array`.

Mechanics (Eq. 1, with the rod's cross-section under ambient pressure in the ``gas`` model)::

    m dv/dt = p1 A1 - p2 A2 - p_atm (A1 - A2) - b v - F_f(v, F) - F_L(t)
    F_L(t)  = F_load + F_dist sin(2 pi f_dist t) + F_step [t > t_step]    (Sec. 4.1, 4.4)

Friction ``F_f``: Stribeck curve ``(Fc + (Fs - Fc) exp(-(v/vs)^2)) sign(v)`` with a Karnopp stick
band ``|v| < v_stick``: inside it the piston sticks while the other forces stay below ``Fs``. The
paper's regularised law ``-(2000/pi) atan(1000 v)`` has a slope of 6.4e5 N s/m at v = 0 (a time
constant of 3 us for 2.2 kg), far too stiff for fixed steps; the Karnopp band realises the same
1000 N Coulomb level without that stiffness.

Chambers, ``gas`` model (polytropic, index n = kappa, inflow at supply temperature T)::

    V1 = V_d1 + A1 (L/2 + y),   V2 = V_d2 + A2 (L/2 - y)
    dp1/dt = n/V1 (R T qm1 - p1 A1 v),   dp2/dt = n/V2 (R T qm2 + p2 A2 v)

with the net mass inflows ``qm_i`` through the valve's metering edges, each an ISO 6358 orifice::

    qm(pu, pd) = C rho_0 pu sqrt(T_0/T) phi(pd/pu)
    phi(r) = 1 (r <= b),  sqrt(1 - ((r - b)/(1 - b))^2) (b < r < r_lam),  linear to 0 at r = 1

``C`` of an edge is the sonic conductance times its opening (spool |xv|/u_max past the dead zone)
plus a small leakage; for xv > 0 the edges supply->1 and 2->exhaust open, for xv < 0 the others.

Chambers, ``paper`` model (Eqs. 2-9, bulk modulus beta = kappa p or constant)::

    dp1/dt = beta1/V1 (-A1 v - C_i (p1 - p2) + q1),   q1 = g R11 xv
    dp2/dt = beta2/V2 ( A2 v + C_i (p1 - p2) - q2),   q2 = g R22 xv
    R11 = s(xv) sqrt(ps - p1) + s(-xv) sqrt(p1 - pr),  R22 = s(xv) sqrt(p2 - pr) + s(-xv) sqrt(ps - p2)

(``sqrt`` is linearised below 0.1 % of ps so its slope stays finite.)

Valve spool (Table 4: 80 Hz), second order with the input saturated to +-u_max::

    d2xv/dt2 = wn^2 (sat(u) - xv) - 2 zeta wn dxv/dt

Velocity reversals are located within each sub-step (see :func:`rk4_sample`), so sticking and
the friction's sign change happen at the right time whatever the step size.

Hard end stops: after each sub-step the position is projected onto ``[-L/2, L/2]`` and an outward
velocity is removed (an inelastic stop); pressures are projected onto ``[p_exhaust, p_supply]``.
"""
from __future__ import annotations

import math

import numpy as np

from pneumatic_sim._jit import jit

from pneumatic_sim.params import IDX, P_ATM

# Indices into the packed parameter vector (compile-time constants for numba).
_MODEL = IDX["model"]
_MODULUS = IDX["modulus"]
_A1 = IDX["_area_1"]
_A2 = IDX["_area_2"]
_HALF = IDX["_half_stroke"]
_VD1 = IDX["dead_volume_1"]
_VD2 = IDX["dead_volume_2"]
_M = IDX["mass"]
_B = IDX["viscous_friction"]
_FC = IDX["coulomb_friction"]
_FS = IDX["static_friction"]
_VS = IDX["stribeck_velocity"]
_VSTICK = IDX["stick_velocity"]
_R = IDX["gas_constant"]
_T = IDX["temperature"]
_KAPPA = IDX["kappa"]
_BETA = IDX["beta_e"]
_PS = IDX["supply_pressure"]
_PR = IDX["exhaust_pressure"]
_PATM = IDX["ambient_pressure"]
_UMAX = IDX["u_max"]
_WN_HZ = IDX["valve_natural_frequency"]
_ZETA = IDX["valve_damping"]
_C = IDX["sonic_conductance"]
_BCR = IDX["critical_pressure_ratio"]
_RLAM = IDX["laminar_pressure_ratio"]
_LEAK = IDX["leakage_fraction"]
_DZ = IDX["dead_zone"]
_CI = IDX["internal_leakage"]
_G = IDX["paper_flow_gain"]
_FLOAD = IDX["load_force"]
_FDIST = IDX["disturbance_amplitude"]
_FDIST_HZ = IDX["disturbance_frequency"]
_FSTEP = IDX["load_step_force"]
_TSTEP = IDX["load_step_time"]
_FLOW_K = IDX["_flow_coefficient"]

#: Time constant with which a stuck piston's residual velocity decays inside the stick band, s.
#: ASSUMPTION (numerical): slow enough for 1 ms RK4 sub-steps, fast against the loop's 5 ms.
STICK_TIME_CONSTANT = 2.0e-3

N_STATES = 6
_TWO_PI = 2.0 * math.pi



@jit
def iso6358_flow(pu: float, pd: float, conductance: float, P: np.ndarray) -> float:
    """Mass flow from ``pu`` to ``pd`` through an ISO 6358 orifice, kg/s (negative if pd > pu)."""
    sign = 1.0
    if pu < pd:
        pu, pd = pd, pu
        sign = -1.0
    if pu <= 0.0 or conductance <= 0.0:
        return 0.0
    r = pd / pu
    b = P[_BCR]
    rl = P[_RLAM]
    if r <= b:
        phi = 1.0
    elif r < rl:
        q = (r - b) / (1.0 - b)
        phi = math.sqrt(1.0 - q * q)
    else:
        ql = (rl - b) / (1.0 - b)
        phi = math.sqrt(1.0 - ql * ql) * (1.0 - r) / (1.0 - rl)
    return sign * conductance * P[_FLOW_K] * pu * phi


@jit
def sqrt_reg(dp: float, delta: float) -> float:
    """sqrt(dp) for dp >= delta, linear dp/sqrt(delta) below (finite slope at 0), 0 for dp <= 0."""
    if dp <= 0.0:
        return 0.0
    if dp >= delta:
        return math.sqrt(dp)
    return dp / math.sqrt(delta)


@jit
def valve_opening(xv: float, P: np.ndarray) -> float:
    """Signed opening in [-1, 1] of the spool at ``xv`` volts, after the dead zone."""
    umax = P[_UMAX]
    dz = P[_DZ]
    a = abs(xv)
    if a <= dz:
        return 0.0
    o = (a - dz) / (umax - dz)
    if o > 1.0:
        o = 1.0
    return o if xv > 0.0 else -o


@jit
def chamber_volumes(y: float, P: np.ndarray) -> tuple:
    """(V1, V2), m^3, at position ``y`` (clamped to the stroke)."""
    h = P[_HALF]
    yc = min(max(y, -h), h)
    return P[_VD1] + P[_A1] * (h + yc), P[_VD2] + P[_A2] * (h - yc)


@jit
def gas_mass_flows(p1: float, p2: float, xv: float, P: np.ndarray) -> tuple:
    """Net mass inflow into chambers 1 and 2 through the valve, kg/s (``gas`` model)."""
    o = valve_opening(xv, P)
    leak = P[_LEAK]
    c = P[_C]
    pos = o if o > 0.0 else 0.0
    neg = -o if o < 0.0 else 0.0
    c_p1 = c * (leak + pos)  # supply -> 1
    c_1t = c * (leak + neg)  # 1 -> exhaust
    c_p2 = c * (leak + neg)  # supply -> 2
    c_2t = c * (leak + pos)  # 2 -> exhaust
    ps = P[_PS]
    pr = P[_PR]
    qm1 = iso6358_flow(ps, p1, c_p1, P) - iso6358_flow(p1, pr, c_1t, P)
    qm2 = iso6358_flow(ps, p2, c_p2, P) - iso6358_flow(p2, pr, c_2t, P)
    return qm1, qm2


@jit
def paper_volume_flows(p1: float, p2: float, xv: float, P: np.ndarray) -> tuple:
    """(q1, q2) of Eqs. (8)-(9), m^3/s: q1 into chamber 1, q2 out of chamber 2."""
    ps = P[_PS]
    pr = P[_PR]
    g = P[_G]
    delta = 1.0e-3 * ps
    if xv >= 0.0:
        r11 = sqrt_reg(ps - p1, delta)
        r22 = sqrt_reg(p2 - pr, delta)
    else:
        r11 = sqrt_reg(p1 - pr, delta)
        r22 = sqrt_reg(ps - p2, delta)
    return g * r11 * xv, g * r22 * xv


@jit
def load_force(t: float, P: np.ndarray) -> float:
    """External force opposing extension at time ``t``, N: constant load, the sinusoidal
    disturbance and the load step (acting for ``t > load_step_time``)."""
    f = P[_FLOAD]
    if P[_FDIST] != 0.0:
        f += P[_FDIST] * math.sin(_TWO_PI * P[_FDIST_HZ] * t)
    if P[_FSTEP] != 0.0 and t > P[_TSTEP]:
        f += P[_FSTEP]
    return f


@jit
def pressure_force(p1: float, p2: float, P: np.ndarray) -> float:
    """Net pneumatic force on the piston, N (ambient on the rod section in the ``gas`` model)."""
    f = p1 * P[_A1] - p2 * P[_A2]
    if P[_MODEL] == 0.0:
        f -= P[_PATM] * (P[_A1] - P[_A2])
    return f


@jit
def friction_and_accel(v: float, f_ext: float, P: np.ndarray) -> tuple:
    """(friction force opposing motion in N, acceleration in m/s^2) for velocity ``v`` and the
    sum of all other forces ``f_ext`` (N), with the Karnopp stick band."""
    m = P[_M]
    fs = P[_FS]
    if abs(v) < P[_VSTICK]:
        if abs(f_ext) <= fs:
            a = -v / STICK_TIME_CONSTANT
            return f_ext - m * a, a
        ff = fs if f_ext > 0.0 else -fs
        return ff, (f_ext - ff) / m
    fc = P[_FC]
    level = fc
    if fs != fc:
        x = v / P[_VS]
        level += (fs - fc) * math.exp(-x * x)
    ff = (level if v > 0.0 else -level) + P[_B] * v
    return ff, (f_ext - ff) / m


@jit
def dynamics(t: float, x: np.ndarray, u: float, P: np.ndarray, dx: np.ndarray) -> None:
    """dx/dt of the plant into ``dx`` (see the module docstring for the equations)."""
    y = x[0]
    v = x[1]
    p1 = x[2]
    p2 = x[3]
    xv = x[4]
    dxv = x[5]
    v1, v2 = chamber_volumes(y, P)
    a1 = P[_A1]
    a2 = P[_A2]
    if P[_MODEL] == 0.0:
        n = P[_KAPPA]
        rt = P[_R] * P[_T]
        qm1, qm2 = gas_mass_flows(p1, p2, xv, P)
        dp1 = n / v1 * (rt * qm1 - p1 * a1 * v)
        dp2 = n / v2 * (rt * qm2 + p2 * a2 * v)
    else:
        if P[_MODULUS] == 0.0:
            b1 = P[_KAPPA] * p1
            b2 = P[_KAPPA] * p2
        else:
            b1 = P[_BETA]
            b2 = P[_BETA]
        q1, q2 = paper_volume_flows(p1, p2, xv, P)
        leak = P[_CI] * (p1 - p2)
        dp1 = b1 / v1 * (-a1 * v - leak + q1)
        dp2 = b2 / v2 * (a2 * v + leak - q2)
    f_ext = pressure_force(p1, p2, P) - load_force(t, P)
    _, a = friction_and_accel(v, f_ext, P)
    umax = P[_UMAX]
    us = min(max(u, -umax), umax)
    wn = _TWO_PI * P[_WN_HZ]
    dx[0] = v
    dx[1] = a
    dx[2] = dp1
    dx[3] = dp2
    dx[4] = dxv
    dx[5] = wn * wn * (us - xv) - 2.0 * P[_ZETA] * wn * dxv


@jit
def project(x: np.ndarray, P: np.ndarray) -> None:
    """Hard end stops, spool travel limits and pressure bounds, applied in place."""
    h = P[_HALF]
    if x[0] >= h:
        x[0] = h
        if x[1] > 0.0:
            x[1] = 0.0
    elif x[0] <= -h:
        x[0] = -h
        if x[1] < 0.0:
            x[1] = 0.0
    ps = P[_PS]
    pr = P[_PR]
    x[2] = min(max(x[2], pr), ps)
    x[3] = min(max(x[3], pr), ps)
    umax = P[_UMAX]
    if x[4] > umax:
        x[4] = umax
        if x[5] > 0.0:
            x[5] = 0.0
    elif x[4] < -umax:
        x[4] = -umax
        if x[5] < 0.0:
            x[5] = 0.0


@jit
def stick_check(t: float, x: np.ndarray, P: np.ndarray) -> None:
    """Karnopp stick band: below ``stick_velocity`` with the other forces under static friction
    the piston is at rest (v = 0)."""
    if abs(x[1]) < P[_VSTICK]:
        f_ext = pressure_force(x[2], x[3], P) - load_force(t, P)
        if abs(f_ext) <= P[_FS]:
            x[1] = 0.0


@jit
def rk4_step(t: float, x: np.ndarray, u: float, h: float, P: np.ndarray, work: np.ndarray) -> None:
    """One classical RK4 step of length ``h`` in place; ``work[0]`` must hold dx/dt at (t, x)
    (rows 1-4 are scratch)."""
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xs = work[4]
    for j in range(N_STATES):
        xs[j] = x[j] + 0.5 * h * k1[j]
    dynamics(t + 0.5 * h, xs, u, P, k2)
    for j in range(N_STATES):
        xs[j] = x[j] + 0.5 * h * k2[j]
    dynamics(t + 0.5 * h, xs, u, P, k3)
    for j in range(N_STATES):
        xs[j] = x[j] + h * k3[j]
    dynamics(t + h, xs, u, P, k4)
    for j in range(N_STATES):
        x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@jit
def rk4_sample(t: float, x: np.ndarray, u: float, dt: float, substeps: int, P: np.ndarray,
               work: np.ndarray) -> None:
    """Advance ``x`` in place from ``t`` to ``t + dt`` with ``u`` held (zero-order hold), using
    ``substeps`` classical RK4 steps.

    Velocity reversals are events: when ``v`` would change sign within a step (explicit-Euler
    prediction, or found after the step), the step is split at the estimated reversal instant,
    ``v`` is set to 0 there and the rest of the step starts from rest -- so the friction's jump
    (stick, or slip the other way) happens at the right time whatever the step size. After each
    step the stick band and the constraints (end stops, pressure bounds, spool travel) apply.

    ``work`` is a (6, 6) scratch array.
    """
    h = dt / substeps
    x0 = work[5]
    k1 = work[0]
    for i in range(substeps):
        ti = t + i * h
        for j in range(N_STATES):
            x0[j] = x[j]
        v0 = x0[1]
        dynamics(ti, x0, u, P, k1)
        a0 = k1[1]
        if v0 != 0.0 and v0 * (v0 + h * a0) < 0.0:
            theta = -v0 / (a0 * h)  # Euler estimate of the reversal instant, in (0, 1)
        else:
            rk4_step(ti, x, u, h, P, work)
            if v0 * x[1] >= 0.0:
                stick_check(ti + h, x, P)
                project(x, P)
                continue
            theta = v0 / (v0 - x[1])  # reversal found after the step: interpolate
            for j in range(N_STATES):
                x[j] = x0[j]
            dynamics(ti, x, u, P, k1)
        rk4_step(ti, x, u, theta * h, P, work)
        x[1] = 0.0
        t_c = ti + theta * h
        dynamics(t_c, x, u, P, k1)
        rk4_step(t_c, x, u, (1.0 - theta) * h, P, work)
        stick_check(ti + h, x, P)
        project(x, P)


@jit
def equilibrium_pressures(P: np.ndarray, y: float) -> tuple:
    """Chamber pressures (Pa) of a piston held at rest at ``y`` at t = 0.

    Chamber 2 sits at the valve's centre equilibrium (``gas``: where its leakage flows to supply and
    exhaust balance, by bisection; ``paper``: mid-way between supply and exhaust); chamber 1 balances
    the forces, ``p1 A1 = p2 A2 (+ p_atm (A1 - A2)) + F_L(0)``, clamped to [exhaust, supply].
    """
    ps = P[_PS]
    pr = P[_PR]
    if P[_MODEL] != 0.0:
        p2 = 0.5 * (ps + pr)
    else:
        lo = pr
        hi = ps
        c = P[_C] * P[_LEAK]
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            q = iso6358_flow(ps, mid, c, P) - iso6358_flow(mid, pr, c, P)
            if q > 0.0:
                lo = mid
            else:
                hi = mid
        p2 = 0.5 * (lo + hi)
    a1 = P[_A1]
    a2 = P[_A2]
    f = p2 * a2 + load_force(0.0, P)
    if P[_MODEL] == 0.0:
        f += P[_PATM] * (a1 - a2)
    p1 = min(max(f / a1, pr), ps)
    return p1, p2


@jit
def quantize(y: float, resolution: float) -> float:
    """Encoder reading of position ``y``: nearest multiple of ``resolution`` (m)."""
    return math.floor(y / resolution + 0.5) * resolution


__all__ = [
    "N_STATES", "STICK_TIME_CONSTANT", "P_ATM", "dynamics", "rk4_sample", "project",
    "iso6358_flow", "paper_volume_flows", "gas_mass_flows", "friction_and_accel", "load_force",
    "pressure_force", "chamber_volumes", "valve_opening", "equilibrium_pressures", "quantize",
    "sqrt_reg",
]
