#!/usr/bin/env python3
"""The means of issue 8 point 3 side by side: the mismatch study of the BSMC with design models
that differ in what they know, for one pair of gain presets.

Usage: python bench/robust_means.py [--bsmc-preset 200hz] [--pid-preset 200hz] [--monte-carlo 200]

Design models compared (each true plant of the study gets one):
    nominal              the case's plant (what the presets are designed with), its supply assumed
                         (``measured_supply=False``)
    supply measured      the case's plant with the true supply pressure, as the nodes take it
                         from the measurement's supply_pressure (the default of the study)
    input gain x1.25/1.5 the case's plant with the valve conductance, so R3 and the observer's
                         b0, overestimated by that factor (a conservative input gain)
    matched              the true plant (the upper bound: the controller knows the cylinder)

Prints, per model, the nominal RMSE of cases 1-4 and the targets of issue 8 met
(``core.robustness.target_check``), with the machine and the command; asserts nothing.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from pneumatic_control.core import robustness as rb  # noqa: E402
from pneumatic_control.core.model import DesignModel  # noqa: E402
from pneumatic_control.core.simulate import MATCHED, NOMINAL  # noqa: E402


def _conservative(factor: float) -> rb.ModelRule:
    return lambda nominal, _true: DesignModel(nominal.replace(sonic_conductance=nominal.sonic_conductance * factor))


#: label -> (design model, the supply measured: ``measured_supply`` of the study).
#: label -> (design model, supply measured, flow gain estimated online)
MODELS: dict[str, tuple[object, bool, bool]] = {
    "nominal": (NOMINAL, False, False),
    "supply measured": (NOMINAL, True, False),
    "supply measured, flow gain estimated (the default)": (NOMINAL, True, True),
    "input gain x1.25": (_conservative(1.25), False, False),
    "input gain x1.5": (_conservative(1.5), False, False),
    "matched": (MATCHED, False, False),
}
#: The study's rows that the targets name, and the stress row.
ENVELOPE = rb.Envelope({"mass": (0.5, 2.0, 4.0), "supply_pressure": (3.0, 5.0), "sonic_conductance": (0.7, 1.3),
                        "friction": (3.0,), "valve_frequency": (40.0,)}, dict(rb.DEFAULT_ENVELOPE.monte_carlo))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bsmc-preset", default=None)
    ap.add_argument("--pid-preset", default=None)
    ap.add_argument("--monte-carlo", type=int, default=200)
    args = ap.parse_args()
    print(f"command: python {' '.join(sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"{platform.platform()}, load average {os.getloadavg()[0]:.2f} (1 min) at the start")
    presets = {k: v for k, v in (("bsmc", args.bsmc_preset), ("pid", args.pid_preset)) if v}
    print(f"gains: bsmc {presets.get('bsmc', 'the case default')}, pid {presets.get('pid', 'the case default')}; "
          f"rows {', '.join(rb.FACTORS[n].row_label(v) for n, v in ENVELOPE.rows())}; "
          f"Monte Carlo {args.monte_carlo} plants (seed 0)")
    print("| design model | nominal RMSE mm, cases 1/2/3/4 | mean | targets met | not met |")
    print("|---|---|---:|---:|---|")
    for label, (model, measured, adapt) in MODELS.items():
        t0 = time.perf_counter()
        res = rb.run_study(["1", "2", "3", "4"], ["bsmc", "pid"], ENVELOPE, n_monte_carlo=args.monte_carlo,
                           presets=presets, model=model, measured_supply=measured, adaptation=adapt)
        checks = rb.target_check(res)
        nom = [res.runs[c]["bsmc"]["rmse_m"][0] * 1e3 for c in res.cases]
        missed = "; ".join(f"{c['case']}: {c['target'].split(':')[0]} ({c['measured']})"
                           for c in checks if not c["ok"])
        print(f"| {label} | {' / '.join(f'{v:.3f}' for v in nom)} | {np.mean(nom):.3f} | "
              f"{sum(c['ok'] for c in checks)} of {len(checks)} | {missed or '-'} |", flush=True)
        print(f"  ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
