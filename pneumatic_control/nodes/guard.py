"""Input guards of the 200 Hz subscriptions (pure Python, no rclpy): nothing crashes, nothing latches.

Every message a node takes from the graph goes through two checks before it reaches the node's
logic; whatever fails is dropped, counted by reason, and logged at most once per second per reason
(:class:`DropLog`).

1. **Decode** (:func:`check_message`, :meth:`GuardedInput.take`): the layout of the topic contract
   (labels exactly ``topic.fields``, as many values as labels), finite values, and a sane stamp
   (``sec >= 0``, ``0 <= nanosec < 1e9``). Reasons: :data:`LABELS`, :data:`LENGTH`,
   :data:`NON_FINITE`, :data:`BAD_STAMP`.
2. **Stamp gate** (:class:`StampGate`): the stamps of one input stream lie on the sample grid and
   advance one sample at a time. The gate learns the grid from the stream itself (nodes downstream
   of the plant have no grid of their own; stamps are on the plant's clock, so replays and
   ``use_sim_time`` work unchanged):

   * the first message is accepted at once (a nominal run is unchanged: the observer starts from
     the plant's first sample, as offline);
   * a message exactly one period after the newest accepted one is accepted (``event`` "next");
   * once the stream is established (``confirm`` consecutive samples) and alive (fewer than
     ``confirm`` messages dropped since its newest accepted one), a message at or up to ``past``
     samples before the newest accepted one is dropped (:data:`PAST`; a duplicate or a second
     publisher of the same stream);
   * anything else -- off the grid (:data:`OFF_GRID`), more than one sample ahead (:data:`FUTURE`),
     further back than ``past`` (:data:`PAST`) -- is dropped *and* starts a candidate chain. A chain
     is extended by a message exactly one period after its last one, and thrown away as soon as
     the current stream delivers again (so a live stream is never taken over, and one stray
     message never counts). The chain takes over -- the message is accepted with ``event`` "gap"
     (same grid, forward, of an established stream: samples were lost, e.g. the node was stopped)
     or "restart" (a new time base: the plant restarted, a bag is replayed, or the stream's first
     message was bogus) -- once it is long enough: 2 messages for a gap
     of at most ``window`` samples, else ``confirm`` (default 3), or ``run + 1`` if the current
     stream itself has only ``run`` consecutive samples so far (a bogus *first* message is replaced
     by the real stream after 2 samples, the real stream once established needs ``confirm``).

   So one bad message affects at most the sample it claims (and only if it is the very first);
   a real restart is followed within ``confirm`` samples (``2 * confirm`` if the new stream repeats
   stamps the old one had just delivered: a bag replayed twice), counted (``gate.gaps``,
   ``gate.restarts``) and reported; a node that takes ``event`` "gap" / "restart" re-initialises
   (observer reset, matcher cleared).

Use in a node (one :class:`GuardedInput` per subscription, one :class:`DropLog` per node)::

    self.drops = DropLog(self.get_logger().warning)
    self.meas_in = GuardedInput(tp.MEASUREMENT, self.drops, gate=StampGate(period_ns))
    ...
    def on_measurement(self, msg):
        got = self.meas_in.take(msg)          # None: dropped (counted and logged by DropLog)
        if got is None:
            return
        stamp_ns, meas, event = got           # event: "first" | "next" | "gap" | "restart"

A node that owns the grid (plant_node and ``valve_command``) passes ``gate=None`` and checks the
stamp against its own sample with :func:`grid_offset` / :func:`window_reason`, recording a drop
with ``drops.drop(topic_name, reason, detail)``.

Counters for ``/diagnostics``: ``drops.counts`` ({reason: n}), ``drops.total``, and per gate
``accepted``, ``gaps``, ``restarts``.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable, NamedTuple, Sequence

from pneumatic_msgs_py import cdr

#: Drop reasons (also the keys of ``DropLog.counts`` and of the nodes' diagnostics).
LABELS = "labels"  #: names differ from the contract's labels
LENGTH = "length"  #: as many names as values, and as the contract, not the case
NON_FINITE = "non_finite"  #: NaN or infinite value
BAD_STAMP = "bad_stamp"  #: negative seconds or nanoseconds outside [0, 1e9)
OFF_GRID = "off_grid"  #: not a whole number of sample periods from the stream's stamps
FUTURE = "future"  #: more than one sample ahead of the stream (not confirmed by the next ones)
PAST = "past"  #: at or before the newest accepted sample (duplicate, stale or a second publisher)
REASONS = (LABELS, LENGTH, NON_FINITE, BAD_STAMP, OFF_GRID, FUTURE, PAST)

#: Events of an accepted message.
FIRST, NEXT, GAP, RESTART = "first", "next", "gap", "restart"


def check_message(fields: Sequence[str] | None, sec: int, nanosec: int, names: Sequence[str],
                  values: Sequence[float], *, allow_non_finite: bool = False,
                  optional: Sequence[str] = (), legacy: Sequence[Sequence[str]] = ()) -> str | None:
    """Reason to drop a ``JointState``-style sample, or None if it is well formed.

    Args:
        fields: the contract's labels in wire order (None: labels vary, only counts are checked).
        sec, nanosec: ``header.stamp``.
        names, values: ``name`` and ``position`` of the message.
        allow_non_finite: accept NaN / inf values (topics that use NaN for "none").
        optional: labels whose value may be NaN / inf (``Topic.optional``: "not measured").
        legacy: older label sets also accepted (``Topic.legacy``: the missing fields are NaN).
    """
    if len(names) != len(values):
        return LENGTH
    if fields is not None and tuple(names) != tuple(fields):
        if tuple(names) not in {tuple(old) for old in legacy}:
            return LENGTH if len(names) != len(fields) else LABELS
    if not (0 <= sec and 0 <= nanosec < 1_000_000_000):
        return BAD_STAMP
    if not allow_non_finite and not all(map(math.isfinite, values)):
        if not optional or not all(math.isfinite(v) for n, v in zip(names, values) if n not in optional):
            return NON_FINITE
    return None


def grid_offset(stamp_ns: int, anchor_ns: int, period_ns: int, *, tolerance_ns: int = 0) -> int | None:
    """Whole sample periods from ``anchor_ns`` to ``stamp_ns`` (negative: before), or None when the
    stamp is further than ``tolerance_ns`` from every grid instant."""
    n, rem = divmod(int(stamp_ns) - int(anchor_ns), int(period_ns))
    if rem <= tolerance_ns:
        return n
    if period_ns - rem <= tolerance_ns:
        return n + 1
    return None


def window_reason(offset: int | None, *, future: int, past: int) -> str | None:
    """:data:`OFF_GRID`, :data:`FUTURE` (``offset > future``), :data:`PAST` (``offset < -past``) or
    None (within the window) for a stamp ``offset`` samples from the node's current sample."""
    if offset is None:
        return OFF_GRID
    if offset > future:
        return FUTURE
    if offset < -past:
        return PAST
    return None


class DropLog:
    """Dropped inputs by reason, with at most one log line per ``interval`` s per reason.

    Args:
        log: called with each line that is due (a logger's ``warning``); None: count only.
        interval: least time between two lines of one reason, s.
        clock: monotonic time source, s (tests pass a fake one).
    """

    def __init__(self, log: Callable[[str], Any] | None = None, *, interval: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (math.isfinite(interval) and interval >= 0.0):
            raise ValueError(f"interval must be finite and >= 0 s, got {interval}")
        self.log = log
        self.interval = float(interval)
        self.clock = clock
        self.counts: dict[str, int] = {}  #: reason -> messages dropped
        self._last: dict[str, float] = {}  #: reason -> time of its last line
        self._quiet: dict[str, int] = {}  #: reason -> drops since its last line

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def describe(self, noun: str = "dropped") -> str:
        """``"N <noun>"``, then the count of each reason, for a node's summary line:
        ``"3 inputs dropped (future 1, labels 2)"``."""
        by_reason = ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items()))
        return f"{self.total} {noun}" + (f" ({by_reason})" if by_reason else "")

    def drop(self, topic: str, reason: str, detail: str = "") -> str | None:
        """Count one dropped message; returns (and logs) the line if one is due."""
        self.counts[reason] = self.counts.get(reason, 0) + 1
        return self.note(reason, f"{topic}: message dropped ({reason})" + (f": {detail}" if detail else ""))

    def drop_value(self, topic: str, label: str, reason: str, detail: str = "") -> str | None:
        """Count one value dropped from a message that is kept (an optional field such as the
        measured supply pressure); returns (and logs) the line if one is due."""
        self.counts[reason] = self.counts.get(reason, 0) + 1
        return self.note(reason, f"{topic}: {label} dropped ({reason}), the message kept"
                         + (f": {detail}" if detail else ""))

    def note(self, key: str, line: str) -> str | None:
        """Log ``line`` unless a line of ``key`` went out less than ``interval`` s ago (those are
        counted and mentioned in the next line)."""
        now = self.clock()
        last = self._last.get(key)
        if last is not None and now - last < self.interval:
            self._quiet[key] = self._quiet.get(key, 0) + 1
            return None
        quiet = self._quiet.pop(key, 0)
        if quiet:
            line += f" (and {quiet} more since the last line)"
        self._last[key] = now
        if self.log is not None:
            self.log(line)
        return line


class StampGate:
    """Admits the stamps of one input stream on its sample grid (see the module docstring).

    Args:
        period_ns: sample period, ns (``round(1e9 / rate_hz)``, as the plant's grid).
        window: largest forward gap (samples) confirmed by 2 messages; larger jumps need ``confirm``.
        past: messages up to this many samples before the newest accepted one of an established
            stream are plain drops (never a candidate for a new time base).
        confirm: consecutive messages a new time base needs before it replaces the current one.
        tolerance_ns: distance from a grid instant still taken as on the grid, ns.
        max_candidates: candidate chains kept at once (the oldest goes first).
    """

    def __init__(self, period_ns: int, *, window: int = 100, past: int = 100, confirm: int = 3,
                 tolerance_ns: int = 0, max_candidates: int = 4) -> None:
        if int(period_ns) <= 0:
            raise ValueError(f"period must be > 0 ns, got {period_ns}")
        if confirm < 2 or window < 1 or past < 0 or max_candidates < 1:
            raise ValueError(f"need confirm >= 2, window >= 1, past >= 0, max_candidates >= 1; got "
                             f"confirm={confirm}, window={window}, past={past}, max_candidates={max_candidates}")
        if not 0 <= tolerance_ns < period_ns / 2:
            raise ValueError(f"tolerance must be in [0, period/2) ns, got {tolerance_ns}")
        self.period_ns = int(period_ns)
        self.window, self.past, self.confirm = int(window), int(past), int(confirm)
        self.tolerance_ns = int(tolerance_ns)
        self.max_candidates = int(max_candidates)
        self.reset()

    def reset(self) -> None:
        """Forget the stream: the next message is accepted as the first."""
        self.anchor: int | None = None  #: newest accepted stamp, ns
        self.run = 0  #: consecutive samples of the current stream (capped at ``confirm``)
        self._chains: list[list[int]] = []  # [last stamp, length, 1 if a gap of the current grid]
        self.misses = 0  #: messages dropped since the newest accepted one
        self.accepted = self.gaps = self.restarts = 0

    def admit(self, stamp_ns: int) -> tuple[str | None, str | None]:
        """``(event, None)`` if the message is accepted, ``(None, reason)`` if it is dropped."""
        s = int(stamp_ns)
        if self.anchor is None:
            return self._accept(s, FIRST, 1), None
        n = grid_offset(s, self.anchor, self.period_ns, tolerance_ns=self.tolerance_ns)
        if n == 1:
            self._chains.clear()  # the current stream is alive: no take-over
            return self._accept(s, NEXT, min(self.run + 1, self.confirm)), None
        if n is not None and -self.past <= n <= 0 and self.run >= self.confirm and self.misses < self.confirm:
            self.misses += 1
            return None, PAST  # (an established, live stream: a duplicate or a second publisher)
        self.misses += 1
        reason = OFF_GRID if n is None else (FUTURE if n > 0 else PAST)
        gap = n is not None and 1 < n <= self.window
        chain = self._extend(s, n is not None and n > 1)
        need = 2 if gap else min(self.confirm, self.run + 1)
        if chain[1] >= need:
            self._chains.clear()
            # a gap only of an established stream: replacing an unconfirmed start is a restart
            event = GAP if chain[2] and self.run >= self.confirm else RESTART
            self.gaps += event == GAP
            self.restarts += event == RESTART
            return self._accept(s, event, min(chain[1], self.confirm)), None
        return None, reason

    def _extend(self, s: int, forward: bool) -> list[int]:
        for c in self._chains:
            if grid_offset(s, c[0], self.period_ns, tolerance_ns=self.tolerance_ns) == 1:
                c[0], c[1] = s, c[1] + 1
                return c
        c = [s, 1, int(forward)]
        self._chains.append(c)
        if len(self._chains) > self.max_candidates:
            del self._chains[0]
        return c

    def _accept(self, s: int, event: str, run: int) -> str:
        self.anchor, self.run, self.misses = s, run, 0
        self.accepted += 1
        return event


class Taken(NamedTuple):
    """One accepted message."""

    stamp_ns: int
    row: Any  #: the topic's NamedTuple (or {label: value} for topics whose labels vary)
    event: str  #: "first", "next", "gap" or "restart" (see :class:`StampGate`); "" without a gate


class GuardedInput:
    """Decode + stamp gate of one subscription.

    Args:
        topic: the contract entry (:class:`pneumatic_msgs_py.topics.Topic`: ``name``, ``fields``,
            ``row``; duck-typed, so this module needs no rclpy).
        drops: the node's drop counter.
        gate: the stream's stamp gate (None: no gate, e.g. the plant checks its own grid).
        allow_non_finite: accept NaN / inf values.
    """

    def __init__(self, topic: Any, drops: DropLog, *, gate: StampGate | None = None,
                 allow_non_finite: bool = False) -> None:
        self.topic = topic
        self.drops = drops
        self.gate = gate
        self.allow_non_finite = bool(allow_non_finite)
        self.fields = tuple(topic.fields) if getattr(topic, "row", None) is not None else None
        self.optional = tuple(getattr(topic, "optional", ()))
        self.legacy = tuple(getattr(topic, "legacy", ()))

    def take(self, msg: Any) -> Taken | None:
        """The sample of ``msg``, or None if it was dropped: a ``sensor_msgs/JointState``, or its
        serialized bytes (a subscription with ``raw=True``; :mod:`pneumatic_msgs_py.cdr` reads
        the contract's own layout directly and deserializes anything else)."""
        try:
            fast = None
            if isinstance(msg, (bytes, bytearray, memoryview)):
                fast = cdr.unpack(self.fields, msg) if self.fields is not None else None
                if fast is None:
                    msg = cdr.deserialize(self.topic, msg)
            if fast is not None:
                (sec, nanosec, values), names = fast, self.fields
                # (the contract's own layout: labels and lengths are the contract's by construction)
                reason = (None if 0 <= nanosec < 1_000_000_000 and sec >= 0
                          and (self.allow_non_finite or all(map(math.isfinite, values))) else
                          check_message(None, sec, nanosec, names, values, allow_non_finite=self.allow_non_finite,
                                        optional=self.optional))
            else:
                sec, nanosec = int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)
                names, values = msg.name, msg.position
                reason = check_message(self.fields, sec, nanosec, names, values,
                                       allow_non_finite=self.allow_non_finite, optional=self.optional,
                                       legacy=self.legacy)
        except (AttributeError, TypeError, ValueError) as exc:  # not a JointState at all
            self.drops.drop(self.topic.name, LENGTH, f"unreadable: {exc}")
            return None
        stamp = sec * 1_000_000_000 + nanosec
        if reason is not None:
            self.drops.drop(self.topic.name, reason, _detail(reason, stamp, names, values, self.fields))
            return None
        event = ""
        if self.gate is not None:
            event, reason = self.gate.admit(stamp)
            if event is None:
                self.drops.drop(self.topic.name, reason, f"stamp {stamp} ns, newest accepted "
                                f"{self.gate.anchor} ns")
                return None
            if event in (GAP, RESTART):
                self.drops.note(event, f"{self.topic.name}: stream {event} at stamp {stamp} ns "
                                f"(confirmed by {self.gate.run} samples)")
        if self.fields is None:
            row: Any = dict(zip(names, values))
        elif len(values) == len(self.fields):
            row = self.topic.row(*values)
        else:  # (a legacy label set: the fields it lacks are NaN)
            row = self.topic.row(*values, *[math.nan] * (len(self.fields) - len(values)))
        return Taken(stamp, row, event)


def _detail(reason: str, stamp: int, names: Sequence[str], values: Sequence[float],
            fields: Sequence[str] | None) -> str:
    if reason == LABELS:
        return f"labels {list(names)}, expected {list(fields or ())}"
    if reason == LENGTH:
        return f"{len(names)} names, {len(values)} values" + (f", expected {len(fields)}" if fields else "")
    if reason == NON_FINITE:
        return f"values {list(values)}"
    return f"stamp {stamp} ns"
