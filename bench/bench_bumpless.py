"""Bumpless restart, measured (issue 7 point 5; the figures of docs/RELIABILITY.md, "Valve hold"):
the controller is stopped for 1 s (SIGSTOP / SIGCONT) or killed and started again mid-run, or the
plant is emergency-stopped and reset 1 s later, and
each run prints its resume: when the valve applied a voltage again, the largest step of the applied
voltage per sample from then, the error 1-1.5 s after the resume beside the controller's own
nominal (offline) error over the same samples, and how the controller held the valve.

    scripts/isolated .venv/bin/python bench/bench_bumpless.py --kind kill --runs 5
    scripts/isolated .venv/bin/python bench/bench_bumpless.py --kind stop --controller pid

test/ros/test_ros_bumpless.py asserts the bounds on the same measure
(pneumatic_control.harness.outage). Not a test: figures, exit status 0 (2 for bad arguments).
"""
from __future__ import annotations

import argparse
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_loop import machine, watchdog_trips  # noqa: E402
from pneumatic_control.harness import run_graph  # noqa: E402
from pneumatic_control.harness.outage import OUTAGE_KINDS, Outage, error_margin, resume_of  # noqa: E402

DURATION = {"stop": 8.0, "kill": 16.0, "estop": 8.0}


def _holds(log_dir: Path) -> str:
    """The valve holds of the last controller process (the restarted one), from its summary line."""
    restarts = sorted(log_dir.glob("controller_node.*.log"), key=lambda p: int(p.suffixes[0][1:]))
    log = restarts[-1] if restarts else log_dir / "controller_node.log"
    text = log.read_text(errors="replace") if log.exists() else ""
    m = re.search(r"(\d+) valve holds \((\d+) samples\)", text)
    return f"{m.group(1)} ({m.group(2)} samples)" if m else "?"


def _keep(out: Path, logs: Path, res) -> None:
    """The evidence of a run beyond the bound: its node logs and its per-sample signals."""
    shutil.copytree(logs, out / "logs", dirs_exist_ok=True)
    a, meas = res.arrays, sorted(res.samples["measurement"])
    np.savez(out / "samples.npz", stamp_ns=a["stamp_ns"], position=a["position"], reference=a["reference"],
             voltage=a["voltage"], applied_stamp_ns=np.array([t for t, _ in meas]),
             applied=np.array([m.applied_voltage for _, m in meas]))
    (out / "plant.txt").write_text("\n".join([res.plant_summary, *res.overload]) + "\n")
    print(f"     kept in {out}", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], prog="bench_bumpless.py")
    ap.add_argument("--kind", choices=OUTAGE_KINDS, default="kill", help="the outage (default kill)")
    ap.add_argument("--controller", choices=("bsmc", "pid"), default="bsmc")
    ap.add_argument("--runs", type=int, default=3, help="runs (default 3)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR",
                    help="keep each run beyond the test's bound in DIR/run_N: the node logs and "
                         "samples.npz (stamp ns, measured position m, reference m, commanded "
                         "voltage V; the measurements' stamps and applied voltage V)")
    a = ap.parse_args(argv)
    if not 1 <= a.runs <= 100:
        ap.error("--runs must be 1-100")
    print(f"machine: {machine()}")
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    print(f"case 1, {a.controller}, {a.kind} at 2 s of plant time (1 s long), {DURATION[a.kind]:g} s runs")
    margin = error_margin(a.kind, a.controller)
    print(f"(the test's bound: at most {1e3 * margin:g} mm above nominal, harness/outage.py error_margin)")
    print("run  resume (s)  max step (V)  error 1-1.5 s (mm)  nominal (mm)  above nominal (mm)  valve holds"
          "  watchdog trips  overload episodes")
    for i in range(a.runs):
        with tempfile.TemporaryDirectory(prefix="bumpless-") as tmp:
            outage = Outage(a.kind, at_s=2.0, length_s=1.0)
            res = run_graph("1", a.controller, duration=DURATION[a.kind], seed=a.seed, log_dir=Path(tmp),
                            grace=5.0, during=outage)
            try:
                r = resume_of(res, outage, case="1", controller=a.controller, duration=DURATION[a.kind],
                              seed=a.seed)
            except ValueError as exc:
                print(f"{i + 1:3d}  no resume: {exc}")
                continue
            episodes = sum(line.startswith("overloaded") for line in res.overload)
            print(f"{i + 1:3d}  {r.resume_s:10.3f}  {r.max_step:12.2f}  {1e3 * r.error:18.2f}  "
                  f"{1e3 * r.nominal_error:12.2f}  {1e3 * (r.error - r.nominal_error):18.2f}  "
                  f"{_holds(Path(tmp)):>11s}  {watchdog_trips(res):14d}  {episodes:17d}", flush=True)
            if a.keep is not None and r.error - r.nominal_error > margin:
                _keep(a.keep / f"run_{i + 1}", Path(tmp), res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
