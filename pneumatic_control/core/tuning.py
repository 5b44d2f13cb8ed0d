"""Gain tuning on the offline simulator: random search plus local refinement, same budget for both
controllers so the comparison is fair.

The objective is the mean usual RMSE (m) over the chosen cases and command latencies, subject to
the valve saturating in at most ``max_saturation`` of the samples in every run (a controller that
is bang-bang most of the time is not a tuning result). Every candidate runs through
:func:`simulate_batch`.

Latencies (:data:`DEFAULT_LATENCIES`): 0 s (every command applied at its sample instant, which
is what the ROS graph does when the command is on time) and one sample (5 ms: every command a
sample late, what a late command is). Tuning for both keeps the loop's delay margin: gains
tuned at 0 s alone reach lower RMSE there but oscillate with a few late commands over ROS.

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

from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.simulate import NOMINAL, simulate_batch

Candidate = tuple[dict, float]  # (gains, observer bandwidth rad/s)

#: Command latencies the objective averages over, s (see the module docstring).
DEFAULT_LATENCIES = (0.0, 0.005)


def _log(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


#: Observer bandwidths searched, rad/s (the refinement stays inside too).
BANDWIDTH_RANGE = (60.0, 200.0)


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
            return {"k1": k1, "k2": k2, "k3": k3, "c1": c1, "c2": c2}, _log(rng, *BANDWIDTH_RANGE)


def sample_pid(rng: np.random.Generator) -> Candidate:
    kd = 0.0 if rng.uniform() < 0.3 else _log(rng, 0.1, 100.0)
    return ({"kp": _log(rng, 10.0, 3000.0), "ki": _log(rng, 10.0, 2.0e4), "kd": kd,
             "derivative_filter": _log(rng, 0.002, 0.05), "tracking_time": _log(rng, 0.01, 1.0)}, 100.0)


def perturb(c: Candidate, rng: np.random.Generator, scale: float) -> Candidate:
    """Multiply every gain (and the bandwidth, kept in :data:`BANDWIDTH_RANGE`) by exp(N(0, scale))."""
    gains, bw = c
    g = {k: v * math.exp(rng.normal(0.0, scale)) for k, v in gains.items()}
    return g, min(BANDWIDTH_RANGE[1], max(BANDWIDTH_RANGE[0], bw * math.exp(rng.normal(0.0, scale))))


@dataclass
class TuneResult:
    controller: str
    cases: tuple[str, ...]
    gains: dict
    eso_bandwidth: float
    rmse_per_case: dict  #: ``{"<case>@<latency ms>ms": RMSE m}``
    saturation_per_case: dict
    mean_rmse: float
    evaluated: int
    latencies: tuple[float, ...] = DEFAULT_LATENCIES


def run_keys(cases: Sequence[str], latencies: Sequence[float]) -> list[str]:
    """Names of the runs of one candidate, ``"<case>@<latency ms>ms"``, in evaluation order."""
    return [f"{c}@{1e3 * lat:g}ms" for c in cases for lat in latencies]


def evaluate(controller: str, cases: Sequence[str], cands: Sequence[Candidate], *, seed: int = 0,
             latencies: Sequence[float] = DEFAULT_LATENCIES, model: DesignModel | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean RMSE m, max saturation fraction, per-run RMSE (runs x N)) of each candidate; the runs
    are every case at every latency (s), in the order of :func:`run_keys`. ``model``: the design
    model of every run (default: each case's plant, nominal)."""
    per = []
    sat = np.zeros(len(cands))
    for case in cases:
        sc = get_scenario(case)
        models = NOMINAL if model is None else [model] * len(cands)
        for lat in latencies:
            r = simulate_batch(sc, controller, gains=[c[0] for c in cands], models=models,
                               eso_bandwidths=[c[1] for c in cands], seed=seed, latency=lat)
            rm = np.where(np.isfinite(r["rmse_m"]), r["rmse_m"], np.inf)
            per.append(rm)
            sat = np.maximum(sat, r["saturation_fraction"])
    per_a = np.array(per)
    return per_a.mean(axis=0), sat, per_a


def tune(controller: str, cases: Sequence[str], *, samples: int = 800, refine: int = 200,
         max_saturation: float = 0.08, seed: int = 1,
         latencies: Sequence[float] = DEFAULT_LATENCIES, model: DesignModel | None = None,
         progress: Callable[[str], None] | None = None) -> TuneResult:
    """Random search (``samples``) then local refinement around the best (``refine``).

    Args:
        latencies: command latencies the objective averages over, s (each ``0 .. dt``).
        model: design model of every run, e.g. from a model file (default: each case's plant).
    """
    rng = np.random.default_rng(seed)
    draw = sample_bsmc if controller == "bsmc" else sample_pid
    cands = [draw(rng) for _ in range(samples)]
    lat = tuple(float(x) for x in latencies)
    mean, sat, per = evaluate(controller, cases, cands, latencies=lat, model=model)
    score = np.where(sat <= max_saturation, mean, np.inf)
    best = int(np.argmin(score))
    if progress:
        progress(f"random search: {samples} candidates x {len(cases)} cases x {len(lat)} latencies, best mean RMSE "
                 f"{score[best] * 1e3:.3f} mm")
    all_c, all_score, all_per, all_sat = list(cands), list(score), list(per.T), list(sat)
    rounds = 4
    for k in range(rounds):
        n = max(1, refine // rounds)
        center = all_c[int(np.argmin(all_score))]
        local = [perturb(center, rng, 0.3 / (k + 1)) for _ in range(n)]
        if controller == "bsmc":
            local = [c for c in local if c[0]["c2"] > 0 and c[0]["k3"] > 0]
        m, s, p = evaluate(controller, cases, local, latencies=lat, model=model)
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
                      {c: float(v) for c, v in zip(run_keys(cases, lat), all_per[i])},
                      {"max": float(all_sat[i])}, float(all_score[i]), len(all_c), lat)
