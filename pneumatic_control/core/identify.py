"""Identification of the design-model parameters from one recorded run (commissioning).

What a servo-pneumatic drive does at commissioning: run an excitation (case ``ident``: moves
and a chirp under a conservative PID), record position, both chamber pressures and the applied
valve voltage, and fit the parameters the design model of Eq. (10) needs. Two regressions, both
on the measured pressures, neither differentiating the quantised encoder signal directly:

**Force balance** (Eq. 1, ``gas`` model: ambient pressure on the rod section)::

    F_p = p1 A1 - p2 A2 - p_atm (A1 - A2) = m y'' + b_p y' + F_c sign(y') + F_L

Both sides are convolved with a smooth kernel ``h`` of half-width ``T``
(``h ~ (1 - (tau/T)^2)^4``, unit area). By parts, ``h * y'' = h'' * y`` and ``h * y' = h' * y``, so
the filtered acceleration and velocity come from the *position samples* weighted by the
kernel's derivatives: no numerical derivative of the 0.127 mm encoder steps. The unknowns
``(m, b_p, F_c, F_L)`` enter linearly (least squares over kernel centres spaced ``T`` apart).
Windows with a velocity reversal or stick (``|v| < min_speed`` anywhere in the window) or near
an end stop are left out: there the friction is not ``F_c sign(v)`` (Stribeck, stick band).

**Chamber flow** (polytropic chambers, index ``n = kappa``; ISO 6358 valve edges)::

    V_i dp_i / n + p_i dV_i = R T qm_i(p_i, x_v; C, p_s) dt,    V_i = V_di + A_i (L/2 +- y)

integrated over windows of ``window`` seconds (trapezoidal sums of the samples). The spool
position ``x_v`` is the applied voltage through the valve's second-order dynamics (the design
model's ``valve_natural_frequency`` and ``valve_damping``: a datasheet value, not fitted), and
``qm`` is the plant's own flow law (``pneumatic_sim.dynamics.gas_mass_flows``), linear in the
sonic conductance ``C``. For a given supply pressure ``p_s`` the unknowns ``(V_d1, V_d2, C)``
are linear; ``p_s`` is found by a bounded 1-D search on the residual (separable least squares),
or fixed when it is measured or known.

Uncertainty: standard errors from the residuals, with a lag-1 Newey-West correction for the
overlapping force windows, and the condition number of the column-scaled regressor matrix.
A parameter whose relative standard error exceeds ``max_rel_std`` is reported as not
identifiable and keeps its base value (dead volumes are the usual case: a few percent of the
chamber volume).

Pure: numpy, scipy and the plant's compiled flow law; no rclpy. Units SI throughout.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from pneumatic_sim._jit import jit
from pneumatic_sim.dynamics import gas_mass_flows
from pneumatic_sim.params import PlantParams

from pneumatic_msgs_py.samples import Measurement

#: Identified parameters: name -> unit (PlantParams field names).
IDENTIFIED_UNITS = {
    "mass": "kg", "viscous_friction": "N s/m", "coulomb_friction": "N", "load_force": "N",
    "sonic_conductance": "m^3/(s Pa)", "supply_pressure": "Pa", "dead_volume_1": "m^3",
    "dead_volume_2": "m^3",
}
#: Fewest samples a segment needs (a few kernel widths).
MIN_SAMPLES = 200
#: Quality checks of a whole fit (:func:`quality_reasons`): a run failing any is refused (nothing
#: adopted, :attr:`IdentResult.refused` says why). On the ``ident`` runs of the test envelope
#: (mass x0.5-4, supply 3-5 MPa, conductance x0.7-1.3) the force fit uses >= 50 windows and
#: both fits explain the data within 3 %; the paper's valve law (a flow law the fit does not
#: have) leaves 47 % of the flow unexplained.
MIN_FORCE_WINDOWS = 30  #: fewest force-balance windows (moving, off the end stops)
MIN_FLOW_WINDOWS = 100  #: fewest chamber-flow windows
MAX_FIT_NRMSE_PERCENT = 10.0  #: largest residual RMS of either fit, % of its signal RMS
#: Plausible supply pressures (absolute, Pa): the fitted or given supply must lie within.
SUPPLY_PLAUSIBLE = (0.2e6, 10.0e6)
#: Position within this of an end stop (m) anywhere in the run is end-stop contact: the impact
#: is in the data, and the excitation was too strong or the valve much stronger than the model.
END_STOP_CONTACT = 1.0e-3
#: Forces can be 0: a force estimate is adopted when its standard error is within
#: ``max_rel_std`` of its value or within this (N), whichever is larger.
FORCE_STD_FLOOR = 5.0


@dataclass(frozen=True)
class IdentData:
    """One contiguous stretch of a recorded run, uniformly sampled (SI).

    ``voltage[k]`` is the valve voltage held over ``[t_k, t_k+1)`` (the measurement of sample
    ``k + 1`` reports it as ``applied_voltage``); its last entry is not used.
    """

    dt: float  #: sample time, s
    position: np.ndarray  #: encoder position, m
    pressure_1: np.ndarray  #: cap-side absolute pressure, Pa
    pressure_2: np.ndarray  #: rod-side absolute pressure, Pa
    voltage: np.ndarray  #: held valve voltage, V

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"dt must be finite and > 0 s, got {self.dt}")
        arrays = [np.asarray(a, dtype=np.float64) for a in
                  (self.position, self.pressure_1, self.pressure_2, self.voltage)]
        n = {len(a) for a in arrays}
        if len(n) != 1:
            raise ValueError(f"position, pressures and voltage differ in length: {sorted(n)}")
        for name, a in zip(("position", "pressure_1", "pressure_2", "voltage"), arrays):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} has {int(np.sum(~np.isfinite(a)))} non-finite samples")
            object.__setattr__(self, name, a)

    def __len__(self) -> int:
        return len(self.position)

    @classmethod
    def from_measurements(cls, measurements: Sequence[Measurement], dt: float) -> "IdentData":
        """The stretch of consecutive samples ``measurements`` (one every ``dt`` s, no gap), with
        the voltage aligned: ``Measurement.applied_voltage`` of sample ``k + 1`` is the voltage held
        over ``[t_k, t_k+1)`` that ended at it, so it becomes ``voltage[k]`` (the last entry,
        held after the stretch, is unknown and set to 0 V; it is not used). Taking sample ``k``'s
        own ``applied_voltage`` instead would pair every interval with the previous one's
        voltage (one sample, 5 ms, of lag: a third of the spool's step response).

        Raises:
            ValueError: fewer than 2 samples, ``dt`` not finite and > 0, or a non-finite
                position, pressure or voltage (the supply may be NaN).
        """
        rows = [tuple(m)[:4] for m in measurements]
        if len(rows) < 2:
            raise ValueError(f"need at least 2 measurements, got {len(rows)}")
        a = np.array(rows, dtype=np.float64)
        held = np.append(a[1:, 3], 0.0)
        return cls(float(dt), a[:, 0], a[:, 1], a[:, 2], held)


@dataclass(frozen=True)
class IdentOptions:
    """Settings of :func:`identify` (SI units)."""

    kernel_half_width: float = 0.06  #: T of the force-balance kernel, s
    min_speed: float = 0.05  #: windows with |v| below this anywhere are left out, m/s
    stroke_margin: float = 0.02  #: windows closer than this to an end stop are left out, m
    window: float = 0.1  #: length of the chamber-flow integration windows, s
    substeps: int = 8  #: sub-steps per sample of the spool model and the flow integral
    supply_pressure: float | None = None  #: measured/known supply (absolute), Pa; None: fit it
    supply_range: tuple[float, float] = (0.95, 3.0)  #: search p_s in this x max measured pressure
    max_rel_std: float = 0.05  #: above this relative standard error a value is not adopted

    def __post_init__(self) -> None:
        for name in ("kernel_half_width", "min_speed", "window", "max_rel_std"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not (math.isfinite(self.stroke_margin) and self.stroke_margin >= 0.0):
            raise ValueError(f"stroke_margin must be finite and >= 0 m, got {self.stroke_margin}")
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")
        if self.supply_pressure is not None and not (math.isfinite(self.supply_pressure)
                                                     and self.supply_pressure > 0.0):
            raise ValueError(f"supply_pressure must be finite and > 0 Pa, got {self.supply_pressure}")
        lo, hi = self.supply_range
        if not (0.5 <= lo < hi and math.isfinite(hi)):
            raise ValueError(f"supply_range must be 0.5 <= low < high, got {self.supply_range}")


@dataclass
class ParamEstimate:
    """One parameter: the fitted value, its standard error and whether it was adopted."""

    name: str
    value: float  #: fitted value (unit :attr:`unit`)
    std: float  #: standard error (same unit); NaN if not computed
    unit: str
    adopted: bool  #: True: written into the model; False: base value kept
    base: float  #: the base model's value
    note: str = ""

    @property
    def rel_std(self) -> float:
        return abs(self.std / self.value) if self.value else math.inf


@dataclass
class FitReport:
    """Residuals of one regression (unit :attr:`unit`)."""

    name: str
    unit: str
    rows: int  #: windows used
    rows_total: int  #: windows available
    residual_rms: float
    signal_rms: float  #: RMS of the left-hand side (what the model explains)
    condition: float  #: condition number of the column-scaled regressor matrix
    measured: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    predicted: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    t: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))  #: window centres, s
    #: row labels (``force``; ``chamber 1`` / ``chamber 2``), one per row
    groups: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, dtype=object))

    @property
    def nrmse_percent(self) -> float:
        """Residual RMS over signal RMS, %."""
        return 100.0 * self.residual_rms / self.signal_rms if self.signal_rms > 0 else math.nan


@dataclass
class IdentResult:
    """What :func:`identify` found."""

    params: PlantParams  #: the base with every adopted estimate replaced
    estimates: dict[str, ParamEstimate]
    fits: dict[str, FitReport]  #: ``force`` (N), ``flow`` (J)
    samples: int
    duration: float  #: s of data used
    #: why the fit is refused (empty: accepted); a refused result adopts nothing (``params`` is
    #: the base)
    refused: tuple[str, ...] = ()

    @property
    def accepted(self) -> bool:
        return not self.refused


# --- kernels ------------------------------------------------------------------------------

def kernel(half_width_samples: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(h, h', h'')`` sampled at ``-T..T`` (``T = half_width_samples dt``), ``sum(h) dt = 1``.

    ``h = c (1 - u^2)^4`` with ``u = tau / T``: it and its first two derivatives vanish at the ends.
    The sampled derivatives are then corrected (by multiples of ``h`` and ``tau^2 h``, and a scale)
    so that the discrete sums are exact for quadratics: ``sum h' = 0``, ``sum h' tau = -1``,
    ``sum h'' = sum h'' tau = 0``, ``sum h'' tau^2 = 2`` (times ``dt``). Without it ``sum h''``
    is off by ~1e-3 of its scale, a bias proportional to the position in the filtered acceleration.
    """
    n = int(half_width_samples)
    if n < 2:
        raise ValueError(f"kernel half-width must be >= 2 samples, got {n}")
    big_t = n * dt
    u = np.arange(-n, n + 1) / n
    w = 1.0 - u * u
    h = w ** 4
    h1 = -8.0 * u * w ** 3 / big_t
    h2 = -8.0 * w * w * (1.0 - 7.0 * u * u) / big_t ** 2
    c = 1.0 / (h.sum() * dt)
    h, h1, h2 = c * h, c * h1, c * h2
    tau = u * big_t
    h1 = h1 * (-1.0 / ((h1 * tau).sum() * dt))
    # h2 + a h + b tau^2 h: zeroth moment 0, second moment 2 (the first is 0 by symmetry)
    m = np.array([[h.sum(), (tau ** 2 * h).sum()], [(tau ** 2 * h).sum(), (tau ** 4 * h).sum()]]) * dt
    rhs = np.array([-h2.sum() * dt, 2.0 - (tau ** 2 * h2).sum() * dt])
    a, b = np.linalg.solve(m, rhs)
    return h, h1, h2 + a * h + b * tau ** 2 * h


def _filtered(x: np.ndarray, k: np.ndarray, dt: float, centres: np.ndarray) -> np.ndarray:
    """``sum_j k_j x[c - j] dt`` at each centre ``c`` (the kernel is indexed ``-n..n``)."""
    n = (len(k) - 1) // 2
    idx = centres[:, None] + np.arange(n, -n - 1, -1)[None, :]
    return (x[idx] * k[None, :]).sum(axis=1) * dt


# --- force balance ------------------------------------------------------------------------

def pressure_force(base: PlantParams, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """Net pneumatic force on the piston from measured pressures, N (as the ``gas`` plant)."""
    f = p1 * base.area_1 - p2 * base.area_2
    if base.model == "gas":
        f = f - base.ambient_pressure * (base.area_1 - base.area_2)
    return f


def force_rows(d: IdentData, base: PlantParams, opt: IdentOptions
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Regressors ``(h''*y, h'*y, h*sign(v), 1)``, target ``h*F_p``, centre times of the usable
    windows of one segment, and how many windows there were."""
    n = max(2, int(round(opt.kernel_half_width / d.dt)))
    h0, h1, h2 = kernel(n, d.dt)
    centres = np.arange(n, len(d) - n, n)
    if not len(centres):
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0), 0
    y = d.position
    # velocity for the friction sign and the selection: a narrow kernel (4 samples), all samples
    _, g1, _ = kernel(4, d.dt)
    inner = np.arange(4, len(d) - 4)
    v = np.zeros(len(d))
    v[inner] = _filtered(y, g1, d.dt, inner)
    ok_v = np.zeros(len(d), dtype=bool)
    ok_v[inner] = np.abs(v[inner]) >= opt.min_speed
    limit = base.half_stroke - opt.stroke_margin
    ok_v &= np.abs(y) <= limit
    span = centres[:, None] + np.arange(-n, n + 1)[None, :]
    keep = ok_v[span].all(axis=1)
    c = centres[keep]
    a = np.column_stack([_filtered(y, h2, d.dt, c), _filtered(y, h1, d.dt, c),
                         _filtered(np.sign(v), h0, d.dt, c), np.ones(len(c))])
    target = _filtered(pressure_force(base, d.pressure_1, d.pressure_2), h0, d.dt, c)
    return a, target, c * d.dt, len(centres)


# --- chamber flow -------------------------------------------------------------------------

def spool_positions(u: np.ndarray, dt: float, base: PlantParams, substeps: int) -> np.ndarray:
    """Spool position (V) at the ``substeps`` sub-step midpoints of every interval, shape
    ``(len(u), substeps)``: the second-order valve of the design model driven by the held
    (saturated) voltage, spool travel limited to +-u_max (as the plant)."""
    from scipy.linalg import expm

    wn = 2.0 * math.pi * base.valve_natural_frequency
    z = base.valve_damping
    h = dt / substeps
    m = np.zeros((3, 3))
    m[0, 1] = 1.0
    m[1, 0] = -wn * wn
    m[1, 1] = -2.0 * z * wn
    m[1, 2] = wn * wn
    e = expm(m * h)
    phi, gam = e[:2, :2], e[:2, 2]
    us = np.clip(u, -base.u_max, base.u_max)
    return _spool_loop(us, phi, gam, substeps, base.u_max)


@jit
def _spool_loop(us: np.ndarray, phi: np.ndarray, gam: np.ndarray, substeps: int,
                umax: float) -> np.ndarray:
    out = np.empty((len(us), substeps))
    x0 = 0.0
    x1 = 0.0
    for k in range(len(us)):
        for s in range(substeps):
            a = phi[0, 0] * x0 + phi[0, 1] * x1 + gam[0] * us[k]
            b = phi[1, 0] * x0 + phi[1, 1] * x1 + gam[1] * us[k]
            if a > umax:
                a = umax
                b = min(b, 0.0)
            elif a < -umax:
                a = -umax
                b = max(b, 0.0)
            out[k, s] = 0.5 * (x0 + a)
            x0 = a
            x1 = b
    return out


@jit
def _unit_flow_integrals(P: np.ndarray, p1: np.ndarray, p2: np.ndarray, xv: np.ndarray,
                         dt: float) -> tuple:
    """Per interval ``k``: integral over ``[t_k, t_k+1]`` of the net mass inflow into each chamber
    with the plant's flow law in ``P`` (kg, per unit of ``P``'s sonic conductance), pressures
    linear in between the samples."""
    n, m = xv.shape
    q1 = np.zeros(n - 1)
    q2 = np.zeros(n - 1)
    h = dt / m
    for k in range(n - 1):
        for s in range(m):
            f = (s + 0.5) / m
            a = p1[k] + f * (p1[k + 1] - p1[k])
            b = p2[k] + f * (p2[k + 1] - p2[k])
            f1, f2 = gas_mass_flows(a, b, xv[k, s], P)
            q1[k] += f1 * h
            q2[k] += f2 * h
    return q1, q2


@dataclass
class FlowSegment:
    """Window sums of one segment for the chamber-flow regression."""

    dp1: np.ndarray  #: sum of dp1 over each window, Pa
    dp2: np.ndarray
    known1: np.ndarray  #: (1/n) sum A1 (L/2 + y) dp1 + sum p1 A1 dy over each window, J
    known2: np.ndarray
    windows: np.ndarray  #: (start, stop) interval indices of each window
    t: np.ndarray  #: window centre times, s
    data: IdentData
    xv: np.ndarray  #: spool sub-step positions, V


def flow_segment(d: IdentData, base: PlantParams, opt: IdentOptions) -> FlowSegment:
    """The parts of the chamber-flow equations that do not depend on the unknowns."""
    w = max(1, int(round(opt.window / d.dt)))
    n_int = len(d) - 1
    starts = np.arange(0, n_int - w + 1, w)
    win = np.column_stack([starts, starts + w])
    y, p1, p2 = d.position, d.pressure_1, d.pressure_2
    dy = np.diff(y)
    ym = 0.5 * (y[1:] + y[:-1])
    kap = base.kappa
    a1, a2, hs = base.area_1, base.area_2, base.half_stroke
    dp1, dp2 = np.diff(p1), np.diff(p2)
    k1 = a1 * (hs + ym) * dp1 / kap + 0.5 * (p1[1:] + p1[:-1]) * a1 * dy
    k2 = a2 * (hs - ym) * dp2 / kap - 0.5 * (p2[1:] + p2[:-1]) * a2 * dy
    xv = spool_positions(d.voltage, d.dt, base, opt.substeps)

    def wsum(x: np.ndarray) -> np.ndarray:
        c = np.concatenate([[0.0], np.cumsum(x)])
        return c[win[:, 1]] - c[win[:, 0]]

    return FlowSegment(wsum(dp1), wsum(dp2), wsum(k1), wsum(k2), win,
                       (starts + 0.5 * w) * d.dt, d, xv)


def flow_integrals(seg: FlowSegment, base: PlantParams, supply: float) -> tuple[np.ndarray, np.ndarray]:
    """``R T`` times the window integrals of the mass inflows per unit sonic conductance, J/C."""
    P = base.replace(sonic_conductance=1.0, supply_pressure=supply).to_array()
    q1, q2 = _unit_flow_integrals(P, seg.data.pressure_1, seg.data.pressure_2, seg.xv, seg.data.dt)
    rt = base.gas_constant * base.temperature
    c1 = np.concatenate([[0.0], np.cumsum(q1)])
    c2 = np.concatenate([[0.0], np.cumsum(q2)])
    w = seg.windows
    return rt * (c1[w[:, 1]] - c1[w[:, 0]]), rt * (c2[w[:, 1]] - c2[w[:, 0]])


def flow_system(segs: Sequence[FlowSegment], base: PlantParams, supply: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Stacked linear system in ``(V_d1, V_d2, C)`` for one supply pressure: rows of chamber 1,
    then chamber 2, of every segment. ``V_d dp / n - C RT qm = -known``."""
    rows, rhs = [], []
    kap = base.kappa
    for s in segs:
        g1, g2 = flow_integrals(s, base, supply)
        z = np.zeros(len(g1))
        rows.append(np.column_stack([s.dp1 / kap, z, -g1]))
        rhs.append(-s.known1)
        rows.append(np.column_stack([z, s.dp2 / kap, -g2]))
        rhs.append(-s.known2)
    return np.vstack(rows), np.concatenate(rhs)


# --- least squares ------------------------------------------------------------------------

@dataclass
class LinearFit:
    """Least-squares solution with a residual-based (sandwich) covariance."""

    x: np.ndarray
    cov: np.ndarray
    residual: np.ndarray
    condition: float


def sandwich_cov(j: np.ndarray, r: np.ndarray, adjacent: np.ndarray | None = None) -> np.ndarray:
    """Covariance of least-squares estimates with Jacobian ``j`` and residuals ``r``:
    heteroscedasticity-robust, plus a lag-1 Newey-West term (weight 1/2) for the rows that
    ``adjacent`` marks as overlapping the row before them."""
    scale = np.sqrt((j * j).sum(axis=0))
    scale[scale == 0.0] = 1.0
    j = j / scale
    jtj_inv = np.linalg.pinv(j.T @ j)
    jr = j * r[:, None]
    meat = jr.T @ jr
    if adjacent is not None and adjacent.any():
        i = np.nonzero(adjacent)[0]
        cross = jr[i].T @ jr[i - 1]
        meat = meat + 0.5 * (cross + cross.T)
    dof = max(1, len(r) - j.shape[1])
    return jtj_inv @ meat @ jtj_inv * (len(r) / dof) / np.outer(scale, scale)


def scaled_lstsq(a: np.ndarray, b: np.ndarray, adjacent: np.ndarray | None = None) -> LinearFit:
    """``min |a x - b|`` with column scaling (for the condition number), sandwich covariance.

    Raises:
        ValueError: fewer rows than unknowns, or a regressor that is zero throughout.
    """
    if a.shape[0] <= a.shape[1]:
        raise ValueError(f"{a.shape[0]} usable windows for {a.shape[1]} unknowns")
    scale = np.sqrt((a * a).sum(axis=0))
    if not np.all(scale > 0.0):
        raise ValueError("a regressor is zero in every usable window (no excitation)")
    s, *_ = np.linalg.lstsq(a / scale, b, rcond=None)
    x = s / scale
    r = b - a @ x
    return LinearFit(x, sandwich_cov(a, r, adjacent), r, float(np.linalg.cond(a / scale)))


# --- the two regressions ------------------------------------------------------------------

FORCE_NAMES = ("mass", "viscous_friction", "coulomb_friction", "load_force")
FLOW_NAMES = ("dead_volume_1", "dead_volume_2", "sonic_conductance", "supply_pressure")


def fit_force(data: Sequence[IdentData], base: PlantParams, opt: IdentOptions
              ) -> tuple[LinearFit, FitReport]:
    """Force balance over every segment: ``(m, b_p, F_c, F_L)`` and its report (N)."""
    rows, rhs, ts, adj, total = [], [], [], [], 0
    offset = 0.0
    for d in data:
        a, b, t, n = force_rows(d, base, opt)
        step = max(2, int(round(opt.kernel_half_width / d.dt))) * d.dt
        near = np.zeros(len(t), dtype=bool)
        near[1:] = np.abs(np.diff(t) - step) < 0.5 * d.dt
        rows.append(a), rhs.append(b), ts.append(t + offset), adj.append(near)
        total += n
        offset += len(d) * d.dt
    a, b = np.vstack(rows), np.concatenate(rhs)
    if len(b) <= a.shape[1]:
        raise ValueError(f"force balance: {len(b)} of {total} windows move at >= {opt.min_speed:g} m/s "
                         f"throughout, away from the end stops; {a.shape[1]} unknowns need more "
                         f"(record an excitation such as case ident)")
    fit = scaled_lstsq(a, b, np.concatenate(adj))
    rep = FitReport("force balance", "N", len(b), total, float(np.sqrt(np.mean(fit.residual ** 2))),
                    float(np.sqrt(np.mean((b - b.mean()) ** 2))), fit.condition, b, a @ fit.x,
                    np.concatenate(ts), np.full(len(b), "force", dtype=object))
    return fit, rep


def _flow_rss(segs: Sequence[FlowSegment], base: PlantParams, supply: float) -> float:
    a, b = flow_system(segs, base, supply)
    x, *_ = np.linalg.lstsq(a, b, rcond=None)
    r = b - a @ x
    return float(r @ r)


def search_supply(segs: Sequence[FlowSegment], base: PlantParams, lo: float, hi: float,
                  *, points: int = 40) -> float:
    """Supply pressure (Pa) minimising the flow residual in ``[lo, hi]``: a grid, then a bounded
    refinement around its best point."""
    from scipy.optimize import minimize_scalar

    grid = np.linspace(lo, hi, points)
    rss = [_flow_rss(segs, base, p) for p in grid]
    i = int(np.argmin(rss))
    a, b = grid[max(0, i - 1)], grid[min(points - 1, i + 1)]
    res = minimize_scalar(lambda p: _flow_rss(segs, base, p), bounds=(a, b), method="bounded",
                          options={"xatol": 1e-6 * hi})
    return float(res.x)


def fit_flow(data: Sequence[IdentData], base: PlantParams, opt: IdentOptions,
             progress: Callable[[str], None] | None = None) -> tuple[LinearFit, FitReport, bool]:
    """Chamber flow over every segment: ``(V_d1, V_d2, C, p_s)``, its report (J), and whether
    ``p_s`` was fitted (else fixed to ``opt.supply_pressure``)."""
    segs = [flow_segment(d, base, opt) for d in data]
    fitted = opt.supply_pressure is None
    if fitted:
        pmax = max(max(d.pressure_1.max(), d.pressure_2.max()) for d in data)
        lo, hi = (f * pmax for f in opt.supply_range)
        if progress:
            progress(f"searching the supply pressure in {lo / 1e6:.3f} .. {hi / 1e6:.3f} MPa abs")
        supply = search_supply(segs, base, lo, hi)
    else:
        supply = float(opt.supply_pressure)
    a, b = flow_system(segs, base, supply)
    lin = scaled_lstsq(a, b)
    x = np.append(lin.x, supply)
    j = a
    if fitted:  # Jacobian column of p_s by a central difference, for the covariance
        dp = 1e-4 * supply
        ap, _ = flow_system(segs, base, supply + dp)
        am, _ = flow_system(segs, base, supply - dp)
        j = np.column_stack([a, (ap - am) @ lin.x / (2.0 * dp)])
    cov = sandwich_cov(j, lin.residual)
    if not fitted:
        cov = np.pad(cov, ((0, 1), (0, 1)))
    scale = np.sqrt((j * j).sum(axis=0))
    fit = LinearFit(x, cov, lin.residual, float(np.linalg.cond(j / scale)))
    t, groups, offset = [], [], 0.0
    for s in segs:
        t += [s.t + offset, s.t + offset]
        groups += [np.full(len(s.t), "chamber 1", dtype=object), np.full(len(s.t), "chamber 2", dtype=object)]
        offset += len(s.data) * s.data.dt
    # measured: the chambers' V dp / n + p dV (J, with the fitted dead volumes); predicted: the
    # valve's R T integral of qm dt (J)
    measured = -b + a[:, :2] @ lin.x[:2]
    predicted = -a[:, 2] * lin.x[2]
    rep = FitReport("chamber flow", "J", len(b), len(b), float(np.sqrt(np.mean(lin.residual ** 2))),
                    float(np.sqrt(np.mean(measured ** 2))), fit.condition, measured, predicted,
                    np.concatenate(t), np.concatenate(groups))
    return fit, rep, fitted


# --- the whole identification -------------------------------------------------------------

#: Forces (can be 0): their uncertainty check has an absolute floor (:data:`FORCE_STD_FLOOR`).
_FORCES = ("load_force", "coulomb_friction")


def _estimates(names: Sequence[str], fit: LinearFit, base: PlantParams, opt: IdentOptions,
               fixed: Sequence[str] = ()) -> dict[str, ParamEstimate]:
    out = {}
    for i, name in enumerate(names):
        value, std = float(fit.x[i]), float(math.sqrt(max(fit.cov[i, i], 0.0)))
        est = ParamEstimate(name, value, std, IDENTIFIED_UNITS[name], True, float(getattr(base, name)))
        if name in fixed:
            est.std, est.note = 0.0, "given (not fitted)"
        elif name not in _FORCES and value <= 0.0:
            est.adopted, est.note = False, "not physical (<= 0): base value kept"
        elif name in _FORCES and est.std > max(opt.max_rel_std * abs(value), FORCE_STD_FLOOR):
            est.adopted = False
            est.note = (f"not identifiable from this run (std {est.std:.3g} N > the larger of "
                        f"{100 * opt.max_rel_std:g} % and {FORCE_STD_FLOOR:g} N): base value kept")
        elif name not in _FORCES and est.rel_std > opt.max_rel_std:
            est.adopted = False
            est.note = (f"not identifiable from this run (relative std {100 * est.rel_std:.0f} % > "
                        f"{100 * opt.max_rel_std:g} %): base value kept")
        elif name == "coulomb_friction" and value < 0.0:
            est.adopted, est.note = False, "not physical (< 0): base value kept"
        out[name] = est
    return out


def quality_reasons(segs: Sequence[IdentData], base: PlantParams, force: FitReport, flow: FitReport,
                    est: dict[str, ParamEstimate]) -> list[str]:
    """Why a whole fit must not be adopted (empty: it may): too few usable windows, a fit that
    leaves more than :data:`MAX_FIT_NRMSE_PERCENT` of its signal unexplained, end-stop contact
    in the excitation, a supply outside :data:`SUPPLY_PLAUSIBLE`."""
    out = []
    if force.rows < MIN_FORCE_WINDOWS:
        out.append(f"force balance: {force.rows} usable windows (< {MIN_FORCE_WINDOWS})")
    if flow.rows < MIN_FLOW_WINDOWS:
        out.append(f"chamber flow: {flow.rows} usable windows (< {MIN_FLOW_WINDOWS})")
    for rep in (force, flow):
        nrmse = rep.nrmse_percent
        if not (math.isfinite(nrmse) and nrmse <= MAX_FIT_NRMSE_PERCENT):
            out.append(f"{rep.name}: the fit leaves {nrmse:.1f} % of the signal unexplained "
                       f"(> {MAX_FIT_NRMSE_PERCENT:g} %): the model's form does not describe this plant")
    reach = max(float(np.max(np.abs(d.position))) for d in segs)
    if reach >= base.half_stroke - END_STOP_CONTACT:
        out.append(f"end-stop contact: the position reaches {1e3 * reach:.1f} mm of the +-"
                   f"{1e3 * base.half_stroke:g} mm stroke (the excitation hit a stop)")
    ps = est["supply_pressure"].value
    if not (math.isfinite(ps) and SUPPLY_PLAUSIBLE[0] <= ps <= SUPPLY_PLAUSIBLE[1]):
        out.append(f"supply pressure {ps:.4g} Pa outside the plausible {SUPPLY_PLAUSIBLE[0]:g} .. "
                   f"{SUPPLY_PLAUSIBLE[1]:g} Pa")
    return out


def identify(data: IdentData | Sequence[IdentData], base: PlantParams, *,
             options: IdentOptions | None = None,
             progress: Callable[[str], None] | None = None) -> IdentResult:
    """Fit the design-model parameters to one recorded run.

    Args:
        data: the run, one or more contiguous segments (gaps in the recording split it).
        base: the model the fit starts from: geometry (areas, stroke), gas constants, valve
            dynamics and flow-law shape are taken as known; every parameter of
            :data:`IDENTIFIED_UNITS` is fitted.
        options: see :class:`IdentOptions`.
        progress: called with one line per stage.

    Returns:
        The estimates, the fit reports and ``params``: ``base`` with every adopted estimate
        (static friction scaled with the Coulomb level by the base's ratio). A fit that fails
        :func:`quality_reasons` is refused: ``refused`` says why and nothing is adopted.

    Raises:
        ValueError: no usable data (too short, no motion, non-finite samples), or a plant model
            other than ``gas``.
    """
    opt = options or IdentOptions()
    segs = [data] if isinstance(data, IdentData) else list(data)
    segs = [d for d in segs if len(d) >= MIN_SAMPLES]
    if not segs:
        raise ValueError(f"no stretch of at least {MIN_SAMPLES} contiguous samples to identify from")
    if base.model != "gas":
        raise ValueError(f"identification fits the gas (ISO 6358) flow law; the base model is {base.model!r}")
    if len({d.dt for d in segs}) != 1:
        raise ValueError("segments differ in sample time")
    if progress:
        progress(f"force balance over {sum(len(d) for d in segs)} samples")
    ffit, frep = fit_force(segs, base, opt)
    if progress:
        progress(f"force balance: {frep.rows} of {frep.rows_total} windows used; chamber flow")
    wfit, wrep, fitted = fit_flow(segs, base, opt, progress)
    est = _estimates(FORCE_NAMES, ffit, base, opt)
    est.update(_estimates(FLOW_NAMES, wfit, base, opt, () if fitted else ("supply_pressure",)))
    refused = quality_reasons(segs, base, frep, wrep, est)
    if refused:
        if progress:
            progress("refused: " + "; ".join(refused))
        for e in est.values():
            if e.adopted:
                e.adopted = False
                e.note = "fit refused: base value kept" + (f" ({e.note})" if e.note else "")
        return IdentResult(base, est, {"force": frep, "flow": wrep}, sum(len(d) for d in segs),
                           sum(len(d) * d.dt for d in segs), tuple(refused))
    changes = {k: e.value for k, e in est.items() if e.adopted}
    if "coulomb_friction" in changes and base.coulomb_friction > 0.0:
        changes["static_friction"] = changes["coulomb_friction"] * base.static_friction / base.coulomb_friction
    return IdentResult(base.replace(**changes), est, {"force": frep, "flow": wrep},
                       sum(len(d) for d in segs), sum(len(d) * d.dt for d in segs))
