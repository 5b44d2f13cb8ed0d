"""Gain tuning on the offline simulator: random search plus local refinement, same budget for both
controllers so the comparison is fair.

The objective is the mean usual RMSE (m) over the chosen cases and command latencies, subject to
the valve saturating in at most ``max_saturation`` of the samples in every run (a controller that
is bang-bang most of the time is not a tuning result). Every candidate runs through
:func:`simulate_batch`.

Robust tuning (``robust=RobustObjective(...)``, ``pneumatic tune --robust``): every candidate also
runs, at every case and latency, on plants of an envelope (``core.robustness``; default
:data:`ROBUST_ENVELOPE`: the one-at-a-time rows of the issue's targets and a few joint draws), with
the design model nominal. The objective per case and latency is then
``w RMSE(nominal) + (1 - w) mean RMSE(envelope plants)`` (``w = nominal_weight``, 0.5), averaged
as before; the saturation limit applies to the nominal runs (a changed plant may need the valve's
full range). Both controllers get the same envelope, objective and budget.

Latencies (:data:`DEFAULT_LATENCIES`): 0 s (every command applied at its sample instant, which
is what the ROS graph does when the command is on time) and one sample (5 ms: every command a
sample late, what a late command is). Tuning for both keeps the loop's delay margin: gains
tuned at 0 s alone reach lower RMSE there but oscillate with a few late commands over ROS.

Search spaces (log-uniform unless stated):
    * BSMC: ``k3`` in [30, 400] 1/s; the (e1, e2) loop ``l^2 + a1 l + a0`` with natural frequency
      in [30, 250] rad/s and damping in [0.6, 2]; ``k1 = f a1`` (f uniform in [0.1, 0.45]),
      ``k2 = k1 g`` (g uniform in [0.3, 1]), ``c2 = a1 - k1 - k2``, ``c1 = a0 - 1 - k1 (k2 + c2)``;
      observer bandwidth in [40, 200] rad/s.
    * PID: ``kp`` in [10, 3000] V/m, ``ki`` in [10, 2e4] V/(m s), ``kd`` 0 (30 %) or in
      [0.1, 100] V s/m, derivative filter in [2, 50] ms, tracking time in [0.01, 1] s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from pneumatic_control.cluster import BatchCall, Runner
from pneumatic_control.core import robustness as rb
from pneumatic_control.core.scenarios import Scenario, get_scenario
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.simulate import NOMINAL
from pneumatic_sim.params import PlantParams

Candidate = tuple[dict, float]  # (gains, observer bandwidth rad/s)

#: Command latencies the objective averages over, s (see the module docstring).
DEFAULT_LATENCIES = (0.0, 0.005)


def _log(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


#: Observer bandwidths searched, rad/s (the refinement stays inside too).
BANDWIDTH_RANGE = (40.0, 200.0)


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


#: The envelope of robust tuning: the one-at-a-time rows of issue 8's targets (mass x0.5, x2 and
#: the x4 stress row, supply 3 and 5 MPa, conductance x0.7 and x1.3, friction x3, valve 40 Hz) and
#: the study's Monte Carlo ranges for the joint draws.
ROBUST_ENVELOPE = rb.Envelope(
    {"mass": (0.5, 2.0, 4.0), "supply_pressure": (3.0, 5.0), "sonic_conductance": (0.7, 1.3),
     "friction": (3.0,), "valve_frequency": (40.0,)}, dict(rb.DEFAULT_ENVELOPE.monte_carlo))


@dataclass(frozen=True)
class RobustObjective:
    """Plants besides the nominal one that every candidate runs on, and the nominal's weight."""

    envelope: rb.Envelope = ROBUST_ENVELOPE
    draws: int = 3  #: joint Monte Carlo draws from ``envelope.monte_carlo`` (seeded by ``seed``)
    seed: int = 0
    nominal_weight: float = 0.5  #: w of the objective (module docstring), 0 .. 1

    def __post_init__(self) -> None:
        if not 0.0 <= self.nominal_weight <= 1.0:
            raise rb.UsageError(f"nominal weight must be within 0 .. 1, got {self.nominal_weight}")
        if self.draws < 0:
            raise rb.UsageError(f"robust draws must be >= 0, got {self.draws}")

    def plants(self, sc: Scenario) -> list[PlantParams]:
        """The envelope's one-at-a-time plants, then the draws, of case ``sc`` (nominal left out)."""
        draws = rb.draw_factors(self.envelope, self.draws, self.seed) if self.draws and \
            self.envelope.monte_carlo else {}
        return rb.study_plants(sc, self.envelope, draws)[1:]


@dataclass
class TuneResult:
    controller: str
    cases: tuple[str, ...]
    gains: dict
    eso_bandwidth: float
    rmse_per_case: dict  #: ``{"<case>@<latency ms>ms": RMSE m}``
    saturation_per_case: dict
    mean_rmse: float  #: mean RMSE of the nominal runs, m
    evaluated: int
    latencies: tuple[float, ...] = DEFAULT_LATENCIES
    objective: float = math.nan  #: the minimised objective, m (= ``mean_rmse`` unless robust)
    #: robust tuning: ``{"<case>@<latency>ms": mean RMSE over the envelope plants, m}``
    envelope_rmse_per_case: dict = field(default_factory=dict)


def run_keys(cases: Sequence[str], latencies: Sequence[float]) -> list[str]:
    """Names of the runs of one candidate, ``"<case>@<latency ms>ms"``, in evaluation order."""
    return [f"{c}@{1e3 * lat:g}ms" for c in cases for lat in latencies]


def _call(controller: str, sc: Scenario, cands: Sequence[Candidate], plants: Sequence[PlantParams],
          latency: float, seed: int, model: DesignModel | None) -> BatchCall:
    """The batch of every candidate on every plant (row = candidate x plant, plants inner)."""
    n, k = len(cands), len(plants)
    models = NOMINAL if model is None else [model] * (n * k)
    return BatchCall(sc, controller, dict(
        plants=[p for _ in cands for p in plants], gains=[c[0] for c in cands for _ in plants],
        models=models, eso_bandwidths=[c[1] for c in cands for _ in plants], seed=seed, latency=latency))


def _shape(r: dict[str, np.ndarray], n: int, k: int) -> dict[str, np.ndarray]:
    """RMSE (inf where not finite) and saturation of a :func:`_call`'s rows: arrays (candidates, plants)."""
    rm = np.where(np.isfinite(r["rmse_m"]), r["rmse_m"], np.inf)
    return {"rmse_m": rm.reshape(n, k), "saturation_fraction": r["saturation_fraction"].reshape(n, k)}


def evaluate(controller: str, cases: Sequence[str], cands: Sequence[Candidate], *, seed: int = 0,
             latencies: Sequence[float] = DEFAULT_LATENCIES, model: DesignModel | None = None,
             robust: RobustObjective | None = None, runner: Runner | None = None,
             stage: str = "evaluate") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(objective m, max saturation fraction of the nominal runs, nominal RMSE (runs x N), mean
    envelope RMSE (runs x N; NaN without ``robust``)) of each candidate; the runs are every case at
    every latency (s), in the order of :func:`run_keys`. ``model``: the design model of every run
    (default: each case's plant, nominal). ``robust``: the envelope plants (module docstring).
    ``runner``: where the batches run, in chunks (default: this process; ``stage`` names the map
    in its checkpoint)."""
    nom, env = [], []
    sat = np.zeros(len(cands))
    jobs = []
    for case in cases:
        sc = get_scenario(case)
        jobs += [(sc, [sc.plant] + (robust.plants(sc) if robust else []), lat) for lat in latencies]
    calls = [_call(controller, sc, cands, plants, lat, seed, model) for sc, plants, lat in jobs]
    results = (runner or Runner()).map(calls, stage=stage, label=f"{controller} {stage}")
    for (_, plants, _), raw in zip(jobs, results):
        r = _shape(raw, len(cands), len(plants))
        nom.append(r["rmse_m"][:, 0])
        env.append(r["rmse_m"][:, 1:].mean(axis=1) if robust else np.full(len(cands), np.nan))
        sat = np.maximum(sat, r["saturation_fraction"][:, 0])
    nom_a, env_a = np.array(nom), np.array(env)
    w = robust.nominal_weight if robust else 1.0
    objective = (w * nom_a + (1.0 - w) * env_a).mean(axis=0) if robust else nom_a.mean(axis=0)
    return objective, sat, nom_a, env_a


def _refine(controller: str, center: Candidate, rng: np.random.Generator, n: int, scale: float
            ) -> list[Candidate]:
    local = [perturb(center, rng, scale) for _ in range(n)]
    if controller == "bsmc":
        local = [c for c in local if c[0]["c2"] > 0 and c[0]["k3"] > 0]
    return local


def tune(controller: str, cases: Sequence[str], *, samples: int = 800, refine: int = 200,
         max_saturation: float = 0.08, seed: int = 1,
         latencies: Sequence[float] = DEFAULT_LATENCIES, model: DesignModel | None = None,
         robust: RobustObjective | None = None,
         progress: Callable[[str], None] | None = None, runner: Runner | None = None) -> TuneResult:
    """Random search (``samples``) then local refinement around the best (``refine``).

    Args:
        latencies: command latencies the objective averages over, s (each ``0 .. dt``).
        model: design model of every run, e.g. from a model file (default: each case's plant).
        robust: also run every candidate on an envelope's plants (module docstring).
        runner: where the batches run, in chunks (:class:`~pneumatic_control.cluster.Runner`:
            this process by default, or a cluster; its checkpoint resumes this job). Every draw
            is made here, so the result is the same to the bit on any runner.
    """
    runner = runner or Runner()
    runner.begin({"job": "tune", "controller": controller, "cases": list(cases), "samples": samples,
                  "refine": refine, "max_saturation": max_saturation, "seed": seed,
                  "latencies": [float(x) for x in latencies], "model": model, "robust": robust})
    rng = np.random.default_rng(seed)
    draw = sample_bsmc if controller == "bsmc" else sample_pid
    lat = tuple(float(x) for x in latencies)
    all_c: list[Candidate] = []
    cols: list[list] = [[], [], [], []]  # score, nominal per run, envelope per run, saturation
    batch = [draw(rng) for _ in range(samples)]
    rounds = 4
    for k in range(rounds + 1):
        obj, sat, nom, env = evaluate(controller, cases, batch, latencies=lat, model=model, robust=robust,
                                      runner=runner, stage=f"round{k}")
        all_c += batch
        for col, vals in zip(cols, (np.where(sat <= max_saturation, obj, np.inf), nom.T, env.T, sat)):
            col += list(vals)
        if progress:
            what = (f"random search: {samples} candidates x {len(cases)} cases x {len(lat)} latencies"
                    + (f" x {1 + len(robust.plants(get_scenario(cases[0])))} plants" if robust else "")
                    if k == 0 else f"refinement {k}/{rounds}")
            progress(f"{what}: best objective {min(cols[0]) * 1e3:.3f} mm")
        if k < rounds:
            center = all_c[int(np.argmin(cols[0]))]
            batch = _refine(controller, center, rng, max(1, refine // rounds), 0.3 / (k + 1))
    i = int(np.argmin(cols[0]))
    gains, bw = all_c[i]
    keys = run_keys(cases, lat)
    return TuneResult(controller, tuple(cases), {k: float(v) for k, v in gains.items()},
                      float(bw) if controller == "bsmc" else math.nan,
                      {c: float(v) for c, v in zip(keys, cols[1][i])}, {"max": float(cols[3][i])},
                      float(np.mean(cols[1][i])), len(all_c), lat, float(cols[0][i]),
                      {c: float(v) for c, v in zip(keys, cols[2][i])} if robust else {})
