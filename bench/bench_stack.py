#!/usr/bin/env python3
"""The control stack's own cost per sample, in this process, without ROS: ``ControlStack.step``
(observer half and controller half, as eso_node and controller_node run them) over the
measurements of an offline run of case 1, with neither online estimate, the flow gain's alone
(the valve law kept), both (the law kept), and both with the valve law chosen (the default). Best of ``--repeat`` passes over 10 s (2000 samples) each.

Usage: python bench/bench_stack.py [--repeat N]

Prints the machine and the command, then us per sample per variant (asserts nothing).
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_control.core.simulate import simulate  # noqa: E402
from pneumatic_control.core.stack import ControlStack  # noqa: E402
from pneumatic_msgs_py.samples import Measurement  # noqa: E402

VARIANTS = (("neither estimate (--no-adaptation)", False),
            ("flow gain only", {"friction": False, "law_selection": False}),
            ("flow gain and friction", {"law_selection": False}),
            ("flow gain, friction, valve law (the default)", True))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5, help="passes per variant (best is printed)")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    print(f"command: python {' '.join(sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"load average {os.getloadavg()[0]:.2f} (1 min)")
    sc = get_scenario("1")
    r = simulate(sc, "bsmc", duration=10.0)
    n = len(r["t"])
    meas = [Measurement(r["position"][k], r["pressure_1"][k], r["pressure_2"][k],
                        r["voltage"][k - 1] if k else 0.0, sc.plant.supply_pressure) for k in range(n)]
    refs = [sc.reference.sample(k * sc.dt) for k in range(n)]
    for label, adaptation in VARIANTS:
        stack = ControlStack.from_scenario(sc, adaptation=adaptation)
        best = float("inf")
        for _ in range(args.repeat):
            stack.reset()
            t0 = time.perf_counter()
            for m, q in zip(meas, refs):
                stack.step(q, m, sc.dt)
            best = min(best, (time.perf_counter() - t0) / n)
        print(f"  {label:46s} {best * 1e6:6.1f} us per sample (best of {args.repeat} x {n} samples)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
