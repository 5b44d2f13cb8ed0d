#!/usr/bin/env python3
"""How long a graph takes to come up, and why (docs/ROS.md "Start-up").

1. *Discovery by creation time.* ``--participants N`` processes each create one rclpy node
   (one Fast DDS participant) ``--gap`` s after the previous one, on one domain, with the
   package's discovery range (``LOCALHOST``); each prints when it first listed each other node.
   Participants created within about 0.5 s of each other see each other at once; a later one
   sees an earlier one only at that one's next periodic announcement (every 3 s).
2. *A whole graph.* ``run_graph('1', 'bsmc', duration=1.0)`` ``--runs`` times with the node
   processes started as fresh interpreters, then forked from a warm parent
   (:mod:`pneumatic_control.harness.forkserver`): wall time from the call to its return.
3. *The first samples.* ``--runs`` forked runs of 3 s of case 1 (PID): how far behind its stamp
   the monitor received each of the first five measurements, and the received rate
   (``(n - 1) / (last - first receive time)``: a late start and its catch-up burst raise it).

Beside them, as for every timing figure here, the bare 5 ms sleep loop of the same run.

    scripts/isolated .venv/bin/python bench/bench_start.py [--participants 4] [--gap 0.3] [--runs 3]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scratch import header  # noqa: E402


def participant(index: int, count: int, t0: float, hold: float) -> None:
    """In a child: one node; print when each other node was first listed (s after ``t0``)."""
    import rclpy

    rclpy.init()
    node = rclpy.create_node(f"p{index}")
    created = time.monotonic() - t0
    seen: dict[str, float] = {}
    deadline = time.monotonic() + 30.0
    while len(seen) < count - 1 and time.monotonic() < deadline:
        for name in set(node.get_node_names()) - {f"p{index}"}:
            seen.setdefault(name, round(time.monotonic() - t0, 2))
        time.sleep(0.005)
    print(json.dumps({"created": round(created, 2), "seen": dict(sorted(seen.items()))}), flush=True)
    time.sleep(max(0.0, hold - (time.monotonic() - t0)))  # stay listed until every other one has seen us


def discovery(count: int, gap: float, domain_id: int) -> list[dict]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    t0 = time.monotonic()
    hold = count * gap + 12.0
    procs = []
    for i in range(count):
        procs.append(subprocess.Popen([sys.executable, __file__, "--child", str(i), str(count), repr(t0), repr(hold)],
                                      env=env, stdout=subprocess.PIPE, text=True))
        time.sleep(gap)
    return [json.loads(p.communicate(timeout=hold + 60)[0] or "{}") for p in procs]


def graph_walls(runs: int, fork: bool) -> list[float]:
    from pneumatic_control.harness import forkserver, run_graph

    out = []
    server = forkserver.ForkServer() if fork else None
    try:
        for _ in range(runs):
            if server is not None:
                with forkserver.use(server):
                    out.append(run_graph("1", "bsmc", duration=1.0).wall_s)
            else:
                out.append(run_graph("1", "bsmc", duration=1.0).wall_s)
    finally:
        if server is not None:
            server.close()
    return out


def first_samples(runs: int) -> list[tuple[list[float], float]]:
    import numpy as np

    from pneumatic_control.harness import forkserver, run_graph

    out = []
    with forkserver.ForkServer() as server, forkserver.use(server):
        for _ in range(runs):
            res = run_graph("1", "pid", duration=3.0, seed=3)
            lag = (np.asarray(res.arrays["measurement_receive_ns"]) - np.asarray(res.arrays["stamp_ns"])) / 1e6
            out.append(([float(x) for x in lag[:5]], float(res.timing["rate_hz"])))
    return out


def bare_loop(seconds: float, period: float = 0.005) -> tuple[float, float]:
    """(% of wake-ups > 2.5 ms late, max lateness ms) of a bare sleep loop at absolute deadlines."""
    n = int(seconds / period)
    late, worst, t0 = 0, 0.0, time.monotonic()
    for k in range(1, n + 1):
        time.sleep(max(0.0, t0 + k * period - time.monotonic()))
        d = time.monotonic() - (t0 + k * period)
        late += d > 0.0025
        worst = max(worst, d)
    return 100.0 * late / n, 1e3 * worst


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--participants", type=int, default=4, help="processes of part 1 (default 4)")
    ap.add_argument("--gap", type=float, default=0.3, help="s between their creations (default 0.3)")
    ap.add_argument("--runs", type=int, default=3, help="run_graph calls per way in part 2 (default 3; 0 = skip)")
    ap.add_argument("--baseline", type=float, default=5.0, help="s of the bare sleep loop (default 5)")
    ap.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        participant(int(a.child[0]), int(a.child[1]), float(a.child[2]), float(a.child[3]))
        return 0
    if not 2 <= a.participants <= 20 or not 0 <= a.gap <= 5 or not 0 <= a.runs <= 20 or a.baseline < 0:
        ap.error("need 2 <= --participants <= 20, 0 <= --gap <= 5 s, 0 <= --runs <= 20, --baseline >= 0")
    from pneumatic_control.nodes.env import pick_domain_id

    print(header())
    if a.baseline:
        pct, worst = bare_loop(a.baseline)
        print(f"bare 5 ms sleep loop, {a.baseline:g} s, no ROS: {pct:.2f} % of wake-ups > 2.5 ms late, "
              f"max {worst:.1f} ms late")
    print(f"\n1. {a.participants} participants created {a.gap:g} s apart (LOCALHOST); s after the first "
          "process was started:")
    for i, r in enumerate(discovery(a.participants, a.gap, pick_domain_id())):
        seen = ", ".join(f"{k} at {v:.2f} s" for k, v in r.get("seen", {}).items())
        print(f"   p{i}: created at {r.get('created', float('nan')):.2f} s, saw {seen}")
    if a.runs:
        print("\n2. run_graph('1', 'bsmc', duration=1.0), wall time per call, s:")
        for fork in (False, True):
            walls = graph_walls(a.runs, fork)
            label = "forked from a warm parent" if fork else "fresh interpreters      "
            print(f"   {label}: " + ", ".join(f"{w:.2f}" for w in walls))
        print("\n3. 3 s of case 1 (PID), forked: the first five measurements' receive lag at the monitor, ms; "
              "received rate, Hz:")
        for lags, rate in first_samples(a.runs):
            print("   " + ", ".join(f"{x:.1f}" for x in lags) + f" ms; {rate:.2f} Hz")
    return 0


if __name__ == "__main__":
    sys.exit(main())
