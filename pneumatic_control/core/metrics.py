"""Tracking metrics of Sec. 4.2 (Eqs. 33-35) and Sec. 4.5, plus the usual ones.

For errors ``e_i = y_i - z1d_i`` (m) over ``N`` samples of period ``Ts``:

* ``mae_m`` (Eq. 33): ``sum |e_i| / N``.
* ``rmse_m``: the usual root-mean-square error ``sqrt(sum e_i^2 / N)``.
* ``paper_rmse_m`` (Eq. 34, called RMSE in the paper): ``sqrt(sum (|e_i| - MAE)^2 / N)``, the
  standard deviation of ``|e|``; Tables 3 and 6 report this.
* ``itae_m_s`` (Eq. 35): ``sum i Ts |e_i|``, m s (depends on Ts and the run length).
* ``mep_percent`` (Sec. 4.5): ``100 max|e| / max|z1d|``.
* ``max_error_m``: ``max |e|``.
* ``saturation_fraction``: share of samples with ``|u| >= u_max``.
"""
from __future__ import annotations

import math

import numpy as np

METRIC_UNITS = {
    "mae_m": "m", "rmse_m": "m", "paper_rmse_m": "m", "itae_m_s": "m s", "mep_percent": "%",
    "max_error_m": "m", "saturation_fraction": "1",
}


def tracking_metrics(t: np.ndarray, position: np.ndarray, reference: np.ndarray,
                     voltage: np.ndarray | None = None, *, u_max: float = 10.0) -> dict[str, float]:
    """All metrics of one run (see the module docstring).

    Args:
        t: sample times, s (uniformly spaced; Ts is their median spacing).
        position: measured position, m.
        reference: desired position at the same samples, m.
        voltage: valve command, V (for the saturation fraction; NaN if omitted).
        u_max: valve range, V.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(position, dtype=float)
    r = np.asarray(reference, dtype=float)
    if not (t.shape == y.shape == r.shape) or t.ndim != 1 or t.size < 2:
        raise ValueError("t, position and reference must be 1-D arrays of the same length >= 2")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
        raise ValueError("t, position and reference must be finite")
    ts = float(np.median(np.diff(t)))
    e = y - r
    a = np.abs(e)
    mae = float(a.mean())
    i = np.arange(1, e.size + 1)
    peak = float(np.max(np.abs(r)))
    sat = math.nan
    if voltage is not None:
        u = np.asarray(voltage, dtype=float)
        if u.shape != y.shape:
            raise ValueError("voltage must have the same length as position")
        sat = float(np.mean(np.abs(u) >= u_max * (1.0 - 1e-9)))
    return {
        "mae_m": mae,
        "rmse_m": float(np.sqrt(np.mean(e * e))),
        "paper_rmse_m": float(np.sqrt(np.mean((a - mae) ** 2))),
        "itae_m_s": float(np.sum(i * ts * a)),
        "mep_percent": float(100.0 * a.max() / peak) if peak > 0 else math.nan,
        "max_error_m": float(a.max()),
        "saturation_fraction": sat,
    }


def rmse_reduction_percent(baseline_rmse: float, new_rmse: float) -> float:
    """``100 (baseline - new) / baseline``, %. The paper's 77.04 % is this for Table 6's unrounded
    averages, (6.7e-2 - 1.53825e-2) / 6.7e-2; its rounded ones, (6.7 - 1.54) / 6.7, give 77.01 %."""
    if not baseline_rmse > 0.0:
        raise ValueError(f"baseline RMSE must be > 0, got {baseline_rmse}")
    return 100.0 * (baseline_rmse - new_rmse) / baseline_rmse
