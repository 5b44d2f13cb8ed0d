"""Node health on ``/diagnostics``, after the conventions of ros/diagnostics ``diagnostic_updater``
(not on PyPI; this is the small part the nodes need).

Pure part (no rclpy): :class:`Status` (what a task reports: level, message, key/values),
:class:`InputMonitor` (rate, silence, QoS deadline / liveliness events of one 200 Hz input) and
:class:`InputsTask` (the ``inputs`` task every node has). ROS part: :class:`Updater`.

Conventions kept from ``diagnostic_updater``:

* one ``diagnostic_msgs/DiagnosticStatus`` per node and task, named ``"<node fully qualified
  name>: <task>"`` (e.g. ``/cyl_a/controller_node: control``), with ``hardware_id``;
* levels OK / WARN / ERROR / STALE (0..3); a task that sets nothing reports ERROR "No message was
  set"; a task that raises reports ERROR with the exception (the node keeps running);
* key/values are strings; a number's unit is in its key, as ``FrequencyStatus`` does
  (``"rate (Hz)"``, ``"residual max (m)"``);
* published as a ``diagnostic_msgs/DiagnosticArray`` on the absolute topic ``/diagnostics``
  (:data:`pneumatic_msgs_py.topics.DIAGNOSTICS`) once per ``period`` (1 s), plus once when a task
  is added ("Node starting up").

A task whose level changes is logged once per episode (into WARN / ERROR, and back to OK), so a
controller that gets no estimates says so in its log as well as on ``/diagnostics``.

Differences: the timer runs on the **steady clock** (the 1 Hz report is for humans; it works with
and without ``/clock`` / ``use_sim_time``) and in the node's ordinary callback group (served by the
executor thread, never by the 200 Hz loop).

Use in a node::

    self.diag = Updater(self, hardware_id="pneumatic cylinder /cyl_a")
    self.meas_health = InputMonitor("measurement", rate_hz=200.0)
    self.diag.add("inputs", InputsTask([self.meas_health], self.drops, {"measurement": gate}))
    ...
    self.meas_health.tick()                     # on each accepted message (200 Hz path)
    self.create_subscription(..., callback_group=HotGroup(),   # the HotLoop also serves its
                             event_callbacks=self.meas_health.event_callbacks())  # QoS events

A task callback gets a :class:`Status` and fills it: ``st.summary(WARN, "...")``,
``st.merge(ERROR, "...")`` (keeps the worst level), ``st.add("rate (Hz)", 199.8)``.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable, Mapping, Sequence

OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


class Status:
    """What one task reports (the ``DiagnosticStatusWrapper`` of diagnostic_updater)."""

    def __init__(self, name: str = "", hardware_id: str = "") -> None:
        self.name = name
        self.hardware_id = hardware_id
        self.level = ERROR
        self.message = "No message was set"
        self.values: list[tuple[str, str]] = []
        self._set = False

    def summary(self, level: int, message: str) -> None:
        """Set the level and message."""
        if level not in LEVEL_NAMES:
            raise ValueError(f"level must be one of {sorted(LEVEL_NAMES)}, got {level!r}")
        self.level, self.message, self._set = int(level), str(message), True

    def merge(self, level: int, message: str) -> None:
        """Raise the level to ``level`` if higher; the messages of the worst level are joined."""
        if not self._set or level > self.level:
            self.summary(level, message)
        elif level == self.level and message:
            self.message = f"{self.message}; {message}" if self.message else message

    def add(self, key: str, value: Any) -> None:
        """One key/value (the unit belongs in the key: ``"rate (Hz)"``)."""
        self.values.append((str(key), _text(value)))

    def get(self, key: str) -> str | None:
        return next((v for k, v in self.values if k == key), None)


def run_task(name: str, fn: Callable[[Status], Any], hardware_id: str) -> Status:
    """``fn`` filled into a fresh :class:`Status` (ERROR if it raised or set nothing)."""
    st = Status(name, hardware_id)
    try:
        fn(st)
    except Exception as exc:  # a broken task must not take the node down: report it
        st.summary(ERROR, f"task failed: {type(exc).__name__}: {exc}")
    return st


class InputMonitor:
    """Rate and silence of one 200 Hz input, and its QoS events.

    Args:
        topic: topic name (for messages).
        rate_hz: expected rate, Hz.
        tolerance: relative rate deviation still OK.
        silent_after: s without a message after which the input is silent (ERROR).
        clock: monotonic time source, s.
    """

    def __init__(self, topic: str, *, rate_hz: float, tolerance: float = 0.1, silent_after: float = 0.5,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate must be finite and > 0 Hz, got {rate_hz}")
        self.topic = topic
        self.rate_hz = float(rate_hz)
        self.tolerance = float(tolerance)
        self.silent_after = float(silent_after)
        self.clock = clock
        self.count = 0  #: messages accepted
        self.last: float | None = None  #: clock time of the newest one
        self.deadline_missed = 0  #: QoS deadline events (no message within the deadline)
        self.liveliness_lost = 0  #: times a publisher of the topic lost its liveliness
        self.alive_publishers: int | None = None  #: from the latest liveliness event
        self._window = (self.clock(), 0)  # (start, count at start) of the current rate window

    def tick(self) -> None:
        """One message accepted (called in the 200 Hz path: keep it cheap)."""
        self.count += 1
        self.last = self.clock()

    def on_deadline(self, info: Any = None) -> None:
        # (the status accumulates until taken: the HotLoop polls events every 0.1 s)
        self.deadline_missed += max(1, int(getattr(info, "total_count_change", 1)))

    def on_liveliness(self, info: Any) -> None:
        lost = int(getattr(info, "not_alive_count_change", 0))
        self.liveliness_lost += max(0, lost)
        self.alive_publishers = int(getattr(info, "alive_count", 0))

    def event_callbacks(self) -> Any:
        """``SubscriptionEventCallbacks`` counting this input's deadline and liveliness events."""
        from rclpy.event_handler import SubscriptionEventCallbacks

        return SubscriptionEventCallbacks(deadline=self.on_deadline, liveliness=self.on_liveliness)

    def silent_for(self) -> float | None:
        """s since the newest message (None before the first)."""
        return None if self.last is None else self.clock() - self.last

    def rate(self) -> float:
        """Messages per second since the previous call (the report period), Hz."""
        now = self.clock()
        t0, n0 = self._window
        self._window = (now, self.count)
        return (self.count - n0) / (now - t0) if now > t0 else math.nan


class InputsTask:
    """The ``inputs`` task of a node: rate, silence and QoS events of each input, drops by reason,
    gaps and restarts of the stamp gates.

    Level: OK when every input comes at its rate; WARN on a rate off by more than the tolerance,
    or when dropped messages, lost liveliness, gaps or restarts went up since the previous report
    (QoS deadline misses are counted, not warned about: every stall of the host longer than the
    deadline is one); ERROR when an input is silent while the ``primary`` one (the node's trigger,
    e.g. ``measurement``) comes, or the primary input stopped after it had come. Before the first
    message of the primary input the node is idle: OK "waiting for the first ...".

    Args:
        inputs: the node's inputs (the first is the primary one).
        drops: the node's :class:`~pneumatic_control.nodes.guard.DropLog` (``counts``, ``total``).
        gates: ``{label: StampGate}`` (``gaps``, ``restarts``).
        real_time: whether the node runs on wall-clock time (False on ``use_sim_time``: a
            lockstep graph runs as fast as it can, so the rate is not checked; silence still is).
    """

    def __init__(self, inputs: Sequence[InputMonitor], drops: Any = None,
                 gates: Mapping[str, Any] | None = None, *,
                 real_time: Callable[[], bool] = lambda: True) -> None:
        if not inputs:
            raise ValueError("at least one input is needed")
        self.real_time = real_time  # False on simulated time: the wall-clock rate means nothing
        self.inputs = list(inputs)
        self.drops = drops
        self.gates = dict(gates or {})
        self._prev: dict[str, int] = {}

    def __call__(self, st: Status) -> None:
        prim = self.inputs[0]
        st.summary(OK, "inputs at their rate" if prim.last is not None else f"waiting for the first {prim.topic}")
        prim_on = prim.last is not None and prim.silent_for() <= prim.silent_after
        for m in self.inputs:
            rate, silent = m.rate(), m.silent_for()
            st.add(f"{m.topic} rate (Hz)", rate)
            st.add(f"{m.topic} messages", m.count)
            st.add(f"{m.topic} silent (s)", math.nan if silent is None else silent)
            st.add(f"{m.topic} deadline missed", m.deadline_missed)
            st.add(f"{m.topic} liveliness lost", m.liveliness_lost)
            if m is prim and m.last is not None and not prim_on:
                st.merge(ERROR, f"no {m.topic} for {silent:.3g} s")
            elif m is not prim and prim_on and (silent is None or silent > m.silent_after):
                st.merge(ERROR, f"no {m.topic} " + ("yet" if silent is None else f"for {silent:.3g} s")
                         + f" while {prim.topic} comes")
            elif (m is prim or prim_on) and m.last is not None and math.isfinite(rate) \
                    and abs(rate / m.rate_hz - 1.0) > m.tolerance and self.real_time():
                st.merge(WARN, f"{m.topic} at {rate:.4g} Hz (expected {m.rate_hz:g} Hz)")
        for name, gate in self.gates.items():
            st.add(f"{name} gaps", gate.gaps)
            st.add(f"{name} restarts", gate.restarts)
        if self.drops is not None:
            st.add("dropped inputs", self.drops.total)
            for reason, n in sorted(self.drops.counts.items()):
                st.add(f"dropped ({reason})", n)
        self._warn_on_increase(st)

    def _warn_on_increase(self, st: Status) -> None:
        now = {"dropped inputs": self.drops.total if self.drops is not None else 0}
        for m in self.inputs:  # (deadline misses are counted, not warned about: every stall
            now[f"{m.topic} liveliness lost"] = m.liveliness_lost  # of the host > 25 ms is one)
        for name, gate in self.gates.items():
            now[f"{name} gaps or restarts"] = gate.gaps + gate.restarts
        risen = [k for k, v in now.items() if v > self._prev.get(k, 0)]
        self._prev = now
        if risen:
            st.merge(WARN, "since the last report: " + ", ".join(risen))


class Updater:
    """Publishes the node's tasks on ``/diagnostics`` every ``period`` s (steady clock).

    Args:
        node: the rclpy node.
        hardware_id: ``hardware_id`` of every status (``"none"`` for a device without one).
        period: s between two reports.
    """

    def __init__(self, node: Any, *, hardware_id: str, period: float = 1.0) -> None:
        from rclpy.clock import Clock, ClockType

        from pneumatic_msgs_py import topics as tp

        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period must be finite and > 0 s, got {period}")
        self.node = node
        self.hardware_id = hardware_id or "none"
        self.prefix = node.get_fully_qualified_name()
        self.tasks: list[tuple[str, Callable[[Status], Any]]] = []
        self.pub = node.create_publisher(tp.DIAGNOSTICS.msg_type, tp.DIAGNOSTICS.name, tp.DIAGNOSTICS.qos)
        self.timer = node.create_timer(period, self.update, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.published = 0
        self._levels: dict[str, int] = {}

    def add(self, task: str, fn: Callable[[Status], Any]) -> None:
        """Add a task; publishes it once at once with OK "Node starting up"."""
        self.tasks.append((task, fn))
        st = Status(task, self.hardware_id)
        st.summary(OK, "Node starting up")
        self.publish([st])

    def statuses(self) -> list[Status]:
        return [run_task(name, fn, self.hardware_id) for name, fn in self.tasks]

    def update(self) -> None:
        """Run every task and publish the results (the timer's callback); a task whose level
        changed is logged once (one line per episode: into WARN / ERROR, and back to OK)."""
        statuses = self.statuses()
        for st in statuses:
            before = self._levels.get(st.name, OK)
            self._levels[st.name] = st.level
            if st.level != before and st.level in (WARN, ERROR):
                self.node.get_logger().warning(f"{st.name}: {LEVEL_NAMES[st.level]}: {st.message}")
            elif st.level == OK and before in (WARN, ERROR):
                self.node.get_logger().info(f"{st.name}: back to OK: {st.message}")
        self.publish(statuses)

    def publish(self, statuses: Sequence[Status]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        arr = DiagnosticArray()
        arr.header.stamp = self.node.get_clock().now().to_msg()
        for s in statuses:
            arr.status.append(DiagnosticStatus(
                level=bytes([s.level]), name=f"{self.prefix}: {s.name}", message=s.message,
                hardware_id=s.hardware_id, values=[KeyValue(key=k, value=v) for k, v in s.values]))
        try:
            self.pub.publish(arr)
            self.published += 1
        except Exception:  # the context is going down (stop in progress): nothing to report to
            if self.node.context.ok():
                raise
