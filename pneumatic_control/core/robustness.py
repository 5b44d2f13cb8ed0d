"""Mismatch study: the true plant changes, the design model and the gains stay as designed.

The envelope of a study is a set of *factors*, each a way the cylinder on the bench can differ from
the case's plant (:data:`FACTORS`): a payload (mass), the supply regulator, the valve, the seals,
the sensors. Two designs of experiment use it:

* **one at a time**: each listed value of each factor alone, every other parameter nominal;
* **Monte Carlo**: ``N`` plants, each with every factor drawn at once (independently, seeded)
  from its range: log-uniform for factors on the case's value (``x`` unit), uniform for
  absolute values (MPa, Hz, N).

Every run is judged by :func:`flags` (each threshold is a named constant here):

* ``osc``, sustained oscillation: the tracking error swings across +-``OSCILLATION_AMPLITUDE``
  (1 mm) at least ``OSCILLATION_FLAG_HZ`` (1) times a second in *every* 1 s window of the
  second half of the run (``simulate.oscillation_rate``); a transient after a step leaves some
  window quiet, a limit cycle (stick-slip hunting, a loop near its gain margin) does not;
* ``stop``, end-stop contact: the true piston position within ``END_STOP_FLAG_M`` (1 mm) of an
  end stop at a sample instant;
* ``sat``, saturation: the valve command at +-u_max in more than ``SATURATION_FLAG`` (5 %) of
  the samples.

A run with any flag is *unstable*. The study itself (:func:`run_study`) runs every case and
controller as one :func:`~pneumatic_control.core.simulate.simulate_batch` call (the nominal plant,
the one-at-a-time plants and the Monte Carlo plants), cut in chunks by a
:class:`~pneumatic_control.cluster.Runner` (this process, or a cluster).
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from pneumatic_control.cluster import BatchCall, Runner
from pneumatic_control.core import adaptation as _adapt
from pneumatic_control.core.scenarios import Scenario, get_scenario
from pneumatic_control.core.simulate import NOMINAL, OSCILLATION_AMPLITUDE, ModelChoice
from pneumatic_control.errors import UsageError
from pneumatic_sim.params import P_ATM, PlantParams

#: ``osc`` flag: fewest full error cycles per second over the 1 s windows, Hz (see module doc).
OSCILLATION_FLAG_HZ = 1.0
#: ``stop`` flag: distance of the true position from an end stop, m.
END_STOP_FLAG_M = 1.0e-3
#: ``sat`` flag: share of saturated samples, 1.
SATURATION_FLAG = 0.05
FLAG_NAMES = ("osc", "stop", "sat")


@dataclass(frozen=True)
class Factor:
    """One way the true plant can differ from the case's plant."""

    name: str  #: key in an envelope file
    unit: str  #: ``x`` (factor on the case's value) or the unit of an absolute value
    label: str  #: row label, ``{v}`` = the value
    lo: float  #: smallest allowed value
    hi: float  #: largest allowed value
    apply: Callable[[PlantParams, float, float], PlantParams]  #: (plant, value, run length s)
    nominal: Callable[[PlantParams], float]  #: the case's own value

    def row_label(self, value: float) -> str:
        return self.label.format(v=f"{value:g}")


def _scaled(*names: str) -> Callable[[PlantParams, float, float], PlantParams]:
    return lambda p, v, _d: p.replace(**{n: getattr(p, n) * v for n in names})


def _one(_p: PlantParams) -> float:
    return 1.0


def _load_step(p: PlantParams, v: float, duration: float) -> PlantParams:
    """A load step of ``v`` N from half the run on (added to the case's load)."""
    return p.replace(load_step_force=v, load_step_time=0.5 * duration)


FACTORS: dict[str, Factor] = {f.name: f for f in (
    Factor("mass", "x", "mass x{v}", 0.05, 20.0, _scaled("mass"), _one),
    Factor("supply_pressure", "MPa", "supply {v} MPa", 0.2, 10.0,
           lambda p, v, _d: p.replace(supply_pressure=v * 1e6 + P_ATM),
           lambda p: (p.supply_pressure - P_ATM) / 1e6),
    Factor("sonic_conductance", "x", "conductance x{v}", 0.1, 10.0, _scaled("sonic_conductance"), _one),
    Factor("friction", "x", "friction x{v}", 0.0, 20.0, _scaled("coulomb_friction", "static_friction"), _one),
    Factor("viscous_friction", "x", "viscous x{v}", 0.0, 20.0, _scaled("viscous_friction"), _one),
    Factor("valve_frequency", "Hz", "valve {v} Hz", 5.0, 500.0,
           lambda p, v, _d: p.replace(valve_natural_frequency=v), lambda p: p.valve_natural_frequency),
    Factor("load_step", "N", "load step {v} N", -2000.0, 2000.0, _load_step, lambda p: p.load_step_force),
    Factor("encoder_coarser", "x", "encoder x{v} coarser", 0.1, 100.0,
           lambda p, v, _d: p.replace(encoder_lines_per_m=p.encoder_lines_per_m / v), _one),
    Factor("pressure_noise", "x", "pressure noise x{v}", 0.0, 1000.0, _scaled("pressure_noise_std"), _one),
)}
#: Factor units as printed: ``x`` is a factor on the case's value; MPa is gauge supply pressure.
UNIT_TEXT = {"x": "x the case's value", "MPa": "MPa gauge", "Hz": "Hz", "N": "N"}


@dataclass(frozen=True)
class Envelope:
    """One-at-a-time values and Monte Carlo ranges, per factor name (in the factor's unit)."""

    one_at_a_time: dict[str, tuple[float, ...]]
    monte_carlo: dict[str, tuple[float, float]]

    def rows(self) -> list[tuple[str, float]]:
        """(factor name, value) of every one-at-a-time row, in order."""
        return [(name, v) for name, values in self.one_at_a_time.items() for v in values]

    def to_dict(self) -> dict[str, Any]:
        return {"one_at_a_time": {k: list(v) for k, v in self.one_at_a_time.items()},
                "monte_carlo": {k: list(v) for k, v in self.monte_carlo.items()}}


#: The issue's envelope. Mass x4 is a stress row (one at a time only): the Monte Carlo draws the
#: plants a commissioning would meet, mass x0.5..x2 with everything else at once.
DEFAULT_ENVELOPE = Envelope(
    one_at_a_time={"mass": (0.5, 2.0, 4.0), "supply_pressure": (3.0, 4.0, 5.0),
                   "sonic_conductance": (0.7, 1.3), "friction": (2.0, 3.0), "viscous_friction": (2.0,),
                   "valve_frequency": (40.0,), "load_step": (200.0,), "encoder_coarser": (4.0,),
                   "pressure_noise": (10.0,)},
    monte_carlo={"mass": (0.5, 2.0), "supply_pressure": (3.0, 5.0), "sonic_conductance": (0.7, 1.3),
                 "friction": (1.0, 3.0), "viscous_friction": (1.0, 2.0), "valve_frequency": (40.0, 80.0),
                 "load_step": (0.0, 200.0), "encoder_coarser": (1.0, 4.0), "pressure_noise": (1.0, 10.0)})


# --- envelope files -------------------------------------------------------------------------
def _number(where: str, v: Any, f: Factor) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise UsageError(f"{where}: {v!r} is not a finite number")
    if not f.lo <= v <= f.hi:
        raise UsageError(f"{where}: {v:g} is outside {f.lo:g} .. {f.hi:g} ({UNIT_TEXT[f.unit]})")
    return float(v)


def _factor(where: str, name: Any) -> Factor:
    if name not in FACTORS:
        raise UsageError(f"{where}: unknown factor {name!r}; known: {', '.join(FACTORS)}")
    return FACTORS[name]


def _section(data: Mapping[str, Any], key: str, source: str) -> dict[str, Any]:
    sec = data.get(key, {})
    if sec is None:
        return {}
    if not isinstance(sec, dict):
        raise UsageError(f"{source}: {key} must be a mapping of factor names, got {type(sec).__name__}")
    return sec


def parse_envelope(data: Any, *, source: str = "envelope") -> Envelope:
    """An :class:`Envelope` from parsed YAML/JSON (``one_at_a_time: {factor: [values]}``,
    ``monte_carlo: {factor: [lo, hi]}``); a section left out is empty. UsageError, one line,
    naming the file and the key, on anything else."""
    if not isinstance(data, dict):
        raise UsageError(f"{source}: expected a mapping with one_at_a_time and/or monte_carlo")
    unknown = set(data) - {"one_at_a_time", "monte_carlo"}
    if unknown:
        raise UsageError(f"{source}: unknown key(s) {sorted(map(str, unknown))}; "
                         "expected one_at_a_time and/or monte_carlo")
    oat: dict[str, tuple[float, ...]] = {}
    for name, values in _section(data, "one_at_a_time", source).items():
        f = _factor(f"{source}: one_at_a_time", name)
        vals = values if isinstance(values, list) else [values]
        oat[name] = tuple(_number(f"{source}: one_at_a_time.{name}", v, f) for v in vals)
    mc: dict[str, tuple[float, float]] = {}
    for name, rng in _section(data, "monte_carlo", source).items():
        f = _factor(f"{source}: monte_carlo", name)
        where = f"{source}: monte_carlo.{name}"
        if not (isinstance(rng, list) and len(rng) == 2):
            raise UsageError(f"{where}: expected [low, high], got {rng!r}")
        lo, hi = (_number(where, v, f) for v in rng)
        if lo > hi:
            raise UsageError(f"{where}: low {lo:g} > high {hi:g}")
        mc[name] = (lo, hi)
    if not oat and not mc:
        raise UsageError(f"{source}: the envelope is empty")
    return Envelope(oat, mc)


def load_envelope(path: str | Path) -> Envelope:
    """Read an envelope YAML file (see :func:`parse_envelope`; ``docs/ROBUSTNESS.md`` has one)."""
    import yaml

    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise UsageError(f"cannot read envelope file {path}: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise UsageError(f"{path}: not valid YAML{at}: {getattr(exc, 'problem', None) or exc}") from None
    return parse_envelope(data, source=str(path))


# --- plants ---------------------------------------------------------------------------------
def draw_factors(envelope: Envelope, n: int, seed: int) -> dict[str, np.ndarray]:
    """``n`` joint draws of every Monte Carlo factor, ``{name: values (n,)}`` (seeded; each factor
    log-uniform if it is a factor ``x`` with ``lo > 0``, otherwise uniform)."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, (lo, hi) in envelope.monte_carlo.items():
        if FACTORS[name].unit == "x" and lo > 0.0:
            out[name] = np.exp(rng.uniform(math.log(lo), math.log(hi), n))
        else:
            out[name] = rng.uniform(lo, hi, n)
    return out


def changed_plant(plant: PlantParams, values: Mapping[str, float], duration: float) -> PlantParams:
    """``plant`` with every factor of ``values`` applied (``duration``: the run's length, s)."""
    for name, v in values.items():
        plant = FACTORS[name].apply(plant, float(v), duration)
    return plant


def study_plants(sc: Scenario, envelope: Envelope, draws: Mapping[str, np.ndarray]) -> list[PlantParams]:
    """Nominal plant, then one per one-at-a-time row, then one per Monte Carlo draw."""
    d = sc.duration
    plants = [sc.plant] + [changed_plant(sc.plant, {name: v}, d) for name, v in envelope.rows()]
    n = len(next(iter(draws.values()))) if draws else 0
    plants += [changed_plant(sc.plant, {k: a[i] for k, a in draws.items()}, d) for i in range(n)]
    return plants


def flags(m: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Boolean arrays ``osc``, ``stop``, ``sat`` and ``unstable`` (any of them) of batch metrics."""
    out = {"osc": np.asarray(m["oscillation_hz"]) >= OSCILLATION_FLAG_HZ,
           "stop": np.asarray(m["end_stop_margin_m"]) <= END_STOP_FLAG_M,
           "sat": np.asarray(m["saturation_fraction"]) > SATURATION_FLAG}
    out["unstable"] = out["osc"] | out["stop"] | out["sat"] | ~np.isfinite(np.asarray(m["rmse_m"]))
    return out


# --- the study ------------------------------------------------------------------------------
@dataclass
class StudyResult:
    """Metrics of every run: ``runs[case][controller]`` = batch metrics + flags, arrays over
    (nominal, one-at-a-time rows..., Monte Carlo draws...)."""

    cases: tuple[str, ...]
    controllers: tuple[str, ...]
    envelope: Envelope
    draws: dict[str, np.ndarray]
    presets: dict[str, str]
    seed: int
    latency: float
    duration: float | None
    model: str
    runs: dict[str, dict[str, dict[str, np.ndarray]]] = field(default_factory=dict)
    wall_time_s: float = 0.0
    load_average: float = math.nan  #: the machine's 1-minute load average when the study started
    model_file: str | None = None  #: the model file of ``model`` (set by the CLI), if any
    measured_supply: bool = True  #: the design model's supply is each true plant's (a supply sensor)
    adaptation: bool = False  #: the BSMC's design model takes the online flow-gain estimate
    friction_adaptation: bool = False  #: ... and the online Coulomb friction estimate
    law_selection: bool = False  #: ... and the valve law chosen online

    @property
    def n_rows(self) -> int:
        return len(self.envelope.rows())

    def row_slice(self) -> slice:
        return slice(1, 1 + self.n_rows)

    def mc_slice(self) -> slice:
        return slice(1 + self.n_rows, None)


#: A design model per run: (the case's plant, the true plant) -> DesignModel (e.g. a model that
#: knows the true supply pressure, as a supply sensor would give).
ModelRule = Callable[[PlantParams, PlantParams], Any]


def _models(model: Any, sc: Scenario, plants: Sequence[PlantParams]) -> Any:
    if isinstance(model, str):
        return model
    if callable(model):
        return [model(sc.plant, p) for p in plants]
    return [model] * len(plants)


def run_study(cases: Sequence[str], controllers: Sequence[str], envelope: Envelope, *,
              n_monte_carlo: int = 0, seed: int = 0, presets: Mapping[str, str] | None = None,
              model: ModelChoice | ModelRule = NOMINAL, latency: float = 0.0,
              duration: float | None = None, measured_supply: bool = True,
              adaptation: bool | Mapping[str, float] = _adapt.DEFAULT, progress: Callable[[str], None] | None = None,
              runner: Runner | None = None) -> StudyResult:
    """Run the study: per case and controller one batch of the nominal, one-at-a-time and Monte
    Carlo plants (the same draws for every case), noise seed ``seed``.

    Args:
        presets: gain preset per controller (default: each case's ``controller_preset``).
        model: design model (``simulate.NOMINAL`` = the case's plant, ``MATCHED``, a
            ``DesignModel`` used for every case, or a :data:`ModelRule`).
        latency: command latency, s (0 .. one sample; see ``simulate``).
        duration: run length override, s.
        measured_supply: the design model's supply pressure is each true plant's, as the nodes take
            it from the measurement (default; ``simulate_batch``); False: the model's own.
        adaptation: the BSMC rows take the online flow-gain and Coulomb friction estimates
            (``simulate_batch``; a mapping: on with these settings, ``adaptation.config``).
        runner: where the batches run, in chunks (:class:`~pneumatic_control.cluster.Runner`: this
            process by default, or a cluster; its checkpoint resumes this job). The draws are made
            here, so the result is the same to the bit on any runner.
    """
    if n_monte_carlo < 0:
        raise UsageError(f"Monte Carlo size must be >= 0, got {n_monte_carlo}")
    draws = draw_factors(envelope, n_monte_carlo, seed) if n_monte_carlo and envelope.monte_carlo else {}
    label = model if isinstance(model, str) else ("rule" if callable(model) else "model file")
    res = StudyResult(tuple(cases), tuple(controllers), envelope, draws, dict(presets or {}), seed,
                      latency, duration, label, measured_supply=bool(measured_supply),
                      adaptation=bool(adaptation),
                      friction_adaptation=_adapt.friction_on(adaptation),
                      law_selection=_adapt.law_selection_on(adaptation))
    res.load_average = os.getloadavg()[0]
    t0 = time.perf_counter()
    runner = runner or Runner()
    runner.begin({"job": "robustness", "cases": list(cases), "controllers": list(controllers),
                  "envelope": envelope.to_dict(), "n_monte_carlo": n_monte_carlo, "seed": seed,
                  "presets": res.presets, "model": model, "latency": latency, "duration": duration,
                  "measured_supply": bool(measured_supply), "adaptation": adaptation})
    jobs, calls = [], []
    for case, ctl in [(c, k) for c in cases for k in controllers]:
        sc = get_scenario(case)
        sc = sc.with_duration(duration) if duration is not None else sc
        plants = study_plants(sc, envelope, draws)
        jobs.append((sc, ctl, len(plants)))
        calls.append(BatchCall(sc, ctl, dict(plants=plants, models=_models(model, sc, plants),
                                             preset=res.presets.get(ctl), seed=seed, latency=latency,
                                             measured_supply=measured_supply, adaptation=adaptation)))
    for i, ((sc, ctl, n), m) in enumerate(zip(jobs, runner.map(calls, stage="study", label="robustness"))):
        m.update(flags(m))
        res.runs.setdefault(sc.name, {})[ctl] = m
        if progress:
            progress(f"case {sc.name} {ctl}: {n} runs ({i + 1}/{len(jobs)}, "
                     f"{time.perf_counter() - t0:.1f} s elapsed)")
    res.cases = tuple(res.runs)
    res.wall_time_s = time.perf_counter() - t0
    return res


def percentile(values: np.ndarray, q: float) -> float:
    """``q``-th percentile (linear interpolation); +inf if any value is not finite."""
    v = np.asarray(values, dtype=float)
    return float(np.percentile(np.where(np.isfinite(v), v, np.inf), q)) if v.size else math.nan


def monte_carlo_summary(res: StudyResult) -> dict[str, dict[str, Any]]:
    """Per case: per controller nominal / median / p95 / max RMSE (m), p95 over nominal, share
    unstable; and the share of plants where the BSMC's RMSE is below the PID's."""
    out: dict[str, dict[str, Any]] = {}
    for case, per in res.runs.items():
        row: dict[str, Any] = {}
        for ctl, m in per.items():
            r = m["rmse_m"][res.mc_slice()]
            nom = float(m["rmse_m"][0])
            row[ctl] = {"nominal_m": nom, "median_m": percentile(r, 50), "p95_m": percentile(r, 95),
                        "max_m": percentile(r, 100), "p95_over_nominal": percentile(r, 95) / nom,
                        "unstable_fraction": float(np.mean(m["unstable"][res.mc_slice()]))}
        if "bsmc" in per and "pid" in per:
            b, p = per["bsmc"]["rmse_m"][res.mc_slice()], per["pid"]["rmse_m"][res.mc_slice()]
            row["bsmc_better_fraction"] = float(np.mean(b < p))
        out[case] = row
    return out


def row_table(res: StudyResult) -> list[dict[str, Any]]:
    """The nominal and one-at-a-time rows: per case and row, per controller RMSE / max (m),
    saturation, ratio to nominal, flags; and BSMC over PID."""
    rows = []
    labels = ["nominal"] + [FACTORS[n].row_label(v) for n, v in res.envelope.rows()]
    keys = [(None, None)] + res.envelope.rows()
    for case, per in res.runs.items():
        for i, (label, (name, value)) in enumerate(zip(labels, keys)):
            row: dict[str, Any] = {"case": case, "row": label, "factor": name, "value": value}
            for ctl, m in per.items():
                row[ctl] = {"rmse_m": float(m["rmse_m"][i]), "max_error_m": float(m["max_error_m"][i]),
                            "saturation_fraction": float(m["saturation_fraction"][i]),
                            "oscillation_hz": float(m["oscillation_hz"][i]),
                            "end_stop_margin_m": float(m["end_stop_margin_m"][i]),
                            "x_nominal": float(m["rmse_m"][i] / m["rmse_m"][0]),
                            "flags": [f for f in FLAG_NAMES if m[f][i]]}
            if "bsmc" in per and "pid" in per:
                row["bsmc_over_pid"] = row["bsmc"]["rmse_m"] / row["pid"]["rmse_m"]
            rows.append(row)
    return rows



#: Issue 8's targets for the BSMC (point 3): in every one-at-a-time row with a value in these
#: ranges, RMSE <= 2x its nominal and below the PID's; at mass x4 neither ``osc`` nor ``stop``;
#: Monte Carlo p95 <= 2x nominal.
TARGET_RANGES = {"mass": (0.5, 2.0), "supply_pressure": (3.0, 5.0), "sonic_conductance": (0.7, 1.3),
                 "friction": (1.0, 3.0), "valve_frequency": (40.0, 80.0)}
TARGET_RATIO = 2.0
STRESS_ROW = ("mass", 4.0)


def target_check(res: StudyResult) -> list[dict[str, Any]]:
    """Each of issue 8's targets that the study covers, with ``ok`` and the measured figure."""
    out = []
    for r in row_table(res):
        name, v = r["factor"], r["value"]
        if "bsmc" not in r or name is None:
            continue
        b = r["bsmc"]
        if (name, v) == STRESS_ROW:
            bad = [f for f in ("osc", "stop") if f in b["flags"]]
            out.append({"case": r["case"], "target": f"{r['row']}: no osc, no stop", "ok": not bad,
                        "measured": ",".join(bad) or "-"})
        elif name in TARGET_RANGES and TARGET_RANGES[name][0] <= v <= TARGET_RANGES[name][1]:
            below = r["pid"]["rmse_m"] if "pid" in r else math.inf
            ok = b["x_nominal"] <= TARGET_RATIO and b["rmse_m"] < below
            out.append({"case": r["case"], "target": f"{r['row']}: <= 2x nominal, < pid", "ok": ok,
                        "measured": f"x{b['x_nominal']:.2f}, bsmc/pid {r.get('bsmc_over_pid', math.nan):.2f}"})
    for case, s in monte_carlo_summary(res).items() if res.draws else ():
        if "bsmc" in s:
            x = s["bsmc"]["p95_over_nominal"]
            out.append({"case": case, "target": "Monte Carlo p95 <= 2x nominal", "ok": x <= TARGET_RATIO,
                        "measured": f"x{x:.2f}"})
    return out

__all__ = ["FACTORS", "Factor", "Envelope", "DEFAULT_ENVELOPE", "parse_envelope", "load_envelope",
           "draw_factors", "changed_plant", "study_plants", "flags", "run_study", "StudyResult",
           "monte_carlo_summary", "row_table", "OSCILLATION_AMPLITUDE", "OSCILLATION_FLAG_HZ",
           "END_STOP_FLAG_M", "SATURATION_FLAG", "TARGET_RANGES", "target_check"]
