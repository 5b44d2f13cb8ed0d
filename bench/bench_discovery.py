#!/usr/bin/env python3
"""How long after a reader has matched a writer does the writer match the reader?

A reliable, volatile writer sends a sample only to the readers *it* has matched. The recorder's
"matched" line (and ``get_publisher_count()``) is the reader's side. This measures, for a reader
that exists first and a writer created later (the recorder started before the graph, the
common case), the time from the reader's match to the writer's match, on the project's topic
contract (two rclpy contexts in one process, Fast DDS, localhost). A sample the writer publishes
in that window never reaches the reader.

    scripts/isolated .venv/bin/python bench/bench_discovery.py [--trials 12]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scratch import header  # noqa: E402


def trial(domain_id: int) -> tuple[float, float]:
    """(reader matched, writer matched), s after the writer was created."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from pneumatic_msgs_py import topics as tp

    ca, cb = Context(), Context()
    rclpy.init(context=ca, domain_id=domain_id)
    rclpy.init(context=cb, domain_id=domain_id)
    try:
        a = Node("reader_side", context=ca, start_parameter_services=False)
        sub = a.create_subscription(tp.ESTIMATE.msg_type, tp.ESTIMATE.name, lambda m: None, tp.CONTROL_QOS, raw=True)
        time.sleep(0.2)  # the reader exists first
        b = Node("writer_side", context=cb, start_parameter_services=False)
        pub = b.create_publisher(tp.ESTIMATE.msg_type, tp.ESTIMATE.name, tp.CONTROL_QOS)
        t0, tr, tw = time.monotonic(), None, None
        while (tr is None or tw is None) and time.monotonic() - t0 < 10.0:
            now = time.monotonic() - t0
            if tr is None and sub.get_publisher_count() > 0:
                tr = now
            if tw is None and pub.get_subscription_count() > 0:
                tw = now
            time.sleep(0.0002)  # polling a discovery state, not waiting for a result
        a.destroy_node()
        b.destroy_node()
        return (tr if tr is not None else float("nan")), (tw if tw is not None else float("nan"))
    finally:
        rclpy.try_shutdown(context=ca)
        rclpy.try_shutdown(context=cb)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=12)
    a = ap.parse_args()
    from pneumatic_control.nodes.env import apply_isolated_env

    dom = apply_isolated_env()
    print(header())
    lags = []
    for i in range(a.trials):
        tr, tw = trial(dom)
        lags.append(1e3 * (tw - tr))
        print(f"trial {i + 1}: reader matched {1e3 * tr:.1f} ms, writer matched {1e3 * tw:.1f} ms after the "
              f"writer was created: writer - reader {lags[-1]:+.1f} ms", flush=True)
    import numpy as np

    print(f"result  : the writer matched {np.median(lags):+.1f} ms (median; min {min(lags):+.1f}, max "
          f"{max(lags):+.1f}) after the reader, over {a.trials} trials")
    return 0


if __name__ == "__main__":
    sys.exit(main())
