"""``pneumatic simulate``, ``pneumatic compare`` and ``pneumatic tune``: the offline simulator."""
from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from pneumatic_control.errors import UsageError

PAPER_TABLE6 = {  # Table 6 "RMSE" (Eq. 34) as printed; the paper gives no unit
    "pid": {"1": 5.9e-2, "2": 7.18e-2, "3": 7.32e-2, "4": 6.4e-2, "average": 6.7e-2},
    "bsmc": {"1": 8.5e-3, "2": 9.73e-3, "3": 3.23e-2, "4": 1.1e-2, "average": 1.54e-2},
}
PAPER_TABLE3 = {  # simulation, Table 3 (MAE, Eq. 34, ITAE) as printed
    "pid": {"mae": 1.325e-3, "paper_rmse": 5.213e-3, "itae": 18.72},
    "bsmc": {"mae": 6.562e-5, "paper_rmse": 1.519e-4, "itae": 1.323},
}
#: As stated (abstract, Sec. 4.5): from Table 6's unrounded averages (PID 6.7e-2, BSMC 1.53825e-2);
#: (6.7 - 1.54) / 6.7 of the rounded ones is 77.01 (docs/PAPER.md).
PAPER_REDUCTION = 77.04


def parse_gains(items: Sequence[str] | None) -> dict[str, float]:
    """``["kp=100", "ki=2e3"]`` -> ``{"kp": 100.0, "ki": 2000.0}`` (non-finite values refused)."""
    out: dict[str, float] = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise UsageError(f"--gain expects NAME=VALUE, got {item!r}")
        try:
            v = float(value)
        except ValueError:
            raise UsageError(f"--gain {name}: {value!r} is not a number") from None
        if not math.isfinite(v):
            raise UsageError(f"--gain {name} must be finite, got {value}")
        out[name.strip()] = v
    return out


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def _latencies(text: str) -> tuple[float, ...]:
    """``"0,0.005"`` -> (0.0, 0.005) s; UsageError on anything else (range checked by the simulator)."""
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UsageError(f"--latencies: {text!r} is not a comma-separated list of seconds") from None
    if not vals or not all(math.isfinite(v) and v >= 0.0 for v in vals):
        raise UsageError(f"--latencies: need one or more finite values >= 0 s, got {text!r}")
    return vals


def _mm(v: float) -> str:
    return "nan" if not math.isfinite(v) else f"{v * 1e3:.4f}"


def metrics_table(m: dict[str, float]) -> str:
    rows = [
        ("RMSE (usual)", _mm(m["rmse_m"]), "mm"),
        ("RMSE (paper Eq. 34: std of |e|)", _mm(m["paper_rmse_m"]), "mm"),
        ("MAE (Eq. 33)", _mm(m["mae_m"]), "mm"),
        ("ITAE (Eq. 35)", f"{m['itae_m_s']:.4g}", "m s"),
        ("MEP", f"{m['mep_percent']:.3f}", "%"),
        ("max |error|", _mm(m["max_error_m"]), "mm"),
        ("valve saturated", f"{100.0 * m['saturation_fraction']:.2f}", "% of samples"),
    ]
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {a:<{w}}  {b:>10} {c}" for a, b, c in rows)


def machine() -> str:
    import os

    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


# --- simulate -----------------------------------------------------------------------------
def cmd_simulate(args: argparse.Namespace) -> int:
    from pneumatic_control.core.scenarios import get_scenario
    from pneumatic_control.core.simulate import simulate

    sc = get_scenario(args.case)
    if args.duration is not None:
        sc = sc.with_duration(args.duration)
    if args.plant_model or args.modulus:
        from dataclasses import replace as dc_replace

        changes = {k: v for k, v in (("model", args.plant_model), ("modulus", args.modulus)) if v}
        sc = dc_replace(sc, plant=sc.plant.replace(**changes))
    args.controller = args.controller or sc.controller
    plant, model = simulated_plant_and_model(sc, args)
    if args.record is not None:
        from pneumatic_control.bag.format import prepare_output_dir

        prepare_output_dir(args.record, force=args.force)  # refuse before the run, not after
    t0 = time.perf_counter()
    res = simulate(sc, args.controller, preset=args.preset, gains=parse_gains(args.gain),
                   eso_bandwidth=args.eso_bandwidth, seed=args.seed, latency=args.latency,
                   plant=plant, model=model, measured_supply=args.measured_supply,
                   adaptation=adaptation_choice(args))
    wall = time.perf_counter() - t0
    if args.record is not None:
        from pneumatic_control.bag.simulated import write_simulated_bag

        extra = {"model_file": str(args.model_file)} if args.model_file else None
        write_simulated_bag(args.record, res, sc, latency=args.latency, force=args.force, extra_info=extra,
                            progress=None if args.json else _stderr)
    if args.plot:
        from pneumatic_control.cli.plotting import plot_run

        keys = ("position", "ref_position", "voltage", "est_position", "est_velocity", "est_acceleration",
                "est_disturbance", "est_force", "true_position", "true_velocity", "true_acceleration",
                "true_disturbance", "true_force")
        sig = {k: res[k] for k in keys}
        if res.adaptation:
            sig["flow_gain"] = res["flow_gain"]
            sig["coulomb_friction"] = res["coulomb_friction"]
        if args.controller != "bsmc":
            for k in keys:
                if k.startswith("est_"):
                    sig.pop(k)
        plot_run(args.plot, res["t"], sig, title=f"case {sc.name}, {args.controller} ({res.gains_label})")
    if args.json:
        print(json.dumps({"case": sc.name, "controller": args.controller, "preset": res.preset,
                          "gains": res.gains, "eso_bandwidth_rad_s": res.eso_bandwidth, "seed": args.seed,
                          "duration_s": sc.duration, "dt_s": sc.dt, "latency_s": args.latency,
                          "metrics": res.metrics, "plant_changes": _changes(sc.plant, plant),
                          "valve_law": res.valve_law if args.controller == "bsmc" else None,
                          "model_file": str(args.model_file) if args.model_file else None,
                          "wall_time_s": wall, "plot": args.plot,
                          "bag": str(args.record) if args.record else None}, indent=2))
        return 0
    print(f"case {sc.name}: {sc.title}")
    print(f"plant model {sc.plant.model}" + (f" (modulus {sc.plant.modulus})" if sc.plant.model == "paper" else ""))
    changed = _changes(sc.plant, plant)
    if changed:
        print("simulated plant differs from the case's: "
              + ", ".join(f"{k} = {v}" if isinstance(v, str) else f"{k} = {v:g}" for k, v in changed.items()))
    if args.model_file:
        print(f"design model: {args.model_file}")
    elif changed:
        print("design model: the case's plant (nominal; --model-file to give one)")
    print(f"controller {args.controller}, preset {res.preset}: {res.gains_label}")
    if args.controller == "bsmc":
        print(f"observer bandwidth {res.eso_bandwidth:g} rad/s; flow gain "
              + (f"estimated online (at the end {res.metrics['flow_gain_final']:.3f} x the model's; "
                 "--no-adaptation: the model's own)" if res.adaptation else "the model's own (--no-adaptation)"))
        if res.adaptation:
            fc0 = res.model.params.coulomb_friction
            print(f"Coulomb friction at the end {res.metrics['coulomb_friction_final_n']:.1f} N "
                  f"(the model's {fc0:g} N; "
                  + ("estimated online, --no-friction-adaptation: the model's own)"
                     if args.friction_adaptation and fc0 > 0.0 else "not estimated)"))
            if res.valve_law_selection:
                print(f"valve law at the end {res.valve_law} (the model's {res.model.params.model}; "
                      "chosen online, --no-law-selection: the model's own)")
    print(f"{sc.duration:g} s at {1.0 / sc.dt:g} Hz, seed {args.seed}, command latency "
          f"{1e3 * args.latency:g} ms, simulated in {wall * 1e3:.0f} ms wall")
    print(metrics_table(res.metrics))
    if args.plot:
        print(f"figure: {args.plot}")
    if args.record is not None:
        print(f"bag: {args.record}")
    return 0


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _changes(base: Any, plant: Any) -> dict[str, float | str]:
    """Fields (numbers and the model choices) in which ``plant`` differs from ``base``."""
    return {k: v for k, v in plant.to_dict().items()
            if isinstance(v, (float, str)) and v != getattr(base, k)}


def simulated_plant_and_model(sc: Any, args: argparse.Namespace) -> tuple[Any, Any]:
    """The simulated plant (the case's, with ``--plant-set`` changes) and the design model
    (``--model-file``, else the case's plant: nominal, whatever the simulated plant is)."""
    from pneumatic_control.core.model_file import design_model, parse_assignments, with_parameters

    plant = sc.plant
    if getattr(args, "plant_set", None):
        plant = with_parameters(plant, parse_assignments(args.plant_set, "--plant-set"), prefix="--plant-set ")
    return plant, design_model(sc, getattr(args, "model_file", None))


def add_measured_supply_argument(p: argparse.ArgumentParser) -> None:
    """``--measured-supply`` / ``--no-measured-supply`` (the nodes' ``measured_supply``)."""
    p.add_argument("--measured-supply", action=argparse.BooleanOptionalAction, default=True,
                   help="the design model's supply pressure is the measured one (the simulated "
                        "plant's), as eso_node and controller_node take it from the measurement "
                        "(default); --no-measured-supply: the design model's own (no supply sensor)")


def add_adaptation_argument(p: argparse.ArgumentParser) -> None:
    """``--adaptation`` / ``--no-adaptation`` (the online flow-gain estimate, BSMC only)."""
    from pneumatic_control.core.adaptation import DEFAULT

    from pneumatic_control.core.adaptation import FRICTION_DEFAULT, LAW_SELECTION_DEFAULT

    p.add_argument("--adaptation", action=argparse.BooleanOptionalAction, default=DEFAULT,
                   help="the BSMC's design model takes the online estimates of the valve's flow "
                        "gain and of the Coulomb friction each sample (core/adaptation.py; "
                        "default); --no-adaptation: the model's own")
    p.add_argument("--friction-adaptation", action=argparse.BooleanOptionalAction,
                   default=FRICTION_DEFAULT,
                   help="with --adaptation, the Coulomb friction (the friction feedforward's "
                        "magnitude) is estimated too (default); --no-friction-adaptation: the "
                        "flow gain alone")
    p.add_argument("--law-selection", action=argparse.BooleanOptionalAction,
                   default=LAW_SELECTION_DEFAULT,
                   help="with --adaptation, the valve law of the design model (gas: ISO 6358, "
                        "paper: orifice) is chosen online, the one that predicts the chamber flows "
                        "better (default); --no-law-selection: the model's own")


def adaptation_choice(args: argparse.Namespace) -> "bool | dict":
    """The ``adaptation=`` value of ``--adaptation``, ``--friction-adaptation`` and
    ``--law-selection``."""
    from pneumatic_control.core.adaptation import choice

    return choice(args.adaptation, args.friction_adaptation, args.law_selection)


def add_model_file_argument(p: argparse.ArgumentParser) -> None:
    """``--model-file``: the design model (docs/ROBUSTNESS.md, model files)."""
    p.add_argument("--model-file", type=Path, default=None, metavar="YAML",
                   help="design model of the controller and observer: a model file, e.g. from "
                        "`pneumatic identify BAG --out plant.yaml` (default: the case's plant)")


# --- compare ------------------------------------------------------------------------------
def run_comparison(cases: Sequence[str], *, seed: int = 0, paper_gains: bool = True) -> dict[str, Any]:
    """Every controller row on every case, the per-case reductions and the averages."""
    from pneumatic_control.core.metrics import rmse_reduction_percent
    from pneumatic_control.core.scenarios import EXPERIMENT_CASES, get_scenario
    from pneumatic_control.core.simulate import simulate

    rows = []
    for case in cases:
        sc = get_scenario(case)
        runs = [("bsmc", None), ("pid", None)]
        if paper_gains:
            runs += [("bsmc", sc.paper_preset), ("pid", sc.paper_preset)]
        for ctl, preset in runs:
            r = simulate(sc, ctl, preset=preset, seed=seed)
            late = simulate(sc, ctl, preset=preset, seed=seed, latency=sc.dt)
            rows.append({"case": sc.name, "controller": ctl, "preset": r.preset, "gains": r.gains,
                         "eso_bandwidth_rad_s": r.eso_bandwidth if ctl == "bsmc" else None,
                         "metrics": r.metrics, "rmse_one_sample_late_m": late.metrics["rmse_m"]})

    def get(case, ctl, preset_kind):
        for row in rows:
            if row["case"] == case and row["controller"] == ctl and \
                    (row["preset"].startswith("paper") == (preset_kind == "paper")):
                return row
        return None

    reductions = {}
    for case in cases:
        c = get_scenario(case).name
        b, p = get(c, "bsmc", "tuned"), get(c, "pid", "tuned")
        reductions[c] = {
            "rmse_reduction_percent": rmse_reduction_percent(p["metrics"]["rmse_m"], b["metrics"]["rmse_m"]),
            "paper_rmse_reduction_percent": rmse_reduction_percent(p["metrics"]["paper_rmse_m"],
                                                                   b["metrics"]["paper_rmse_m"]),
        }
    exp = [get_scenario(c).name for c in cases if get_scenario(c).name in EXPERIMENT_CASES]
    summary = {}
    if exp:
        for key in ("rmse_m", "paper_rmse_m"):
            pb = sum(get(c, "pid", "tuned")["metrics"][key] for c in exp) / len(exp)
            bb = sum(get(c, "bsmc", "tuned")["metrics"][key] for c in exp) / len(exp)
            summary[key] = {"pid_average_m": pb, "bsmc_average_m": bb,
                            "reduction_of_averages_percent": rmse_reduction_percent(pb, bb),
                            "mean_of_case_reductions_percent": sum(
                                reductions[c]["rmse_reduction_percent" if key == "rmse_m"
                                              else "paper_rmse_reduction_percent"] for c in exp) / len(exp)}
        summary["cases"] = exp
    return {"seed": seed, "rows": rows, "reductions": reductions, "average_over_experiment_cases": summary,
            "paper": {"table3_simulation": PAPER_TABLE3, "table6_experiment": PAPER_TABLE6,
                      "reduction_percent": PAPER_REDUCTION}}


def comparison_markdown(cmp: dict[str, Any]) -> str:
    out = ["| case | controller | gains preset | RMSE mm | Eq.34 mm | MAE mm | ITAE m s | MEP % | max mm "
           "| sat % | paper Eq.34 | RMSE mm, 1 sample late |",
           "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in cmp["rows"]:
        m = r["metrics"]
        paper = ""
        if not r["preset"].startswith("paper"):
            if r["case"] == "sim":
                paper = f"{PAPER_TABLE3[r['controller']]['paper_rmse']:.3g}"
            else:
                paper = f"{PAPER_TABLE6[r['controller']][r['case']]:.3g}"
        out.append(f"| {r['case']} | {r['controller']} | {r['preset']} | {_mm(m['rmse_m'])} | "
                   f"{_mm(m['paper_rmse_m'])} | {_mm(m['mae_m'])} | {m['itae_m_s']:.4g} | "
                   f"{m['mep_percent']:.3g} | {_mm(m['max_error_m'])} | "
                   f"{100 * m['saturation_fraction']:.1f} | {paper} | {_mm(r['rmse_one_sample_late_m'])} |")
    out.append("")
    out.append("| case | RMSE reduction BSMC vs PID % | Eq.34 reduction % |")
    out.append("|---|---:|---:|")
    for c, v in cmp["reductions"].items():
        out.append(f"| {c} | {v['rmse_reduction_percent']:.2f} | {v['paper_rmse_reduction_percent']:.2f} |")
    s = cmp["average_over_experiment_cases"]
    if s:
        r, q = s["rmse_m"], s["paper_rmse_m"]
        out.append(f"| average of cases {','.join(s['cases'])} (reduction of the averages, as the paper) | "
                   f"{r['reduction_of_averages_percent']:.2f} | {q['reduction_of_averages_percent']:.2f} |")
        out.append(f"| mean of the per-case reductions | {r['mean_of_case_reductions_percent']:.2f} | "
                   f"{q['mean_of_case_reductions_percent']:.2f} |")
        out.append(f"| paper (Sec. 4.5; Table 6's unrounded averages, docs/PAPER.md) | | {PAPER_REDUCTION:.2f} |")
    return "\n".join(out)


def cmd_compare(args: argparse.Namespace) -> int:
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    if not cases:
        raise UsageError("--cases is empty")
    t0 = time.perf_counter()
    cmp = run_comparison(cases, seed=args.seed, paper_gains=not args.no_paper_gains)
    cmp["wall_time_s"] = time.perf_counter() - t0
    if args.json:
        print(json.dumps(cmp, indent=2))
        return 0
    print(f"pneumatic compare --cases {','.join(cases)} --seed {args.seed}   ({machine()})")
    print("RMSE = usual root-mean-square of (measured position - reference); Eq.34 = the paper's 'RMSE'.")
    print("Tuned presets: bsmc/pid '200hz' (bench plant, tuned for the nominal plant and the robustness envelope), "
          "'200hz-sim' (simulation plant); "
          "'paper-*' rows are the paper's gains (Tables 2, 5) run at 200 Hz.")
    print("Commands take effect at their sample instant (the paper's assumption); the last column "
          "reruns each row with every command one 5 ms sample late (simulate --latency 0.005).")
    print(comparison_markdown(cmp))
    print(f"({cmp['wall_time_s']:.1f} s wall)")
    return 0


# --- tune ---------------------------------------------------------------------------------
def _robust_objective(args: argparse.Namespace) -> Any:
    """``--robust`` (with ``--envelope``, ``--robust-draws``, ``--nominal-weight``) or None."""
    if not args.robust:
        if args.envelope or args.robust_draws is not None or args.nominal_weight is not None:
            raise UsageError("--envelope, --robust-draws and --nominal-weight need --robust")
        return None
    from pneumatic_control.core import robustness as rb
    from pneumatic_control.core.tuning import ROBUST_ENVELOPE, RobustObjective

    env = rb.load_envelope(args.envelope) if args.envelope else ROBUST_ENVELOPE
    draws = 3 if args.robust_draws is None else args.robust_draws
    w = 0.5 if args.nominal_weight is None else args.nominal_weight
    return RobustObjective(env, draws=draws, seed=0, nominal_weight=w)


def _tune_model(args: argparse.Namespace) -> Any:
    if args.model_file is None:
        return None
    from pneumatic_control.core.model import DesignModel
    from pneumatic_control.core.model_file import load_model_file

    return DesignModel(load_model_file(args.model_file))


def _print_tune(args: argparse.Namespace, cases: Sequence[str], r: Any, wall: float, robust: Any) -> None:
    from pneumatic_control.core.controllers import GAIN_UNITS

    print(f"{args.controller} tuned on cases {','.join(cases)} at command latencies "
          f"{', '.join(f'{1e3 * x:g}' for x in r.latencies)} ms ({r.evaluated} candidates, "
          f"{wall:.1f} s wall, {machine()})")
    if args.model_file is not None:
        print(f"  design model: {args.model_file} (the simulated plants are the cases')")
    if robust is not None:
        rows = ", ".join(f"{n} {v:g}" for n, v in robust.envelope.rows())
        print(f"  robust: objective = {robust.nominal_weight:g} x nominal RMSE + {1 - robust.nominal_weight:g} x "
              f"mean RMSE over {len(robust.envelope.rows())} envelope rows ({rows}) and {robust.draws} "
              "joint draws (seed 0), design model nominal")
    for k, v in r.gains.items():
        print(f"  {k:<18} {v:12.6g} {GAIN_UNITS[k]}")
    if args.controller == "bsmc":
        print(f"  {'eso_bandwidth':<18} {r.eso_bandwidth:12.6g} rad/s")
    print("  RMSE per case@latency: " + ", ".join(f"{c}: {v * 1e3:.4f} mm" for c, v in r.rmse_per_case.items()))
    if robust is not None:
        print("  envelope mean RMSE per case@latency: "
              + ", ".join(f"{c}: {v * 1e3:.4f} mm" for c, v in r.envelope_rmse_per_case.items()))
        print(f"  objective {r.objective * 1e3:.4f} mm; nominal mean RMSE {r.mean_rmse * 1e3:.4f} mm; "
              f"max saturation (nominal runs) {100 * r.saturation_per_case['max']:.2f} %")
    else:
        print(f"  mean RMSE {r.mean_rmse * 1e3:.4f} mm; max saturation {100 * r.saturation_per_case['max']:.2f} %")


def cmd_tune(args: argparse.Namespace) -> int:
    from pneumatic_control.core.scenarios import get_scenario
    from pneumatic_control.core.tuning import tune

    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    for c in cases:
        get_scenario(c)
    if args.samples < 1 or args.refine < 0:
        raise UsageError("--samples must be >= 1 and --refine >= 0")
    robust = _robust_objective(args)
    t0 = time.perf_counter()
    log = (lambda s: print(s, file=sys.stderr, flush=True)) if not args.quiet else None
    from pneumatic_control.cluster import runner_from_args

    with runner_from_args(args, log=log) as runner:
        r = tune(args.controller, cases, samples=args.samples, refine=args.refine,
                 max_saturation=args.max_saturation, seed=args.seed, latencies=_latencies(args.latencies),
                 model=_tune_model(args), robust=robust, progress=log, runner=runner)
    wall = time.perf_counter() - t0
    if args.json:
        out = dict(r.__dict__, model_file=str(args.model_file) if args.model_file else None,
                   robust=None if robust is None else {"envelope": robust.envelope.to_dict(),
                                                       "draws": robust.draws, "seed": robust.seed,
                                                       "nominal_weight": robust.nominal_weight},
                   wall_time_s=wall)
        print(json.dumps(out, indent=2))
        return 0
    _print_tune(args, cases, r, wall, robust)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from pneumatic_control.core.controllers import CONTROLLER_NAMES
    from pneumatic_control.core.scenarios import SCENARIO_NAMES

    p = sub.add_parser("simulate", help="run one case offline (closed loop at 200 Hz) and print metrics",
                       description="Run one scenario in closed loop with the offline simulator "
                                   "(plant + ESO + BSMC or PID at 200 Hz); deterministic for a seed.")
    p.add_argument("--case", default="1", help=f"scenario: {', '.join(SCENARIO_NAMES)} (default 1)")
    p.add_argument("--controller", default=None, choices=CONTROLLER_NAMES,
                   help="control law (default: the case's: bsmc, or pid for case ident)")
    p.add_argument("--preset", default=None,
                   help="gain preset: 200hz, 200hz-sim, paper-sim, paper-experiment, ident "
                        "(default: the case's)")
    p.add_argument("--gain", action="append", metavar="NAME=VALUE",
                   help="override one gain (repeatable), e.g. --gain k3=80 --gain kp=120 (SI units)")
    p.add_argument("--eso-bandwidth", type=_positive_float, default=None, metavar="RAD_S",
                   help="observer bandwidth w_o in rad/s (default: the preset's)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="override the duration, s")
    p.add_argument("--plant-model", choices=("gas", "paper"), default=None,
                   help="plant physics: gas (ISO 6358 mass flow, default) or paper (Eqs. 1-9)")
    p.add_argument("--modulus", choices=("kappa_p", "constant"), default=None,
                   help="paper model's bulk modulus: kappa*p per chamber or constant beta_e")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    p.add_argument("--latency", type=float, default=0.0, metavar="S",
                   help="s from each sample to the valve receiving its command, 0 .. one sample "
                        "(default 0: the paper's instantaneous controller; 0.005 = one sample late)")
    p.add_argument("--plot", metavar="PNG", help="write the paper's figures (Figs. 4-10) for this run")
    add_model_file_argument(p)
    p.add_argument("--plant-set", action="append", metavar="NAME=VALUE",
                   help="change one parameter of the simulated plant only (repeatable, SI units, "
                        "e.g. --plant-set mass=6.4 --plant-set supply_pressure=5.1013e6); the "
                        "design model stays the case's unless --model-file is given (but for the "
                        "supply pressure, which is measured: --no-measured-supply)")
    add_measured_supply_argument(p)
    add_adaptation_argument(p)
    p.add_argument("--record", type=Path, default=None, metavar="OUT_DIR",
                   help="also write the run as a rosbag2 (MCAP) bag directory: the topics and run "
                        "description of `pneumatic run --record` (docs/BAGS.md)")
    p.add_argument("--force", action="store_true", help="replace an existing --record directory")
    p.add_argument("--json", action="store_true", help="exact figures as JSON")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("compare", help="BSMC+ESO vs PID on every case, next to the paper's tables",
                       description="Run BSMC+ESO and PID (tuned presets, and the paper's own gains) on "
                                   "the simulation case and cases 1-4; print every metric, the RMSE "
                                   "reduction per case and on average, and the paper's Tables 3 and 6.")
    p.add_argument("--cases", default="sim,1,2,3,4", help="comma-separated cases (default sim,1,2,3,4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-paper-gains", action="store_true", help="skip the rows with the paper's gains")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("tune", help="tune BSMC or PID gains on the offline simulator",
                       description="Random search + local refinement of the gains on the mean RMSE "
                                   "over the cases (same budget for both controllers).")
    p.add_argument("controller", choices=CONTROLLER_NAMES)
    p.add_argument("--cases", default="1,2,3,4")
    p.add_argument("--samples", type=int, default=800, help="random candidates (default 800)")
    p.add_argument("--refine", type=int, default=200, help="local refinement candidates (default 200)")
    p.add_argument("--max-saturation", type=float, default=0.08,
                   help="largest allowed share of saturated samples in any case (default 0.08)")
    p.add_argument("--latencies", default="0,0.005", metavar="S,S",
                   help="command latencies the objective averages over, s, each 0 .. one sample "
                        "(default 0,0.005: on time, and every command one 5 ms sample late)")
    p.add_argument("--seed", type=int, default=1)
    add_model_file_argument(p)
    p.add_argument("--robust", action="store_true",
                   help="also run every candidate on an envelope's plants (design model nominal); "
                        "objective = w x nominal RMSE + (1 - w) x mean envelope RMSE (docs/ROBUSTNESS.md)")
    p.add_argument("--envelope", metavar="YAML",
                   help="with --robust: the envelope (rows and Monte Carlo ranges, as for "
                        "`pneumatic robustness`; default: the rows of the robustness targets)")
    p.add_argument("--robust-draws", type=int, default=None, metavar="N",
                   help="with --robust: joint draws from the envelope's ranges (default 3)")
    p.add_argument("--nominal-weight", type=float, default=None, metavar="W",
                   help="with --robust: weight w of the nominal plant, 0 .. 1 (default 0.5)")
    from pneumatic_control.cluster import add_arguments as add_cluster_arguments

    add_cluster_arguments(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar or lines on stderr")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_tune)
