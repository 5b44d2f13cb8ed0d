"""Record the graph's topics into a rosbag2 bag (MCAP), losing nothing at 200 Hz.

``python -m pneumatic_control.bag.recorder OUT_DIR [--namespace NS] [--topics T ...]`` (and
``pneumatic record``) subscribes to every topic of :data:`pneumatic_msgs_py.topics.TOPICS` in
namespace ``NS`` with ``raw=True``. Every ``--poll-interval`` (10 ms) it takes all waiting messages
as serialized CDR bytes, reads the header stamp from bytes 4..11 (``int32 sec, uint32 nanosec``
right after the 4-byte CDR encapsulation header) and hands ``(topic, DDS receive time, stamp,
bytes)`` to the :class:`~pneumatic_control.bag.writer.BagWriter` queue; a writer thread does the
MCAP work. Nothing is decoded in the hot path.

It prints ``recording <path>`` once its subscriptions exist, and ``matched <n> topics`` once every
recorded topic has a publisher matched to it. "matched" is the reader's side: DDS matching is
asymmetric, and the writer may match our reader much later (``bench/bench_discovery.py``; seconds
when a discovery message is lost and waits for the next heartbeat). The subscriptions are
therefore *transient local* (:func:`pneumatic_msgs_py.topics.listener_qos`) and every contract
publisher offers a transient-local history (``publisher_qos``): a writer that matches us late sends
what it published before, so the bag still gets every sample. What such a writer kept from before
the recorder started (a recorder started on a running graph) is skipped and counted ("from before
the recording"): a recording starts when the recorder starts. ``--expect-messages N`` prints
``received N messages on every topic`` once every topic has N recorded (writer-side proof that
the run reached the bag; the harness waits for it before stopping the graph). SIGINT or SIGTERM
stops it: it takes what is still queued in DDS (until 0.2 s pass without a message), closes the
bag (summary, indexes, metadata.yaml), prints ``recorded N messages ...; lost L`` and exits 0.
``lost`` counts the gaps in each publisher's sequence numbers (messages it sent while we were
matched that never arrived: a publisher whose keep-last history wrapped before we acknowledged);
what a publisher sent before our first recorded message is reported apart ("published before the
first recorded message"). After a SIGKILL, the chunks written so far (one every
``--chunk-interval`` s) stay readable and ``pneumatic recover`` rebuilds the bag.

QoS: reliable and transient local (``listener_qos``); the subscription's history is deeper than the
contract's (``--depth``, default 1000 samples = 5 s per topic at 200 Hz): it holds the messages
between polls (and a late-matched writer's history), and DDS acknowledges a sample once it is in
that history, so publishers never block or drop because of the recorder. The bag's channels
carry the contract publishers' offered profile (``ros2 bag play`` publishes with it).
"""
from __future__ import annotations

import argparse
import faulthandler
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from pneumatic_control.bag import format as fmt
from pneumatic_control.bag.writer import BagWriter
from pneumatic_control.errors import PneumaticError, UsageError, report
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

    No executor runs the subscriptions: :meth:`poll` takes every message waiting in each reader's
    DDS history (``take`` without deserialisation) and queues it with its DDS receive timestamp.
    Polling every ``poll_interval`` s costs ~4x less CPU per message than one executor callback
    per message (bench/bench_record.py) and the history (``depth``) buffers the messages between
    polls, so nothing is lost.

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
        kwargs.setdefault("start_parameter_services", False)  # nothing spins this node
        super().__init__(node_name, **kwargs)
        self.received = 0
        self._last_rx = time.monotonic()
        n = len(topics)
        #: per topic: publication sequence number of the last message taken (None before the first)
        self._last_seq: list[int | None] = [None] * n
        #: per topic: messages the publisher sent that never reached us (gaps in its sequence numbers)
        self.lost = [0] * n
        #: per topic: messages the publisher sent before our first one (before it matched us)
        self.before_first = [0] * n
        #: per topic: messages recorded
        self.counts = [0] * n
        #: messages a transient-local writer sent from its history that were published before
        #: the recorder started (not recorded)
        self.before_start = 0
        self._start_ns = time.time_ns()
        qos = [tp.listener_qos(depth=max(int(depth), t.qos.depth)) for t in topics]
        specs = [fmt.TopicSpec(name=self.resolve_topic_name(t.name), type_name=t.type_name,
                               qos=(fmt.contract_qos_dict(),)) for t in topics]
        info = {"namespace": self.get_namespace(), **dict(run_info or {})}
        self.writer = BagWriter(out_dir, specs, force=force, run_info=info,
                                chunk_interval=chunk_interval, threaded=True)
        self.topic_names = [s.name for s in specs]
        self._subs = [self.create_subscription(t.msg_type, t.name, _never_called, q, raw=True)
                      for t, q in zip(topics, qos)]

    def poll(self) -> int:
        """Take every message waiting in the subscriptions, queue them in receive-time order.

        Log time = the DDS receive timestamp (system clock, ns); publish time = header stamp.
        Returns the number of messages taken.
        """
        batch = []
        for i, sub in enumerate(self._subs):
            handle, msg_type = sub.handle, sub.msg_type
            with handle:
                while True:
                    got = handle.take_message(msg_type, True)
                    if got is None:
                        break
                    data, info = got
                    if 0 < (info.get("source_timestamp") or 0) < self._start_ns:
                        self.before_start += 1  # a late joiner's history from before we started
                        continue
                    t = info.get("received_timestamp") or time.time_ns()
                    self._sequence(i, info.get("publication_sequence_number"))
                    self.counts[i] += 1
                    batch.append((t, i, data))
        if not batch:
            return 0
        batch.sort(key=_first)
        put, stamp = self.writer.write, fmt.stamp_from_cdr
        for t, i, data in batch:
            put(i, t, stamp(data, t), data)
        self.received += len(batch)
        self._last_rx = time.monotonic()
        return len(batch)

    def _sequence(self, i: int, seq: int | None) -> None:
        """Count what the publisher's sequence numbers say we missed. One publisher per topic
        (the contract); a number that does not increase is a new publisher (a restarted node)."""
        if not seq:
            return
        last = self._last_seq[i]
        if last is None:
            self.before_first[i] += seq - 1
        elif seq > last + 1:
            self.lost[i] += seq - last - 1
        self._last_seq[i] = seq

    def loss_report(self) -> str:
        """``lost N`` (gaps inside the recording) and what came before the first message, per topic."""
        gaps = {n.rsplit("/", 1)[-1]: c for n, c in zip(self.topic_names, self.lost) if c}
        early = {n.rsplit("/", 1)[-1]: c for n, c in zip(self.topic_names, self.before_first) if c}
        out = f"lost {sum(self.lost)}" + (f" ({', '.join(f'{k} {v}' for k, v in gaps.items())})" if gaps else "")
        if early:
            out += (f"; published before the first recorded message: "
                    f"{', '.join(f'{k} {v}' for k, v in early.items())}")
        if self.before_start:
            out += f"; {self.before_start} messages from before the recording skipped"
        return out

    def all_matched(self) -> bool:
        """True once every recorded topic has at least one publisher matched to our reader."""
        return all(sub.get_publisher_count() > 0 for sub in self._subs)

    def has_at_least(self, n: int) -> bool:
        """True once every recorded topic has ``n`` messages recorded."""
        return min(self.counts) >= n

    def seconds_since_last_message(self) -> float:
        """s since the last message was taken (or since start)."""
        return time.monotonic() - self._last_rx

    def close(self) -> Path:
        """Close the bag (summary, indexes, metadata.yaml); returns its directory."""
        return self.writer.close()


def _never_called(_msg: Any) -> None:  # the recorder takes messages itself (RecorderNode.poll)
    raise AssertionError("recorder subscriptions are not spun by an executor")


def _first(item: tuple) -> Any:
    return item[0]


def record(args: argparse.Namespace) -> int:
    """Run the recorder until SIGINT/SIGTERM (or ``--duration``); returns the exit status."""
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    if not 1 <= args.depth <= 100000:
        raise UsageError(f"--depth must be in 1..100000, got {args.depth}")
    if not 0.001 <= args.poll_interval <= 0.5:
        raise UsageError(f"--poll-interval must be in 0.001..0.5 s, got {args.poll_interval}")
    if not 0.01 <= args.chunk_interval <= 60:
        raise UsageError(f"--chunk-interval must be in 0.01..60 s, got {args.chunk_interval}")
    if args.expect_messages is not None and not args.expect_messages >= 1:
        raise UsageError(f"--expect-messages must be >= 1, got {args.expect_messages}")
    topics = select_topics(args.topics)
    run_info = parse_meta(args.meta)
    namespace = "/" + args.namespace.strip("/")
    fmt.prepare_output_dir(args.out_dir, force=args.force)  # fail before starting ROS

    stop = threading.Event()
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 PID`: where is it?

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set()  # (nothing waits on `stop` in this thread: see the poll loop)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=getattr(args, "ros_args", None), signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = RecorderNode(args.out_dir, topics=topics, force=args.force, run_info=run_info,
                                  depth=args.depth, chunk_interval=args.chunk_interval,
                                  namespace=namespace)
        print(f"recording {node.writer.path}", flush=True)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        interval = args.poll_interval
        matched, expect = False, args.expect_messages
        next_check = 0.0
        try:
            while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
                node.poll()
                if not matched and time.monotonic() >= next_check:
                    next_check = time.monotonic() + 0.05
                    if node.all_matched():
                        matched = True
                        print(f"matched {len(node.topic_names)} topics", flush=True)
                if expect is not None and node.has_at_least(expect):
                    print(f"received {expect} messages on every topic", flush=True)
                    expect = None
                # a sleep, not stop.wait(interval): the signal handler's stop.set() takes the event's
                # lock, which a stop.wait of this same thread may hold at that instant (a recorder
                # hung so at its stop, its bag left without a footer)
                time.sleep(interval)
            t_drain = time.monotonic()  # take what DDS still holds, until it goes quiet
            node.poll()
            while (node.seconds_since_last_message() < _DRAIN_QUIET
                   and time.monotonic() - t_drain < _DRAIN_MAX):
                time.sleep(interval)
                node.poll()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        path = node.close()
        w = node.writer
        span = ((w.end_ns or 0) - (w.start_ns or 0)) / 1e9
        print(f"recorded {w.message_count} messages on {sum(1 for c in w.counts if c)} topics "
              f"({span:.2f} s) to {path}; {node.loss_report()}", flush=True)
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
    from pneumatic_control.cli.bag import add_record_arguments
    add_record_arguments(parser)
    args = parser.parse_args(argv)
    args.ros_args = ros_args
    try:
        return record(args)
    except PneumaticError as exc:
        return report("recorder", exc)


if __name__ == "__main__":
    sys.exit(main())
