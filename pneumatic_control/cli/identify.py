"""``pneumatic identify BAG [--out plant.yaml]``: the design model fitted to a recorded run.

Exit status: 0 done; 1 the bag cannot be read (damaged, not a bag: as ``pneumatic analyze``);
2 usage error: bad option, output exists without ``--force``, or a bag that holds no run to
identify from (too short, no motion). Errors are one line on stderr.
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from pneumatic_control.errors import UsageError
from pneumatic_control.cli.sim import _positive_float


class IdentifyError(UsageError):
    """The bag holds no run the parameters can be identified from."""


def _base(spec: str | None, run: dict[str, str]) -> tuple[Any, str]:
    """``(PlantParams, label)`` of the base model: ``--base`` (preset, case:NAME or a model
    file), else the bag's case, else the bench preset."""
    from pneumatic_control.core.model_file import DEFAULT_BASE, base_plant, load_model_file

    if spec is None:
        spec = f"case:{run['case']}" if run.get("case") else DEFAULT_BASE
    if spec.endswith((".yaml", ".yml")) or Path(spec).is_file():
        return load_model_file(spec), spec
    return base_plant(spec), spec


def _truth(run: dict[str, str]) -> Any:
    """The simulated plant stored in a bag of ``pneumatic simulate --record`` (else None)."""
    text = run.get("plant_params")
    if not text:
        return None
    from pneumatic_sim.params import PlantParams

    try:
        return PlantParams(**json.loads(text))
    except (ValueError, TypeError):
        return None


def _fmt(v: float) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.5g}"


def report_text(res: Any, segs: Any, *, bag: str, base_label: str, truth: Any = None) -> str:
    """The fit report: data used, both regressions, the parameter table (units everywhere)."""
    f, w = res.fits["force"], res.fits["flow"]
    lines = [f"bag {bag}: {segs.samples} samples in {len(segs.data)} stretch(es), "
             f"{res.duration:.2f} s at {1.0 / segs.dt:g} Hz; {segs.dropped_nonfinite} non-finite and "
             f"{segs.dropped_repeated} repeated measurement(s) dropped, {segs.gaps} gap(s)",
             f"base model {base_label} (geometry, gas constants, valve dynamics and flow-law shape "
             f"taken as known)",
             f"force balance  m y'' + b_p y' + F_c sign(y') + F_L = p1 A1 - p2 A2 - p_atm (A1 - A2): "
             f"{f.rows} of {f.rows_total} windows, residual RMS {f.residual_rms:.3g} N "
             f"({f.nrmse_percent:.2f} % of {f.signal_rms:.3g} N), condition {f.condition:.3g}",
             f"chamber flow   V dp/n + p dV = R T qm(p, x_v; C, p_s) dt: {w.rows} windows, residual "
             f"RMS {w.residual_rms:.3g} J ({w.nrmse_percent:.2f} % of {w.signal_rms:.3g} J), "
             f"condition {w.condition:.3g}"]
    if res.refused:
        lines += ["", "REFUSED (nothing adopted, the base model stands):"] + [f"  - {r}" for r in res.refused]
    head = f"  {'parameter':<18} {'identified':>12} {'std':>10} {'unit':<11} {'base':>12}"
    if truth is not None:
        head += f" {'truth':>12} {'error %':>8}"
    lines += ["", head]
    for name, e in res.estimates.items():
        row = f"  {name:<18} {_fmt(e.value):>12} {_fmt(e.std):>10} {e.unit:<11} {_fmt(e.base):>12}"
        if truth is not None:
            tv = float(getattr(truth, name))
            err = 100.0 * (e.value - tv) / tv if tv else math.nan
            row += f" {_fmt(tv):>12} {('%+.2f' % err) if math.isfinite(err) else '-':>8}"
        lines.append(row + ("" if e.adopted else "   (not adopted)") + (f"  {e.note}" if e.note else ""))
    if truth is not None:
        lines.append("  (truth: the simulated plant, stored in the bag by `pneumatic simulate --record`)")
    return "\n".join(lines)


def _notes(res: Any) -> dict[str, str]:
    out = {}
    for name, e in res.estimates.items():
        out[name] = (f"identified, std {e.std:.3g}" if e.adopted and e.note == ""
                     else (e.note if e.adopted else f"base value kept: fit gave {e.value:.4g}, std {e.std:.3g}"))
    if "coulomb_friction" in res.estimates and res.estimates["coulomb_friction"].adopted:
        out["static_friction"] = "scaled with coulomb_friction by the base's ratio"
    return out


def estimates_dict(res: Any, truth: Any = None) -> dict[str, dict[str, Any]]:
    """The estimates in JSON form (value, std, unit, adopted, base, note; truth if given)."""
    return {k: {"value": e.value, "std": e.std, "unit": e.unit, "adopted": e.adopted, "base": e.base,
                "note": e.note, **({"truth": float(getattr(truth, k))} if truth is not None else {})}
            for k, e in res.estimates.items()}


#: Rows of :func:`truth_table` (the parameters the acceptance bounds, then the load).
TRUTH_TABLE_ROWS = ("mass", "viscous_friction", "coulomb_friction", "sonic_conductance", "supply_pressure",
                    "dead_volume_1", "dead_volume_2", "load_force")


def truth_table(estimates: dict[str, dict[str, Any]], truth: Any) -> str:
    """Markdown table: parameter | truth | identified | std | error % | adopted (a zero truth gets
    the absolute error in its unit)."""
    lines = ["| parameter | truth | identified | std | error % | adopted |", "|---|---:|---:|---:|---:|---|"]
    for name in TRUTH_TABLE_ROWS:
        e = estimates[name]
        tv = float(getattr(truth, name))
        err = f"{100.0 * (e['value'] - tv) / tv:+.2f}" if tv else f"({e['value'] - tv:+.3g} {e['unit']})"
        lines.append(f"| {name} ({e['unit']}) | {tv:.5g} | {e['value']:.5g} | {e['std']:.2g} | {err} | "
                     f"{'yes' if e['adopted'] else 'no: ' + e['note'].split(':')[0]} |")
    return "\n".join(lines)


def result_dict(res: Any, segs: Any, *, bag: str, base_label: str, truth: Any) -> dict[str, Any]:
    """JSON form of the identification (SI units; keys carry them where not obvious)."""
    fits = {k: {"rows": f.rows, "rows_total": f.rows_total, "unit": f.unit,
                "residual_rms": f.residual_rms, "signal_rms": f.signal_rms,
                "nrmse_percent": f.nrmse_percent, "condition": f.condition}
            for k, f in res.fits.items()}
    est = estimates_dict(res, truth)
    return {"bag": bag, "base": base_label, "accepted": res.accepted, "refused": list(res.refused),
            "samples": segs.samples, "stretches": len(segs.data),
            "duration_s": res.duration, "dt_s": segs.dt, "dropped_nonfinite": segs.dropped_nonfinite,
            "dropped_repeated": segs.dropped_repeated, "gaps": segs.gaps, "fits": fits,
            "estimates": est}


def plot_fit(path: Path, res: Any, *, title: str) -> Path:
    """Measured against predicted for both regressions: over time and as scatter (PNG/PDF/SVG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(3, 2, figsize=(13, 11), gridspec_kw={"width_ratios": [2.2, 1]})
    panels = [(res.fits["force"], "force", "force balance: p1 A1 - p2 A2 - p_atm (A1 - A2), filtered", "N"),
              (res.fits["flow"], "chamber 1", "chamber 1: V dp/n + p dV per window", "J"),
              (res.fits["flow"], "chamber 2", "chamber 2: V dp/n + p dV per window", "J")]
    for row, (fit, group, label, unit) in enumerate(panels):
        sel = fit.groups == group
        t, m, p = fit.t[sel], fit.measured[sel], fit.predicted[sel]
        a = ax[row, 0]
        a.plot(t, m, ".", ms=3, label="measured", color="C0")
        a.plot(t, p, "x", ms=3, label="predicted (identified model)", color="C1")
        a.set_ylabel(unit)
        a.set_title(f"{label}; residual RMS {np.sqrt(np.mean((m - p) ** 2)):.3g} {unit}")
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="upper right")
        b = ax[row, 1]
        b.plot(m, p, ".", ms=3, color="C2")
        lo, hi = (min(m.min(), p.min()), max(m.max(), p.max())) if len(m) else (0.0, 1.0)
        b.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        b.set_xlabel(f"measured, {unit}")
        b.set_ylabel(f"predicted, {unit}")
        b.grid(alpha=0.3)
    ax[-1, 0].set_xlabel("time, s")
    from pneumatic_control.cli.plotting import save_figure

    return save_figure(fig, path, title)


def _check_outputs(args: argparse.Namespace) -> None:
    from pneumatic_control.cli.plotting import check_figure_path

    check_figure_path(args.plot, force=args.force)
    if args.out is not None:
        if args.out.suffix.lower() not in (".yaml", ".yml"):
            raise UsageError(f"--out must end in .yaml or .yml, got {args.out}")
        if args.out.exists() and not args.force:
            raise UsageError(f"{args.out} exists; not overwriting it (pass --force)")
        if not args.out.parent.is_dir():
            raise UsageError(f"--out: directory {args.out.parent} does not exist")


def options_from_args(args: argparse.Namespace) -> Any:
    from pneumatic_control.core.identify import IdentOptions

    try:
        return IdentOptions(kernel_half_width=args.kernel_half_width, min_speed=args.min_speed,
                            window=args.window, supply_pressure=args.supply_pressure,
                            max_rel_std=args.max_rel_std)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def cmd_identify(args: argparse.Namespace) -> int:
    from pneumatic_control.bag.reader import open_bag
    from pneumatic_control.bag.segments import measurement_segments
    from pneumatic_control.core.identify import MIN_SAMPLES, identify
    from pneumatic_control.core.model_file import write_model_file

    _check_outputs(args)
    opt = options_from_args(args)
    log = None if (args.quiet or args.json) else (lambda s: print(f"identify: {s}", file=sys.stderr, flush=True))
    bag = open_bag(args.bag)
    base, base_label = _base(args.base, bag.run_info)
    segs = measurement_segments(bag, args.namespace, min_samples=MIN_SAMPLES)
    if not segs.data:
        raise IdentifyError(f"{args.bag}: no stretch of {MIN_SAMPLES} contiguous measurements "
                            f"({segs.measurements} in the bag, {segs.gaps} gap(s))")
    try:
        res = identify(segs.data, base, options=opt, progress=log)
    except ValueError as exc:
        raise IdentifyError(f"{args.bag}: cannot identify: {exc}") from None
    truth = _truth(bag.run_info)
    if res.refused:  # nothing adopted, no model file: the report says what the fit saw, exit 2
        why = "; ".join(res.refused)
        if args.json:
            d = result_dict(res, segs, bag=str(args.bag), base_label=base_label, truth=truth)
            d.update(model_file=None, plot=None)
            print(json.dumps(d, indent=2, default=lambda x: None))
            print(f"pneumatic identify: error: {args.bag}: fit refused: {why}", file=sys.stderr, flush=True)
            return 2
        print(report_text(res, segs, bag=str(args.bag), base_label=base_label, truth=truth))
        raise IdentifyError(f"{args.bag}: fit refused, nothing adopted{' (no model file written)' if args.out else ''}: {why}")
    if args.out is not None:
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        info = result_dict(res, segs, bag=str(args.bag), base_label=base_label, truth=None)
        info = {"bag": info["bag"], "date": stamp, "base": base_label,
                "options": {k: v for k, v in asdict(opt).items() if v is not None}, "fits": info["fits"]}
        write_model_file(args.out, res.params, force=args.force, base=_file_base(base_label),
                         notes=_notes(res), identification=info,
                         header=f"Design model identified by `pneumatic identify` from {args.bag}\n"
                                f"({stamp}). SI units; every field is given, the base names where "
                                f"the ones not identified came from.")
    if args.plot is not None:
        plot_fit(args.plot, res, title=f"pneumatic identify {args.bag}")
    if args.json:
        d = result_dict(res, segs, bag=str(args.bag), base_label=base_label, truth=truth)
        d.update(model_file=str(args.out) if args.out else None, plot=str(args.plot) if args.plot else None)
        print(json.dumps(d, indent=2, default=lambda x: None))
        return 0
    print(report_text(res, segs, bag=str(args.bag), base_label=base_label, truth=truth))
    if args.out is not None:
        print(f"model file: {args.out}")
    if args.plot is not None:
        print(f"figure: {args.plot}")
    return 0


def _file_base(label: str) -> str:
    """A base a model file can name (a model-file base is written out in full anyway)."""
    from pneumatic_control.core.model_file import DEFAULT_BASE
    from pneumatic_sim.params import PLANT_PRESETS

    return label if label.startswith("case:") or label in PLANT_PRESETS else DEFAULT_BASE


def _pressure(text: str) -> float:
    v = _positive_float(text)
    if v < 1.2e5:
        raise argparse.ArgumentTypeError(f"absolute pressure in Pa expected (> 1.2e5), got {text}")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``pneumatic identify``."""
    p = sub.add_parser(
        "identify", help="fit the design model (mass, friction, valve conductance, supply, dead "
                         "volumes) to a recorded run",
        description="Identify the design-model parameters from a bag (best: a run of case ident, "
                    "`pneumatic run --case ident --record DIR` or `pneumatic simulate --case ident "
                    "--record DIR`): force balance on the measured pressures for mass and friction, "
                    "chamber pressure dynamics for the valve's sonic conductance, the supply "
                    "pressure and the dead volumes. Prints the fit report; --out writes a model "
                    "file for --model-file / the nodes' model_file parameter. Exit status 0 done, "
                    "1 bag unreadable, 2 usage error or a bag without a run to identify from.")
    p.add_argument("bag", type=Path, metavar="BAG", help="bag directory (or its .mcap file)")
    p.add_argument("--out", type=Path, default=None, metavar="YAML", help="write the model file here")
    p.add_argument("--force", action="store_true", help="replace an existing --out / --plot file")
    p.add_argument("--plot", type=Path, default=None, metavar="PNG",
                   help="figure of measured against predicted (both regressions)")
    p.add_argument("--namespace", default=None, help="namespace of the run (if the bag holds several)")
    p.add_argument("--base", default=None, metavar="SPEC",
                   help="model the fit starts from and takes the geometry from: a plant preset, "
                        "case:NAME or a model file (default: the bag's case)")
    p.add_argument("--supply-pressure", type=_pressure, default=None, metavar="PA",
                   help="known (measured) absolute supply pressure, Pa: fixed instead of fitted")
    p.add_argument("--kernel-half-width", type=_positive_float, default=0.06, metavar="S",
                   help="half-width of the force-balance smoothing kernel, s (default 0.06)")
    p.add_argument("--min-speed", type=_positive_float, default=0.05, metavar="M_S",
                   help="leave out force windows slower than this anywhere, m/s (default 0.05)")
    p.add_argument("--window", type=_positive_float, default=0.1, metavar="S",
                   help="chamber-flow integration window, s (default 0.1)")
    p.add_argument("--max-rel-std", type=_positive_float, default=0.05, metavar="FRACTION",
                   help="adopt an estimate only if its relative standard error is below this "
                        "(default 0.05)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--json", action="store_true", help="exact figures as JSON")
    p.set_defaults(func=cmd_identify)
