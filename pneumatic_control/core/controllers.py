"""Backstepping sliding-mode controller (Eq. 25) and the PID baseline.

BSMC (Sec. 3.3). Errors and virtual controls (Eqs. 15-23), with ``z`` the ESO estimate::

    e1 = y - z1d                      z2d = -k1 e1 + dz1d            e2 = z2 - z2d
    z3d = -k2 e2 + dz2d - e1          e3 = z3 - z3d                  s  = c1 e1 + c2 e2 + e3
    dz2d = -k1 (z2 - dz1d) + ddz1d    ddz2d = -k1 (z3 - ddz1d) + dddz1d
    de1 = z2 - dz1d                   de2 = z3 - dz2d
    dz3d = -k2 de2 + ddz2d - de1

Control law (Eq. 25), which is ``ds/dt = -k3 s``::

    u = -(c1 de1 + c2 de2 + R1 z2 + R2 z3 + z4 - dz3d + k3 s) / R3

``R3`` depends on the sign of ``u`` (Eqs. 8-9). Both branches are positive, so
``sign(u) = -sign(numerator)``: the branch is chosen from the numerator's sign, which is always
consistent. ``u`` is then saturated to the valve range. There is no switching term (the paper's
Eq. 25 has none): the "sliding mode" part is the reaching law ``-k3 s``.

Friction feedforward (not in the paper; gain ``friction_velocity`` ``v_s``, m/s, 0 = off). The
design model's Coulomb friction ``F_c`` flips with the velocity, so at each reversal the jerk
chain of Eq. (10) takes a disturbance ``xi_f = -(F_c/m) d/dt sign(v)``, an impulse that the ESO
can only follow after the fact, with its bandwidth, while the piston sticks. The law adds the
impulse it can predict from the reference, with the sign smoothed over ``v_s``, to the ESO's
disturbance estimate::

    xi_f = -(F_c / m) (1 - tanh(dz1d / v_s)^2) ddz1d / v_s       (d/dt of -(F_c/m) tanh(dz1d/v_s))
    u = -(... + z4 + xi_f - ...) / R3

so the valve starts swinging the chamber pressures by ``2 F_c`` before the reversal instead of
after it. The ESO itself is unchanged (it sees the commands as they were held). ``F_c`` is the
design model's (``coulomb_friction``: the datasheet value, or an identified one from ``pneumatic
identify``). Measured in docs/RESULTS.md and docs/ROBUSTNESS.md.

Closed loop (exact model and estimates): ``s = e1'' + a1 e1' + a0 e1`` with ``a1 = k1 + k2 + c2``,
``a0 = c1 + 1 + k1 (k2 + c2)``, so the error poles are the roots of
``(l + k3)(l^2 + a1 l + a0)``. :func:`bsmc_gains_for_bandwidth` puts all three at ``-lambda``.
Table 2's gains give -10.1, -1000, -1009.9 rad/s; at 200 Hz (Nyquist 628 rad/s) they cannot be
realised and saturate the valve (kept as the ``paper-sim`` / ``paper-experiment`` presets).

PID (baseline): on the position error ``e = z1d - y`` (m)::

    u = Kp e + Ki integral(e) + Kd de_f/dt,   de_f/dt: derivative through a first-order filter tau_d

Gain units: ``Kp`` V/m, ``Ki`` V/(m s), ``Kd`` V s/m. Anti-windup by back-calculation with
tracking time ``tau_t``: ``I += dt (Ki e + (u_sat - u) / tau_t)``.
Output clamped to +-u_max. Table 2's ``Kp = 15, Ki = 1, Kd = 3`` are read as V/mm (V per m would
give 0.15 V at 10 mm: no motion); preset ``paper-sim`` is therefore ``15000 V/m, 1000 V/(m s),
3000 V s/m``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping, NamedTuple, Sequence

import numpy as np

from pneumatic_sim._jit import jit

from pneumatic_control.errors import UsageError
from pneumatic_control.core.model import DesignModel, r_terms
from pneumatic_msgs_py.samples import Estimate, Measurement, Reference
from pneumatic_sim.params import IDX

_FC = IDX["coulomb_friction"]
_M = IDX["mass"]


CONTROLLER_NAMES = ("bsmc", "pid")
BSMC_GAIN_NAMES = ("k1", "k2", "k3", "c1", "c2", "friction_velocity")
#: Gains that may be left out of a gain set, and the value they then take (off).
OPTIONAL_GAINS = {"friction_velocity": 0.0}
#: ``friction_velocity`` of the tuned presets (m/s): the reference velocity over which the friction
#: feedforward's sign goes from -1 to +1 (tanh). Chosen by a sweep of 0.001-0.05 m/s over cases
#: 1-4 with the ``200hz`` gains, on time and one sample late: 0.002-0.005 m/s give case 1 0.14 mm
#: (0.32 without), case 4 0.15-0.16 mm (0.36); case 2, whose valve hardly opens, moves between
#: 0.272 and 0.286 mm (0.269 without) with no trend, and 0.003 m/s is the value of that range
#: within 2 % of it (docs/RESULTS.md).
FRICTION_VELOCITY = 0.003
PID_GAIN_NAMES = ("kp", "ki", "kd", "derivative_filter", "tracking_time")
GAIN_UNITS = {
    "k1": "1/s", "k2": "1/s", "k3": "1/s", "c1": "1/s^2", "c2": "1/s", "friction_velocity": "m/s",
    "kp": "V/m", "ki": "V/(m s)", "kd": "V s/m", "derivative_filter": "s", "tracking_time": "s",
}


def bsmc_gains_for_bandwidth(bandwidth: float) -> dict[str, float]:
    """Gains putting all three closed-loop poles at ``-bandwidth`` (rad/s).

    ``k3 = L``, ``k1 = k2 = L/2``, ``c2 = L``, ``c1 = L^2/4 - 1`` give ``a1 = 2L``, ``a0 = L^2``.
    """
    lam = float(bandwidth)
    if not (math.isfinite(lam) and lam > 2.0):
        raise UsageError(f"BSMC bandwidth must be finite and > 2 rad/s, got {bandwidth}")
    return {"k1": lam / 2.0, "k2": lam / 2.0, "k3": lam, "c1": lam * lam / 4.0 - 1.0, "c2": lam,
            "friction_velocity": 0.0}


def bsmc_poles(g: Mapping[str, float]) -> np.ndarray:
    """Closed-loop error poles (rad/s) of the BSMC gains ``g``: roots of (l + k3)(l^2 + a1 l + a0),
    complex (the tuned presets' quadratic has a complex pair), sorted by real part then imaginary."""
    a1 = g["k1"] + g["k2"] + g["c2"]
    a0 = g["c1"] + 1.0 + g["k1"] * (g["k2"] + g["c2"])
    return np.sort_complex(np.concatenate([[-g["k3"]], np.roots([1.0, a1, a0])]).astype(np.complex128))


#: BSMC presets. ``paper-sim``: Table 2. ``paper-experiment``: Table 5 (both cannot be realised at
#: 200 Hz: see the module docstring). Tuned at 200 Hz with the same search budget and objective as
#: the PID (docs/RESULTS.md), rounded to 3 digits; every objective averages commands on time and
#: one sample (5 ms) late (``tuning.DEFAULT_LATENCIES``), so a late command over ROS costs
#: accuracy, not stability:
#:
#: * ``200hz`` (bench plant, cases 1-4; the default): ``pneumatic tune bsmc --cases 1,2,3,4
#:   --robust --samples 300 --refine 100``, the nominal plant and issue 8's envelope weighed
#:   half and half (``tuning.RobustObjective``; docs/ROBUSTNESS.md). Observer bandwidth 40 rad/s:
#:   a lighter or heavier payload (mass x0.5 .. x4) does not make the loop oscillate.
#: * ``200hz-nominal``: ``pneumatic tune bsmc --cases 1,2,3,4`` (the nominal plant only): lower
#:   RMSE when the design model is right (e.g. identified, docs/ROBUSTNESS.md), less robust.
#: * ``200hz-sim`` (the simulation plant): ``pneumatic tune bsmc --cases sim``.
#: * ``bandwidth-100``: all three poles at -100 rad/s (``bsmc_gains_for_bandwidth``), the simple
#:   one-number design.
#:
#: ``200hz`` and ``200hz-nominal`` carry the friction feedforward (``friction_velocity`` =
#: :data:`FRICTION_VELOCITY`; the k and c gains were tuned without it); the paper's presets,
#: ``200hz-sim`` (no better with it on the simulation plant) and ``bandwidth-100`` have it off.
_BSMC: dict[str, dict[str, float]] = {
    "paper-sim": {"k1": 10.0, "k2": 10.0, "k3": 1.0e3, "c1": 1.0e2, "c2": 1.0e3,
                  "friction_velocity": 0.0},
    "paper-experiment": {"k1": 50.0, "k2": 50.0, "k3": 1.0e3, "c1": 5.0e2, "c2": 1.0e3,
                         "friction_velocity": 0.0},
    "200hz": {"k1": 20.8, "k2": 5.07, "k3": 98.8, "c1": 3.81e3, "c2": 66.9,
              "friction_velocity": FRICTION_VELOCITY},
    "200hz-nominal": {"k1": 38.0, "k2": 50.3, "k3": 53.8, "c1": 1.21e4, "c2": 25.7,
                      "friction_velocity": FRICTION_VELOCITY},
    "200hz-sim": {"k1": 72.1, "k2": 37.7, "k3": 26.9, "c1": 2.19e4, "c2": 37.1,
                  "friction_velocity": 0.0},
    "bandwidth-100": bsmc_gains_for_bandwidth(100.0),
}
#: PID presets. ``paper-sim`` / ``paper-experiment``: Tables 2 / 5 read as V/mm. ``200hz``,
#: ``200hz-nominal``, ``200hz-sim``: tuned by ``pneumatic tune pid`` with the same options, budget
#: and objective as the BSMC preset of the same name (docs/RESULTS.md).
_PID: dict[str, dict[str, float]] = {
    "paper-sim": {"kp": 15.0e3, "ki": 1.0e3, "kd": 3.0e3, "derivative_filter": 0.005, "tracking_time": 0.1},
    "paper-experiment": {"kp": 15.0e3, "ki": 10.0e3, "kd": 0.3e3, "derivative_filter": 0.005,
                         "tracking_time": 0.1},
    "200hz": {"kp": 65.0, "ki": 1440.0, "kd": 0.418, "derivative_filter": 0.00635, "tracking_time": 0.0174},
    "200hz-nominal": {"kp": 92.5, "ki": 2180.0, "kd": 0.0, "derivative_filter": 0.0307,
                      "tracking_time": 0.0621},
    "200hz-sim": {"kp": 243.0, "ki": 1430.0, "kd": 5.33, "derivative_filter": 0.00142,
                  "tracking_time": 0.0133},
}
#: Observer bandwidth (rad/s) that goes with each BSMC preset (the paper's Table 2: 100 rad/s).
_ESO_BW: dict[str, float] = {
    "paper-sim": 100.0, "paper-experiment": 100.0, "200hz": 40.0, "200hz-nominal": 72.4,
    "200hz-sim": 200.0, "bandwidth-100": 100.0}
DEFAULT_PRESET = "200hz"
#: The ``bandwidth-100`` preset names a BSMC design only; a PID asked for it gets ``200hz``.
_PID["bandwidth-100"] = dict(_PID["200hz"])
#: ``ident``: the identification run (case ``ident``) on a cylinder whose parameters are not known
#: yet. A proportional controller only (no integrator to wind up, no derivative on the encoder
#: steps), 40 V/m: a crossover near 2 Hz, well below the pneumatic resonance of the heaviest
#: plant of the envelope (mass x4), so the run stays stable and inside the stroke from mass x0.5
#: to x4, supply 3 to 5 MPa, conductance x0.7 to x1.3 (test_identify.py). The BSMC needs a model
#: and has no identification gains: ``ident`` names its ``200hz`` design.
_PID["ident"] = {"kp": 40.0, "ki": 0.0, "kd": 0.0, "derivative_filter": 0.01, "tracking_time": 0.1}
_BSMC["ident"] = dict(_BSMC["200hz"])
_ESO_BW["ident"] = _ESO_BW["200hz"]


def _frozen(table: Mapping[str, Mapping[str, float]]) -> Mapping[str, Mapping[str, float]]:
    return MappingProxyType({name: MappingProxyType(dict(g)) for name, g in table.items()})


# The published tables are read-only views (a script that changed one would change every later
# run's defaults in the process): ``resolve_gains`` copies a preset before overlaying gains.
#: BSMC presets (see above), read-only: ``{preset: {gain: value}}``.
BSMC_PRESETS: Mapping[str, Mapping[str, float]] = _frozen(_BSMC)
#: PID presets (see above), read-only.
PID_PRESETS: Mapping[str, Mapping[str, float]] = _frozen(_PID)
#: Observer bandwidth (rad/s) of each preset, read-only.
ESO_BANDWIDTH_PRESETS: Mapping[str, float] = MappingProxyType(dict(_ESO_BW))
#: ``{controller: its preset table}``, read-only.
PRESETS: Mapping[str, Mapping[str, Mapping[str, float]]] = MappingProxyType(
    {"bsmc": BSMC_PRESETS, "pid": PID_PRESETS})
del _BSMC, _PID, _ESO_BW
#: Observer bandwidth (rad/s) for a preset missing from :data:`ESO_BANDWIDTH_PRESETS`: Table 2's.
TABLE_2_BANDWIDTH = 100.0


def preset_eso_bandwidth(preset: str | None = None) -> float:
    """The observer bandwidth (rad/s) that goes with ``preset`` (default :data:`DEFAULT_PRESET`):
    the one every default of the package uses (``simulate``, ``eso_node``, :class:`ESO`,
    :class:`~pneumatic_control.core.stack.ControlStack`)."""
    return float(ESO_BANDWIDTH_PRESETS.get(preset or DEFAULT_PRESET, TABLE_2_BANDWIDTH))


class ControlOutput(NamedTuple):
    voltage: float  #: saturated valve voltage, V
    unsaturated_voltage: float  #: control law before saturation, V
    diagnostics: tuple[float, ...]  #: values of ``diagnostic_fields``


@jit
def bsmc_law(P: np.ndarray, g: np.ndarray, y: float, p1: float, p2: float,
             z2: float, z3: float, z4: float,
             r0: float, r1d: float, r2d: float, r3d: float, u_max: float) -> tuple:
    """Eq. (25) with the friction feedforward (module docstring). ``g = (k1, k2, k3, c1, c2,
    friction_velocity)``; ``y`` measured position (m), ``z2..z4`` the ESO estimate; ``r0..r3d``
    the reference and its three derivatives.

    Returns:
        (u_sat V, u V, e1 m, e2 m/s, e3 m/s^2, s m/s^2)
    """
    k1, k2, k3, c1, c2 = g[0], g[1], g[2], g[3], g[4]
    R1, R2, r3p, r3n = r_terms(P, y, p1, p2)
    e1 = y - r0
    de1 = z2 - r1d
    e2 = de1 + k1 * e1                 # z2 - z2d
    dz2d = -k1 * de1 + r2d
    de2 = z3 - dz2d
    e3 = de2 + k2 * e2 + e1            # z3 - z3d
    s = c1 * e1 + c2 * e2 + e3
    dde1 = z3 - r2d
    ddz2d = -k1 * dde1 + r3d
    dz3d = -k2 * de2 + ddz2d - de1
    vs = g[5] if g.shape[0] > 5 else 0.0  # (the five gains of Eq. 25 alone: no feedforward)
    if vs > 0.0:  # the Coulomb friction's jerk at a reversal of the reference (module docstring)
        th = math.tanh(r1d / vs)
        z4 = z4 - P[_FC] / P[_M] * (1.0 - th * th) * r2d / vs
    num = c1 * de1 + c2 * de2 + R1 * z2 + R2 * z3 + z4 - dz3d + k3 * s
    r3 = r3n if num > 0.0 else r3p     # sign(u) = -sign(num)
    u = -num / r3
    us = min(max(u, -u_max), u_max)
    return us, u, e1, e2, e3, s


@jit
def pid_law(state: np.ndarray, g: np.ndarray, e: float, dt: float, u_max: float) -> tuple:
    """One PID sample in place. ``state = (integral V, previous error m, filtered derivative m/s,
    initialised flag)``; ``g = (kp, ki, kd, tau_d, tau_t)``.

    Returns:
        (u_sat V, u V, p V, i V, d V)
    """
    kp, ki, kd, tau_d, tau_t = g[0], g[1], g[2], g[3], g[4]
    if state[3] == 0.0:
        state[1] = e
        state[3] = 1.0
    raw = (e - state[1]) / dt
    alpha = dt / (tau_d + dt)
    state[2] += alpha * (raw - state[2])
    state[1] = e
    p = kp * e
    d = kd * state[2]
    i = state[0]
    u = p + i + d
    us = min(max(u, -u_max), u_max)
    state[0] = i + dt * (ki * e + (us - u) / tau_t)  # back-calculation anti-windup
    return us, u, p, i, d


def _gain(gains: Mapping[str, float], name: str) -> float:
    """``gains[name]``, or an optional gain's off value when left out (:data:`OPTIONAL_GAINS`)."""
    return gains[name] if name in gains else OPTIONAL_GAINS[name]


def _validate_gains(name: str, gains: Mapping[str, float], names: Sequence[str]) -> np.ndarray:
    unknown = set(gains) - set(names)
    if unknown:
        raise UsageError(f"unknown {name} gain(s) {sorted(unknown)}; known: {list(names)}")
    missing = [n for n in names if n not in gains and n not in OPTIONAL_GAINS]
    if missing:
        raise UsageError(f"missing {name} gain(s) {missing}")
    out = []
    for n in names:
        v = float(_gain(gains, n))
        if not math.isfinite(v):
            raise UsageError(f"{name} gain {n} must be finite, got {v}")
        if v < 0.0 or (v == 0.0 and n in ("k3", "derivative_filter", "tracking_time")):
            raise UsageError(f"{name} gain {n} must be > 0 {GAIN_UNITS[n]}, got {v}")
        out.append(v)
    return np.array(out, dtype=np.float64)


def resolve_gains(controller: str, preset: str | None = None,
                  gains: Mapping[str, float] | None = None) -> dict[str, float]:
    """Preset (default ``200hz``) overlaid with explicit ``gains``; validated."""
    if controller not in PRESETS:
        raise UsageError(f"unknown controller {controller!r}; choose one of {list(CONTROLLER_NAMES)}")
    table = PRESETS[controller]
    preset = DEFAULT_PRESET if preset is None else preset
    if preset not in table:
        raise UsageError(f"unknown {controller} preset {preset!r}; choose one of {sorted(table)}")
    merged = dict(table[preset])
    merged.update(gains or {})
    names = BSMC_GAIN_NAMES if controller == "bsmc" else PID_GAIN_NAMES
    _validate_gains(controller, merged, names)
    return merged


def _check_dt(dt: float) -> None:
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be finite and > 0 s, got {dt}")


def _check_finite(what: str, values: Sequence[float]) -> None:
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{what} must be finite, got {tuple(values)}")


class BSMC:
    """Backstepping sliding-mode controller of Eq. (25) (needs the ESO estimate)."""

    name = "bsmc"
    needs_estimate = True
    diagnostic_fields = ("e1", "e2", "e3", "s", "unsaturated_voltage", "saturated")

    def __init__(self, model: DesignModel, gains: Mapping[str, float]) -> None:
        self.model = model
        self.gains = dict(gains)
        self._g = _validate_gains("bsmc", gains, BSMC_GAIN_NAMES)
        self._g_no_ff = self._without_feedforward(self._g)
        self.u_max = model.u_max

    @staticmethod
    def _without_feedforward(g: np.ndarray) -> np.ndarray:
        out = g.copy()
        out[5] = 0.0
        return out

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def resume(self) -> None:
        """After an outage: stateless, the next sample starts from the measurement and estimate."""

    def set_gains(self, gains: Mapping[str, float]) -> None:
        """Replace some or all gains (validated together first; on error nothing changes)."""
        merged = {**self.gains, **gains}
        self._g = _validate_gains("bsmc", merged, BSMC_GAIN_NAMES)
        self._g_no_ff = self._without_feedforward(self._g)
        self.gains = merged

    def step(self, ref: Reference, meas: Measurement, est: Estimate | None, dt: float, *,
             friction_feedforward: bool = True) -> ControlOutput:
        """Eq. (25) at one sample. ``meas.supply_pressure`` is not read: the model's supply is
        what its vector holds (:class:`~pneumatic_control.core.stack.ControllerHalf` writes the
        measured one into its own model first). ``friction_feedforward=False``: this sample
        without the friction feedforward whatever ``friction_velocity`` is (controller_node while
        its resume blend runs: the blend's reference starts from the standing piston, and the
        feedforward's pulse there would be a step of several volts)."""
        _check_dt(dt)
        if est is None:
            raise ValueError("bsmc needs the ESO estimate")
        _check_finite("reference", ref)
        _check_finite("measurement", meas[:4])  # (the supply may be NaN)
        _check_finite("estimate", est[:4])
        g = self._g if friction_feedforward else self._g_no_ff
        us, u, e1, e2, e3, s = bsmc_law(self.model.array, g, meas.position, meas.pressure_1,
                                        meas.pressure_2, est.velocity, est.acceleration, est.disturbance,
                                        ref.position, ref.velocity, ref.acceleration, ref.jerk, self.u_max)
        return ControlOutput(us, u, (e1, e2, e3, s, u, float(us != u)))


class PID:
    """PID on the measured position with filtered derivative, back-calculation anti-windup and
    output clamp (gains in V/m, V/(m s), V s/m)."""

    name = "pid"
    needs_estimate = False
    diagnostic_fields = ("error", "p", "i", "d", "unsaturated_voltage", "saturated")

    def __init__(self, gains: Mapping[str, float], *, u_max: float = 10.0) -> None:
        self.gains = dict(gains)
        self._g = _validate_gains("pid", gains, PID_GAIN_NAMES)
        self.u_max = float(u_max)
        self._state = np.zeros(4)

    def reset(self) -> None:
        """Zero the integrator, the derivative filter and the previous error."""
        self._state[:] = 0.0

    def resume(self) -> None:
        """After an outage (a gap of several samples): keep the integrator (bumpless), restart the
        derivative (previous error and filter), so nothing is differentiated or integrated over the
        gap; the caller steps with the nominal ``dt``."""
        self._state[1:] = 0.0

    def set_gains(self, gains: Mapping[str, float]) -> None:
        """Replace some or all gains, keeping the integrator and filter state (bumpless as far as
        the integral term goes); validated together first, on error nothing changes."""
        merged = {**self.gains, **gains}
        self._g = _validate_gains("pid", merged, PID_GAIN_NAMES)
        self.gains = merged

    def step(self, ref: Reference, meas: Measurement, est: Estimate | None, dt: float) -> ControlOutput:
        _check_dt(dt)
        _check_finite("reference", ref)
        _check_finite("measurement", meas[:4])  # (the supply may be NaN)
        e = ref.position - meas.position
        us, u, p, i, d = pid_law(self._state, self._g, e, dt, self.u_max)
        return ControlOutput(us, u, (e, p, i, d, u, float(us != u)))


Controller = BSMC | PID


def make_controller(name: str, *, model: DesignModel, preset: str | None = None,
                    gains: Mapping[str, float] | None = None) -> Controller:
    """Build ``bsmc`` or ``pid`` from a preset (default ``200hz``) and optional gain overrides."""
    merged = resolve_gains(name, preset, gains)
    if name == "bsmc":
        return BSMC(model, merged)
    return PID(merged, u_max=model.u_max)


@dataclass(frozen=True)
class ControllerSpec:
    """What the offline simulator needs to build a controller (picklable)."""

    name: str
    gains: dict

    def __post_init__(self) -> None:
        if self.name not in CONTROLLER_NAMES:  # array() would give any other name the PID order
            raise UsageError(f"unknown controller {self.name!r}; choose one of {list(CONTROLLER_NAMES)}")

    @classmethod
    def resolve(cls, name: str, preset: str | None = None, gains: Mapping[str, float] | None = None
                ) -> "ControllerSpec":
        return cls(name, resolve_gains(name, preset, gains))

    def array(self) -> np.ndarray:
        names = BSMC_GAIN_NAMES if self.name == "bsmc" else PID_GAIN_NAMES
        return np.array([_gain(self.gains, n) for n in names], dtype=np.float64)
