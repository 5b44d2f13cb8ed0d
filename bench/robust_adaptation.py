#!/usr/bin/env python3
"""The online flow-gain estimate (``--adaptation``, core/adaptation.py) on the plants it is for.

Usage: python bench/robust_adaptation.py [--cases 1,2,3,4] [--duration S] [--plot PNG] [--repeat N]

Prints, with the machine and the command (asserts nothing; docs/ROBUSTNESS.md quotes it):

1. per case, the BSMC (default preset, design model nominal, supply measured, seed 0) without and
   with adaptation on the nominal plant, conductance x0.7 and x1.3 and the ``paper`` valve law
   (a flow that goes as sqrt(dp) where the design model's ISO 6358 law is choked): RMSE, x the
   BSMC's nominal RMSE without adaptation, BSMC / PID (PID on the same plant), the estimate
   and the design model's valve law at the end of the run;
2. the estimator's other settings on the same plants: the valve law kept (``law_selection:
   false``: the flow gain alone on the model's law), per metering edge (``rows: edges``), a
   covariance floor (``covariance_min: 1``), change detection (``change_threshold: 0.1``), and,
   for contrast, the design model set to the ``paper`` law itself (no adaptation);
3. convergence on case 1 from conductance x0.7 and x1.3 and on the ``paper`` valve law: the time
   at which the estimate enters and stays within 10 % of the truth (1 on the ``paper`` law: the
   plant's ``g`` is the model's), its end value, when the valve law switched (``--plot``: the
   estimate and the tracking error against time);
4. cost: ``simulate`` of case 1 (best of ``--repeat`` in this process) and ``simulate_batch`` of
   100 plants (best of 3), without adaptation, with the flow gain estimated alone (the law
   kept), with the Coulomb friction too, and with the valve law chosen too (the default);
5. the valve law's choice on the robustness study's plants (the one-at-a-time rows and
   ``--law-plants`` Monte Carlo plants per case, seed 0, the gas law's plants), with the supply
   measured and without: how many runs differ with and without law selection (a run differs only
   if the law switched), and how many of them are more than 5 % better or worse.

"With adaptation" in tables 1-3 is the default: the flow gain and the Coulomb friction estimated,
the valve law chosen.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from pneumatic_control.core import adaptation as ad  # noqa: E402
from pneumatic_control.core import robustness as rb  # noqa: E402
from pneumatic_control.core.model import DesignModel  # noqa: E402
from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_control.core.simulate import simulate, simulate_batch  # noqa: E402

#: label -> change of the true plant (conductance: the study's factor; paper: the valve law).
PLANTS = {"nominal": {}, "conductance x0.7": {"sonic_conductance": 0.7},
          "conductance x1.3": {"sonic_conductance": 1.3}, "`paper` valve law": "paper"}
#: label -> adaptation settings of the variants table (``simulate(adaptation=...)``).
VARIANTS = {"default (one weighted row)": True,
            "law kept (`law_selection: false`)": {"law_selection": False}, "per edge (`rows: edges`)": {"rows": "edges"},
            "covariance floor (`covariance_min: 1`)": {"covariance_min": 1.0},
            "change detection (`change_threshold: 0.1`)": {"change_threshold": 0.1}}


def _plant(sc, change):
    if change == "paper":
        return sc.plant.replace(model="paper")
    return rb.changed_plant(sc.plant, change, sc.duration)


def _mm(r) -> float:
    return r.metrics["rmse_m"] * 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default="1,2,3,4")
    ap.add_argument("--duration", type=float, default=None, help="override every case's duration, s")
    ap.add_argument("--plot", default=None, help="PNG of the convergence runs")
    ap.add_argument("--repeat", type=int, default=15, help="runs timed per figure of the cost table")
    ap.add_argument("--law-plants", type=int, default=300,
                    help="Monte Carlo plants per case of table 5 (default 300)")
    args = ap.parse_args()
    if args.duration is not None and not (np.isfinite(args.duration) and args.duration > 0):
        ap.error("--duration must be a positive number of seconds")
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    if args.law_plants < 0:
        ap.error("--law-plants must be >= 0")
    cases = [c for c in args.cases.split(",") if c]
    print(f"command: python {' '.join(sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    d = args.duration

    print("\n1. BSMC without and with adaptation (default preset, design model nominal, supply measured, seed 0)")
    print("| case | true plant | RMSE mm without | x nominal | bsmc/pid | RMSE mm with | x nominal | bsmc/pid "
          "| estimate at the end | valve law at the end |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for c in cases:
        sc = get_scenario(c)
        nom = nom_on = None
        for label, change in PLANTS.items():
            plant = _plant(sc, change)
            pid = _mm(simulate(sc, "pid", plant=plant, duration=d))
            off = _mm(simulate(sc, "bsmc", plant=plant, duration=d, adaptation=False))
            r = simulate(sc, "bsmc", plant=plant, duration=d, adaptation=True)
            nom = off if nom is None else nom
            nom_on = _mm(r) if nom_on is None else nom_on  # (each column's x nominal: its own nominal row)
            print(f"| {c} | {label} | {off:.3f} | {off / nom:.2f} | {off / pid:.2f} | {_mm(r):.3f} | "
                  f"{_mm(r) / nom_on:.2f} | {_mm(r) / pid:.2f} | {r.metrics['flow_gain_final']:.3f} | "
                  f"{r.valve_law} |", flush=True)

    print("\n2. BSMC RMSE mm with the estimator's settings (x the nominal RMSE without adaptation), "
          "and with the design model on the `paper` law")
    heads = list(VARIANTS) + ["design model `paper` law, no adaptation"]
    print("| case | true plant | " + " | ".join(heads) + " |")
    print("|---|---|" + "---:|" * len(heads))
    for c in cases:
        sc = get_scenario(c)
        nom = _mm(simulate(sc, "bsmc", duration=d, adaptation=False))
        for label, change in PLANTS.items():
            plant = _plant(sc, change)
            cells = [_mm(simulate(sc, "bsmc", plant=plant, duration=d, adaptation=a)) for a in VARIANTS.values()]
            paper = (_mm(simulate(sc, "bsmc", plant=plant, duration=d, model=DesignModel(sc.plant.replace(model="paper")), adaptation=False))
                     if change == "paper" else None)
            cells.append(paper)
            print(f"| {c} | {label} | " + " | ".join("-" if v is None else f"{v:.3f} ({v / nom:.2f}x)"
                                                     for v in cells) + " |", flush=True)

    print("\n3. Convergence, case 1, BSMC with adaptation (within 10 % of the truth from then on)")
    print("| true plant | within 10 % after s | estimate at the end | valve law (switched at s) | RMSE mm |")
    print("|---|---:|---:|---|---:|")
    sc = get_scenario("1")
    runs = {}
    for label, change, f in (("conductance x0.7", {"sonic_conductance": 0.7}, 0.7),
                             ("conductance x1.3", {"sonic_conductance": 1.3}, 1.3),
                             ("`paper` valve law", "paper", 1.0)):
        r = simulate(sc, "bsmc", plant=_plant(sc, change), duration=d, adaptation=True)
        t, g = r["t"], r["flow_gain"]
        out = np.nonzero(np.abs(g / f - 1.0) > 0.1)[0]
        t_in = float(t[out[-1] + 1]) if out.size and out[-1] + 1 < t.size else (float(t[0]) if not out.size else float("nan"))
        switched = _switches(sc, r)
        runs[label] = (r, f, switched)
        law = r.valve_law + (f" ({', '.join(f'{x:.2f}' for x in switched)})" if switched else "")
        within = f"{t_in:.2f}" if change != "paper" else "-"  # (its factor is on the law in use)
        print(f"| {label} | {within} | {g[-1]:.3f} | {law} | {_mm(r):.3f} |")
    if args.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(8, 5.5))
        for i, (label, (r, f, switched)) in enumerate(runs.items()):
            name = label.replace("`", "")
            a1.plot(r["t"], r["flow_gain"], color=f"C{i}", label=name)
            a1.axhline(f, color="grey", lw=0.6, ls="--")
            a2.plot(r["t"], (r["position"] - r["ref_position"]) * 1e3, color=f"C{i}", lw=0.8, label=name)
            for x in switched:
                for ax in (a1, a2):
                    ax.axvline(x, color=f"C{i}", lw=0.8, ls=":")
        a1.set_ylabel("flow-gain estimate (1, on the law in use)")
        a1.legend()
        a2.set_ylabel("tracking error (mm)")
        a2.set_xlabel("time (s)")
        a1.set_title("case 1, BSMC with --adaptation, design model nominal (dotted: the valve law switched)")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=100)
        print(f"figure: {args.plot}")

    print(f"\n4. Cost, case 1, BSMC: simulate best of {args.repeat}, simulate_batch of 100 plants best of 3")
    print("| adaptation | simulate ms | x real time | simulate_batch s | scenario-s per s |")
    print("|---|---:|---:|---:|---:|")
    labels = {False: "off", "flow": "flow gain only (law kept)", "friction": "flow gain and friction (law kept)",
              True: "flow gain, friction and valve law (default)"}
    settings = {False: False, "flow": {"friction": False, "law_selection": False},
                "friction": {"law_selection": False}, True: True}
    dur = d if d is not None else sc.duration
    rng = np.random.default_rng(0)
    plants = [rb.changed_plant(sc.plant, {"mass": m}, sc.duration) for m in rng.uniform(0.5, 2.0, 100)]
    for key in (False, "flow", "friction", True):
        a = settings[key]
        simulate(sc, "bsmc", duration=d, adaptation=a)  # compiled / cached before timing
        simulate_batch(sc, "bsmc", plants=plants[:2], adaptation=a)
        best = min(_timed(lambda: simulate(sc, "bsmc", duration=d, adaptation=a)) for _ in range(args.repeat))
        batch = min(_timed(lambda: simulate_batch(sc, "bsmc", plants=plants, adaptation=a)) for _ in range(3))
        print(f"| {labels[key]} | {best * 1e3:.1f} | {dur / best:.0f} | {batch:.2f} | "
              f"{100 * sc.duration / batch:.0f} |", flush=True)
    _law_table(cases, args.law_plants, d)
    return 0


def _law_table(cases: list[str], n: int, duration: float | None) -> None:
    """Table 5: the runs of the study's plants that law selection changes."""
    print(f"\n5. The valve law's choice on the study's plants (one-at-a-time rows and {n} Monte Carlo "
          "plants per case, seed 0; BSMC, with and without law selection)")
    print("| case | supply | runs | differ | > 5 % better | > 5 % worse | Monte Carlo p95 mm without / with |")
    print("|---|---|---:|---:|---:|---:|---|")
    env = rb.DEFAULT_ENVELOPE
    draws = rb.draw_factors(env, n, 0) if n else {}
    for c in cases:
        sc = get_scenario(c)
        sc = sc.with_duration(duration) if duration is not None else sc
        plants = rb.study_plants(sc, env, draws)
        mc = slice(1 + len(env.rows()), None)
        for measured in (True, False):
            runs = [simulate_batch(sc, "bsmc", plants=plants, measured_supply=measured, adaptation=a)["rmse_m"]
                    for a in ({"law_selection": False}, True)]
            off, on = runs
            p95 = (f"{np.percentile(off[mc], 95) * 1e3:.3f} / {np.percentile(on[mc], 95) * 1e3:.3f}"
                   if n else "-")
            supply = "measured" if measured else "the model's (--no-measured-supply)"
            print(f"| {c} | {supply} | {len(on)} | "
                  f"{int(np.sum(on != off))} | {int(np.sum(on < 0.95 * off))} | {int(np.sum(on > 1.05 * off))} | "
                  f"{p95} |", flush=True)


def _switches(sc, r) -> list[float]:
    """When the valve law switched in run ``r``: FlowGainEstimator (the same kernel as the
    compiled loop, test_law_selection.py) replayed on its measurements, s."""
    est = ad.FlowGainEstimator(DesignModel(sc.plant))
    law, out = est.valve_law, []
    for k in range(len(r["t"])):
        est.update(r["position"][k], r["pressure_1"][k], r["pressure_2"][k],
                   r["voltage"][k - 1] if k else 0.0, sc.dt)
        if est.valve_law != law:
            law = est.valve_law
            out.append(float(r["t"][k]))
    return out


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


if __name__ == "__main__":
    sys.exit(main())
