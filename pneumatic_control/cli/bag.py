"""``pneumatic record | replay | analyze | recover | bag-info``: the bag subcommands.

Exit status: 0 done, 1 the bag cannot be read or written as asked (one line on stderr saying what
is wrong and what is readable), 2 usage error (bad option value, output exists without
``--force``).
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from pneumatic_control.errors import UsageError


def add_record_arguments(p: argparse.ArgumentParser) -> None:
    """The recorder's options (shared by ``pneumatic record`` and ``-m ...recorder``)."""
    p.add_argument("out_dir", metavar="OUT_DIR", type=Path, help="bag directory to create")
    p.add_argument("--namespace", default="/", help="namespace of the graph (default: /)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC",
                   help="contract topics to record (default: all), e.g. measurement valve_command")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--force", action="store_true", help="replace an existing bag directory")
    p.add_argument("--meta", action="append", metavar="KEY=VALUE",
                   help="run description stored in the bag (repeatable), e.g. case=1")
    p.add_argument("--depth", type=int, default=1000,
                   help="subscription history per topic, samples (default 1000)")
    p.add_argument("--poll-interval", type=float, default=0.01, metavar="S",
                   help="take waiting messages every S seconds (default 0.01 s)")
    p.add_argument("--chunk-interval", type=float, default=0.5, metavar="S",
                   help="write a chunk at least every S seconds (default 0.5 s)")
    p.add_argument("--expect-messages", type=int, default=None, metavar="N",
                   help="print 'received N messages on every topic' once every topic has N "
                        "(for scripts that stop the graph only once the bag has the run)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the bag subcommands to ``pneumatic``."""
    p = sub.add_parser("record", help="record the project's topics to a rosbag2 MCAP bag",
                       description="Record every project topic (or --topics) of one graph into a "
                                   "rosbag2 bag directory (MCAP, cdr, ros2msg). Stops on SIGINT/"
                                   "SIGTERM or after --duration; the bag is then complete.")
    add_record_arguments(p)
    p.set_defaults(func=_record)

    p = sub.add_parser("replay", help="publish a bag's messages with their original timing",
                       description="Publish a bag's messages with their recorded timing "
                                   "(like `ros2 bag play`).")
    p.add_argument("bag", type=Path, metavar="BAG")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1.0)")
    p.add_argument("--loop", action="store_true", help="start over at the end until SIGINT")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                   help="skip the first S seconds of the bag (default 0 s)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC",
                   help="topics to publish: contract names (measurement) or bag topics")
    p.add_argument("--clock", nargs="?", type=float, const=100.0, default=None, metavar="HZ",
                   help="publish /clock (bag time) at HZ of bag time (default 100 Hz)")
    p.add_argument("--namespace", default=None,
                   help="publish the project topics under this namespace instead of the recorded one")
    p.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                   help="before playing, wait until every topic has N subscribers (default 0)")
    p.add_argument("--wait-timeout", type=float, default=10.0, metavar="S",
                   help="how long --wait-for-subscribers waits (default 10 s)")
    p.set_defaults(func=_replay)

    p = sub.add_parser("analyze", help="a run's metrics (and observer re-run) from a bag alone",
                       description="Compute a recorded run's tracking metrics and timing summary "
                                   "from the bag alone; --rerun-observer replays the recorded "
                                   "measurements into a fresh ESO and compares its estimates.")
    p.add_argument("bag", type=Path, metavar="BAG")
    p.add_argument("--namespace", default=None, help="which graph, if the bag holds several")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--plot", type=Path, default=None, metavar="PNG",
                   help="write a figure (position, error, voltage, estimate)")
    p.add_argument("--rerun-observer", action="store_true",
                   help="re-run the ESO on the recorded measurements and compare")
    p.add_argument("--force", action="store_true", help="overwrite an existing --plot file")
    p.set_defaults(func=_analyze)

    p = sub.add_parser("recover", help="rebuild a complete bag after a crash or SIGKILL",
                       description="Read every complete chunk of a damaged bag (CRC checked) and "
                                   "write a complete bag (summary, index, metadata.yaml). The "
                                   "damaged file is never modified.")
    p.add_argument("bag", type=Path, metavar="BAG")
    p.add_argument("-o", "--output", type=Path, default=None,
                   help="new bag directory (default: BAG.recovered)")
    p.add_argument("--in-place", action="store_true",
                   help="rebuild inside BAG; the damaged file is kept as *.damaged")
    p.add_argument("--force", action="store_true", help="replace an existing --output bag")
    p.set_defaults(func=_recover)

    p = sub.add_parser("bag-info", help="what a bag holds (topics, counts, duration, run)",
                       description="Check a bag and list its topics, counts and run description.")
    p.add_argument("bag", type=Path, metavar="BAG")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_info)


def _record(args: argparse.Namespace) -> int:
    from pneumatic_control.bag import recorder
    args.ros_args = None
    return recorder.record(args)


def _replay(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from pneumatic_control.bag import replay
    from pneumatic_control.bag.reader import open_bag
    from pneumatic_control.errors import BagError

    if not (math.isfinite(args.rate) and 0 < args.rate <= 1000):
        raise UsageError(f"--rate must be in (0, 1000], got {args.rate}")
    if args.wait_for_subscribers < 0:
        raise UsageError(f"--wait-for-subscribers must be >= 0, got {args.wait_for_subscribers}")
    bag = open_bag(args.bag)
    plan = replay.plan(bag, topics=args.topics, namespace=args.namespace,
                       start_offset=args.start_offset, clock_hz=args.clock)
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = replay.ReplayNode(plan, clock=args.clock is not None)
        if args.wait_for_subscribers and not node.wait_for_subscribers(
                args.wait_for_subscribers, args.wait_timeout, stop):
            if stop.is_set():
                return 130
            missing = [t for t, p in zip(plan.out_topics, node.pubs)
                       if p.get_subscription_count() < args.wait_for_subscribers]
            raise BagError(f"no {args.wait_for_subscribers} subscriber(s) after "
                           f"{args.wait_timeout:g} s on {', '.join(missing)}")
        n_msgs = int((plan.pub >= 0).sum())
        print(f"replaying {bag.path}: {n_msgs} messages on {len(plan.out_topics)} topics, "
              f"{plan.span_ns / 1e9:.3f} s of bag time at rate {args.rate:g}"
              f"{' (loop)' if args.loop else ''}", flush=True)
        stats = replay.play(plan, [p.publish for p in node.pubs],
                            node.publish_clock if args.clock is not None else None,
                            rate=args.rate, loop=args.loop, stop=stop)
        acked = node.wait_for_acks(5.0)
        print(f"replayed {stats.messages} messages ({stats.passes} passes, {stats.clock_ticks} "
              f"/clock ticks) in {stats.wall_time:.3f} s wall; lateness p99 "
              f"{stats.lateness_p99 * 1e3:.3f} ms, max {stats.lateness_max * 1e3:.3f} ms"
              f"{'' if acked else '; not all messages were acknowledged within 5 s'}", flush=True)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return 0


def _analyze(args: argparse.Namespace) -> int:
    from pneumatic_control.bag import analyze
    from pneumatic_control.bag.reader import open_bag

    from pneumatic_control.cli.plotting import check_figure_path

    check_figure_path(args.plot, force=args.force)
    bag = open_bag(args.bag)
    result = analyze.analyze_bag(bag, namespace=args.namespace,
                                 rerun_observer=args.rerun_observer)
    if args.plot is not None:
        analyze.plot_bag(bag, args.plot, namespace=args.namespace, result=result)
    if args.json:
        print(json.dumps(_jsonable(result.to_dict()), indent=2, sort_keys=False))
    else:
        print(result.format_text())
        if args.plot is not None:
            print(f"figure: {args.plot}")
    if result.observer is not None and not result.observer.passed:
        return 1
    return 0


def _recover(args: argparse.Namespace) -> int:
    from pneumatic_control.bag.recover import recover_bag
    report = recover_bag(args.bag, output=args.output, in_place=args.in_place, force=args.force)
    print(report.summary())
    return 0


def _info(args: argparse.Namespace) -> int:
    from pneumatic_control.bag.reader import open_bag
    bag = open_bag(args.bag)
    d = {
        "path": str(bag.path), "file": bag.mcap_path.name, "messages": len(bag.messages),
        "duration_s": bag.duration, "start_ns": bag.start_ns, "chunks": bag.scan.chunks,
        "topics": {t: {"type": s.type_name, "count": bag.counts.get(t, 0)}
                   for t, s in bag.topics.items()},
        "run": bag.run_info,
    }
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    print(f"bag      {bag.path} ({bag.mcap_path.name}, {bag.mcap_path.stat().st_size} bytes, "
          f"{bag.scan.chunks} chunks, CRCs checked)")
    print(f"duration {bag.duration:.3f} s, {len(bag.messages)} messages")
    for t, s in bag.topics.items():
        print(f"  {t:<32} {s.type_name:<28} {bag.counts.get(t, 0):>7} msgs")
    for k, v in bag.run_info.items():
        print(f"  run.{k} = {v}")
    return 0


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if hasattr(x, "item"):
        return _jsonable(x.item())
    return x


if __name__ == "__main__":  # pragma: no cover
    from pneumatic_control.cli import main
    sys.exit(main())
