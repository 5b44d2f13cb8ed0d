"""Record the graph's topics into a rosbag2 bag (MCAP), losing nothing at 200 Hz.

``python -m pneumatic_control.bag.recorder OUT_DIR [--namespace NS] [--topics T ...]`` (and
``pneumatic record``) subscribes to every topic of :data:`pneumatic_msgs_py.topics.TOPICS` in
namespace ``NS`` with ``raw=True``: callbacks get the serialized CDR bytes, read the header stamp
from bytes 4..11 (``int32 sec, uint32 nanosec`` right after the CDR encapsulation header) and hand
``(topic, receive time, stamp, bytes)`` to the :class:`~pneumatic_control.bag.writer.BagWriter`
queue; a writer thread does the MCAP work. Nothing is decoded in the hot path.

It prints ``recording <path>`` once its subscriptions exist. SIGINT or SIGTERM stops it: it takes
what is still queued in DDS (until 0.2 s pass without a message), closes the bag (summary,
indexes, metadata.yaml) and exits 0. After a SIGKILL, the chunks written so far (one every
``--chunk-interval`` s) stay readable and ``pneumatic recover`` rebuilds the bag.

QoS: reliability and durability of the contract; the subscription's history is deeper than the
contract's (``--depth``, default 1000 samples per topic) so a stalled executor does not drop samples
that DDS already acknowledged.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions

from pneumatic_control.bag import format as fmt
from pneumatic_control.bag.writer import BagWriter
from pneumatic_control.errors import PneumaticError, UsageError
from pneumatic_msgs_py import topics as tp

#: Drain at stop: keep spinning until this long passes without a message (s), at most _DRAIN_MAX.
_DRAIN_QUIET = 0.2
_DRAIN_MAX = 3.0


def select_topics(names: Sequence[str] | None) -> list[Any]:
    """Contract topics to record: all, or those named (contract names such as ``measurement``).

    Raises:
        UsageError: an unknown name.
    """
    if not names:
        return list(tp.TOPICS)
    out = []
    for n in names:
        key = n.strip("/")
        if key not in tp.TOPICS_BY_NAME:
            raise UsageError(f"unknown topic {n!r}; project topics: {', '.join(tp.TOPICS_BY_NAME)}")
        if tp.TOPICS_BY_NAME[key] not in out:
            out.append(tp.TOPICS_BY_NAME[key])
    return out


def parse_meta(items: Sequence[str] | None) -> dict[str, str]:
    """``KEY=VALUE`` strings -> dict.

    Raises:
        UsageError: an item without ``=`` or with an empty key.
    """
    out: dict[str, str] = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--meta expects KEY=VALUE, got {item!r}")
        out[key.strip()] = value
    return out


class RecorderNode(Node):
    """Subscribes (raw) to the contract topics and feeds a :class:`BagWriter`.

    Args:
        out_dir: bag directory to create.
        topics: contract topics to record.
        force: replace an existing bag directory.
        run_info: run description stored in the bag (strings).
        depth: subscription history depth per topic (samples).
        chunk_interval: s between chunk writes (what a SIGKILL can lose at most).
        **kwargs: passed to ``Node`` (``namespace=``, ``context=``, ...).
    """

    def __init__(self, out_dir: str | Path, *, topics: Sequence[Any], force: bool = False,
                 run_info: Mapping[str, str] | None = None, depth: int = 1000,
                 chunk_interval: float = 0.5, node_name: str = "pneumatic_recorder",
                 **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.received = 0
        self._last_rx = time.monotonic()
        specs, qos = [], []
        for t in topics:
            q = QoSProfile(history=t.qos.history, depth=max(int(depth), t.qos.depth),
                           reliability=t.qos.reliability, durability=t.qos.durability)
            qos.append(q)
            specs.append(fmt.TopicSpec(
                name=self.resolve_topic_name(t.name), type_name=t.type_name,
                qos=(fmt.qos_dict(depth=t.qos.depth),)))
        info = {"namespace": self.get_namespace(), **dict(run_info or {})}
        self.writer = BagWriter(out_dir, specs, force=force, run_info=info,
                                chunk_interval=chunk_interval, threaded=True)
        self.topic_names = [s.name for s in specs]
        for i, (t, q) in enumerate(zip(topics, qos)):
            self.create_subscription(t.msg_type, t.name, self._callback(i), q, raw=True)

    def _callback(self, index: int):
        put = self.writer.write
        now = time.time_ns
        stamp = fmt.stamp_from_cdr

        def on_message(data: bytes) -> None:
            t = now()
            put(index, t, stamp(data, t), data)
            self.received += 1
            self._last_rx = time.monotonic()
        return on_message

    def seconds_since_last_message(self) -> float:
        """s since the last message arrived (or since start)."""
        return time.monotonic() - self._last_rx

    def close(self) -> Path:
        """Close the bag (summary, indexes, metadata.yaml); returns its directory."""
        return self.writer.close()


def record(args: argparse.Namespace) -> int:
    """Run the recorder until SIGINT/SIGTERM (or ``--duration``); returns the exit status."""
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    if not 1 <= args.depth <= 100000:
        raise UsageError(f"--depth must be in 1..100000, got {args.depth}")
    if not 0.01 <= args.chunk_interval <= 60:
        raise UsageError(f"--chunk-interval must be in 0.01..60 s, got {args.chunk_interval}")
    topics = select_topics(args.topics)
    run_info = parse_meta(args.meta)
    namespace = "/" + args.namespace.strip("/")
    fmt.prepare_output_dir(args.out_dir, force=args.force)  # fail before starting ROS

    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=getattr(args, "ros_args", None), signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = RecorderNode(args.out_dir, topics=topics, force=args.force, run_info=run_info,
                                  depth=args.depth, chunk_interval=args.chunk_interval,
                                  namespace=namespace)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        print(f"recording {node.writer.path}", flush=True)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        try:
            while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
                executor.spin_once(timeout_sec=0.1)
            t_drain = time.monotonic()
            while (node.seconds_since_last_message() < _DRAIN_QUIET
                   and time.monotonic() - t_drain < _DRAIN_MAX):
                executor.spin_once(timeout_sec=0.05)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        path = node.close()
        w = node.writer
        span = ((w.end_ns or 0) - (w.start_ns or 0)) / 1e9
        print(f"recorded {w.message_count} messages on {sum(1 for c in w.counts if c)} topics "
              f"({span:.2f} s) to {path}", flush=True)
    finally:
        if node is not None:
            node.writer.abort()  # no-op after close(); keeps flushed chunks on an error
            node.destroy_node()
        rclpy.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m pneumatic_control.bag.recorder``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = None
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros_args = argv[:i], argv[i:]
    parser = argparse.ArgumentParser(prog="pneumatic_control.bag.recorder",
                                     description="Record the project's topics to a rosbag2 MCAP bag.")
    from pneumatic_control.cli_bag import add_record_arguments
    add_record_arguments(parser)
    args = parser.parse_args(argv)
    args.ros_args = ros_args
    try:
        return record(args)
    except UsageError as exc:
        print(f"recorder: error: {exc}", file=sys.stderr)
        return 2
    except PneumaticError as exc:
        print(f"recorder: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
