#!/usr/bin/env python3
"""Acceptance of the identification (issue 8, point 4), from the project's own commands.

For each changed plant (mass x4; supply 5 MPa; sonic conductance x0.7; all three at once):

1. ``pneumatic simulate --case ident --plant-set ... --record DIR``: the identification run on the
   changed plant (the P controller of case ident; the design model is not used by it);
2. ``pneumatic identify DIR --out DIR.yaml``: the fit; table A compares every parameter with the
   simulated plant (error %; the acceptance asks <= 10 % for each identified one);
3. ``pneumatic simulate --case C --controller bsmc --plant-set ... --model-file M``, for cases
   1-4, with M = the nominal model (none), the identified one and the true (matched) one;
   table B gives the RMSE of each and the ratio identified / matched (acceptance: <= 1.5).
   Each case is identified on its own plant (its supply and load, plus the change): a drive is
   commissioned at the supply it runs with.

``--live`` adds one identification run over the ROS graph, ``pneumatic run --case ident
--record DIR`` on the nominal plant (run under ``scripts/isolated``), and its table A row.

Usage: python bench/bench_ident.py [--out-dir DIR] [--cases 1,2,3,4] [--live]
Prints figures with the machine, date, commit and the commands; asserts nothing (not a test).
"""
from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pneumatic_control.cli.identify import truth_table  # noqa: E402
from pneumatic_control.cli.main import main as pneumatic  # noqa: E402
from pneumatic_control.core.model_file import write_model_file  # noqa: E402
from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_sim.params import P_ATM  # noqa: E402

#: The acceptance's changed plants: name -> field changes relative to a case's plant.
CHANGES = {
    "mass x4": lambda p: {"mass": 4.0 * p.mass},
    "supply 5 MPa": lambda p: {"supply_pressure": 5.0e6 + P_ATM},
    "conductance x0.7": lambda p: {"sonic_conductance": 0.7 * p.sonic_conductance},
    "all three": lambda p: {"mass": 4.0 * p.mass, "supply_pressure": 5.0e6 + P_ATM,
                            "sonic_conductance": 0.7 * p.sonic_conductance},
}


def run(argv: list[str], log: list[str], *, ok: tuple[int, ...] = (0,)) -> dict:
    """``pneumatic ARGV --json`` in this process; its JSON. The command goes into ``log``."""
    log.append("pneumatic " + " ".join(argv))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = pneumatic(argv + ["--json"])
    if status not in ok:
        raise SystemExit(f"`pneumatic {' '.join(argv)}` failed with status {status}")
    return json.loads(out.getvalue())


_IDENTIFIED: dict[tuple, tuple[dict, Path, dict]] = {}


def plant_set(changes: dict[str, float]) -> list[str]:
    return [a for k, v in changes.items() for a in ("--plant-set", f"{k}={v!r}")]


def identify_changed(name: str, case: str, out: Path, log: list[str]) -> tuple[dict, Path, dict]:
    """Identification run on case ``case``'s plant with change ``name``: (identify JSON, model
    file, the field changes relative to the ident case's plant)."""
    ident, sc = get_scenario("ident").plant, get_scenario(case).plant
    true = sc.replace(**CHANGES[name](sc))
    diff = {k: v for k, v in true.to_dict().items() if isinstance(v, float) and v != getattr(ident, k)}
    key = tuple(sorted(diff.items()))
    if key not in _IDENTIFIED:  # cases 2 and 3 share a plant
        slug = f"ident_{name.replace(' ', '_').replace('.', '')}_plant{case}"
        bag, model = out / slug, out / f"{slug}.yaml"
        run(["simulate", "--case", "ident", *plant_set(diff), "--record", str(bag), "--force"], log)
        res = run(["identify", str(bag), "--out", str(model), "--force"], log)
        _IDENTIFIED[key] = (res, model, diff)
    return _IDENTIFIED[key]


def table_a(title: str, res: dict, truth: object) -> list[str]:
    return [f"### {title}", "", truth_table(res["estimates"], truth), ""]


def bsmc_rmse(case: str, diff: dict, model: Path | None, log: list[str]) -> float:
    argv = ["simulate", "--case", case, "--controller", "bsmc", *plant_set(diff)]
    argv += ["--model-file", str(model)] if model is not None else []
    return run(argv, log)["metrics"]["rmse_m"]


def table_b(cases: list[str], out: Path, log: list[str]) -> list[str]:
    lines = ["| change | case | RMSE nominal model mm | RMSE identified model mm | RMSE matched model mm "
             "| identified / matched |", "|---|---|---:|---:|---:|---:|"]
    for name in CHANGES:
        for case in cases:
            sc = get_scenario(case).plant
            true = sc.replace(**CHANGES[name](sc))
            diff = {k: v for k, v in true.to_dict().items() if isinstance(v, float) and v != getattr(sc, k)}
            _, ident_model, _ = identify_changed(name, case, out, log)
            matched = write_model_file(out / f"true_{name.replace(' ', '_')}_{case}.yaml", true, force=True,
                                       header="the simulated plant (the matched design model)")
            r = [bsmc_rmse(case, diff, m, log) for m in (None, ident_model, matched)]
            lines.append(f"| {name} | {case} | {1e3 * r[0]:.3f} | {1e3 * r[1]:.3f} | {1e3 * r[2]:.3f} | "
                         f"{r[1] / r[2]:.3f} |")
    return lines + [""]


def commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out-dir", type=Path, default=None, help="where the bags and model files go "
                    "(default: a temporary directory, removed at the end)")
    ap.add_argument("--cases", default="1,2,3,4", help="cases of table B (default 1,2,3,4)")
    ap.add_argument("--live", action="store_true", help="also identify from a live ROS graph run")
    args = ap.parse_args()
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    tmp = None if args.out_dir else tempfile.TemporaryDirectory(prefix="bench_ident_")
    out = args.out_dir or Path(tmp.name)
    out.mkdir(parents=True, exist_ok=True)
    print(f"command: python {' '.join(sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"{platform.platform()}; date {datetime.date.today().isoformat()}; commit {commit()}")
    log: list[str] = []
    lines = ["## A. Identified parameters (`pneumatic simulate --case ident --plant-set ... --record`, "
             "`pneumatic identify`)", ""]
    ident = get_scenario("ident").plant
    for name in CHANGES:
        res, _, _ = identify_changed(name, "ident", out, log)
        lines += table_a(name, res, ident.replace(**CHANGES[name](ident)))
    if args.live:
        bag = out / "ident_live_nominal"
        live = run(["run", "--case", "ident", "--record", str(bag), "--force"], log, ok=(0, 1))
        t = live["timing"]
        lines += [f"live run: {live['wall_s']:.1f} s wall, clean stop {live['clean_stop']}, late commands "
                  f"{100 * t['late_fraction']:.2f} %, stalls {int(t['stalls'])}, missing measurements "
                  f"{int(t['missing_samples'])}", ""]
        res = run(["identify", str(bag), "--out", str(out / "ident_live_nominal.yaml"), "--force"], log)
        lines += table_a("live ROS graph (pneumatic run), nominal plant", res, ident)
    lines += ["## B. BSMC (preset 200hz) on the changed plants: design model nominal, identified, matched", ""]
    lines += table_b(cases, out, log)
    print("\n".join(lines))
    print(f"({len(log)} pneumatic commands; the first of each kind:)")
    seen = set()
    for c in log:
        key = (c.split()[1], "--record" in c, "--model-file" in c)
        if key not in seen:
            seen.add(key)
            print(f"  {c}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
