"""Make the reference bags in ``bags/``: live runs of the default cases, recorded.

``python -m pneumatic_control.bag.reference [--out bags] [--force]`` (wrapped by
``scripts/make_reference_bags.sh``, which adds the loopback-only network namespace) runs each
entry of :data:`REFERENCE_RUNS` through :func:`pneumatic_control.harness.run_graph` with
``record_dir=bags/<name>`` and writes, next to each bag, ``<name>.live.json``: the metrics and
timing summary the live run reported. Tests analyse the bags and compare with those files.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Sequence

from pneumatic_control.errors import PneumaticError, UsageError, report

#: name -> (case, controller, duration s)
REFERENCE_RUNS: dict[str, tuple[str, str, float]] = {
    "case1_bsmc_10s": ("1", "bsmc", 10.0),
    "case1_pid_10s": ("1", "pid", 10.0),
    "case3_bsmc_10s": ("3", "bsmc", 10.0),
}
#: Runs tried per bag before giving up on a complete one (every topic duration * 200 samples;
#: run_graph starts the run once the recorder matched every topic, so the first one should do).
ATTEMPTS = 3
#: Size limit of one reference bag, bytes.
MAX_BYTES = 5_000_000


def _clean(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def make(out: Path, *, force: bool, names: Sequence[str] | None = None) -> list[Path]:
    """Record the reference runs into ``out``; returns the bag directories."""
    from pneumatic_control.bag.reader import open_bag
    from pneumatic_control.harness import run_graph

    chosen = list(names or REFERENCE_RUNS)
    unknown = [n for n in chosen if n not in REFERENCE_RUNS]
    if unknown:
        raise UsageError(f"unknown reference run(s) {unknown}; choose from {list(REFERENCE_RUNS)}")
    out.mkdir(parents=True, exist_ok=True)
    made = []
    for name in chosen:
        case, controller, duration = REFERENCE_RUNS[name]
        bag_dir = out / name
        live = out / f"{name}.live.json"
        if live.exists() and not force:
            raise UsageError(f"{live} exists; not overwriting it (pass --force)")
        want = int(round(duration * 200.0))
        for attempt in range(1, ATTEMPTS + 1):
            res = run_graph(case, controller, duration=duration, seed=0, record_dir=bag_dir,
                            record_force=force or attempt > 1)
            bag = open_bag(bag_dir)
            short = {t: c for t, c in bag.counts.items() if c != want}
            if not short:
                break
            print(f"{bag_dir}: attempt {attempt}: incomplete ({short}, want {want} each)",
                  file=sys.stderr, flush=True)
        else:
            raise PneumaticError(f"{bag_dir}: no complete recording in {ATTEMPTS} attempts")
        size = bag.mcap_path.stat().st_size
        if size > MAX_BYTES:
            raise PneumaticError(f"{bag_dir}: {size} bytes, over the {MAX_BYTES} byte limit")
        doc = {"case": case, "controller": controller, "duration_s": duration, "seed": 0,
               "metrics": _clean(res.metrics), "timing": _clean(res.timing),
               "monitor_counts": {t: s.count for t, s in res.topics.items()},
               "clean_stop": bool(res.clean_stop)}
        live.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"{bag_dir}: {len(bag.messages)} messages, {bag.duration:.2f} s, {size / 1e6:.2f} MB; "
              f"RMSE {res.metrics['rmse_m'] * 1e3:.3f} mm, latency p99 "
              f"{res.timing.get('latency_p99_ms', math.nan):.2f} ms", flush=True)
        made.append(bag_dir)
    return made


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m pneumatic_control.bag.reference``."""
    p = argparse.ArgumentParser(prog="pneumatic_control.bag.reference",
                                description="Record the reference bags (live runs of the default cases).")
    p.add_argument("--out", type=Path, default=Path("bags"), help="directory (default: bags)")
    p.add_argument("--force", action="store_true", help="replace existing reference bags")
    p.add_argument("names", nargs="*", help=f"runs to make (default all: {', '.join(REFERENCE_RUNS)})")
    a = p.parse_args(argv)
    try:
        make(a.out, force=a.force, names=a.names)
    except PneumaticError as exc:
        return report("reference", exc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
