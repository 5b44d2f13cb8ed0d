"""Figures of one run, after the paper's Figs. 4-10 (matplotlib, no display needed)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np


def plot_run(path: str | Path, t: np.ndarray, signals: Mapping[str, np.ndarray], *, title: str) -> Path:
    """Write a PNG with tracking, error, valve command and the ESO estimates against the truth.

    ``signals`` keys (missing ones are skipped): ``position``, ``ref_position``, ``voltage``,
    ``est_position``, ``est_velocity``, ``est_acceleration``, ``est_disturbance``, ``est_force``
    and their ``true_*`` counterparts (``true_disturbance`` for xi, ``true_force`` for F_L).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, axes = plt.subplots(4, 2, figsize=(13, 12), sharex=True)
    ax = axes.ravel()
    mm = 1e3

    def line(a, key, label, scale=1.0, **kw):
        if key in signals and signals[key] is not None and np.size(signals[key]):
            a.plot(t, np.asarray(signals[key]) * scale, label=label, lw=1.0, **kw)

    line(ax[0], "ref_position", "reference", mm, color="k", ls="--")
    line(ax[0], "position", "measured", mm, color="C0")
    ax[0].set_ylabel("position, mm")
    ax[0].set_title("Tracking (Fig. 4)")
    if "position" in signals and "ref_position" in signals:
        ax[1].plot(t, (np.asarray(signals["position"]) - np.asarray(signals["ref_position"])) * mm,
                   lw=0.8, color="C3")
    ax[1].set_ylabel("error, mm")
    ax[1].set_title("Tracking error (Fig. 5)")
    line(ax[2], "voltage", "valve command", color="C2")
    ax[2].set_ylabel("voltage, V")
    ax[2].set_title("Controller output (Fig. 6)")
    if "flow_gain" in signals and np.size(signals["flow_gain"]):  # (adaptation: the online estimate)
        tw = ax[2].twinx()
        tw.plot(t, np.asarray(signals["flow_gain"]), color="C4", lw=1.2, label="flow-gain estimate")
        tw.set_ylabel("flow-gain factor, 1 (= design model)")
        tw.legend(loc="lower right", fontsize=8)
    panels = [
        (ax[3], "position", "Position estimate (Fig. 7)", "mm", mm),
        (ax[4], "velocity", "Velocity estimate (Fig. 8)", "m/s", 1.0),
        (ax[5], "acceleration", "Acceleration estimate (Fig. 9)", "m/s^2", 1.0),
        (ax[6], "force", "Disturbance force F_L (Fig. 10 / 13)", "N", 1.0),
        (ax[7], "disturbance", "Compound disturbance xi = z4", "m/s^3", 1.0),
    ]
    for a, key, ttl, unit, sc in panels:
        line(a, f"true_{key}", "plant (true)", sc, color="k", alpha=0.7)
        line(a, f"est_{key}", "ESO", sc, color="C1", ls="--")
        a.set_title(ttl)
        a.set_ylabel(unit)
    line(ax[6], "coulomb_friction", "Coulomb friction in use (estimate)", color="C4")
    for a in ax:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="upper right", fontsize=8)
    for a in axes[-1]:
        a.set_xlabel("time, s")
    lo, hi = np.nanpercentile(np.asarray(signals.get("true_disturbance", [0.0])), [1, 99]) \
        if "true_disturbance" in signals else (None, None)
    if lo is not None and np.isfinite(lo) and hi > lo:
        pad = 0.5 * (hi - lo)
        ax[7].set_ylim(lo - pad, hi + pad)
    return save_figure(fig, path, title)


def save_figure(fig: "object", path: str | Path, title: str) -> Path:
    """Title, tight layout, write (creating the directory), close; returns the path."""
    import matplotlib.pyplot as plt

    path = Path(path)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def check_figure_path(path: Path | None, *, force: bool, option: str = "--plot") -> None:
    """Refuse (UsageError) a figure path of an unknown type, or an existing one without ``force``."""
    from pneumatic_control.errors import UsageError

    if path is None:
        return
    if path.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise UsageError(f"{option} must end in .png, .pdf or .svg, got {path}")
    if path.exists() and not force:
        raise UsageError(f"{path} exists; not overwriting it (pass --force)")


def plot_robustness(path: str | Path, rows: list[dict], controllers: Sequence[str], *, title: str) -> Path:
    """Write a PNG: one panel per factor of the one-at-a-time ``rows``
    (``core.robustness.row_table``), RMSE (mm, log scale) against the factor's value with the
    case's nominal run at its nominal value; one colour per case, solid BSMC, dashed PID, a cross
    on each unstable run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pneumatic_control.core.robustness import FACTORS, UNIT_TEXT
    from pneumatic_control.core.scenarios import get_scenario

    factors = list(dict.fromkeys(r["factor"] for r in rows if r["factor"]))
    cases = list(dict.fromkeys(r["case"] for r in rows))
    cols = min(3, max(1, len(factors)))
    nrow = max(1, math.ceil(len(factors) / cols))
    fig, axes = plt.subplots(nrow, cols, figsize=(4.6 * cols, 3.4 * nrow), squeeze=False)
    for a, name in zip(axes.ravel(), factors):
        f = FACTORS[name]
        for ci, case in enumerate(cases):
            nominal = next(r for r in rows if r["case"] == case and r["factor"] is None)
            mine = [r for r in rows if r["case"] == case and r["factor"] == name]
            pts = sorted([(f.nominal(get_scenario(case).plant), nominal)] + [(r["value"], r) for r in mine],
                         key=lambda x: x[0])
            for ctl in controllers:
                x = [v for v, _ in pts]
                y = [r[ctl]["rmse_m"] * 1e3 for _, r in pts]
                a.plot(x, y, marker="o", ms=3, color=f"C{ci}", ls="-" if ctl == "bsmc" else "--",
                       label=f"case {case} {ctl}")
                bad = [(v, r[ctl]["rmse_m"] * 1e3) for v, r in pts if r[ctl]["flags"]]
                if bad:
                    a.plot(*zip(*bad), ls="none", marker="x", ms=8, color=f"C{ci}")
        a.set_yscale("log")
        a.set_xlabel(f"{name} ({UNIT_TEXT[f.unit]})")
        a.set_ylabel("RMSE, mm")
        a.grid(alpha=0.3, which="both")
    for a in axes.ravel()[len(factors):]:
        a.set_visible(False)
    axes.ravel()[0].legend(fontsize=7, ncol=2)
    return save_figure(fig, path, title + " (x: flagged unstable)")
