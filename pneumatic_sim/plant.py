"""The simulated plant, one sample at a time (what ``plant_node`` wraps).

:class:`Plant` integrates :func:`pneumatic_sim.dynamics.dynamics` over each sample with the valve
voltage held (zero-order hold) and returns what the data acquisition would report: the encoder
position quantised to its lines (200 lines per inch, optionally x4), the chamber pressures with
seeded Gaussian sensor noise, and the voltage it applied.
"""
from __future__ import annotations

import math

import numpy as np

from pneumatic_msgs_py.samples import Measurement, Truth
from pneumatic_sim import dynamics as dyn
from pneumatic_sim.errors import PlantError
from pneumatic_sim.params import PlantParams

#: RK4 sub-steps per sample by default: 5 ms / 8 = 0.625 ms (convergence: test_dynamics.py, bench).
DEFAULT_SUBSTEPS = 8
#: Pressure noise is drawn in blocks of this many samples from one numpy Generator, so a Plant and
#: the offline simulator with the same seed see the same noise sequence.
NOISE_BLOCK = 4096


def noise_stream(seed: int, n: int) -> np.ndarray:
    """The first ``n`` (2,) standard-normal pressure-noise draws of ``seed``: shape (n, 2)."""
    return np.random.default_rng(seed).standard_normal((n, 2))


class Plant:
    """Cylinder + valve + sensors, advanced one sample at a time.

    Args:
        params: plant parameters.
        seed: seed of the pressure-sensor noise.
        substeps: RK4 sub-steps per sample.
    """

    def __init__(self, params: PlantParams, *, seed: int = 0, substeps: int = DEFAULT_SUBSTEPS) -> None:
        if substeps < 1:
            raise PlantError(f"substeps must be >= 1, got {substeps}")
        self.params = params
        self.substeps = int(substeps)
        self._P = params.to_array()
        self._x = np.zeros(dyn.N_STATES)
        self._dx = np.zeros(dyn.N_STATES)
        self._work = np.zeros((6, dyn.N_STATES))
        self.seed = int(seed)
        self.reset()

    def reset(self, *, y0: float | None = None, seed: int | None = None) -> Measurement:
        """Back to rest at ``y0`` (default ``params.initial_position``), valve centred, t = 0.

        Returns:
            The measurement at t = 0.
        """
        p = self.params
        y0 = p.initial_position if y0 is None else float(y0)
        if not math.isfinite(y0) or abs(y0) > p.half_stroke:
            raise PlantError(f"y0 must be finite and within +-{p.half_stroke} m, got {y0}")
        if seed is not None:
            self.seed = int(seed)
        p1, p2 = dyn.equilibrium_pressures(self._P, y0)
        self._x[:] = (y0, 0.0, p1, p2, 0.0, 0.0)
        self.t = 0.0
        self.k = 0
        self._u = 0.0
        self._rng = np.random.default_rng(self.seed)
        self._noise = self._rng.standard_normal((NOISE_BLOCK, 2))
        self._noise_i = 0
        self.measurement = self._measure()
        return self.measurement

    def set_params(self, params: PlantParams) -> None:
        """Change the parameters mid-run, keeping the state (a supply-pressure or load step of
        fault injection); the next :meth:`step` integrates with them."""
        self.params = params
        self._P = params.to_array()

    def step(self, u: float, dt: float) -> Measurement:
        """Hold the valve voltage ``u`` (V, saturated to +-u_max) for ``dt`` seconds.

        Returns:
            The measurement at the end of the interval.

        Raises:
            PlantError: ``u`` is not finite or ``dt <= 0``.
        """
        if not math.isfinite(u):
            raise PlantError(f"valve voltage must be finite, got {u}")
        if not (dt > 0.0 and math.isfinite(dt)):
            raise PlantError(f"dt must be finite and > 0, got {dt}")
        umax = self.params.u_max
        self._u = min(max(float(u), -umax), umax)
        dyn.rk4_sample(self.t, self._x, self._u, dt, self.substeps, self._P, self._work)
        self.k += 1
        self.t = self.k * dt if self.k * dt - self.t - dt < 1e-12 else self.t + dt
        self.measurement = self._measure()
        return self.measurement

    def _measure(self) -> Measurement:
        p = self.params
        if self._noise_i == NOISE_BLOCK:
            self._noise = self._rng.standard_normal((NOISE_BLOCK, 2))
            self._noise_i = 0
        n1, n2 = self._noise[self._noise_i]
        self._noise_i += 1
        x = self._x
        s = p.pressure_noise_std
        return Measurement(
            position=dyn.quantize(x[0], p.encoder_resolution),
            pressure_1=float(x[2] + s * n1),
            pressure_2=float(x[3] + s * n2),
            applied_voltage=self._u,
            supply_pressure=float(p.supply_pressure),  # (the supply sensor: the true supply)
        )

    @property
    def state(self) -> tuple[float, ...]:
        """(y m, v m/s, p1 Pa, p2 Pa, spool V, spool rate V/s)."""
        return tuple(float(v) for v in self._x)

    @property
    def truth(self) -> Truth:
        """True state at :attr:`t`, with the acceleration, friction and load forces."""
        x = self._x
        dyn.dynamics(self.t, x, self._u, self._P, self._dx)
        f_load = dyn.load_force(self.t, self._P)
        f_ext = dyn.pressure_force(x[2], x[3], self._P) - f_load
        ff, _ = dyn.friction_and_accel(x[1], f_ext, self._P)
        return Truth(position=float(x[0]), velocity=float(x[1]), acceleration=float(self._dx[1]),
                     pressure_1=float(x[2]), pressure_2=float(x[3]), spool=float(x[4]),
                     friction_force=float(ff), load_force=float(f_load))
