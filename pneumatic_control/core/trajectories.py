"""Reference trajectories with analytic derivatives up to the third (jerk).

Eq. (25) needs z1d and its first three derivatives, so every reference here is C3: steps and ramp
corners are shaped with the septic smoothstep ``S(x) = 35x^4 - 84x^5 + 70x^6 - 20x^7`` on
``[0, 1]``, whose first three derivatives vanish at both ends.

All trajectories are one compiled evaluator, :func:`evaluate` ``(kind, params, t)``, so the offline
simulator's compiled loop and the ROS reference node compute the same numbers.

Kinds:
    * ``paper-sim``: ``A sin(w t) (1 - exp(-c t^3))`` (Sec. 4.1; the paper gives no unit: A in m).
    * ``sine``: ``A sin(w t)`` times a smoothstep fade-in over ``T_in`` seconds (cases 1 and 4:
      ``x_d = 200 sin(0.5 pi t)`` mm; without the fade-in the velocity would jump at t = 0).
    * ``ramps``: piecewise-linear position with slopes ``v_i`` starting at ``t_i``, each corner
      blended over ``T_b`` seconds (case 2: two ramps at +-20 mm/s).
    * ``steps``: square wave between ``low`` and ``high`` with period ``1/f``, each edge a smoothstep
      of ``T_e`` seconds (case 3: 200 mm at 0.25 Hz).
    * ``ident``: the excitation of the identification run (case ``ident``): a staircase of position
      levels (each move a smoothstep of ``T_e`` seconds), then a linear chirp
      ``A w(tau) sin(2 pi (f0 tau + (f1 - f0) tau^2 / (2 T)))`` over ``T`` seconds, with the
      envelope ``w`` fading in and out over ``T_f`` seconds (smoothsteps).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pneumatic_sim._jit import jit

from pneumatic_msgs_py.samples import Reference


KIND_PAPER_SIM = 0
KIND_SINE = 1
KIND_RAMPS = 2
KIND_STEPS = 3
KIND_IDENT = 4
KINDS = {"paper-sim": KIND_PAPER_SIM, "sine": KIND_SINE, "ramps": KIND_RAMPS, "steps": KIND_STEPS,
         "ident": KIND_IDENT}


@jit
def smoothstep(x: float) -> tuple:
    """Septic smoothstep S and its derivatives S', S'', S''' (w.r.t. x); 0 below 0, 1 above 1."""
    if x <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    x2 = x * x
    x3 = x2 * x
    x4 = x3 * x
    s = x4 * (35.0 - 84.0 * x + 70.0 * x2 - 20.0 * x3)
    d1 = x3 * (140.0 - 420.0 * x + 420.0 * x2 - 140.0 * x3)
    d2 = x2 * (420.0 - 1680.0 * x + 2100.0 * x2 - 840.0 * x3)
    d3 = x * (840.0 - 5040.0 * x + 8400.0 * x2 - 4200.0 * x3)
    return s, d1, d2, d3


@jit
def smoothstep_integral(x: float) -> float:
    """Q(x) = integral_0^x S: 0 below 0, ``x - 1/2`` above 1 (a blended ramp corner)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return x - 0.5
    x4 = x * x * x * x
    return x4 * x * (7.0 - 14.0 * x + 10.0 * x * x - 2.5 * x * x * x)


@jit
def _product(f0, f1, f2, f3, g0, g1, g2, g3) -> tuple:
    """Derivatives 0..3 of f g (Leibniz rule)."""
    return (f0 * g0, f1 * g0 + f0 * g1, f2 * g0 + 2.0 * f1 * g1 + f0 * g2,
            f3 * g0 + 3.0 * f2 * g1 + 3.0 * f1 * g2 + f0 * g3)


@jit
def _sine(a: float, w: float, t: float) -> tuple:
    s = math.sin(w * t)
    c = math.cos(w * t)
    return a * s, a * w * c, -a * w * w * s, -a * w * w * w * c


@jit
def _staircase(p: np.ndarray, t: float) -> tuple:
    """Levels ``p[2 + n + i]`` reached from ``p[2 + i]`` (s) over ``p[0]`` s; ``n = p[1]``; from 0."""
    te = p[0]
    n = int(p[1])
    x0 = 0.0
    x1 = 0.0
    x2 = 0.0
    x3 = 0.0
    prev = 0.0
    for i in range(n):
        level = p[2 + n + i]
        s0, s1, s2, s3 = smoothstep((t - p[2 + i]) / te)
        h = level - prev
        prev = level
        x0 += h * s0
        x1 += h * s1 / te
        x2 += h * s2 / te ** 2
        x3 += h * s3 / te ** 3
    return x0, x1, x2, x3


@jit
def _chirp(t0: float, dur: float, a: float, f0: float, f1: float, fade: float, t: float) -> tuple:
    """Faded linear chirp from ``t0`` for ``dur`` s (see the module docstring) and 3 derivatives."""
    tau = t - t0
    if tau <= 0.0 or tau >= dur:
        return 0.0, 0.0, 0.0, 0.0
    w1 = 2.0 * math.pi * (f0 + (f1 - f0) * tau / dur)  # d phase / dt, rad/s
    w2 = 2.0 * math.pi * (f1 - f0) / dur
    ph = 2.0 * math.pi * (f0 * tau + 0.5 * (f1 - f0) * tau * tau / dur)
    s = math.sin(ph)
    c = math.cos(ph)
    g0 = a * s
    g1 = a * c * w1
    g2 = a * (-s * w1 * w1 + c * w2)
    g3 = a * (-c * w1 ** 3 - 3.0 * s * w1 * w2)
    u0, u1, u2, u3 = smoothstep(tau / fade)
    v0, v1, v2, v3 = smoothstep((dur - tau) / fade)
    e0, e1, e2, e3 = _product(u0, u1 / fade, u2 / fade ** 2, u3 / fade ** 3,
                              v0, -v1 / fade, v2 / fade ** 2, -v3 / fade ** 3)
    return _product(g0, g1, g2, g3, e0, e1, e2, e3)


@jit
def evaluate(kind: int, p: np.ndarray, t: float) -> tuple:
    """(position m, velocity m/s, acceleration m/s^2, jerk m/s^3) of trajectory ``kind`` at ``t``.

    Parameter layouts ``p``:
        paper-sim: (A, w, c); sine: (A, w, T_in); ramps: (T_b, n, t_1..t_n, v_1..v_n);
        steps: (low, high, f, T_e, t_first);
        ident: (T_e, n, t_1..t_n, level_1..level_n, t_chirp, T, A, f0, f1, T_f).
    """
    if kind == KIND_PAPER_SIM:
        a, w, c = p[0], p[1], p[2]
        f0, f1, f2, f3 = _sine(a, w, t)
        e = math.exp(-c * t * t * t)
        g0 = 1.0 - e
        g1 = 3.0 * c * t * t * e
        g2 = (6.0 * c * t - 9.0 * c * c * t ** 4) * e
        g3 = (6.0 * c - 54.0 * c * c * t ** 3 + 27.0 * c ** 3 * t ** 6) * e
        return _product(f0, f1, f2, f3, g0, g1, g2, g3)
    if kind == KIND_SINE:
        a, w, tin = p[0], p[1], p[2]
        f0, f1, f2, f3 = _sine(a, w, t)
        if tin <= 0.0:
            return f0, f1, f2, f3
        s0, s1, s2, s3 = smoothstep(t / tin)
        return _product(f0, f1, f2, f3, s0, s1 / tin, s2 / tin ** 2, s3 / tin ** 3)
    if kind == KIND_RAMPS:
        tb = p[0]
        n = int(p[1])
        x0 = 0.0
        x1 = 0.0
        x2 = 0.0
        x3 = 0.0
        vprev = 0.0
        for i in range(n):
            ti = p[2 + i]
            vi = p[2 + n + i]
            dv = vi - vprev
            vprev = vi
            xi = (t - ti) / tb
            s0, s1, s2, _ = smoothstep(xi)
            x0 += dv * tb * smoothstep_integral(xi)
            x1 += dv * s0
            x2 += dv * s1 / tb
            x3 += dv * s2 / (tb * tb)
        return x0, x1, x2, x3
    if kind == KIND_STEPS:
        low, high, f, te, t_first = p[0], p[1], p[2], p[3], p[4]
        period = 1.0 / f
        h = high - low
        x0 = low
        x1 = 0.0
        x2 = 0.0
        x3 = 0.0
        if t > t_first:
            k = math.floor((t - t_first) / period)
            tau = t - t_first - k * period  # time since this period's rising edge
            if tau < 0.5 * period:
                s0, s1, s2, s3 = smoothstep(tau / te)
            else:
                s0, s1, s2, s3 = smoothstep((tau - 0.5 * period) / te)
                x0 = high
                h = -h
            x0 += h * s0
            x1 = h * s1 / te
            x2 = h * s2 / te ** 2
            x3 = h * s3 / te ** 3
        return x0, x1, x2, x3
    if kind == KIND_IDENT:
        n = int(p[1])
        s0, s1, s2, s3 = _staircase(p, t)
        j = 2 + 2 * n
        c0, c1, c2, c3 = _chirp(p[j], p[j + 1], p[j + 2], p[j + 3], p[j + 4], p[j + 5], t)
        return s0 + c0, s1 + c1, s2 + c2, s3 + c3
    return math.nan, math.nan, math.nan, math.nan


@dataclass(frozen=True)
class Trajectory:
    """A named reference: ``kind`` with packed parameters ``params`` (see :func:`evaluate`)."""

    kind: str
    params: tuple[float, ...]
    description: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown trajectory kind {self.kind!r}; choose one of {sorted(KINDS)}")
        if not all(math.isfinite(v) for v in self.params):
            raise ValueError(f"trajectory parameters must be finite, got {self.params}")
        object.__setattr__(self, "_array", np.asarray(self.params, dtype=np.float64))

    @property
    def kind_id(self) -> int:
        return KINDS[self.kind]

    @property
    def array(self) -> np.ndarray:
        return self._array  # type: ignore[attr-defined]

    def sample(self, t: float) -> Reference:
        """The reference at time ``t`` (s since the start of the scenario)."""
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t}")
        return Reference(*evaluate(KINDS[self.kind], self._array, float(t)))  # type: ignore[attr-defined]

    def peak(self, duration: float, dt: float = 0.005) -> float:
        """max |position| over ``[0, duration]``, m (for MEP)."""
        return max(abs(self.sample(k * dt).position) for k in range(int(duration / dt) + 1))


def paper_sim(amplitude: float = 0.2, omega: float = 2.0, c: float = 0.01) -> Trajectory:
    """Sec. 4.1: ``z1d = A sin(w t) (1 - exp(-c t^3))`` (A = 0.2 m keeps it inside +-0.25 m)."""
    return Trajectory("paper-sim", (amplitude, omega, c),
                      f"{amplitude * 1e3:g} mm sin({omega:g} t)(1 - exp(-{c:g} t^3))")


def sine(amplitude: float = 0.2, frequency: float = 0.25, fade_in: float = 1.0) -> Trajectory:
    """Cases 1 and 4: ``A sin(2 pi f t)`` with a C3 fade-in over ``fade_in`` s."""
    return Trajectory("sine", (amplitude, 2.0 * math.pi * frequency, fade_in),
                      f"{amplitude * 1e3:g} mm sin(2 pi {frequency:g} t), {fade_in:g} s fade-in")


def ramps(times: tuple[float, ...] = (0.5, 10.5, 20.5), slopes: tuple[float, ...] = (0.02, -0.02, 0.0),
          blend: float = 1.0) -> Trajectory:
    """Case 2: slopes ``slopes[i]`` (m/s) from ``times[i]`` (s), corners blended over ``blend`` s."""
    if len(times) != len(slopes):
        raise ValueError("ramps: times and slopes must have the same length")
    return Trajectory("ramps", (blend, float(len(times)), *times, *slopes),
                      "ramps " + ", ".join(f"{v * 1e3:+g} mm/s from {t:g} s" for t, v in zip(times, slopes)))


def steps(low: float = 0.0, high: float = 0.2, frequency: float = 0.25, edge: float = 0.4,
          first: float = 0.5) -> Trajectory:
    """Case 3: square wave ``low``/``high`` (m) at ``frequency`` Hz, edges shaped over ``edge`` s."""
    if not 0.0 < edge < 0.5 / frequency:
        raise ValueError("steps: edge time must be in (0, half a period)")
    return Trajectory("steps", (low, high, frequency, edge, first),
                      f"steps {low * 1e3:g} <-> {high * 1e3:g} mm at {frequency:g} Hz, {edge:g} s edges")


def ident(times: tuple[float, ...] = (0.5, 2.0, 3.5, 5.0, 6.5, 8.0, 9.5),
          levels: tuple[float, ...] = (0.08, -0.08, 0.2, -0.12, 0.12, -0.2, 0.0),
          edge: float = 0.5, chirp_start: float = 11.5, chirp_duration: float = 15.0,
          amplitude: float = 0.03, f0: float = 0.3, f1: float = 4.0, fade: float = 1.0) -> Trajectory:
    """Case ``ident``: position ``levels`` (m) reached from ``times`` (s) over ``edge`` s each, then a
    chirp of ``amplitude`` m from ``f0`` to ``f1`` Hz over ``chirp_duration`` s from ``chirp_start``,
    faded in and out over ``fade`` s."""
    if len(times) != len(levels) or not times:
        raise ValueError("ident: times and levels must be non-empty and of the same length")
    if edge <= 0.0 or any(b - a < edge for a, b in zip(times, times[1:])):
        raise ValueError("ident: edge must be > 0 s and moves must not overlap")
    if not (chirp_duration > 2.0 * fade > 0.0 and 0.0 < f0 < f1):
        raise ValueError("ident: need chirp_duration > 2 fade > 0 and 0 < f0 < f1")
    if chirp_start < times[-1] + edge:
        raise ValueError("ident: the chirp must start after the last move")
    return Trajectory("ident", (edge, float(len(times)), *times, *levels, chirp_start, chirp_duration,
                                amplitude, f0, f1, fade),
                      f"{len(levels)} moves to {', '.join(f'{v * 1e3:g}' for v in levels)} mm "
                      f"({edge:g} s each), then a {amplitude * 1e3:g} mm chirp {f0:g}-{f1:g} Hz over "
                      f"{chirp_duration:g} s")
