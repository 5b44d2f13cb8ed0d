#!/usr/bin/env python3
"""Summarise the files of bench/stall_sampler: per node process, the stalls after its start-up
(those whose main-thread stack is in the running loop, not in imports or the node's construction).

Usage: python bench/stall_report.py DIR [--all]

``--all`` also lists the start-up stalls. Prints one line per process (name, PID, start time, the
number of stalls in the loop and the longest, ms), then each stall in the loop with its stack.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

#: A main-thread stack with one of these frames is in a node's running loop (``params.spin_node``,
#: which runs the ``HotLoop``), not in its imports or construction.
LOOP_FRAMES = (":spin_node", "hotloop.py:")


def _in_loop(stack: str) -> bool:
    return any(name in stack for name in LOOP_FRAMES)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", help="the PNEUMATIC_STALL_DIR of the run")
    ap.add_argument("--all", action="store_true", help="also list the stalls during start-up")
    args = ap.parse_args()
    files = sorted(Path(args.dir).glob("*.txt"), key=os.path.getmtime)
    if not files:
        ap.error(f"no sampler files in {args.dir}")
    total = 0
    for f in files:
        lines = f.read_text().splitlines()
        if not lines or not lines[0].startswith("start "):
            print(f"{f.name}: not a sampler file, skipped", file=sys.stderr)
            continue
        start = float(lines[0].split()[1])
        stalls = []
        for ln in lines[1:]:
            parts = ln.split(" ", 2)
            if len(parts) == 3:
                t, late, stack = float(parts[0]), float(parts[1]), parts[2]
                if args.all or _in_loop(stack):
                    stalls.append((t - start, late, stack))
        total += len(stalls)
        worst = max((s[1] for s in stalls), default=0.0)
        print(f"{f.stem}: started {start:.3f} s, {len(stalls)} stalls{' in the loop' if not args.all else ''}"
              f"{f', longest {worst:.0f} ms' if stalls else ''}")
        for dt, late, stack in stalls:
            print(f"    +{dt:7.2f} s  {late:6.1f} ms  {stack}")
    print(f"{len(files)} processes, {total} stalls{' in their loops' if not args.all else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
