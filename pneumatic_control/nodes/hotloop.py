"""A lean loop for a node's 200 Hz callbacks; rclpy's executor keeps everything else.

rclpy's (Jazzy) executors rebuild their wait set and wrap every callback in a task on each
wake-up: about 0.2-0.3 ms of CPU per message on this class of machine, three times per sample
along plant -> ESO -> controller -> plant. The subscriptions and the timer on that path are
created in :data:`HOT` callback groups (:class:`HotGroup`), which no rclpy executor runs
(``can_execute`` is False); :class:`HotLoop` waits on exactly those entities with one rcl wait set
and calls their callbacks directly, taking every message that is waiting (a subscription with a
``hot_take`` attribute is taken with it instead, and its callback gets what it returns: the plant
takes ``valve_command`` with the publisher's GID). Parameter services,
other timers and the rest of the node are spun by a ``SingleThreadedExecutor`` in a background
thread, as usual (so ``ros2 param set`` and the on-set callbacks work unchanged).

The QoS events (deadline, liveliness, incompatible QoS) of the hot subscriptions, and of the
publishers created with ``callback_group=`` a :class:`HotGroup`, stay in that group and are
polled here, every ``event_period`` s, in a wait set of their own (an event's status accumulates
until it is taken). Left to the executor they cost far more than the messages: rmw_fastrtps wakes
every wait set attached to a subscription or publisher when a message arrives or is written, so
an executor waiting on their events alone wakes up, finds nothing and rebuilds its wait set for
every message (measured: the observer process went from 0.45 to 2.5 ms of CPU per sample in a
lockstep run, most of it in the executor thread); in the loop's own wait set, the composed graph's
36 events doubled the cost of every wait.

On ``use_sim_time`` rclpy's TimeSource subscribes the node to ``/clock`` in its default group;
the loop moves that subscription (and its events) into a hot group and serves it too, for the
same reason.

Used by :func:`pneumatic_control.nodes.params.run_node` when the node has hot entities.
"""
from __future__ import annotations

import threading
import time
from typing import Any, Sequence

from rclpy.callback_groups import CallbackGroup
from rclpy.event_handler import EventHandler
from rclpy.exceptions import InvalidHandle
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerGuardCondition

from pneumatic_control.nodes.intra import bus_of
from pneumatic_msgs_py.topics import CLOCK_TOPIC


class HotGroup(CallbackGroup):
    """A callback group that rclpy executors leave alone: :class:`HotLoop` serves it.

    Args:
        on_drained: called once per wake-up of the loop after every message waiting on this
            group's subscriptions was taken (a node that must act on the newest input only, such
            as the controller after a stall, collects in its callbacks and acts here).
    """

    def __init__(self, on_drained: Any = None) -> None:
        super().__init__()
        self.on_drained = on_drained

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        pass


#: The group the ``/clock`` subscription of a node on ``use_sim_time`` is moved into.
_CLOCK_GROUP = HotGroup()


def _is_clock(sub: Any) -> bool:
    """The ``/clock`` subscription rclpy's TimeSource creates for a node on ``use_sim_time``."""
    try:
        return sub.topic_name == CLOCK_TOPIC
    except (InvalidHandle, RuntimeError):  # destroyed meanwhile
        return False


class HotLoop:
    """Serve the subscriptions and timers of ``node`` that are in a :class:`HotGroup`.

    Args:
        node: the node, or the nodes of one process (one context; the composed graph: one wait
            set, one thread for all of them); their other entities are left to an executor.
        timeout_sec: the longest wait before entities are looked up again, s (new hot timers or
            subscriptions are picked up within it).
        event_period: s between two polls of the QoS events (0.5 s: a zero-timeout wait on the
            composed graph's 36 events costs about as much as one sample's messages, and the
            events' counts accumulate in between; the diagnostics report them once a second).
    """

    def __init__(self, node: Any | Sequence[Any], *, timeout_sec: float = 0.1,
                 event_period: float = 0.5, profiler: Any = None) -> None:
        self.nodes = list(node) if isinstance(node, (list, tuple)) else [node]
        if not self.nodes or any(n.context is not self.nodes[0].context for n in self.nodes):
            raise ValueError("HotLoop needs at least one node, all in one context")
        self.context = self.nodes[0].context
        self.timeout_ns = int(timeout_sec * 1e9)
        self._wake = GuardCondition(None, None, context=self.context)
        self._sigint = SignalHandlerGuardCondition(context=self.context)
        self.context.on_shutdown(self.wake)
        self._stop = threading.Event()
        self.event_period_ns = int(event_period * 1e9)
        self._events_ws: tuple[int, Any] | None = None
        self.bus = bus_of(self.context)  # the composed graph's in-process hand-over (or None)
        self.prof = profiler  # (profiling.Profiler: callbacks, takes and waits timed; or None)
        if profiler is not None:
            self._take = profiler.wrap("take", self._take)
        self._entities()  # /clock out of the executor's group now (before it starts, in run_node)

    def wake(self) -> None:
        """Make the loop look again (after a new hot entity, or to stop)."""
        try:
            self._wake.trigger()
        except InvalidHandle:
            pass

    def stop(self) -> None:
        self._stop.set()
        self.wake()

    def _signature(self) -> tuple[int, ...]:
        """Changes when a node gains or loses a subscription, timer or waitable (cheap: rclpy's
        own lists; a timer destroyed and another created in one callback changes it too)."""
        # (count and newest of each list: an entity added, or one destroyed and another created,
        # changes it; a tuple of every id cost 80 steps a wake-up in the composed graph)
        out = []
        for n in self.nodes:
            for attr in ("_subscriptions", "_timers", "_Node__waitables"):
                lst = getattr(n, attr, ())
                out += (len(lst), id(lst[-1]) if lst else 0)
        return tuple(out)

    def _entities(self) -> tuple[list, list, list]:
        subs, timers, events = [], [], []
        for node in self.nodes:
            for s in node.subscriptions:
                if not isinstance(s.callback_group, HotGroup) and _is_clock(s):
                    s.callback_group = _CLOCK_GROUP  # the time source's /clock: served here too;
                    for h in getattr(s, "event_handlers", ()):  # its QoS events (incompatible QoS
                        h.callback_group = _CLOCK_GROUP  # logs) out of the executor and ignored
                if isinstance(s.callback_group, HotGroup):
                    subs.append(s)
            timers += [t for t in node.timers if isinstance(t.callback_group, HotGroup)]
            # QoS events of hot subscriptions and of publishers created with callback_group=hot
            # (not /clock's: the executor may still hold them in a wait set, and an EventHandler
            # keeps its index in the last wait set it was added to)
            events += [w for w in node.waitables if isinstance(w, EventHandler)
                       and isinstance(w.callback_group, HotGroup) and w.callback_group is not _CLOCK_GROUP]
        return subs, timers, events

    def _poll_events(self, events: list) -> None:
        """Take and dispatch the QoS events that are pending (a wait set of their own, no wait)."""
        if self._events_ws is None or self._events_ws[0] != len(events):
            self._events_ws = (len(events), _rclpy.WaitSet(0, 0, 0, 0, 0, len(events), self.context.handle))
        ws = self._events_ws[1]
        ws.clear_entities()
        for h in events:
            h.add_to_wait_set(ws)
        ws.wait(0)
        for h in events:
            try:
                if h.is_ready(ws):
                    data = h.take_data()
                    if data is not None:
                        h.callback(data)
            except InvalidHandle:  # destroyed meanwhile
                continue

    @staticmethod
    def _take(s: Any) -> Any:
        """The next message waiting on ``s`` (what its callback takes), or None."""
        take = getattr(s, "hot_take", None)  # its own take: (message, source), or None
        if take is not None:
            return take()
        with s.handle:
            got = s.handle.take_message(s.msg_type, s.raw)
        return None if got is None else got[0]

    def _profile_callbacks(self, subs: list, timers: list) -> None:
        """Time every callback (and ``on_drained``) as its node's ``callback`` work, once."""
        pairs = [(e, n.get_name()) for n in self.nodes for e in (*n.subscriptions, *n.timers)
                 if e in subs or e in timers]
        if self.bus is not None:
            pairs += [(s, s.node.get_name()) for subs_ in self.bus.subscriptions.values() for s in subs_]
        for e, name in pairs:
            if not hasattr(e.callback, "__wrapped__"):
                e.callback = self.prof.wrap("callback", e.callback, node=name)
            group = e.callback_group
            if getattr(group, "on_drained", None) is not None and not hasattr(group.on_drained, "__wrapped__"):
                group.on_drained = self.prof.wrap("callback", group.on_drained, node=name)

    def spin(self) -> None:
        """Run until the context shuts down or :meth:`stop` (SIGINT stops it via rclpy's handler)."""
        if self.prof is not None:
            self.prof.start()
        ws = None
        size = None
        last_events = 0
        ents, sig, refreshed = None, None, 0
        while self.context.ok() and not self._stop.is_set():
            now = time.monotonic_ns()
            if ents is None or self._signature() != sig or now - refreshed > self.timeout_ns:
                sig, refreshed = self._signature(), now  # a callback may have added or destroyed some
                ents = self._entities()
                if self.prof is not None:
                    self._profile_callbacks(ents[0], ents[1])
            subs, timers, events = ents
            if ws is None or (len(subs), len(timers)) != size:
                size = (len(subs), len(timers))
                ws = _rclpy.WaitSet(len(subs), 2, len(timers), 0, 0, 0, self.context.handle)
            ws.clear_entities()
            try:
                for s in subs:
                    ws.add_subscription(s.handle)
                for t in timers:
                    ws.add_timer(t.handle)
            except (InvalidHandle, _rclpy.RCLError):  # destroyed since the entities were looked up
                ents = None
                continue
            ws.add_guard_condition(self._wake.handle)
            ws.add_guard_condition(self._sigint.handle)
            cpu0 = time.thread_time_ns() if self.prof is not None else 0
            ws.wait(0 if self.bus is not None and self.bus.pending else self.timeout_ns)
            if self.prof is not None:
                self.prof.waited(time.thread_time_ns() - cpu0)
            if self._stop.is_set() or not self.context.ok():
                break
            ready_s = ws.get_ready_entities("subscription")
            drained = []
            for s in subs:
                if s.handle.pointer not in ready_s:
                    continue
                if s.callback_group.on_drained is not None and s.callback_group not in drained:
                    drained.append(s.callback_group)
                while True:
                    try:
                        got = self._take(s)
                    except InvalidHandle:
                        break
                    if got is None:
                        break
                    s.callback(got)
            for group in drained:
                group.on_drained()
            # timers after the messages: a command that came with (or during a stall before) the
            # plant's tick is in when the tick runs
            if timers:
                ready_t = ws.get_ready_entities("timer")
                for t in timers:
                    if t.handle.pointer in ready_t:
                        try:
                            with t.handle:
                                t.handle.call_timer()
                        except (InvalidHandle, RuntimeError):  # cancelled or destroyed meanwhile
                            continue
                        t.callback()
            if self.bus is not None and self.bus.pending:  # what the callbacks published, in
                self.bus.drain(until_ns=time.monotonic_ns() + self.timeout_ns // 20)  # order (then the
                # timers and events get their turn again: a lockstep run never waits otherwise)
            if events and now - last_events >= self.event_period_ns:
                last_events = now
                self._poll_events(events)

    def close(self) -> None:
        for gc in (self._sigint, self._wake):
            try:
                gc.destroy()
            except (InvalidHandle, ValueError):
                pass
