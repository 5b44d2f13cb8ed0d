"""The plant node's sampling grid and command bookkeeping (pure Python, no rclpy).

The plant samples like a DAQ with a hardware sample clock: measurement ``k`` is stamped
``stamp_k = t_first + k * Ts`` on the node clock, whatever the timer's jitter. If a timer callback
comes so late that later grid instants have passed too, the plant catches up in that callback:
it integrates and publishes every missed sample in order (so the observer still sees one sample
period between measurements; their commands are then late, and counted).

:class:`CommandTracker` matches each ``valve_command`` (stamped with the measurement it answers)
to the publication of that measurement and produces the ``plant/timing`` row of sample ``k``:

* ``command_latency``: s from publishing measurement ``k`` to receiving its command (monotonic
  clock); NaN if the command never came (a later command arrived first);
* ``command_late``: 1.0 if that command had not arrived when the tick of sample ``k + 1`` started;
* ``tick_lateness``: s the timer callback that published ``k`` ran after ``stamp_k``;
* ``tick_period``: s between that callback and the previous one (0 for catch-up samples
  published by the same callback).

A row is final when its command arrives (or a newer one does), so it is emitted then.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from pneumatic_msgs_py.samples import Timing


class SampleGrid:
    """Ideal sampling instants ``t_first + k * period`` (integer ns).

    Args:
        t_first_ns: stamp of sample 0, ns.
        rate_hz: sample rate, Hz.
    """

    def __init__(self, t_first_ns: int, rate_hz: float) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate must be finite and > 0 Hz, got {rate_hz}")
        self.t_first_ns = int(t_first_ns)
        self.period_ns = int(round(1e9 / rate_hz))
        #: sample period, s (exactly ``period_ns`` ns, so stamps and plant time agree).
        self.period = self.period_ns / 1e9

    def stamp(self, k: int) -> int:
        """Stamp of sample ``k``, ns."""
        return self.t_first_ns + k * self.period_ns

    def due(self, now_ns: int) -> int:
        """Index of the newest sample whose instant has passed at ``now_ns`` (-1 before sample 0)."""
        return (int(now_ns) - self.t_first_ns) // self.period_ns

    def index(self, stamp_ns: int) -> int | None:
        """Sample index of a stamp on this grid, or None if it is not a grid instant."""
        k, rem = divmod(int(stamp_ns) - self.t_first_ns, self.period_ns)
        return k if rem == 0 and k >= 0 else None


@dataclass
class _Pending:
    published_ns: int
    lateness: float
    period: float
    late: bool = False


class CommandTracker:
    """Publication time of each measurement, matched to the command that answers it."""

    def __init__(self, *, max_wait: int = 200) -> None:
        #: samples after which a missing command is given up on (reported lost)
        self.max_wait = int(max_wait)
        self._pending: dict[int, _Pending] = {}
        self.answered = 0  #: commands that matched a published measurement
        self.late = 0  #: of those (and the lost ones), how many missed the next tick
        self.lost = 0  #: measurements whose command never came (a newer one came first)
        self.unmatched = 0  #: commands for no pending measurement (duplicates, other graphs)
        self.latencies: list[float] = []  #: s, of every answered command

    def published(self, k: int, published_ns: int, *, lateness: float, period: float) -> None:
        """Measurement ``k`` went out at ``published_ns`` (monotonic ns)."""
        self._pending[k] = _Pending(int(published_ns), float(lateness), float(period))

    def published_at(self, k: int) -> int:
        """Monotonic ns at which measurement ``k`` went out, if it still waits for its command
        (0 otherwise: answered, or given up on)."""
        p = self._pending.get(k)
        return p.published_ns if p is not None else 0

    def tick(self, k: int) -> list[tuple[int, Timing]]:
        """The tick of sample ``k`` started: every command still missing for ``j < k`` is late.

        Returns:
            Rows of samples given up on (no command within ``max_wait`` samples), as lost.
        """
        for j, p in self._pending.items():
            if j < k:
                p.late = True
        old = sorted(j for j in self._pending if j < k - self.max_wait)
        return [(j, self._lost_row(j)) for j in old]

    def received(self, k: int, received_ns: int) -> list[tuple[int, Timing]]:
        """The command for sample ``k`` arrived at ``received_ns`` (monotonic ns).

        Returns:
            The final timing rows ``(sample index, Timing)`` this settles, oldest first: the
            samples before ``k`` whose command is now known to be lost, then ``k`` itself.
            Empty if ``k`` is not pending.
        """
        p = self._pending.pop(k, None)
        if p is None:
            self.unmatched += 1
            return []
        rows = [(j, self._lost_row(j)) for j in sorted(j for j in self._pending if j < k)]
        self.answered += 1
        self.late += int(p.late)
        latency = (received_ns - p.published_ns) / 1e9
        self.latencies.append(latency)
        rows.append((k, Timing(latency, float(p.late), p.lateness, p.period)))
        return rows

    def latency_percentiles(self) -> tuple[float, float, float]:
        """(p50, p99, max) of the command latency, s (NaN without commands)."""
        if not self.latencies:
            return math.nan, math.nan, math.nan
        x = sorted(self.latencies)
        pick = lambda q: x[min(len(x) - 1, int(math.ceil(q * len(x))) - 1)]  # noqa: E731
        return pick(0.5), pick(0.99), x[-1]

    def _lost_row(self, j: int) -> Timing:
        p = self._pending.pop(j)
        self.lost += 1
        self.late += 1
        return Timing(math.nan, 1.0, p.lateness, p.period)

    @property
    def pending(self) -> int:
        """Measurements still waiting for their command."""
        return len(self._pending)


class CommandHold:
    """The valve command the plant holds over each sample interval, with a watchdog.

    Commands are stamped with the sample they answer; the newest one wins (an older one arriving
    late is ignored) and a non-finite one is refused. The plant holds the newest command over
    ``[t_k, t_k+1]``; if the newest command answers a sample more than ``timeout_samples``
    before ``k`` (the controller has stopped answering), the valve goes to ``safe`` (0 V: the
    closed centre of a 5/3 proportional valve, the piston held by the trapped air) until a fresh
    command comes. This is the fail-safe of a valve driver with a command watchdog.

    Args:
        timeout_samples: samples without a fresh command before the watchdog trips (None = never).
        safe: command held while tripped (and before the first command), V.
    """

    def __init__(self, timeout_samples: int | None, *, safe: float = 0.0) -> None:
        if timeout_samples is not None and timeout_samples < 1:
            raise ValueError(f"timeout must be >= 1 sample or None, got {timeout_samples}")
        if not math.isfinite(safe):
            raise ValueError(f"safe command must be finite, got {safe}")
        self.timeout_samples = timeout_samples
        self.safe = float(safe)
        self.reset()

    def reset(self) -> None:
        """Forget every command: hold ``safe`` until the first one."""
        self.voltage, self.index = self.safe, -1
        self.tripped = False
        self.trips = 0  #: times the watchdog tripped
        self.safe_samples = 0  #: intervals held at ``safe`` because of the watchdog
        self.refused = 0  #: non-finite commands refused

    def command(self, k: int, voltage: float) -> bool:
        """A command answering sample ``k`` arrived; True if it is the one now held."""
        if not math.isfinite(voltage):
            self.refused += 1
            return False
        if k <= self.index:
            return False
        self.voltage, self.index = float(voltage), int(k)
        return True

    def held(self, k: int) -> tuple[float, bool]:
        """(command held over ``[t_k, t_k+1]``, V; True if the watchdog tripped just now)."""
        stale = self.timeout_samples is not None and self.index >= 0 and k - self.index > self.timeout_samples
        just = stale and not self.tripped
        self.tripped = stale
        if stale:
            self.trips += int(just)
            self.safe_samples += 1
            return self.safe, just
        return self.voltage, False  # (safe until the first command)
