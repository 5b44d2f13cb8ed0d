"""The harness's in-process reader of every graph topic (:class:`Monitor`)."""
from __future__ import annotations

import os
import threading
import time
from typing import Any, Mapping, Sequence

from pneumatic_msgs_py import topics as tp

#: Topics the monitor collects.
MONITORED = (tp.MEASUREMENT, tp.TRUTH, tp.TIMING, tp.REFERENCE, tp.VALVE_COMMAND, tp.ESTIMATE,
             tp.CONTROLLER_DIAGNOSTICS)


class Monitor:
    """In-process reader of every graph topic, in its own context.

    No executor: a thread takes every waiting message (serialized, not decoded) from each reader
    every ``poll_interval`` s, with its DDS receive time, as the recorder does -- a few times less
    CPU per message than executor callbacks, which matters on two cores. The readers' history
    (1000 samples) holds the messages between polls. The readers are transient local
    (:func:`~pneumatic_msgs_py.topics.listener_qos`): a writer that matches one of them after the
    reader matched it (DDS matching is asymmetric) sends what it published in between.
    """

    def __init__(self, domain_id: int, namespace: str, env: Mapping[str, str], *,
                 poll_interval: float = 0.01, depth: int = 1000) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        self.context = Context()
        saved = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS")}
        try:  # discovery settings are read from the environment when the context starts
            for k in saved:
                if k in env:
                    os.environ[k] = env[k]
                else:
                    os.environ.pop(k, None)
            rclpy.init(context=self.context, domain_id=domain_id,
                       signal_handler_options=SignalHandlerOptions.NO)
            self.node = Node("pneumatic_monitor", namespace=namespace, context=self.context,
                             enable_rosout=False, start_parameter_services=False)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        self.received: dict[str, list[tuple[int, bytes]]] = {t.name: [] for t in MONITORED}
        # transient local: a writer that matches a reader of ours late still sends its history
        self._qos = {t.name: tp.listener_qos(depth=depth) for t in MONITORED}
        # measurement last (open_gate): the plant starts when it has every subscriber, so the
        # monitor's other readers are matched before the first sample
        self.subs = {t.name: self.node.create_subscription(t.msg_type, t.name, _never_called,
                                                           self._qos[t.name], raw=True)
                     for t in MONITORED if t is not tp.MEASUREMENT}
        self.poll_interval = float(poll_interval)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="pneumatic-monitor", daemon=True)
        self.thread.start()

    def poll(self) -> int:
        """Take every waiting message; returns how many."""
        n = 0
        with self._lock:
            for name, sub in self.subs.items():
                box = self.received[name]
                with sub.handle:
                    while True:
                        got = sub.handle.take_message(sub.msg_type, True)
                        if got is None:
                            break
                        data, info = got
                        box.append((info.get("received_timestamp") or time.time_ns(), data))
                        n += 1
        return n

    def unmatched(self, subscribers: Mapping[str, int]) -> list[str]:
        """Topics not ready yet: no publisher matched to our reader, or (graph view) fewer
        subscribers than ``subscribers[topic]`` besides the monitor."""
        out = [n for n, sub in self.subs.items() if sub.get_publisher_count() < 1]
        for name, need in subscribers.items():
            have = self.node.count_subscribers(self.node.resolve_topic_name(name)) - (name in self.subs)
            if have < need:
                out.append(f"{name} ({have} of {need} subscribers)")
        return out

    def open_gate(self) -> None:
        """Subscribe to ``measurement`` (the plant counts this subscriber before it starts)."""
        t = tp.MEASUREMENT
        with self._lock:
            self.subs[t.name] = self.node.create_subscription(t.msg_type, t.name, _never_called,
                                                              self._qos[t.name], raw=True)

    def _run(self) -> None:
        while not self._stop.wait(self.poll_interval):
            self.poll()

    def count(self, topic: str) -> int:
        return len(self.received[topic])

    def last_stamp(self, topic: str) -> int | None:
        """Header stamp (ns) of the newest message of ``topic`` received, None if there is none
        or it does not decode."""
        from rclpy.serialization import deserialize_message

        box = self.received[topic]
        if not box:
            return None
        try:
            st = deserialize_message(box[-1][1], tp.TOPICS_BY_NAME[topic].msg_type).header.stamp
        except Exception:  # (a rogue message: the caller falls back to waiting)
            return None
        return st.sec * 1_000_000_000 + st.nanosec

    def topic_info(self) -> dict[str, tuple[str, list[str], list[str]]]:
        out = {}
        for t in MONITORED:
            name = self.node.resolve_topic_name(t.name)
            infos = self.node.get_publishers_info_by_topic(name)
            out[t.name] = (name, sorted({i.topic_type for i in infos}),
                           sorted({i.node_name for i in infos}))
        return out

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self.thread.join(timeout=5.0)
        self.poll()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _never_called(_msg: Any) -> None:  # the monitor takes messages itself (Monitor.poll)
    raise AssertionError("no executor spins the monitor")


def decode_raw(topic: tp.Topic, raw: Sequence[tuple[int, bytes]]) -> tuple[list[tuple[int, Any]], list[int]]:
    """``([(stamp_ns, row)], [receive time ns])`` of the messages that are well formed, the
    first of each stamp only (a rogue, malformed or stale copy on the graph's topics is left out,
    as the nodes' input guards drop it: a second message of a stamp already received is a
    duplicate or a stale one from another publisher)."""
    from rclpy.serialization import deserialize_message

    from pneumatic_control.nodes.guard import check_message

    fields = topic.fields if topic.row is not None else None
    nan_ok = topic is tp.TIMING or topic.row is None  # (NaN = "no command" / free labels)
    rows, rx, seen = [], [], set()
    for t_rx, data in raw:
        msg = deserialize_message(data, topic.msg_type)
        st = msg.header.stamp
        if check_message(fields, st.sec, st.nanosec, msg.name, msg.position, allow_non_finite=nan_ok,
                         optional=topic.optional, legacy=topic.legacy):
            continue
        row = tp.decode(topic, msg)
        if row[0] in seen:
            continue
        seen.add(row[0])
        rows.append(row)
        rx.append(t_rx)
    return rows, rx
