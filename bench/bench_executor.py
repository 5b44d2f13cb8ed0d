"""Which loop should serve the 200 Hz path: rclpy's executors against the graph's own (a bench).

    scripts/isolated .venv/bin/python bench/bench_executor.py [--duration 10] [--variants ...]

Three nodes in one process pass one sample around the loop the graph has, plant -> observer ->
controller -> plant, at 200 Hz: the plant's timer publishes a ``measurement``, the observer
answers with an ``estimate``, the controller with a ``valve_command`` (the contract's topics,
serialized with :mod:`pneumatic_msgs_py.cdr`, raw subscriptions, the contract's QoS). Each variant
runs in a fresh process of its own, so its CPU time is its own:

* ``single``: rclpy's ``SingleThreadedExecutor`` (``spin_once`` in the main thread);
* ``events``: ``rclpy.experimental.EventsExecutor`` (``spin_once`` in the main thread);
* ``hotloop``: the graph's :class:`~pneumatic_control.nodes.hotloop.HotLoop` (one rcl wait set,
  callbacks called directly), the samples through DDS;
* ``hotloop+bus``: the same with the composed graph's in-process hand-over
  (:mod:`pneumatic_control.nodes.intra`): what ``graph_node`` runs.

Prints, per variant: round-trip latency p50 / p99 (ms, from the plant's publish to the command's
arrival), the fraction of commands that missed the next 5 ms tick, and the process CPU (% of one
core over the run), beside the bare ``time.sleep`` loop's late wake-ups measured in its own process
just before. A bench, not a test; exit status 0 (2 for bad options).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

VARIANTS = ("single", "events", "hotloop", "hotloop+bus")
PERIOD = 0.005  #: s between two samples (200 Hz)


def _loop(variant: str, duration: float) -> dict[str, float]:
    """Run one variant in this process; its figures."""
    import numpy as np
    import rclpy
    from rclpy.node import Node

    from pneumatic_control.nodes import intra
    from pneumatic_control.nodes.hotloop import HotGroup, HotLoop
    from pneumatic_msgs_py import cdr
    from pneumatic_msgs_py import topics as tp

    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    ctx = rclpy.get_default_context()
    if variant == "hotloop+bus":
        intra.enable(ctx)
    hot = variant.startswith("hotloop")
    group = HotGroup() if hot else None
    nodes = [Node(n) for n in ("plant", "observer", "controller")]
    pub_qos, sub_qos = tp.publisher_qos(), tp.subscription_qos(real_time=True)
    sent: dict[int, int] = {}
    lat: list[float] = []

    def pub(node, topic):
        return intra.hot_publisher(node, topic, pub_qos, group)

    def sub(node, topic, cb):
        if hot:
            return intra.hot_subscription(node, topic, cb, sub_qos, group)
        return node.create_subscription(topic.msg_type, topic.name, cb, sub_qos, raw=True)

    p_meas, p_est, p_cmd = pub(nodes[0], tp.MEASUREMENT), pub(nodes[1], tp.ESTIMATE), pub(nodes[2], tp.VALVE_COMMAND)

    def on_meas(data):
        stamp, _ = cdr.decode(tp.MEASUREMENT, data)
        p_est.publish(cdr.encode(tp.ESTIMATE, (0.0, 0.0, 0.0, 0.0, 0.0), stamp))

    def on_est(data):
        stamp, _ = cdr.decode(tp.ESTIMATE, data)
        p_cmd.publish(cdr.encode(tp.VALVE_COMMAND, (0.0, 0.0), stamp))

    def on_cmd(data):
        stamp, _ = cdr.decode(tp.VALVE_COMMAND, data)
        t0 = sent.pop(stamp, None)
        if t0 is not None:
            lat.append((time.monotonic_ns() - t0) / 1e9)

    keep = [sub(nodes[1], tp.MEASUREMENT, on_meas), sub(nodes[2], tp.ESTIMATE, on_est),
            sub(nodes[0], tp.VALVE_COMMAND, on_cmd)]
    k = [0]

    def tick():
        stamp = k[0] * 5_000_000
        k[0] += 1
        sent[stamp] = time.monotonic_ns()
        p_meas.publish(cdr.encode(tp.MEASUREMENT, (0.0, 3e5, 3e5, 0.0, 6e5), stamp))

    deadline = time.monotonic() + 3.0  # discovery: every reader matched before the run
    while time.monotonic() < deadline and not all(
            s.get_publisher_count() > 0 for s in keep if hasattr(s, "get_publisher_count")):
        time.sleep(0.05)
    timer = nodes[0].create_timer(PERIOD, tick, callback_group=group)
    cpu0, t_start = time.process_time(), time.monotonic()
    stop_at = t_start + duration
    if hot:
        loop = HotLoop(nodes)
        stopper = nodes[0].create_timer(duration, loop.stop, callback_group=group)
        loop.spin()
        stopper.cancel()
    else:
        if variant == "events":
            from rclpy.experimental import EventsExecutor
            ex = EventsExecutor(context=ctx)
        else:
            from rclpy.executors import SingleThreadedExecutor
            ex = SingleThreadedExecutor(context=ctx)
        for n in nodes:
            ex.add_node(n)
        while time.monotonic() < stop_at:
            ex.spin_once(timeout_sec=0.05)
    wall = time.monotonic() - t_start
    cpu = time.process_time() - cpu0
    timer.cancel()
    n_sent = k[0]
    a = np.array(lat) if lat else np.array([math.nan])
    out = {"samples": n_sent, "answered": len(lat), "p50_ms": float(1e3 * np.median(a)),
           "p99_ms": float(1e3 * np.percentile(a, 99)), "late": float(np.mean(a > PERIOD)) if lat else math.nan,
           "cpu_pct": 100.0 * cpu / wall}
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown()
    return out


def _bare(duration: float) -> dict[str, float]:
    sys.path.insert(0, str(ROOT / "bench"))
    from bench_loop import sleep_baseline
    return sleep_baseline(duration)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_executor.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=10.0, help="s per variant, >= 2 (default 10)")
    ap.add_argument("--variants", default=",".join(VARIANTS),
                    help=f"comma-separated, of {', '.join(VARIANTS)} (default all)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if not (math.isfinite(a.duration) and a.duration >= 2.0):
        print("bench_executor.py: error: --duration must be >= 2 s", file=sys.stderr)
        return 2
    if a.child:
        print(json.dumps(_bare(a.duration) if a.child == "bare" else _loop(a.child, a.duration)))
        return 0
    variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if bad or not variants:
        print(f"bench_executor.py: error: unknown variant {', '.join(bad) or '(none)'}; "
              f"one of {', '.join(VARIANTS)}", file=sys.stderr)
        return 2
    from bench_loop import machine  # (bench/ is on sys.path: this script's folder)
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip() or "?"
    print(f"machine: {machine()}; load average {os.getloadavg()[0]:.2f}")
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}; commit {commit}; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"{'variant':14s} {'p50 (ms)':>9s} {'p99 (ms)':>9s} {'late (%)':>9s} {'CPU (% core)':>13s} {'answered':>10s}")
    for v in ["bare", *variants]:
        got = subprocess.run([sys.executable, __file__, "--duration", str(a.duration), "--child", v],
                             capture_output=True, text=True)
        if got.returncode != 0:
            print(f"{v:14s} failed: {got.stderr.strip().splitlines()[-1] if got.stderr.strip() else got.returncode}")
            continue
        r = json.loads(got.stdout.strip().splitlines()[-1])
        if v == "bare":
            print(f"{'bare sleep':14s} {r['late_p50_ms']:9.3f} {r['late_p99_ms']:9.3f} {100 * r['late_fraction']:9.3f} "
                  f"{'-':>13s} {int(r['wakeups']):10d}   (wake-up lateness; late = > 2.5 ms)")
            continue
        print(f"{v:14s} {r['p50_ms']:9.3f} {r['p99_ms']:9.3f} {100 * r['late']:9.3f} {r['cpu_pct']:13.1f} "
              f"{r['answered']:>5d}/{r['samples']:<5d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
