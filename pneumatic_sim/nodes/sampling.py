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
from array import array
from dataclasses import dataclass

from pneumatic_control.nodes.guard import FUTURE, OFF_GRID, PAST, grid_offset, window_reason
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


class PublishedSamples:
    """When each recent measurement went out: the plant applies a command only if its stamp is
    the stamp of one of the last ``window`` measurements it published (the plant's stamp gate,
    with the reasons of :mod:`pneumatic_control.nodes.guard`).

    Args:
        grid: the plant's sample grid.
        window: samples back from the newest published one that a command may answer.
    """

    #: Why a command's stamp is refused: off the grid, for a sample not published yet, for one
    #: older than the window, for one whose measurement was not published (an encoder dropout).
    REASONS = (OFF_GRID, FUTURE, PAST, "unpublished")

    def __init__(self, grid: SampleGrid, window: int) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1 sample, got {window}")
        self.grid = grid
        self.window = int(window)
        self.newest = -1  #: newest published sample
        self._at: dict[int, int] = {}

    def published(self, k: int, mono_ns: int) -> None:
        """Measurement ``k`` went out at monotonic ``mono_ns``."""
        self._at[k] = int(mono_ns)
        self.newest = max(self.newest, int(k))
        for j in [j for j in self._at if j < self.newest - self.window]:
            del self._at[j]

    def check(self, stamp_ns: int) -> tuple[int, int] | str:
        """``(sample, monotonic ns it was published)`` a command stamped ``stamp_ns`` answers, or
        why it cannot be applied (one of :attr:`REASONS`)."""
        if self.newest < 0:
            return FUTURE
        offset = grid_offset(stamp_ns, self.grid.stamp(self.newest), self.grid.period_ns)
        reason = window_reason(offset, future=0, past=min(self.window, self.newest))
        if reason is not None:
            return reason
        k = self.newest + offset
        at = self._at.get(k)
        return "unpublished" if at is None else (k, at)


class LatencyHistogram:
    """The distribution of a latency in bounded memory: counts in log-spaced bins, with the exact
    count, minimum and maximum.

    The bins span ``[low, high)`` s, ``bins_per_decade`` to a factor of ten, with one bin below
    ``low`` and one at or above ``high``; memory is fixed at construction (8 bytes a bin: 1,402
    bins, 11 kB, by default), whatever the number of samples. A quantile is the nearest-rank
    sample's bin, read as the bin's geometric centre and bounded by the exact minimum and maximum:
    within :attr:`resolution` (relative; 0.58 % by default) of the exact nearest-rank value for
    values in ``[low, high)``, within ``low`` (absolute) below it, and the exact maximum above it.

    Args:
        low: lower edge of the first regular bin, s (> 0).
        high: upper edge of the last regular bin, s (> ``low``).
        bins_per_decade: bins to a factor of ten (>= 1).
    """

    def __init__(self, *, low: float = 1e-6, high: float = 10.0, bins_per_decade: int = 200) -> None:
        if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low < high):
            raise ValueError(f"need finite 0 < low < high s, got low={low}, high={high}")
        if int(bins_per_decade) != bins_per_decade or bins_per_decade < 1:
            raise ValueError(f"bins_per_decade must be an integer >= 1, got {bins_per_decade}")
        self.low, self.high, self.bins_per_decade = float(low), float(high), int(bins_per_decade)
        self._log_low = math.log10(self.low)
        self._bins = max(1, math.ceil(round(math.log10(self.high / self.low) * self.bins_per_decade, 9)))
        self._counts = array("q", bytes(8 * (self._bins + 2)))  # [0]: < low, [-1]: >= high
        self.count = 0  #: samples added
        self.min = math.inf  #: smallest sample, s (inf while empty)
        self.max = -math.inf  #: largest sample, s (-inf while empty)

    @property
    def resolution(self) -> float:
        """Largest relative error of a quantile within ``[low, high)`` (half a bin in log)."""
        return 10.0 ** (0.5 / self.bins_per_decade) - 1.0

    @property
    def nbytes(self) -> int:
        """Bytes of the bin counts (fixed at construction)."""
        return self._counts.itemsize * len(self._counts)

    def add(self, x: float) -> None:
        """Count one sample, s (finite; ValueError otherwise)."""
        if not math.isfinite(x):
            raise ValueError(f"a latency must be finite, got {x}")
        if x < self.low:
            i = 0
        elif x >= self.high:
            i = self._bins + 1
        else:
            i = min(self._bins, 1 + int((math.log10(x) - self._log_low) * self.bins_per_decade))
        self._counts[i] += 1
        self.count += 1
        if x < self.min:
            self.min = x
        if x > self.max:
            self.max = x

    def quantile(self, q: float) -> float:
        """The nearest-rank ``q`` quantile (``0 <= q <= 1``), s, within :attr:`resolution`
        (see the class docstring); NaN while empty. ``q = 1`` is the exact maximum, ``q = 0`` the
        exact minimum."""
        if not 0.0 <= q <= 1.0:
            raise ValueError(f"q must be in [0, 1], got {q}")
        if self.count == 0:
            return math.nan
        if q >= 1.0:
            return self.max
        if q <= 0.0:
            return self.min
        rank = max(1, int(math.ceil(q * self.count)))
        seen = 0
        for i, n in enumerate(self._counts):
            seen += n
            if seen >= rank:
                break
        if i == 0:
            centre = self.low
        elif i > self._bins:
            centre = self.max
        else:
            centre = 10.0 ** (self._log_low + (i - 0.5) / self.bins_per_decade)
        return min(self.max, max(self.min, centre))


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
        #: s, of every answered command (bounded: a histogram, not the samples)
        self.latency = LatencyHistogram()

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
        self.latency.add(latency)
        rows.append((k, Timing(latency, float(p.late), p.lateness, p.period)))
        return rows

    def latency_percentiles(self) -> tuple[float, float, float]:
        """(p50, p99, max) of the command latency, s (NaN without commands): nearest rank, from
        :attr:`latency`, a histogram (p50 and p99 within its ``resolution``, 0.58 % relative,
        for latencies of 1 us to 10 s; the max exact), so memory does not grow with the run."""
        h = self.latency
        return h.quantile(0.5), h.quantile(0.99), h.quantile(1.0)

    def _lost_row(self, j: int) -> Timing:
        p = self._pending.pop(j)
        self.lost += 1
        self.late += 1
        return Timing(math.nan, 1.0, p.lateness, p.period)

    @property
    def pending(self) -> int:
        """Measurements still waiting for their command."""
        return len(self._pending)
