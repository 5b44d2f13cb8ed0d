#!/usr/bin/env python3
"""The BSMC's friction feedforward (gain ``friction_velocity``): what it does, and how its value
was chosen. Prints tables with the machine and the command; asserts nothing.

Usage: python bench/friction_sweep.py [--preset 200hz] [--values 0,0.001,0.002,...] [--duration S]

1. Sweep: case 1-4 BSMC RMSE (mm) per ``friction_velocity`` (m/s; 0 = off), commands on time and
   one sample (5 ms) late, the flow-gain estimate off and on.
2. The true plant's Coulomb (and static) friction scaled while the design model keeps its own
   (the feedforward then over- or under-compensates): RMSE with the feedforward off and at the
   preset's value, estimate on (the default).
3. Sensitivity to the valve's flow gain (true plant's conductance x0.9-x1.1, design model
   nominal), case 1, feedforward off / on, estimate off / on.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from pneumatic_control.core.controllers import BSMC_PRESETS  # noqa: E402
from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_control.core.simulate import simulate  # noqa: E402

CASES = ("1", "2", "3", "4")


def _floats(text: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not vals or any(not (v >= 0.0) for v in vals):
        raise argparse.ArgumentTypeError(f"values must be >= 0 m/s, got {text!r}")
    return vals


def rmse_mm(case: str, **kw) -> float:
    sc = get_scenario(case)
    if kw.pop("late", False):
        kw["latency"] = sc.dt
    return 1e3 * simulate(sc, "bsmc", **kw).metrics["rmse_m"]


def sweep(preset: str, values: list[float], duration: float | None) -> None:
    print(f"1. BSMC RMSE mm per friction_velocity (preset {preset}, design model nominal, seed 0), "
          "on time / one sample late")
    print("| friction_velocity m/s | estimate | " + " | ".join(f"case {c}" for c in CASES) + " |")
    print("|---:|---|" + "---:|" * len(CASES))
    for adapt in (False, True):
        for v in values:
            cells = []
            for c in CASES:
                kw = dict(preset=preset, gains={"friction_velocity": v}, adaptation=adapt, duration=duration)
                cells.append(f"{rmse_mm(c, **kw):.3f} / {rmse_mm(c, late=True, **kw):.3f}")
            print(f"| {v:g} | {'on' if adapt else 'off'} | " + " | ".join(cells) + " |", flush=True)


def friction_rows(preset: str, duration: float | None) -> None:
    vs = BSMC_PRESETS[preset]["friction_velocity"]
    print(f"\n2. True friction scaled, design model nominal (its Coulomb friction fed forward), "
          f"estimate on: RMSE mm, feedforward off / at {vs:g} m/s")
    factors = (0.0, 0.5, 1.0, 2.0, 3.0)
    print("| case | " + " | ".join(f"friction x{f:g}" for f in factors) + " |")
    print("|---|" + "---:|" * len(factors))
    for c in CASES:
        p = get_scenario(c).plant
        cells = []
        for f in factors:
            q = p.replace(coulomb_friction=f * p.coulomb_friction, static_friction=f * p.static_friction)
            off = rmse_mm(c, preset=preset, plant=q, gains={"friction_velocity": 0.0}, duration=duration)
            on = rmse_mm(c, preset=preset, plant=q, duration=duration)
            cells.append(f"{off:.3f} / {on:.3f}")
        print(f"| {c} | " + " | ".join(cells) + " |", flush=True)


def flow_gain_rows(preset: str, duration: float | None) -> None:
    print("\n3. Case 1, true valve conductance scaled (design model nominal): RMSE mm")
    factors = (0.9, 0.96, 0.98, 1.0, 1.02, 1.04, 1.1)
    print("| feedforward | estimate | " + " | ".join(f"x{f:g}" for f in factors) + " |")
    print("|---|---|" + "---:|" * len(factors))
    p = get_scenario("1").plant
    for ff in (False, True):
        for adapt in (False, True):
            gains = None if ff else {"friction_velocity": 0.0}
            cells = [f"{rmse_mm('1', preset=preset, plant=p.replace(sonic_conductance=f * p.sonic_conductance), gains=gains, adaptation=adapt, duration=duration):.3f}"
                     for f in factors]
            print(f"| {'on' if ff else 'off'} | {'on' if adapt else 'off'} | " + " | ".join(cells) + " |",
                  flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="200hz", choices=sorted(BSMC_PRESETS), help="BSMC preset (default 200hz)")
    ap.add_argument("--values", type=_floats, default=[0.0, 0.001, 0.002, 0.003, 0.005, 0.01, 0.02, 0.05],
                    help="friction_velocity values, m/s (default 0,0.001,0.002,0.003,0.005,0.01,0.02,0.05)")
    ap.add_argument("--duration", type=float, default=None, help="s of each case (default: the case's, 20 s)")
    args = ap.parse_args(argv)
    if args.duration is not None and not args.duration > 0.0:
        ap.error(f"--duration must be > 0 s, got {args.duration}")
    print("command: python bench/friction_sweep.py" + "".join(f" {a}" for a in (argv if argv is not None else sys.argv[1:])))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    t0 = time.perf_counter()
    sweep(args.preset, args.values, args.duration)
    friction_rows(args.preset, args.duration)
    flow_gain_rows(args.preset, args.duration)
    print(f"\n({time.perf_counter() - t0:.0f} s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
