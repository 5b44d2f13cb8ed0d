"""Publish a bag's messages with their original timing (the part of ``ros2 bag play`` used here).

Messages go out as recorded (serialized bytes, never decoded) in log-time order; message ``i`` is
published at wall time ``t0 + (log_time_i - log_time_first) / rate``, against an absolute schedule,
so timing errors do not accumulate. Options: ``rate``, ``loop``, ``start_offset`` (s of bag time
skipped), a topic filter, another ``namespace`` for the contract topics, and ``/clock``
(rosgraph_msgs/Clock carrying the bag's log time, at ``clock_hz`` of bag time) for nodes with
``use_sim_time``.

Publishers use the contract's publisher profile (reliable, transient local) with a ``depth`` history (``depth``) so a
reader that falls behind briefly still gets every message; at the end the player waits until all
messages are acknowledged (reliable) before returning.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node

from pneumatic_control.bag import format as fmt
from pneumatic_control.bag.reader import Bag
from pneumatic_control.errors import BagError, UsageError
from pneumatic_msgs_py import topics as tp

#: Sleep at most this long at once so a stop request is seen quickly (s).
_SLICE = 0.05


@dataclass(frozen=True)
class PlayPlan:
    """What will be published: resolved topic mapping and the event schedule (one pass)."""

    out_topics: tuple[str, ...]  #: published topic names, index = publisher id
    types: tuple[str, ...]  #: message type of each published topic
    bag_topics: tuple[str, ...]  #: the bag topic each one comes from
    times: np.ndarray  #: int64, bag log time of each event, ns
    pub: np.ndarray  #: int32, publisher id of each event; -1 for a /clock tick
    data: list[bytes | None]  #: payload of each event (None for /clock)
    start_ns: int  #: bag time the pass starts at, ns
    span_ns: int  #: bag time from start to the last event, ns


def plan(bag: Bag, *, topics: Sequence[str] | None = None, namespace: str | None = None,
         start_offset: float = 0.0, clock_hz: float | None = None) -> PlayPlan:
    """Work out which messages go where and when (pure; no ROS).

    Args:
        bag: an opened bag.
        topics: contract names (``measurement``) or absolute bag topics to play; default all.
        namespace: publish the contract topics under this namespace instead of the recorded one.
        start_offset: skip this much bag time from the start, s (>= 0, < the bag's duration).
        clock_hz: add ``/clock`` ticks at this rate of bag time, Hz; None: no clock.

    Raises:
        UsageError: unknown topic, negative or too large offset, bad clock rate.
    """
    if not math.isfinite(start_offset) or start_offset < 0:
        raise UsageError(f"--start-offset must be >= 0 s, got {start_offset}")
    if clock_hz is not None and not (0 < clock_hz <= 10000):
        raise UsageError(f"--clock rate must be in (0, 10000] Hz, got {clock_hz}")
    selected = _select(bag, topics)
    out_names, types, sources = [], [], []
    index = {}
    for bag_topic in selected:
        spec = bag.topics[bag_topic]
        out = bag_topic
        if namespace is not None:
            sp = bag._contract(bag_topic)
            if sp is not None:
                out = fmt.join_topic(namespace, sp[1])
        index[bag_topic] = len(out_names)
        out_names.append(out)
        types.append(spec.type_name)
        sources.append(bag_topic)
    t_first = bag.start_ns
    start = t_first + int(round(start_offset * 1e9))
    if bag.messages and start > bag.end_ns:
        raise UsageError(f"--start-offset {start_offset} s is past the end of the bag "
                         f"({bag.duration:.3f} s long)")
    times, pubs, data = [], [], []
    for m in bag.messages:
        if m.log_time >= start and m.topic in index:
            times.append(m.log_time)
            pubs.append(index[m.topic])
            data.append(m.data)
    if not times:
        raise UsageError("no messages to replay with these --topics/--start-offset")
    t_arr = np.asarray(times, dtype=np.int64)
    p_arr = np.asarray(pubs, dtype=np.int32)
    if clock_hz is not None:
        period = int(round(1e9 / clock_hz))
        ticks = np.arange(start, int(t_arr[-1]) + 1, period, dtype=np.int64)
        # a tick goes out just before the messages of the same instant
        order = np.argsort(np.concatenate([ticks, t_arr]), kind="stable")
        t_arr = np.concatenate([ticks, t_arr])[order]
        p_arr = np.concatenate([np.full(len(ticks), -1, np.int32), p_arr])[order]
        all_data: list[bytes | None] = [None] * len(ticks) + data
        data = [all_data[i] for i in order]
    return PlayPlan(out_topics=tuple(out_names), types=tuple(types), bag_topics=tuple(sources),
                    times=t_arr, pub=p_arr, data=data, start_ns=start,
                    span_ns=int(t_arr[-1] - start))


def _select(bag: Bag, topics: Sequence[str] | None) -> list[str]:
    if not topics:
        return list(bag.topics)
    out = []
    mapping = {}
    for ns in bag.namespaces():
        for name, bag_topic in bag.contract_topics(ns).items():
            mapping.setdefault(name, []).append(bag_topic)
    for t in topics:
        if t in bag.topics:
            hits = [t]
        elif t.strip("/") in mapping:
            hits = mapping[t.strip("/")]
        else:
            raise UsageError(f"topic {t!r} is not in the bag (topics: {', '.join(bag.topics)})")
        out.extend(h for h in hits if h not in out)
    return out


@dataclass
class PlayStats:
    """What one :func:`play` call did."""

    published: dict[str, int] = field(default_factory=dict)  #: per published topic
    clock_ticks: int = 0
    passes: int = 0  #: complete passes over the bag
    wall_time: float = 0.0  #: s from the first to the last publish
    lateness_p99: float = 0.0  #: s, 99th percentile of publish time minus scheduled time
    lateness_max: float = 0.0  #: s
    stopped: bool = False  #: ended by a stop request

    @property
    def messages(self) -> int:
        """Messages published (clock ticks not included)."""
        return sum(self.published.values())


def play(p: PlayPlan, publish: Sequence[Callable[[bytes], None]],
         publish_clock: Callable[[int], None] | None, *, rate: float = 1.0, loop: bool = False,
         stop: threading.Event | None = None, clock: Callable[[], float] = time.monotonic,
         sleep: Callable[[float], None] = time.sleep) -> PlayStats:
    """Publish the plan with its timing.

    Args:
        p: from :func:`plan`.
        publish: one callable per ``p.out_topics`` entry, taking the serialized bytes.
        publish_clock: takes a bag time (ns) and publishes ``/clock``; needed if the plan has ticks.
        rate: playback speed factor (2.0 = twice as fast).
        loop: start over after the last message until ``stop`` is set.
        stop: set it to end playback early.
        clock: monotonic time source, s.
        sleep: sleeps, s.

    Raises:
        UsageError: ``rate`` not in (0, 1000].
    """
    if not (math.isfinite(rate) and 0 < rate <= 1000):
        raise UsageError(f"--rate must be in (0, 1000], got {rate}")
    stop = stop or threading.Event()
    stats = PlayStats(published={t: 0 for t in p.out_topics})
    counts = [0] * len(p.out_topics)
    late: list[float] = []
    offsets = (p.times - p.start_ns) / 1e9 / rate
    pass_len = p.span_ns / 1e9 / rate
    # loop passes are spaced by one mean message interval so the wrap keeps the rate
    gap = pass_len / max(1, len(offsets) - 1) if len(offsets) > 1 else 0.1
    t0 = clock() + 0.01
    first = last = None
    while not stop.is_set():
        for off, pid, data, bag_t in zip(offsets, p.pub, p.data, p.times):
            target = t0 + off
            while True:
                d = target - clock()
                if d <= 0 or stop.is_set():
                    break
                sleep(min(d, _SLICE))
            if stop.is_set():
                break
            now = clock()
            if pid < 0:
                if publish_clock is not None:
                    publish_clock(int(bag_t))
                    stats.clock_ticks += 1
            else:
                publish[pid](data)
                counts[pid] += 1
            late.append(now - target)
            first = now if first is None else first
            last = now
        else:
            stats.passes += 1
            if loop:
                t0 = t0 + pass_len + gap
                continue
            break
        break
    stats.stopped = stop.is_set()
    stats.published = dict(zip(p.out_topics, counts))
    if late:
        arr = np.asarray(late)
        stats.lateness_p99 = float(np.percentile(arr, 99))
        stats.lateness_max = float(arr.max())
    stats.wall_time = 0.0 if first is None else float(last - first)
    return stats


class ReplayNode(Node):
    """Holds one raw publisher per replayed topic (and ``/clock``).

    Args:
        p: the plan (topic names and types).
        depth: history of each publisher (samples).
        clock: create a ``/clock`` publisher.
        **kwargs: passed to ``Node`` (``context=``, ...).
    """

    def __init__(self, p: PlayPlan, *, depth: int = 1000, clock: bool = False,
                 node_name: str = "pneumatic_replay", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        self._Clock = Clock
        types = {"sensor_msgs/msg/JointState": JointState, tp.CLOCK_TYPE_NAME: Clock}
        self.pubs = []
        for name, type_name in zip(p.out_topics, p.types):
            msg_type = types.get(type_name)
            if msg_type is None:
                raise BagError(f"cannot replay {name}: type {type_name} is not supported "
                               "(JointState topics only)")
            # the contract's publisher profile (deadline and liveliness offered: nodes that request
            # them get nothing from a publisher offering none; transient local, as the recorder
            # and the monitor request), deeper for bursts
            self.pubs.append(self.create_publisher(msg_type, name, tp.publisher_qos(depth=depth)))
        self.clock_pub = self.create_publisher(Clock, tp.CLOCK_TOPIC, 10) if clock else None

    def publish_clock(self, ns: int) -> None:
        """Publish ``/clock`` = ``ns`` (bag time)."""
        assert self.clock_pub is not None
        self.clock_pub.publish(self._Clock(clock=tp.ns_to_stamp(ns)))

    def wait_for_subscribers(self, count: int, timeout: float, stop: threading.Event) -> bool:
        """Wait until every topic publisher has ``count`` subscriptions; False on timeout."""
        deadline = time.monotonic() + timeout
        while not stop.is_set():
            if all(pub.get_subscription_count() >= count for pub in self.pubs):
                return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return False

    def wait_for_acks(self, timeout: float) -> bool:
        """Wait until every published message is acknowledged by every reader."""
        ok = True
        for pub in self.pubs + ([self.clock_pub] if self.clock_pub else []):
            ok = pub.wait_for_all_acked(Duration(seconds=timeout)) and ok
        return ok
