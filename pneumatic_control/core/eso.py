"""Extended state observer of Eq. (12), discretised for a 200 Hz loop.

Continuous form (Eq. 12), ``e = y - z1_hat``::

    dz1/dt = z2 + q1 e
    dz2/dt = z3 + q2 e
    dz3/dt = R1 z2 + R2 z3 + R3 u + z4 + q3 e
    dz4/dt = q4 e

Bandwidth parameterisation: ``q = (4 w, 6 w^2, 4 w^3, w^4)`` puts all four poles of the error
matrix at ``-w`` for ``R1 = R2 = 0``. Table 2's ``q = (4e2, 6e4, 4e6, 1e8)`` is ``w = 100 rad/s``.

Discretisation (what runs here): a *current estimator* with exact model prediction.

1. Predict over the sample ``T`` with the applied (saturated, held) voltage ``u``: integrate the
   model part of Eq. (11), ``dz/dt = A(R1, R2) z + B(R3) u`` with ``R1, R2, R3`` frozen at the
   previous measurement, by RK4 with ``PREDICTION_SUBSTEPS`` sub-steps (the pneumatic spring
   ``sqrt(-R1)`` reaches 250+ rad/s near the stroke ends: an Euler step at 5 ms is unstable there).
2. Correct with the new position: ``z_hat = z_bar + L (y_k - z_bar_1)``, ``L`` placing all four
   eigenvalues of ``(I - L C) Phi_0`` at ``exp(-w T)`` for the integrator chain ``Phi_0``
   (Ackermann; the discrete counterpart of the bandwidth parameterisation).

The error dynamics ``(I - L C) Phi(R1, R2)`` have spectral radius < 1 (test_eso.py) for
``w <= 100`` rad/s over every ``R1`` the plants can reach (``model.r1_lower_bound``: down to
-2.9e5 1/s^2, the cap chamber at its dead volume and supply pressure), and for ``w <= 200`` rad/s
over the working range of every case (``|y| <= 0.9 L/2``). The limit is sampling: the stability
threshold on R1 is -3.05e5 (w = 100), -2.41e5 (150), -1.90e5 (200) 1/s^2; a pneumatic spring of
sqrt(3e5) = 550 rad/s is close to the 628 rad/s Nyquist frequency. A forward-Euler version of Eq.
(12) with Table 2's gains is unstable at 200 Hz as soon as ``R1 <= -1e4`` 1/s^2 (already the case
mid-stroke at 2 MPa): spectral radius of ``I + T A`` 1.004 at ``R1 = -1e4``, 1.35 at ``-3e4``.
"""
from __future__ import annotations

import math

import numpy as np

from pneumatic_sim._jit import jit

from pneumatic_control.core import controllers as _ctl
from pneumatic_control.core.model import DesignModel, lumped_force, r_terms
from pneumatic_msgs_py.samples import Estimate, Measurement


#: RK4 sub-steps of the prediction over one sample.
PREDICTION_SUBSTEPS = 4
#: Observer bandwidth of Table 2's gains, rad/s.
TABLE_2_BANDWIDTH = _ctl.TABLE_2_BANDWIDTH
#: Default observer bandwidth, rad/s: the default gain preset's (``controllers.DEFAULT_PRESET``,
#: 40 rad/s), so ``ESO(model)`` is the observer the default controller gains were tuned with.
DEFAULT_BANDWIDTH = _ctl.preset_eso_bandwidth(_ctl.DEFAULT_PRESET)


def paper_gains(bandwidth: float) -> tuple[float, float, float, float]:
    """Continuous gains ``(4w, 6w^2, 4w^3, w^4)`` of Eq. (12) for bandwidth ``w`` (rad/s)."""
    w = bandwidth
    return 4.0 * w, 6.0 * w * w, 4.0 * w**3, w**4


def chain_transition(dt: float) -> np.ndarray:
    """Phi_0 = exp(A_0 T) of the 4-state integrator chain."""
    t = dt
    return np.array([[1.0, t, t * t / 2.0, t**3 / 6.0],
                     [0.0, 1.0, t, t * t / 2.0],
                     [0.0, 0.0, 1.0, t],
                     [0.0, 0.0, 0.0, 1.0]])


def discrete_gains(bandwidth: float, dt: float) -> np.ndarray:
    """Current-estimator gains L: eig((I - L C) Phi_0) = exp(-w T) (four times), by Ackermann."""
    if not (math.isfinite(bandwidth) and bandwidth > 0.0):
        raise ValueError(f"observer bandwidth must be finite and > 0 rad/s, got {bandwidth}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be finite and > 0 s, got {dt}")
    # In plain Python floats, not numpy's BLAS/LAPACK: their kernels differ per CPU in the last
    # bits (OpenBLAS Haswell / Sandybridge / Prescott kernels gave three different L here), and the
    # closed loop with friction carries last-bit differences into figures (case 2 BSMC RMSE
    # 0.2857-0.2869 mm). This way the gains are the same whichever BLAS kernel runs (glibc's FMA
    # variants of exp/sin still move the golden table's last bits: docs/TESTING.md).
    phi = chain_transition(dt).tolist()
    powers = [[[float(i == j) for j in range(4)] for i in range(4)]]  # Phi^0 .. Phi^4
    for _ in range(4):
        powers.append(_mat_mul(powers[-1], phi))
    obs = [_mat_mul([phi[0]], powers[i])[0] for i in range(4)]  # rows C Phi^(i+1)
    p = math.exp(-bandwidth * dt)
    coeffs = (1.0, -4.0 * p, 6.0 * p * p, -4.0 * p ** 3, p ** 4)  # (z - p)^4
    a_phi = [[sum(c * powers[4 - k][i][j] for k, c in enumerate(coeffs)) for j in range(4)]
             for i in range(4)]
    x = _solve(obs, [0.0, 0.0, 0.0, 1.0])
    return np.array([sum(a_phi[i][k] * x[k] for k in range(4)) for i in range(4)])


def _mat_mul(a: list, b: list) -> list:
    return [[sum(a[i][k] * b[k][j] for k in range(len(b))) for j in range(len(b[0]))]
            for i in range(len(a))]


def _solve(a: list, b: list) -> list:
    """x with a x = b (Gaussian elimination with partial pivoting, plain floats)."""
    n = len(b)
    m = [list(map(float, row)) + [float(v)] for row, v in zip(a, b)]
    for c in range(n):
        piv = max(range(c, n), key=lambda r: abs(m[r][c]))
        m[c], m[piv] = m[piv], m[c]
        for r in range(c + 1, n):
            f = m[r][c] / m[c][c]
            for k in range(c, n + 1):
                m[r][k] -= f * m[c][k]
    x = [0.0] * n
    for r in range(n - 1, -1, -1):
        x[r] = (m[r][n] - sum(m[r][k] * x[k] for k in range(r + 1, n))) / m[r][r]
    return x


def error_matrix(bandwidth: float, dt: float, r1: float, r2: float) -> np.ndarray:
    """The discrete error matrix ``(I - L C) Phi(R1, R2)`` (for stability checks)."""
    import scipy.linalg

    a = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, r1, r2, 1.0], [0.0, 0.0, 0.0, 0.0]])
    L = discrete_gains(bandwidth, dt)
    return (np.eye(4) - np.outer(L, [1.0, 0.0, 0.0, 0.0])) @ scipy.linalg.expm(a * dt)


def continuous_error_matrix(q: tuple[float, float, float, float], r1: float, r2: float = 0.0) -> np.ndarray:
    """The matrix A of Eq. (14) (with R2 on the diagonal; Eq. 14 omits it)."""
    q1, q2, q3, q4 = q
    return np.array([[-q1, 1.0, 0.0, 0.0], [-q2, 0.0, 1.0, 0.0], [-q3, r1, r2, 1.0], [-q4, 0.0, 0.0, 0.0]])


@jit
def _f(z0, z1, z2, z3, r1, r2, bu) -> tuple:
    return z1, z2, r1 * z1 + r2 * z2 + bu + z3, 0.0


@jit
def eso_update(z: np.ndarray, y: float, bu: float, r1: float, r2: float, L: np.ndarray,
               dt: float, substeps: int) -> None:
    """One observer sample in place: predict ``z`` over ``dt`` with input term ``bu = R3 u``
    (m/s^3) and frozen ``r1, r2``; then correct with the measured position ``y`` (m)."""
    h = dt / substeps
    a0, a1, a2, a3 = z[0], z[1], z[2], z[3]
    for _ in range(substeps):
        k10, k11, k12, k13 = _f(a0, a1, a2, a3, r1, r2, bu)
        k20, k21, k22, k23 = _f(a0 + 0.5 * h * k10, a1 + 0.5 * h * k11, a2 + 0.5 * h * k12,
                                a3 + 0.5 * h * k13, r1, r2, bu)
        k30, k31, k32, k33 = _f(a0 + 0.5 * h * k20, a1 + 0.5 * h * k21, a2 + 0.5 * h * k22,
                                a3 + 0.5 * h * k23, r1, r2, bu)
        k40, k41, k42, k43 = _f(a0 + h * k30, a1 + h * k31, a2 + h * k32, a3 + h * k33, r1, r2, bu)
        a0 += h / 6.0 * (k10 + 2.0 * k20 + 2.0 * k30 + k40)
        a1 += h / 6.0 * (k11 + 2.0 * k21 + 2.0 * k31 + k41)
        a2 += h / 6.0 * (k12 + 2.0 * k22 + 2.0 * k32 + k42)
        a3 += h / 6.0 * (k13 + 2.0 * k23 + 2.0 * k33 + k43)
    e = y - a0
    z[0] = a0 + L[0] * e
    z[1] = a1 + L[1] * e
    z[2] = a2 + L[2] * e
    z[3] = a3 + L[3] * e


@jit
def input_term(P: np.ndarray, y: float, p1: float, p2: float, u: float) -> tuple:
    """(R1, R2, R3(sign u) * u) at the start of an interval."""
    r1, r2, r3p, r3n = r_terms(P, y, p1, p2)
    return r1, r2, (r3p if u >= 0.0 else r3n) * u


class ESO:
    """The observer of Eq. (12) at a fixed sample time.

    Args:
        model: design model (R1, R2, R3 of Eq. 10).
        bandwidth: observer bandwidth ``w_o``, rad/s (all poles at ``exp(-w_o T)``).
        dt: nominal sample time, s (the gains are computed for it; ``update`` checks ``dt``).
    """

    def __init__(self, model: DesignModel, *, bandwidth: float = DEFAULT_BANDWIDTH, dt: float = 0.005) -> None:
        self.model = model
        self.bandwidth = float(bandwidth)
        self.dt = float(dt)
        self.L = discrete_gains(self.bandwidth, self.dt)
        self._z = np.zeros(4)
        self._last: Measurement | None = None

    @property
    def started(self) -> bool:
        """True once a measurement has been taken since the last :meth:`reset` without one."""
        return self._last is not None

    def reset(self, meas: Measurement | None = None) -> Estimate:
        """Start from rest at the measured position (or 0 m without a measurement)."""
        self._z[:] = 0.0
        self._last = None
        if meas is not None:
            _check(meas)
            self._z[0] = meas.position
            self._last = meas
        return self.estimate(meas)

    def update(self, meas: Measurement, dt: float) -> Estimate:
        """One sample: ``meas.applied_voltage`` is the voltage held over the ``dt`` that ended at
        ``meas``; the model terms come from the previous measurement. ``meas.supply_pressure``
        is not read here: the model's supply is whatever its vector holds (the
        :class:`~pneumatic_control.core.stack.ObserverHalf` writes the measured supply into its
        own model before this update; use it, or :class:`ControlStack`, to get that rule).

        Raises:
            ValueError: non-finite measurement or ``dt`` not within 1 % of the nominal sample time.
        """
        _check(meas)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be finite and > 0 s, got {dt}")
        if abs(dt - self.dt) > 0.01 * self.dt:
            raise ValueError(f"dt {dt} s differs from the observer's sample time {self.dt} s")
        if self._last is None:
            return self.reset(meas)
        last = self._last
        r1, r2, bu = input_term(self.model.array, last.position, last.pressure_1, last.pressure_2,
                                meas.applied_voltage)
        eso_update(self._z, meas.position, bu, r1, r2, self.L, self.dt, PREDICTION_SUBSTEPS)
        self._last = meas
        return self.estimate(meas)

    def estimate(self, meas: Measurement | None = None) -> Estimate:
        """The current estimate (with the lumped force F_L of Eq. 1 if a measurement is given)."""
        z = self._z
        force = math.nan
        if meas is not None:
            force = lumped_force(self.model.array, meas.pressure_1, meas.pressure_2, z[1], z[2])
        return Estimate(float(z[0]), float(z[1]), float(z[2]), float(z[3]), float(force))


def _check(meas: Measurement) -> None:
    if not all(math.isfinite(v) for v in meas[:4]):  # (the supply may be NaN: not measured)
        raise ValueError(f"measurement must be finite, got {meas}")


#: Defaults of the divergence guard (eso_node's ``divergence_threshold`` m, ``divergence_samples``).
DIVERGENCE_THRESHOLD = 0.005
DIVERGENCE_SAMPLES = 20


class DivergenceGuard:
    """Resets the observer when its position estimate has left the measurement (issue 7).

    The observer's position error ``|y - z1_hat|`` after the correction is small in any nominal
    run: it peaks for a few samples at each friction reversal (the friction force swings by twice
    the Coulomb force within milliseconds, a disturbance the observer follows with its bandwidth:
    up to 1.0 mm with the 40 rad/s observer of the ``200hz`` presets, case ``ident``), and no
    level above a tenth of the default threshold is held for the default ``samples`` in any case,
    BSMC or PID (test_observing.py runs them all with this logic). If it stays above
    ``threshold`` for ``samples`` consecutive samples the estimate is no longer
    worth feeding to the controller (an unstable observer, a plant far from the design model):
    :meth:`update` says to reset it from the measurement. A non-finite residual (the estimate
    overflowed), or one above ``IMMEDIATE_FACTOR`` times the threshold (50 mm by default: no
    transient of a working observer comes near it, and an observer that runs away would otherwise
    feed the controller up to ``samples - 1`` absurd estimates first), asks for a reset at once.
    ``episodes`` counts the resets asked for.

    Args:
        threshold: position error above which a sample counts, m.
        samples: consecutive such samples that trigger a reset.
    """

    #: An error this many times the threshold resets the observer on its first sample.
    IMMEDIATE_FACTOR = 10.0

    def __init__(self, *, threshold: float = DIVERGENCE_THRESHOLD, samples: int = DIVERGENCE_SAMPLES) -> None:
        if not (math.isfinite(threshold) and threshold > 0.0):
            raise ValueError(f"divergence threshold must be finite and > 0 m, got {threshold}")
        if int(samples) < 1:
            raise ValueError(f"divergence samples must be >= 1, got {samples}")
        self.threshold = float(threshold)
        self.samples = int(samples)
        self.episodes = 0
        self.reset()

    def reset(self) -> None:
        """Forget the current run of large errors (after the observer was reset)."""
        self.over = 0

    def update(self, residual: float) -> bool:
        """One sample's ``y - z1_hat`` (m); True when the observer must be reset now."""
        if math.isfinite(residual) and abs(residual) <= self.threshold:
            self.over = 0
            return False
        self.over += 1
        if (self.over >= self.samples or not math.isfinite(residual)
                or abs(residual) > self.IMMEDIATE_FACTOR * self.threshold):
            self.over = 0
            self.episodes += 1
            return True
        return False
