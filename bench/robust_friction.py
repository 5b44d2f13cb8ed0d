#!/usr/bin/env python3
"""The online Coulomb friction estimate (``--friction-adaptation``, core/adaptation.py) on
plants whose seals are not the design model's.

Usage: python bench/robust_friction.py [--cases 1,2,3,4] [--factors 0.5,1,2,3] [--duration S] [--plot PNG]

Prints, with the machine and the command (asserts nothing; docs/ROBUSTNESS.md quotes it):

1. per case and friction factor (Coulomb and static friction of the true plant scaled
   together, as the robustness study's ``friction`` factor), the BSMC (default preset, design
   model nominal, supply measured, flow-gain estimate on, seed 0) without the friction estimate
   (``{"friction": False}``), with it (the default), and with the design model given the true
   plant's friction (``model="matched"`` would also match the rest; only the friction is set
   here), the PID for contrast; RMSE in mm, x the BSMC's nominal RMSE with the default, the
   estimate at the end (N) against the truth, the time after which it stays within 10 % of the
   truth (s; "-" when it never moves off the model's value);
2. ``--plot``: the estimate against time for case 1 at each factor, and the tracking error
   without and with it at the largest factor.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from pneumatic_control.core.model import DesignModel  # noqa: E402
from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_control.core.simulate import simulate  # noqa: E402


def _scaled(p, f: float):
    return p.replace(coulomb_friction=f * p.coulomb_friction, static_friction=f * p.static_friction)


def _mm(r) -> float:
    return r.metrics["rmse_m"] * 1e3


def _settled(t: np.ndarray, fc: np.ndarray, truth: float) -> float:
    """Time (s) from which the estimate stays within 10 % of ``truth``; NaN if it never does."""
    out = np.nonzero(np.abs(fc / truth - 1.0) > 0.10)[0]
    if not out.size:
        return float(t[0])
    return float(t[out[-1] + 1]) if out[-1] + 1 < t.size else math.nan


def _factors(text: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--factors must be numbers, got {text!r}") from None
    if not vals or not all(math.isfinite(v) and 0.0 < v <= 20.0 for v in vals):
        raise argparse.ArgumentTypeError(f"--factors must lie in (0, 20], got {text!r}")
    return vals


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default="1,2,3,4")
    ap.add_argument("--factors", type=_factors, default=[0.5, 1.0, 2.0, 3.0],
                    help="friction factors of the true plant (default 0.5,1,2,3)")
    ap.add_argument("--duration", type=float, default=None, help="override every case's duration, s")
    ap.add_argument("--plot", default=None, help="PNG of case 1's estimates")
    args = ap.parse_args()
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        ap.error("--duration must be a positive number of seconds")
    cases = [c for c in args.cases.split(",") if c]
    try:
        scenarios = {c: get_scenario(c) for c in cases}
    except Exception as e:  # (UsageError: an unknown case)
        ap.error(str(e))
    print(f"command: python {' '.join(sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    d = args.duration
    print("\n1. BSMC without and with the Coulomb friction estimate (default preset, design model nominal, "
          "supply measured, flow gain estimated, seed 0)")
    print("| case | friction | RMSE mm without | with (default) | x nominal | model told the friction "
          "| pid | estimate at the end N (truth) | within 10 % after s |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    runs: dict[float, tuple] = {}
    for c, sc in scenarios.items():
        nominal = _mm(simulate(sc, "bsmc", duration=d))
        for f in args.factors:
            plant = _scaled(sc.plant, f)
            off = simulate(sc, "bsmc", plant=plant, duration=d, adaptation={"friction": False})
            on = simulate(sc, "bsmc", plant=plant, duration=d)
            told = simulate(sc, "bsmc", plant=plant, duration=d, adaptation={"friction": False},
                            model=DesignModel(_scaled(sc.plant, f)))
            pid = simulate(sc, "pid", plant=plant, duration=d)
            truth = plant.coulomb_friction
            fc = on["coulomb_friction"]
            moved = bool(np.any(fc != sc.plant.coulomb_friction))
            t_in = _settled(on["t"], fc, truth) if moved else math.nan
            print(f"| {c} | x{f:g} | {_mm(off):.3f} | {_mm(on):.3f} | {_mm(on) / nominal:.2f} | "
                  f"{_mm(told):.3f} | {_mm(pid):.3f} | {fc[-1]:.1f} ({truth:g}) | "
                  f"{'-' if not moved else ('never' if math.isnan(t_in) else f'{t_in:.2f}')} |", flush=True)
            if c == "1":
                runs[f] = (on, off)
    if args.plot and runs:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(8, 5.5))
        fc0 = scenarios["1"].plant.coulomb_friction
        for f, (on, _) in runs.items():
            line, = a1.plot(on["t"], on["coulomb_friction"], label=f"friction x{f:g}")
            a1.axhline(f * fc0, color=line.get_color(), lw=0.6, ls="--")
        top = max(runs)
        on, off = runs[top]
        a2.plot(off["t"], (off["position"] - off["ref_position"]) * 1e3, lw=0.7, color="C7",
                label=f"friction x{top:g}, model's friction")
        a2.plot(on["t"], (on["position"] - on["ref_position"]) * 1e3, lw=0.8, color="C3",
                label=f"friction x{top:g}, estimated")
        a1.set_ylabel("Coulomb friction in use (N)")
        a1.legend(fontsize=8)
        a2.set_ylabel("tracking error (mm)")
        a2.set_xlabel("time (s)")
        a2.legend(fontsize=8)
        a1.set_title("case 1, BSMC, design model nominal (dashed: the true plant's)")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=100)
        print(f"figure: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
