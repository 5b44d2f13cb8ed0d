"""The plant node's backends: the part of the node that talks to a plant (pure Python, no rclpy).

The node keeps what every plant needs (sample clock, valve safety, stamps, diagnostics, faults)
and steps one backend per tick, chosen by its ``backend`` parameter:

- ``sim`` (default): :class:`pneumatic_sim.plant.Plant`, the simulated cylinder, itself (it has
  the truth the evaluation topics publish);
- ``device``: :class:`DeviceBackend`, a bench's I/O driver opened from a device file
  (:mod:`pneumatic_control.plant.devices`), stepped once per period, no truth.

:class:`DeviceBackend` turns whatever goes wrong at the device into one
:class:`~pneumatic_control.plant.contract.PlantIOError` (a driver's own, any other exception
from it: ``protocol``, a step longer than ``io_timeout`` (default one period): ``timeout``)
after putting the valve in its safe state (the driver's ``safe()``: 0 V written), and latches
it: every later ``step`` refuses until :meth:`DeviceBackend.reopen` has opened the device again. Thread-safe: ``safe()`` may come
from the watchdog or service thread while the sample loop steps.
"""
from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import Any, Callable

from pneumatic_control.plant.contract import PlantIOError, has_split_io, is_device_paced, make_safe
from pneumatic_control.plant.devices import DeviceConfig, load_device, open_device
from pneumatic_msgs_py.samples import Measurement

#: The node's ``backend`` parameter values.
BACKENDS = ("sim", "device")
#: Step durations kept for the diagnostics' percentiles.
STEP_HISTORY = 2000


class DeviceBackend:
    """A device driver as the plant node's backend (see the module docstring).

    Args:
        device_file: path of the device file.
        params: the plant parameters the node's other parts read (``u_max`` is the device's).
        period: the longest I/O time of one step, s (the sample period by default): longer is a
            ``timeout``.
        opener: ``DeviceConfig -> PlantInterface`` (default: the registry's ``open_device``).

    Raises:
        UsageError: the device file is wrong. PlantIOError: the device cannot be opened.
    """

    has_truth = False
    truth = None

    def __init__(self, device_file: str, *, params: Any, period: float,
                 opener: Callable[[DeviceConfig], Any] = open_device) -> None:
        self.cfg = load_device(device_file)
        self.params = params.replace(u_max=self.cfg.valve.u_max_v)
        self.period = float(period)
        self.opener = opener
        self.lock = threading.RLock()
        self.fault: PlantIOError | None = None  #: the latched fault (None: healthy)
        self.faults = 0  #: faults latched
        self.faults_by: dict[str, int] = {}
        self.reopens = 0
        self.step_s: deque[float] = deque(maxlen=STEP_HISTORY)  #: s per step (write + read)
        self.device: Any = None
        self.device = self.opener(self.cfg)
        #: the driver writes the valve and reads the sample in two calls (``write`` / ``read``)
        self.split = has_split_io(self.device)
        #: the device's clock paces the samples (``read`` waits for the device's next one)
        self.device_paced = is_device_paced(self.device)

    @property
    def name(self) -> str:
        return f"{self.cfg.name} ({self.cfg.driver}, {self.cfg.path})"

    def reset(self) -> Measurement:
        return self._guarded(lambda: self.device.reset())

    def step(self, u: float, dt: float) -> Measurement:
        return self._guarded(lambda: self.device.step(u, dt))

    def write(self, u: float) -> None:
        """Write ``u`` V to the valve now (a split driver only; a fault latched as for ``step``)."""
        self._guarded(lambda: self.device.write(u), sample=False)

    def read(self) -> Measurement:
        """The device's sample now (a split driver only)."""
        return self._guarded(lambda: self.device.read())

    def set_params(self, _params: Any) -> None:
        """(A bench's physics cannot be changed: the simulated plant's faults do nothing here.)"""

    def _guarded(self, call: Callable[[], Any], *, sample: bool = True) -> Any:
        with self.lock:
            if self.fault is not None:
                raise self.fault
            t0 = time.perf_counter()
            try:
                meas = call()
                took = time.perf_counter() - t0
                if took > self.period:
                    raise PlantIOError("timeout", f"the device took {took * 1e3:.1f} ms for one "
                                                  f"{'sample' if sample else 'valve write'}, longer than the "
                                                  f"{self.period * 1e3:.1f} ms a step may take "
                                                  "(io_timeout; 0: one sample period)")
                if not sample:
                    return None
                if not all(math.isfinite(v) for v in meas.core()):
                    raise PlantIOError("protocol", f"the driver returned a non-finite sample {tuple(meas)}")
            except PlantIOError as exc:
                self._latch(exc)
                raise
            except Exception as exc:  # noqa: BLE001 - any failure of a driver is a fault, never a crash
                err = PlantIOError("protocol", f"the driver raised {type(exc).__name__}: {exc}")
                self._latch(err)
                raise err from exc
            self.step_s.append(took)
            return meas

    def _latch(self, exc: PlantIOError) -> None:
        make_safe(self.device)
        self.fault = exc
        self.faults += 1
        self.faults_by[exc.reason] = self.faults_by.get(exc.reason, 0) + 1

    def safe(self) -> None:
        """The valve's safe state now (never raises)."""
        with self.lock:
            make_safe(self.device)

    def reopen(self) -> str:
        """Close the device and open it again (the fault cleared on success); returns what was done.

        Raises:
            PlantIOError: the device still cannot be opened or read (the fault stays latched).
        """
        with self.lock:
            self.close()
            try:
                self.device = self.opener(self.cfg)
                self.device.reset()
            except PlantIOError as exc:
                self.fault = exc
                raise
            except Exception as exc:  # noqa: BLE001
                self.fault = PlantIOError("protocol", f"reopening: {type(exc).__name__}: {exc}")
                raise self.fault from exc
            was, self.fault = self.fault, None
            self.reopens += 1
            return f"device {self.cfg.name} reopened" + (f" after {was.reason}" if was is not None else "")

    def close(self) -> None:
        """Valve safe, device released (never raises)."""
        with self.lock:
            dev, self.device = self.device, None
            if dev is None:
                return
            close = getattr(dev, "close", None)
            try:
                if close is not None:
                    close()
                else:
                    make_safe(dev)
            except Exception:  # noqa: BLE001
                pass

    def summary(self) -> str:
        """The backend's account for the plant's summary line: I/O faults, reopens and the time the
        driver's step took per sample (ms; write the command, read the sample: a device-paced
        board's step includes the wait for its next sample) over the last samples kept."""
        p50, p99 = (1e3 * x for x in self.step_percentiles())
        return (f"device: {self.faults} I/O faults, {self.reopens} reopens, driver step p50 {p50:.3f} ms, "
                f"p99 {p99:.3f} ms over its last {len(self.step_s)} samples")

    def step_percentiles(self) -> tuple[float, float]:
        """(p50, p99) of the recent steps' I/O time, s (NaN before the first)."""
        if not self.step_s:
            return math.nan, math.nan
        xs = sorted(self.step_s)
        return xs[len(xs) // 2], xs[min(len(xs) - 1, int(0.99 * len(xs)))]
