"""``pneumatic robustness``: the mismatch study (the true plant changes, the design model and the
gains stay nominal); see :mod:`pneumatic_control.core.robustness`."""
from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, Sequence

from pneumatic_control.cli.sim import machine
from pneumatic_control.cluster import add_arguments as add_cluster_arguments, runner_from_args
from pneumatic_control.errors import UsageError

#: Largest Monte Carlo size accepted (a guard against a typo; 1,000 plants take about a minute).
MAX_MONTE_CARLO = 100_000


def _names(text: str, known: Sequence[str], what: str) -> list[str]:
    names = [c.strip() for c in text.split(",") if c.strip()]
    if not names:
        raise UsageError(f"--{what} is empty")
    bad = [c for c in names if c not in known]
    if bad:
        raise UsageError(f"--{what}: unknown {', '.join(bad)}; choose from {', '.join(known)}")
    return list(dict.fromkeys(names))


def _cases(text: str) -> list[str]:
    from pneumatic_control.core.scenarios import get_scenario

    names = [c.strip() for c in text.split(",") if c.strip()]
    if not names:
        raise UsageError("--cases is empty")
    return list(dict.fromkeys(get_scenario(c).name for c in names))


def _mm(v: float, digits: int = 3) -> str:
    return f"{v * 1e3:.{digits}f}" if math.isfinite(v) else "nan"


def _ratio(v: float) -> str:
    return f"{v:.2f}" if math.isfinite(v) else "nan"


def _cells(r: dict[str, Any]) -> list[str]:
    return [_mm(r["rmse_m"]), _ratio(r["x_nominal"]), _mm(r["max_error_m"], 2),
            f"{100 * r['saturation_fraction']:.1f}", ",".join(r["flags"]) or "-"]


def rows_markdown(rows: list[dict[str, Any]], controllers: Sequence[str]) -> str:
    """The one-at-a-time table (one line per case and row, controllers side by side)."""
    head = ["case", "true plant"]
    for c in controllers:
        head += [f"{c} RMSE mm", "x nominal", "max mm", "sat %", "flags"]
    both = "bsmc" in controllers and "pid" in controllers
    head += ["bsmc/pid"] if both else []
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * 2 + "---:|---:|---:|---:|---|" * len(controllers)
           + ("---:|" if both else "")]
    for r in rows:
        cells = [r["case"], r["row"]]
        for c in controllers:
            cells += _cells(r[c])
        cells += [_ratio(r["bsmc_over_pid"])] if both else []
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def mc_markdown(summary: dict[str, dict[str, Any]], controllers: Sequence[str]) -> str:
    """The Monte Carlo table (one line per case and controller)."""
    out = ["| case | controller | nominal mm | median mm | p95 mm | max mm | p95 x nominal | unstable % "
           "| bsmc better than pid % |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for case, per in summary.items():
        better = per.get("bsmc_better_fraction")
        for c in controllers:
            s = per[c]
            out.append(f"| {case} | {c} | {_mm(s['nominal_m'])} | {_mm(s['median_m'])} | {_mm(s['p95_m'])} | "
                       f"{_mm(s['max_m'])} | {_ratio(s['p95_over_nominal'])} | "
                       f"{100 * s['unstable_fraction']:.1f} | "
                       f"{'' if better is None else f'{100 * better:.1f}'} |")
    return "\n".join(out)


def _ranges_text(envelope: Any) -> str:
    from pneumatic_control.core.robustness import FACTORS

    parts = []
    for name, (lo, hi) in envelope.monte_carlo.items():
        f = FACTORS[name]
        unit = "x" if f.unit == "x" else f" {f.unit}"
        law = "log-uniform" if f.unit == "x" and lo > 0 else "uniform"
        parts.append(f"{name} {lo:g}-{hi:g}{unit} ({law})" if f.unit != "x" else
                     f"{name} x{lo:g}-{hi:g} ({law})")
    return ", ".join(parts)


def _model_text(args: argparse.Namespace, res: Any) -> str:
    if args.model_file is not None:
        text = f"{args.model_file} (every case)"
    else:
        text = {"nominal": "nominal (each case's plant)", "matched": "matched (each true plant)"}[res.model]
    return (text + (", supply pressure measured (each true plant's)" if res.measured_supply
                    else ", supply pressure the model's (not measured)")
            + ((", flow gain and Coulomb friction estimated online (BSMC)" if res.friction_adaptation
                else ", flow gain estimated online (BSMC)") if res.adaptation else "")
            + (", valve law chosen online" if res.adaptation and res.law_selection else ""))


def _header(args: argparse.Namespace, res: Any) -> list[str]:
    from pneumatic_control.core import robustness as rb

    presets = ", ".join(f"{c} {res.presets.get(c) or 'the case default (200hz)'}" for c in res.controllers)
    return [
        f"pneumatic robustness --cases {','.join(res.cases)} --controllers {','.join(res.controllers)} "
        f"--monte-carlo {args.monte_carlo} --seed {args.seed}"
        f"{'' if res.measured_supply else ' --no-measured-supply'}"
        f"{' --adaptation' if res.adaptation else ''}"
        f"{' --no-friction-adaptation' if res.adaptation and not res.friction_adaptation else ''}"
        f"{' --no-law-selection' if res.adaptation and not res.law_selection else ''}   ({machine()})",
        f"design model: {_model_text(args, res)}; "
        f"gains: {presets}; command latency {1e3 * res.latency:g} ms; seed {res.seed} "
        f"(noise and draws); {res.wall_time_s:.1f} s wall, load average {res.load_average:.2f} (1 min) "
        "at the start",
        f"flags: osc = sustained oscillation (the error crosses +-{rb.OSCILLATION_AMPLITUDE * 1e3:g} mm "
        f">= {rb.OSCILLATION_FLAG_HZ:g} cycle/s in every 1 s window of the second half), stop = true "
        f"position within {rb.END_STOP_FLAG_M * 1e3:g} mm of an end stop, sat = valve saturated in > "
        f"{100 * rb.SATURATION_FLAG:g} % of the samples; x nominal = RMSE / the same controller's "
        "nominal RMSE on the case",
    ]


def targets_text(checks: list[dict[str, Any]]) -> str:
    """One line: how many of the robustness targets for the BSMC the study met, and which it did not."""
    if not checks:
        return "Robustness targets (BSMC): none covered by this study"
    missed = [c for c in checks if not c["ok"]]
    head = f"Robustness targets (BSMC, docs/ROBUSTNESS.md): {len(checks) - len(missed)} of {len(checks)} met"
    return head + ("; not met: " + "; ".join(f"case {c['case']} {c['target'].split(':')[0]} ({c['measured']})"
                                             for c in missed) if missed else "")


def study_json(res: Any) -> dict[str, Any]:
    from pneumatic_control.core import robustness as rb

    runs = {case: {ctl: {k: [float(x) if k not in ("osc", "stop", "sat", "unstable") else bool(x)
                             for x in v[res.mc_slice()]] for k, v in m.items()}
                   for ctl, m in per.items()} for case, per in res.runs.items()}
    return {"cases": list(res.cases), "controllers": list(res.controllers), "presets": res.presets,
            "design_model": res.model, "model_file": res.model_file,
            "measured_supply": res.measured_supply, "adaptation": res.adaptation,
            "friction_adaptation": res.friction_adaptation, "law_selection": res.law_selection,
            "seed": res.seed, "latency_s": res.latency,
            "duration_s": res.duration, "envelope": res.envelope.to_dict(),
            "thresholds": {"oscillation_amplitude_m": rb.OSCILLATION_AMPLITUDE,
                           "oscillation_flag_hz": rb.OSCILLATION_FLAG_HZ,
                           "end_stop_flag_m": rb.END_STOP_FLAG_M, "saturation_flag": rb.SATURATION_FLAG},
            "one_at_a_time": rb.row_table(res), "targets": rb.target_check(res),
            "monte_carlo": {"n": len(next(iter(res.draws.values()))) if res.draws else 0,
                            "draws": {k: v.tolist() for k, v in res.draws.items()},
                            "summary": rb.monte_carlo_summary(res), "runs": runs},
            "wall_time_s": res.wall_time_s, "load_average_1min": res.load_average}


def _design_model(args: argparse.Namespace) -> Any:
    """``--model-file`` (one design model for every case), else ``--model`` (nominal / matched)."""
    if args.model_file is None:
        return args.model
    if args.model != "nominal":
        raise UsageError("--model-file and --model matched exclude each other")
    from pneumatic_control.core.model import DesignModel
    from pneumatic_control.core.model_file import load_model_file

    return DesignModel(load_model_file(args.model_file))


def cmd_robustness(args: argparse.Namespace) -> int:
    from pneumatic_control.cli.sim import adaptation_choice
    from pneumatic_control.core import robustness as rb
    from pneumatic_control.core.controllers import CONTROLLER_NAMES

    cases = _cases(args.cases)
    controllers = _names(args.controllers, CONTROLLER_NAMES, "controllers")
    if not 0 <= args.monte_carlo <= MAX_MONTE_CARLO:
        raise UsageError(f"--monte-carlo must be within 0 .. {MAX_MONTE_CARLO}, got {args.monte_carlo}")
    envelope = rb.load_envelope(args.envelope) if args.envelope else rb.DEFAULT_ENVELOPE
    presets = {c: p for c, p in (("bsmc", args.bsmc_preset), ("pid", args.pid_preset)) if p}
    log = None if args.quiet else (lambda s: print(f"robustness: {s}", file=sys.stderr, flush=True))
    with runner_from_args(args, log=log) as runner:
        res = rb.run_study(cases, controllers, envelope, n_monte_carlo=args.monte_carlo, seed=args.seed,
                           presets=presets, model=_design_model(args), latency=args.latency,
                           duration=args.duration, measured_supply=args.measured_supply,
                           adaptation=adaptation_choice(args), progress=log, runner=runner)
    res.model_file = str(args.model_file) if args.model_file else None
    if args.plot:
        from pneumatic_control.cli.plotting import plot_robustness

        plot_robustness(args.plot, rb.row_table(res), controllers,
                        title=f"RMSE against each factor, design model {res.model}")
    if args.json:
        print(json.dumps(study_json(res), indent=2))
        return 0
    print("\n".join(_header(args, res)))
    if envelope.one_at_a_time:
        print("\nOne at a time (true plant changed, design model and gains nominal):")
        print(rows_markdown(rb.row_table(res), controllers))
    if res.draws:
        print(f"\nMonte Carlo: {args.monte_carlo} plants, every factor drawn at once: {_ranges_text(envelope)}")
        print(mc_markdown(rb.monte_carlo_summary(res), controllers))
    print("\n" + targets_text(rb.target_check(res)))
    if args.plot:
        print(f"figure: {args.plot}")
    return 0


def _latency(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and 0.0 <= v <= 0.005):
        raise argparse.ArgumentTypeError(f"must be within 0 .. 0.005 s (one sample), got {text}")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    from pneumatic_control.cli.sim import (_positive_float, add_adaptation_argument, add_measured_supply_argument,
                                           add_model_file_argument)
    from pneumatic_control.core.simulate import MATCHED, NOMINAL

    p = sub.add_parser(
        "robustness", help="mismatch study: true plant changed, design model and gains nominal",
        description="Run the cases with the true plant changed one factor at a time over an envelope "
                    "and with N plants drawn jointly from it (Monte Carlo), the design model and the "
                    "gains kept nominal; print RMSE, max error, saturation, the ratio to nominal, "
                    "BSMC/PID and instability flags (docs/ROBUSTNESS.md).")
    p.add_argument("--cases", default="1,2,3,4", help="comma-separated cases (default 1,2,3,4)")
    p.add_argument("--controllers", default="bsmc,pid", help="comma-separated: bsmc, pid (default both)")
    p.add_argument("--monte-carlo", type=int, default=1000, metavar="N",
                   help="plants drawn jointly from the envelope's ranges (default 1000; 0 = none)")
    p.add_argument("--envelope", metavar="YAML",
                   help="your own envelope: one_at_a_time: {factor: [values]}, monte_carlo: "
                        "{factor: [low, high]} (factors and units: docs/ROBUSTNESS.md)")
    p.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo draws and the sensor noise")
    p.add_argument("--bsmc-preset", default=None, help="BSMC gain preset (default: the case's, 200hz)")
    p.add_argument("--pid-preset", default=None, help="PID gain preset (default: the case's, 200hz)")
    p.add_argument("--model", choices=(NOMINAL, MATCHED), default=NOMINAL,
                   help="design model: nominal (the case's plant, default) or matched (each true plant)")
    add_model_file_argument(p)
    add_measured_supply_argument(p)
    add_adaptation_argument(p)
    p.add_argument("--latency", type=_latency, default=0.0, metavar="S",
                   help="command latency, 0 .. 0.005 s (default 0; 0.005 = every command one sample late)")
    p.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                   help="override every case's duration, s")
    p.add_argument("--plot", metavar="PNG", help="write RMSE against each factor (both controllers)")
    p.add_argument("--json", action="store_true", help="every figure as JSON (Monte Carlo runs included)")
    add_cluster_arguments(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar or lines on stderr")
    p.set_defaults(func=cmd_robustness)
