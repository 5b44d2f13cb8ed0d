"""Gain tuning on the offline simulator: random search plus local refinement, same budget for both
controllers so the comparison is fair.

The objective is the mean usual RMSE (m) over the chosen cases, subject to the valve saturating
in at most ``max_saturation`` of the samples in every case (a controller that is bang-bang most
of the time is not a tuning result). Every candidate runs through :func:`simulate_batch`.

Search spaces (log-uniform unless stated):
    * BSMC: ``k3`` in [30, 400] 1/s; the (e1, e2) loop ``l^2 + a1 l + a0`` with natural frequency
      in [30, 250] rad/s and damping in [0.6, 2]; ``k1 = f a1`` (f uniform in [0.1, 0.45]),
      ``k2 = k1 g`` (g uniform in [0.3, 1]), ``c2 = a1 - k1 - k2``, ``c1 = a0 - 1 - k1 (k2 + c2)``;
      observer bandwidth in [60, 200] rad/s.
    * PID: ``kp`` in [10, 3000] V/m, ``ki`` in [10, 2e4] V/(m s), ``kd`` 0 (30 %) or in
      [0.1, 100] V s/m, derivative filter in [2, 50] ms, tracking time in [0.01, 1] s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from pneumatic_control.scenarios import get_scenario
from pneumatic_control.simulate import simulate_batch

Candidate = tuple[dict, float]  # (gains, observer bandwidth rad/s)


def _log(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def sample_bsmc(rng: np.random.Generator) -> Candidate:
    while True:
        k3 = _log(rng, 30.0, 400.0)
        w = _log(rng, 30.0, 250.0)
        z = _log(rng, 0.6, 2.0)
        a1, a0 = 2.0 * z * w, w * w
        k1 = rng.uniform(0.1, 0.45) * a1
        k2 = k1 * rng.uniform(0.3, 1.0)
        c2 = a1 - k1 - k2
        c1 = a0 - 1.0 - k1 * (k2 + c2)
        if c2 > 0.0 and c1 >= 0.0:
            return {"k1": k1, "k2": k2, "k3": k3, "c1": c1, "c2": c2}, _log(rng, 60.0, 200.0)


def sample_pid(rng: np.random.Generator) -> Candidate:
    kd = 0.0 if rng.uniform() < 0.3 else _log(rng, 0.1, 100.0)
    return ({"kp": _log(rng, 10.0, 3000.0), "ki": _log(rng, 10.0, 2.0e4), "kd": kd,
             "derivative_filter": _log(rng, 0.002, 0.05), "tracking_time": _log(rng, 0.01, 1.0)}, 100.0)


def perturb(c: Candidate, rng: np.random.Generator, scale: float) -> Candidate:
    """Multiply every gain (and the bandwidth) by exp(N(0, scale))."""
    gains, bw = c
    g = {k: v * math.exp(rng.normal(0.0, scale)) for k, v in gains.items()}
    return g, bw * math.exp(rng.normal(0.0, scale))


@dataclass
class TuneResult:
    controller: str
    cases: tuple[str, ...]
    gains: dict
    eso_bandwidth: float
    rmse_per_case: dict
    saturation_per_case: dict
    mean_rmse: float
    evaluated: int


def evaluate(controller: str, cases: Sequence[str], cands: Sequence[Candidate], *, seed: int = 0
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean RMSE m, max saturation fraction, per-case RMSE (cases x N)) of each candidate."""
    per = []
    sat = np.zeros(len(cands))
    for case in cases:
        sc = get_scenario(case)
        r = simulate_batch(sc, controller, gains=[c[0] for c in cands],
                           eso_bandwidths=[c[1] for c in cands], seed=seed)
        rm = np.where(np.isfinite(r["rmse_m"]), r["rmse_m"], np.inf)
        per.append(rm)
        sat = np.maximum(sat, r["saturation_fraction"])
    per_a = np.array(per)
    return per_a.mean(axis=0), sat, per_a


def tune(controller: str, cases: Sequence[str], *, samples: int = 800, refine: int = 200,
         max_saturation: float = 0.08, seed: int = 1,
         progress: Callable[[str], None] | None = None) -> TuneResult:
    """Random search (``samples``) then local refinement around the best (``refine``)."""
    rng = np.random.default_rng(seed)
    draw = sample_bsmc if controller == "bsmc" else sample_pid
    cands = [draw(rng) for _ in range(samples)]
    mean, sat, per = evaluate(controller, cases, cands)
    score = np.where(sat <= max_saturation, mean, np.inf)
    best = int(np.argmin(score))
    if progress:
        progress(f"random search: {samples} candidates x {len(cases)} cases, best mean RMSE "
                 f"{score[best] * 1e3:.3f} mm")
    all_c, all_score, all_per, all_sat = list(cands), list(score), list(per.T), list(sat)
    rounds = 4
    for k in range(rounds):
        n = max(1, refine // rounds)
        center = all_c[int(np.argmin(all_score))]
        local = [perturb(center, rng, 0.3 / (k + 1)) for _ in range(n)]
        if controller == "bsmc":
            local = [c for c in local if c[0]["c2"] > 0 and c[0]["k3"] > 0]
        m, s, p = evaluate(controller, cases, local)
        sc = np.where(s <= max_saturation, m, np.inf)
        all_c += local
        all_score += list(sc)
        all_per += list(p.T)
        all_sat += list(s)
        if progress:
            progress(f"refinement {k + 1}/{rounds}: best mean RMSE {min(all_score) * 1e3:.3f} mm")
    i = int(np.argmin(all_score))
    gains, bw = all_c[i]
    return TuneResult(controller, tuple(cases), {k: float(v) for k, v in gains.items()},
                      float(bw) if controller == "bsmc" else math.nan,
                      {c: float(v) for c, v in zip(cases, all_per[i])},
                      {"max": float(all_sat[i])}, float(all_score[i]), len(all_c))
