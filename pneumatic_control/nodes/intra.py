"""The 200 Hz topics' publishers and subscriptions, and their hand-over inside one process.

Every node creates its 200 Hz publishers with :func:`hot_publisher` and its 200 Hz subscriptions
with :func:`hot_subscription`. On their own (``ros2 run``, one node per process) they are plain
rclpy publishers and subscriptions in a :class:`~pneumatic_control.nodes.hotloop.HotGroup`, with
one difference: a publisher sends nothing to DDS while no subscription is matched to it
(:meth:`HotPublisher.wanted` also lets a node skip building the message; the plant's evaluation
topics cost nothing while nobody listens). A subscription that joins gets the samples from then
on.

In the composed graph (``graph_node``: the four nodes of one cylinder in one process) the process
has a :class:`LocalBus` (:func:`enable`, before the nodes are built). Then a hot subscription to
one of the contract's topics is a *local* subscription: no DDS reader; each sample published by a
node of the process goes to it directly (its serialized bytes, exactly what a DDS reader would
have taken, through the same input guard), queued and delivered by the process's
:class:`~pneumatic_control.nodes.hotloop.HotLoop` in publication order, one callback at a time
(never nested in the publisher's call). DDS carries a sample only to the subscribers outside the
process (a recorder, ``ros2 topic echo``, the harness), and not at all while there are none: the
samples stop crossing DDS inside the process, which is where the graph's CPU went (samples,
wait-set wake-ups and takes).

The composed graph is closed: its nodes take the contract's topics from each other only. A
publisher of ``measurement``, ``estimate``, ``reference`` or ``valve_command`` outside the process
is never heard; :meth:`LocalBus.outside_publishers` names it (graph_node logs it once and reports
it on ``/diagnostics``). For ``valve_command`` this is the one-commander rule as it is: only the
graph's own controller commands its valve.
"""
from __future__ import annotations

import ctypes
import time
import weakref
from collections import deque
from typing import Any, Callable

#: Messages queued in a process's bus at the most (as a DDS reader's keep-last history: the oldest
#: goes first, counted in :attr:`LocalBus.overflowed`). Delivery is synchronous, so a handful
#: is the most ever seen.
BUS_DEPTH = 1000

_BUSES: "weakref.WeakKeyDictionary[Any, LocalBus]" = weakref.WeakKeyDictionary()


class LocalSubscription:
    """A subscription served by the process's :class:`LocalBus` (no DDS reader).

    What the nodes use of an rclpy subscription: ``topic_name``, ``callback``, ``callback_group``,
    ``get_publisher_count()`` (the publishers the ROS graph shows, inside the process or not).
    """

    def __init__(self, node: Any, topic_name: str, callback: Callable[[Any], None], group: Any,
                 with_source: bool) -> None:
        self.node = node
        self.topic_name = topic_name
        self.callback = callback
        self.callback_group = group
        self.with_source = with_source  #: the callback gets ``(bytes, publisher GID)``
        self.received = 0  #: messages delivered

    def get_publisher_count(self) -> int:
        return self.node.count_publishers(self.topic_name)


class LocalBus:
    """The hand-over of one process's hot samples (the composed graph's nodes).

    Args:
        depth: messages queued at the most (the oldest are dropped beyond it, counted).
    """

    def __init__(self, *, depth: int = BUS_DEPTH) -> None:
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self.subscriptions: dict[str, list[LocalSubscription]] = {}
        self.publishers: dict[str, list[HotPublisher]] = {}
        self._queue: deque[tuple[LocalSubscription, Any]] = deque()
        self.depth = int(depth)
        self.delivered = 0  #: messages handed to a local subscription
        self.overflowed = 0  #: messages dropped because the queue was full
        self._reported: set[bytes] = set()

    def subscribe(self, node: Any, topic_name: str, callback: Callable[[Any], None], group: Any, *,
                  with_source: bool = False) -> LocalSubscription:
        sub = LocalSubscription(node, topic_name, callback, group, with_source)
        self.subscriptions.setdefault(topic_name, []).append(sub)
        return sub

    def local_count(self, topic_name: str) -> int:
        """Local subscriptions of ``topic_name``."""
        return len(self.subscriptions.get(topic_name, ()))

    def deliver(self, topic_name: str, data: bytes, gid: bytes | None) -> None:
        """Queue ``data`` (a serialized message) for every local subscription of the topic."""
        for sub in self.subscriptions.get(topic_name, ()):
            if len(self._queue) >= self.depth:
                self._queue.popleft()
                self.overflowed += 1
            self._queue.append((sub, (data, gid) if sub.with_source else data))

    @property
    def pending(self) -> int:
        """Messages queued, not delivered yet."""
        return len(self._queue)

    def drain(self, *, until_ns: int) -> None:
        """Deliver what is queued, oldest first, one callback at a time, and what those callbacks
        publish, until the queue is empty or the monotonic clock passes ``until_ns``. Each time
        the queue runs empty, the groups that received messages get their ``on_drained`` (the end
        of a wake-up, as :class:`~pneumatic_control.nodes.hotloop.HotLoop` gives it for DDS)."""
        q = self._queue
        drained: list[Any] = []
        clock = time.monotonic_ns
        while True:
            while q and clock() <= until_ns:
                sub, msg = q.popleft()
                sub.received += 1
                self.delivered += 1
                group = sub.callback_group
                if getattr(group, "on_drained", None) is not None and group not in drained:
                    drained.append(group)
                sub.callback(msg)
            if not drained:
                return
            for group in drained:
                group.on_drained()
            drained.clear()
            if clock() > until_ns:
                return

    def outside_publishers(self, node: Any) -> list[str]:
        """Lines naming publishers outside the process of the topics this bus serves (each once):
        the composed graph never hears them."""
        ours = {p.gid for pubs in self.publishers.values() for p in pubs}
        lines = []
        for name in sorted(self.subscriptions):
            try:
                infos = node.get_publishers_info_by_topic(name)
            except Exception:  # noqa: BLE001  (the context is shutting down)
                return lines
            for info in infos:
                gid = bytes(info.endpoint_gid)
                if gid in ours or gid in self._reported:
                    continue
                self._reported.add(gid)
                who = info.node_namespace.rstrip("/") + "/" + info.node_name
                lines.append(f"{name}: a publisher outside this process ({who}) is ignored: the "
                             f"composed graph takes {name} from its own nodes only")
        return lines


def enable(context: Any) -> LocalBus:
    """Give the processes' nodes on ``context`` a :class:`LocalBus` (before they are built)."""
    bus = _BUSES.get(context)
    if bus is None:
        bus = _BUSES[context] = LocalBus()
    return bus


def bus_of(node_or_context: Any) -> LocalBus | None:
    """The bus of a node's context (or of a context), None outside the composed graph."""
    context = getattr(node_or_context, "context", node_or_context)
    try:
        return _BUSES.get(context)
    except TypeError:  # (not weak-referenceable: no bus)
        return None


#: s the first sample of a :meth:`HotPublisher.hold_first` publisher waits for its readers at most
#: (under the lockstep plant's 5 s wait for a sample's command).
FIRST_HOLD_S = 4.0


class HotPublisher:
    """A 200 Hz publisher: local subscriptions first (composed graph), DDS when someone is there.

    ``publish(data)`` takes a serialized message (:func:`pneumatic_msgs_py.cdr.encode`) or a
    message object (``/clock``); a message object goes to DDS only.
    """

    def __init__(self, publisher: Any, bus: LocalBus | None) -> None:
        self.pub = publisher
        self.bus = bus
        self.topic_name = publisher.topic_name
        self.gid = publisher_gid(publisher) if bus is not None else None
        self._hold: tuple[int, float, Callable[[str], None] | None] | None = None
        if bus is not None:
            bus.publishers.setdefault(self.topic_name, []).append(self)

    def hold_first(self, readers: int, *, timeout_s: float = FIRST_HOLD_S,
                   warn: Callable[[str], None] | None = None) -> None:
        """Make the first :meth:`publish` wait (up to ``timeout_s`` s) until ``readers``
        subscriptions get this publisher's messages (:meth:`get_subscription_count`, the writer's
        own count of matched readers). For a lockstep start: the nodes' subscriptions are volatile,
        so a reader the writer matches after sample 0 never gets sample 0, and the lockstep plant
        waits for that sample's command in vain. ``warn`` gets one line if the time runs out (the
        sample is then published to the readers there are). 0 readers: no wait.

        Raises:
            ValueError: ``readers`` < 0 or ``timeout_s`` not finite and >= 0.
        """
        if readers < 0 or not (0.0 <= timeout_s < float("inf")):
            raise ValueError(f"readers must be >= 0 and timeout_s finite >= 0, got {readers}, {timeout_s}")
        self._hold = (int(readers), float(timeout_s), warn) if readers else None

    def _wait_for_readers(self) -> None:
        n, timeout_s, warn = self._hold  # type: ignore[misc]
        self._hold = None
        deadline = time.monotonic() + timeout_s
        while self.get_subscription_count() < n:  # (DDS matches in its own threads meanwhile)
            if time.monotonic() >= deadline:
                if warn is not None:
                    warn(f"{self.topic_name}: {self.get_subscription_count()} of {n} subscribers "
                         f"{timeout_s:g} s after the first sample; publishing to those")
                return
            time.sleep(0.002)

    def wanted(self) -> bool:
        """Somebody would get a message published now (a local or a DDS subscription)."""
        return self.get_subscription_count() > 0

    def publish(self, data: Any) -> None:
        if self._hold is not None:
            self._wait_for_readers()
        bus = self.bus
        if bus is not None and isinstance(data, bytes):
            bus.deliver(self.topic_name, data, self.gid)
        # (a separate node always publishes: a reliable reader its writer has not matched yet gets
        # the sample from the transient-local history; skipping it lost a lockstep run's first
        # command in the two-host test under load. The composed graph's local readers are served
        # above, so it sends to DDS only for the readers outside.)
        if bus is None or self.pub.get_subscription_count() > 0:
            self.pub.publish(data)

    def get_subscription_count(self) -> int:
        """Subscriptions that get this publisher's messages: DDS readers plus local ones."""
        local = self.bus.local_count(self.topic_name) if self.bus is not None else 0
        return local + self.pub.get_subscription_count()

    def __getattr__(self, name: str) -> Any:  # (handle, destroy, assert_liveliness, ...)
        return getattr(self.pub, name)


def first_hold_help(topic: str) -> str:
    """The description of a node's ``first_sample_subscribers`` parameter (:meth:`HotPublisher.hold_first`)."""
    return (f"before its first {topic} sample, wait until it has this many subscribers (at most "
            f"{FIRST_HOLD_S:g} s; the harness sets it in lockstep, where a subscriber matched after "
            f"sample 0 would never get it; 0 = no wait)")


def hot_publisher(node: Any, topic: Any, qos: Any, group: Any, msg_type: Any = None) -> HotPublisher:
    """A :class:`HotPublisher` of ``topic`` (a :class:`pneumatic_msgs_py.topics.Topic`, or a
    name with ``msg_type``) in ``group``."""
    name, mtype = (topic, msg_type) if isinstance(topic, str) else (topic.name, topic.msg_type)
    return HotPublisher(node.create_publisher(mtype, name, qos, callback_group=group), bus_of(node))


def hot_subscription(node: Any, topic: Any, callback: Callable[[Any], None], qos: Any, group: Any, *,
                     event_callbacks: Any = None, with_source: bool = False) -> Any:
    """A raw (serialized) subscription of ``topic`` in ``group``: an rclpy subscription, or in the
    composed graph a :class:`LocalSubscription` (``with_source``: its callback gets ``(bytes,
    publisher GID)``; an rclpy subscription's caller attaches its own taker for that)."""
    bus = bus_of(node)
    if bus is not None:
        return bus.subscribe(node, node.resolve_topic_name(topic.name), callback, group,
                             with_source=with_source)
    return node.create_subscription(topic.msg_type, topic.name, callback, qos, callback_group=group,
                                    raw=True, event_callbacks=event_callbacks)


def publisher_gid(publisher: Any) -> bytes | None:
    """The 16-byte GID of an rclpy publisher (``endpoint_gid`` of the graph's endpoint info), or
    None if the rmw layer cannot be reached through ctypes."""
    from pneumatic_sim.nodes.commander import GID_SIZE, _Gid

    try:
        rcl = ctypes.CDLL("librcl.so")
        rcl.rcl_publisher_get_rmw_handle.restype = ctypes.c_void_p
        rcl.rcl_publisher_get_rmw_handle.argtypes = [ctypes.c_void_p]
        rcl.rmw_get_gid_for_publisher.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Gid)]
        with publisher.handle:
            rmw_pub = rcl.rcl_publisher_get_rmw_handle(publisher.handle.pointer)
        gid = _Gid()
        if not rmw_pub or rcl.rmw_get_gid_for_publisher(rmw_pub, ctypes.byref(gid)) != 0:
            return None
        return bytes(gid.data)[:GID_SIZE]
    except (OSError, AttributeError):
        return None
