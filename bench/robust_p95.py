#!/usr/bin/env python3
"""What the BSMC's Monte Carlo p95 is made of: the default study's joint draws with one factor
(or a group of factors) held at the case's own value, the rest drawn as before.

Usage: python bench/robust_p95.py [--monte-carlo 1000] [--cases 1,2,3,4] [--seed 0]

The target of the robustness study is p95 <= 2x the nominal RMSE per case. The nominal plant sits
at the lower end of five of the nine ranges (friction x1, viscous friction x1, no load step, the
case's encoder and pressure noise), so every drawn plant is at least as hard as the nominal on
those five; the median column shows how far the envelope's middle already is from the nominal.

Prints, per variant, p95 / nominal and median / nominal of the BSMC (default presets, the study's
design model: nominal, supply measured, flow gain, Coulomb friction and valve law estimated
online), the same draws (seed) in every row, and a last row with the design model equal to each
true plant (matched: what no estimation can beat), then the package's other BSMC gain presets on
the full draws, with each design model. Deterministic; asserts nothing.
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
from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_control.core.simulate import MATCHED, NOMINAL, simulate_batch  # noqa: E402
from pneumatic_control.errors import UsageError  # noqa: E402

#: Other BSMC gain presets compared on the full draws (each against its own nominal RMSE).
OTHER_PRESETS = ("200hz-nominal", "200hz-sim", "bandwidth-100")
#: Groups held at the case's value together (besides every factor alone).
GROUPS = (("friction", "viscous_friction"), ("friction", "viscous_friction", "load_step"),
          ("friction", "viscous_friction", "load_step", "encoder_coarser", "pressure_noise"))


def _ratios(cases: list[str], held: tuple[str, ...], n: int, seed: int, model: str,
            preset: str | None = None) -> dict[str, tuple[float, float]]:
    """(p95 / nominal, median / nominal) per case, the factors ``held`` at the case's value, the
    BSMC on gain preset ``preset`` (default: each case's).

    The draws of the other factors are those of the full envelope (``draw_factors`` draws every
    factor in order from one generator; held ones are dropped after the draw)."""
    full = dict(rb.DEFAULT_ENVELOPE.monte_carlo)
    draws = rb.draw_factors(rb.Envelope({}, full), n, seed)
    kept = {k: v for k, v in full.items() if k not in held}
    out = {}
    for case in cases:
        sc = get_scenario(case)
        plants = [sc.plant] + [rb.changed_plant(sc.plant, {k: draws[k][i] for k in kept}, sc.duration)
                               for i in range(n)]
        # (matched: the true plant in the model, nothing to estimate; nominal: the study's default)
        m = simulate_batch(sc, "bsmc", plants=plants, models=model, seed=seed, measured_supply=True,
                           adaptation=model is not MATCHED, preset=preset)
        r = np.asarray(m["rmse_m"])
        out[case] = (rb.percentile(r[1:], 95.0) / r[0], float(np.median(r[1:])) / r[0])
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--monte-carlo", type=int, default=1000, help="plants per row (default 1000)")
    ap.add_argument("--cases", default="1,2,3,4", help="comma-separated cases (default 1,2,3,4)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the draws and the noise (default 0)")
    args = ap.parse_args()
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    try:
        for c in cases:
            get_scenario(c)
        if args.monte_carlo < 1:
            raise ValueError("--monte-carlo must be >= 1")
    except (ValueError, UsageError) as exc:
        ap.error(str(exc))
    print(f"command: python {' '.join(sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"{platform.platform()}, load average {os.getloadavg()[0]:.2f} (1 min) at the start")
    print(f"BSMC, default presets and adaptation, {args.monte_carlo} joint draws (seed {args.seed}) of "
          + ", ".join(f"{k} {lo:g}-{hi:g}" for k, (lo, hi) in rb.DEFAULT_ENVELOPE.monte_carlo.items()))
    print("| held at the case's value | design model | " + " | ".join(f"case {c} p95 x nominal" for c in cases)
          + " | " + " | ".join(f"case {c} median x nominal" for c in cases) + " |")
    print("|---|---|" + "---:|" * (2 * len(cases)))
    rows = [((), NOMINAL, None)] + [((k,), NOMINAL, None) for k in rb.DEFAULT_ENVELOPE.monte_carlo]
    rows += [(g, NOMINAL, None) for g in GROUPS] + [((), MATCHED, None)]
    rows += [((), model, p) for p in OTHER_PRESETS for model in (NOMINAL, MATCHED)]
    t0 = time.perf_counter()
    for held, model, preset in rows:
        r = _ratios(cases, held, args.monte_carlo, args.seed, model, preset)
        label = ", ".join(held) if held else "nothing (the study's draws)"
        design = "matched" if model is MATCHED else "nominal, estimated online"
        print(f"| {label} | {design}{f'; gains {preset}' if preset else ''} | "
              + " | ".join(f"{r[c][0]:.2f}" for c in cases) + " | " + " | ".join(f"{r[c][1]:.2f}" for c in cases)
              + " |", flush=True)
        print(f"  ({time.perf_counter() - t0:.0f} s elapsed)", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
