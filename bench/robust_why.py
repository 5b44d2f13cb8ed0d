#!/usr/bin/env python3
"""Why the BSMC loses when the true plant's input gain differs from the design model's: measured.

Usage: python bench/robust_why.py [--case 1] [--preset 200hz]

For the nominal plant and the rows of issue 8's table (supply 5 and 3 MPa, conductance x0.7,
mass x0.5 and x4), with the design model nominal, one run each; per row:

* ``R3 ratio``: R3 of the true plant over R3 of the design model (Eq. 10), both branches, at
  mid-stroke and the run's median chamber pressures: the input-gain error the ESO must lump;
* ``p > model supply``: share of samples in which a measured chamber pressure is above the
  design model's supply pressure (the model then believes that chamber cannot be filled further);
* ``xi RMS``: RMS of the true lumped disturbance xi of Eq. (10) w.r.t. the design model, m/s^3
  (what the ESO's z4 has to follow; nominal: friction and load only);
* ``e peak Hz``: frequency of the largest peak of the tracking error's spectrum over the second
  half of the run, next to the true plant's pneumatic natural frequency sqrt(-R1)/(2 pi) at
  mid-stroke and the median pressures;
* RMSE and flags (``core.robustness.flags``).

Prints with the machine and the command; asserts nothing.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from pneumatic_control.core import robustness as rb  # noqa: E402
from pneumatic_control.core.model import DesignModel  # noqa: E402
from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_control.core.simulate import simulate  # noqa: E402

ROWS = [{}, {"supply_pressure": 5.0}, {"supply_pressure": 3.0}, {"sonic_conductance": 0.7},
        {"mass": 0.5}, {"mass": 4.0}]


def _row(sc, preset, change: dict) -> str:
    plant = rb.changed_plant(sc.plant, change, sc.duration)
    # (the supply assumed, the flow gain the model's: the input-gain error as the ESO meets it)
    r = simulate(sc, "bsmc", plant=plant, preset=preset, measured_supply=False, adaptation=False)
    p1, p2 = float(np.median(r["pressure_1"])), float(np.median(r["pressure_2"]))
    _, _, mp, mn = DesignModel(sc.plant).r_terms(0.0, p1, p2)
    r1t, _, tp, tn = DesignModel(plant).r_terms(0.0, p1, p2)
    above = np.mean(np.maximum(r["pressure_1"], r["pressure_2"]) > sc.plant.supply_pressure)
    half = len(r["t"]) // 2
    e = (r["position"] - r["ref_position"])[half:]
    spec = np.abs(np.fft.rfft(e - e.mean()))
    f = np.fft.rfftfreq(e.size, sc.dt)
    peak = f[1 + int(np.argmax(spec[1:]))]
    m = r.metrics
    fl = rb.flags({k: np.array([v]) for k, v in m.items()})
    flags = ",".join(k for k in rb.FLAG_NAMES if fl[k][0]) or "-"
    label = ", ".join(rb.FACTORS[k].row_label(v) for k, v in change.items()) or "nominal"
    return (f"| {label} | {tp / mp:.2f} / {tn / mn:.2f} | {100 * above:.1f} | "
            f"{np.sqrt(np.mean(r['true_disturbance'] ** 2)):.0f} | {peak:.2f} | "
            f"{math.sqrt(-r1t) / (2 * math.pi):.1f} | {m['rmse_m'] * 1e3:.3f} | {flags} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", default="1")
    ap.add_argument("--preset", default=None, help="BSMC preset (default: the case's)")
    args = ap.parse_args()
    sc = get_scenario(args.case)
    print(f"command: python {' '.join(sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print(f"case {sc.name}, BSMC preset {args.preset or sc.controller_preset}, design model nominal "
          f"(supply {(sc.plant.supply_pressure - 101325.0) / 1e6:g} MPa gauge)")
    print(table(args.case, args.preset))
    return 0


def table(case: str = "1", preset: str | None = None) -> str:
    """The Markdown table of ``case`` with BSMC ``preset`` (None: the case's), one row per ROWS
    entry (test/docs_check.py checks docs/ROBUSTNESS.md against it)."""
    sc = get_scenario(case)
    lines = ["| true plant | R3 ratio u>0 / u<0 | p > model supply % | xi RMS m/s^3 | e peak Hz "
             "| pneumatic natural freq. Hz | RMSE mm | flags |", "|---|---:|---:|---:|---:|---:|---:|---|"]
    lines += [_row(sc, preset, change) for change in ROWS]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
