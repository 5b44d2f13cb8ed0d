"""A recorded run's metrics, timing and observer check, computed from the bag alone.

:func:`analyze_bag` decodes the contract topics through ``topics.decode``, turns them into the
sample arrays the live harness collects, and computes the metrics with the same pure functions
(:mod:`pneumatic_control.harness.run_metrics` when present), so the numbers equal the live run's.

``rerun_observer=True`` feeds the recorded measurements, in stamp order, into a fresh observer
half of the control stack (:class:`~pneumatic_control.core.stack.ObserverHalf`, as ``eso_node``) built from the run description stored in the bag (case /
plant parameters, observer bandwidth, sample time) and compares its estimates with the recorded
``estimate`` topic, sample by sample (matched by stamp): a regression check of the observer on
recorded data.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from pneumatic_control.bag.reader import Bag, TopicSamples
from pneumatic_control.errors import BagError
from pneumatic_msgs_py import topics as tp

#: Units of the estimate fields (for the comparison table).
ESTIMATE_UNITS = dict(zip(tp.ESTIMATE.fields, tp.ESTIMATE.units))
#: Pass/fail of the observer re-run: |offline - recorded| <= ABS + REL * |recorded|, per field.
#: The node and the offline run execute the same compiled kernel on the same float64 inputs, so
#: anything above rounding means the observer (or its inputs) changed.
RERUN_REL_TOL = 1e-9
RERUN_ABS_TOL = {"position": 1e-12, "velocity": 1e-9, "acceleration": 1e-6, "disturbance": 1e-3,
                 "disturbance_force": 1e-6}


@dataclass
class ObserverComparison:
    """Offline ESO vs the recorded ``estimate``, per field."""

    samples: int  #: estimates compared (matched by stamp)
    unmatched: int  #: recorded estimates without a measurement of the same stamp
    resets: int  #: times the offline observer restarted (first sample, gaps in the stamps)
    bandwidth: float  #: rad/s
    dt: float  #: s
    source: str  #: where the model parameters came from
    max_abs: dict[str, float] = field(default_factory=dict)  #: field -> max |diff| (field's unit)
    rms: dict[str, float] = field(default_factory=dict)  #: field -> RMS diff (field's unit)
    tolerance: dict[str, float] = field(default_factory=dict)  #: field -> abs. tolerance used
    failed: dict[str, int] = field(default_factory=dict)  #: field -> samples out of tolerance

    @property
    def passed(self) -> bool:
        """True if every field of every compared sample is within tolerance."""
        return self.samples > 0 and not any(self.failed.values())


@dataclass
class AnalysisResult:
    """Everything ``pneumatic analyze`` reports."""

    bag: str
    namespace: str
    run: dict[str, str]
    counts: dict[str, int]  #: contract topic -> messages
    duration: float  #: s of recording (log time)
    metrics: dict[str, float]  #: tracking metrics (metrics.METRIC_UNITS)
    timing: dict[str, float]  #: loop timing summary (units in the key suffix)
    samples: int  #: samples the metrics use
    observer: ObserverComparison | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        d = {k: v for k, v in self.__dict__.items() if k != "observer"}
        if self.observer is not None:
            d["observer"] = dict(self.observer.__dict__, passed=self.observer.passed)
        return d

    def format_text(self) -> str:
        """Human-readable report, every number with its unit."""
        lines = [f"bag        {self.bag} (namespace {self.namespace}, {self.duration:.3f} s recorded)"]
        if self.run:
            lines.append("run        " + ", ".join(f"{k}={v}" for k, v in sorted(self.run.items())
                                                 if k in ("case", "controller", "seed", "duration")))
        lines.append("messages   " + ", ".join(f"{k} {v}" for k, v in self.counts.items()))
        lines.append(f"tracking ({self.samples} samples; the table of `pneumatic simulate` and `run`)")
        from pneumatic_control.cli.sim import metrics_table  # metrics.tracking_metrics' keys

        lines.append(metrics_table(self.metrics))
        if self.timing:
            from pneumatic_control.cli.run import timing_table
            lines.append("loop timing")
            lines.append(timing_table(self.timing))
        if self.observer is not None:
            o = self.observer
            lines.append(f"observer   re-run of ESO (w = {o.bandwidth:g} rad/s, dt = {o.dt:g} s, "
                         f"model from {o.source}) on {o.samples} recorded measurements, "
                         f"{o.resets} reset(s), {o.unmatched} estimate(s) without a measurement")
            for f in o.max_abs:
                u = ESTIMATE_UNITS.get(f, "")
                lines.append(f"  {f:<18} max |diff| {o.max_abs[f]:.3e} {u}, RMS {o.rms[f]:.3e} {u}, "
                             f"tolerance {o.tolerance[f]:.1e} {u} + {RERUN_REL_TOL:.0e} rel, "
                             f"{o.failed[f]} out of tolerance")
            lines.append(f"  result: {'PASS' if o.passed else 'FAIL'}")
        return "\n".join(lines)


def _optional(bag: Bag, name: str, namespace: str) -> TopicSamples | None:
    mapping = bag.contract_topics(namespace)
    return bag.samples(name, namespace) if name in mapping else None


def _require(bag: Bag, name: str, namespace: str) -> TopicSamples:
    s = _optional(bag, name, namespace)
    if s is None or len(s) == 0:
        have = [k for k, v in bag.contract_topics(namespace).items() if bag.counts.get(v, 0)]
        raise BagError(f"{bag.path}: no {name} messages, needed for the metrics "
                       f"(topics with messages: {', '.join(have) or 'none'})")
    return s


def _rows(s: TopicSamples, row: type) -> list[tuple[int, Any]]:
    """``(stamp_ns, NamedTuple)`` pairs in recorded order (what a live subscriber collects)."""
    return [(int(st), row(*v)) for st, v in zip(s.stamp_ns, s.values)]


def run_arrays(bag: Bag, namespace: str | None = None) -> dict[str, Any]:
    """The per-sample arrays of a run, built by the harness's own
    :func:`pneumatic_control.harness.run_metrics.arrays_from_samples` from the recorded samples.

    ``measurement_receive_ns`` are the recorder's receive times (log times) of the measurements.

    Raises:
        BagError: measurement, reference or valve_command missing, or not lining up by stamp.
    """
    from pneumatic_control.harness import run_metrics
    from pneumatic_msgs_py.samples import Command, Measurement, Reference, Timing

    ns = namespace if namespace is not None else (bag.namespaces() or ["/"])[0]
    meas = _require(bag, "measurement", ns)
    ref = _require(bag, "reference", ns)
    cmd = _require(bag, "valve_command", ns)
    timing = _optional(bag, "plant/timing", ns)
    try:
        return run_metrics.arrays_from_samples(
            _rows(meas, Measurement), _rows(ref, Reference), _rows(cmd, Command),
            _rows(timing, Timing) if timing is not None and len(timing) else (),
            measurement_receive_ns=[int(x) for x in meas.log_ns])
    except ValueError as exc:
        raise BagError(f"{bag.path}: {exc}") from None


def _u_max(run: Mapping[str, str]) -> float:
    plant = _plant_params(run)[0]
    return float(plant.u_max) if plant is not None else 10.0


def _rate(run: Mapping[str, str]) -> float | None:
    try:
        return float(run["rate_hz"]) if run.get("rate_hz") else None
    except ValueError:
        raise BagError(f"run description rate_hz={run['rate_hz']!r} is not a number") from None


def compute_metrics(arrays: Mapping[str, Any], run: Mapping[str, str]) -> tuple[dict[str, float], dict[str, float]]:
    """``(tracking metrics, timing summary)``: :func:`pneumatic_control.harness.run_metrics.metrics_from_arrays`,
    the function the live harness reports with, with the run's valve range and sample rate."""
    from pneumatic_control.harness import run_metrics
    return run_metrics.metrics_from_arrays(arrays, u_max=_u_max(run), rate_hz=_rate(run))


def analyze_bag(bag: Bag, *, namespace: str | None = None, rerun_observer: bool = False) -> AnalysisResult:
    """Metrics, timing and (optionally) the observer re-run of one recorded run.

    Raises:
        BagError: topics needed for the metrics are missing or do not line up.
    """
    mapping = bag.contract_topics(namespace)
    ns = namespace if namespace is not None else (bag.namespaces() or ["/"])[0]
    arrays = run_arrays(bag, ns)
    metrics, timing = compute_metrics(arrays, bag.run_info)
    res = AnalysisResult(
        bag=str(bag.path), namespace=ns, run=dict(bag.run_info),
        counts={k: bag.counts.get(v, 0) for k, v in mapping.items()}, duration=bag.duration,
        metrics=metrics, timing=timing, samples=int(len(arrays["t"])))
    if rerun_observer:
        res.observer = rerun_eso(bag, ns)
    return res


def _plant_params(run: Mapping[str, str]) -> tuple[Any, str]:
    """Design-model plant parameters of the run: ``model_params``/``plant_params`` JSON in the
    run description, else the named case's plant (what eso_node uses); ``(None, reason)`` if
    neither is there."""
    from pneumatic_sim.params import PlantParams

    for key in ("model_params", "plant_params"):
        text = run.get(key)
        if text:
            try:
                return PlantParams(**json.loads(text)), f"run.{key}"
            except (ValueError, TypeError) as exc:
                raise BagError(f"run description {key!r} is not plant parameters: {exc}") from None
    case = run.get("case")
    if case:
        from pneumatic_control.core.scenarios import get_scenario
        try:
            return get_scenario(case).plant, f"case {case}"
        except ValueError as exc:
            raise BagError(f"run description case={case!r}: {exc}") from None
    return None, "nothing (no case or plant parameters in the bag)"


def _flag(run: Mapping[str, str], key: str, *, default: bool = False) -> bool:
    """A true/false entry of the run description. A bag without ``adaptation`` was recorded
    before the key was written, when the nodes did not estimate the flow gain (the default
    then); one without ``measured_supply`` had the supply measured (the default since the
    parameter exists)."""
    text = run.get(key)
    if text is None or text == "":
        return default
    if text.lower() in ("true", "1"):
        return True
    if text.lower() in ("false", "0"):
        return False
    raise BagError(f"run description {key}={text!r} is not true or false")


def _bandwidth(run: Mapping[str, str]) -> float:
    """Observer bandwidth of the run, rad/s: ``eso_bandwidth``, else the preset's (eso_node's rule)."""
    from pneumatic_control.core.controllers import ESO_BANDWIDTH_PRESETS
    from pneumatic_control.core.scenarios import get_scenario

    if run.get("eso_bandwidth"):
        try:
            return float(run["eso_bandwidth"])
        except ValueError:
            raise BagError(f"run description eso_bandwidth={run['eso_bandwidth']!r} is not a number") from None
    preset = run.get("preset") or (get_scenario(run["case"]).controller_preset if run.get("case") else "")
    if preset not in ESO_BANDWIDTH_PRESETS:
        raise BagError(f"cannot tell the observer bandwidth: no eso_bandwidth in the bag and preset "
                       f"{preset!r} is not one of {sorted(ESO_BANDWIDTH_PRESETS)}")
    return float(ESO_BANDWIDTH_PRESETS[preset])


def rerun_eso(bag: Bag, namespace: str | None = None) -> ObserverComparison:
    """Feed the recorded measurements into a fresh ESO and compare with the recorded estimates.

    Same rules as ``eso_node`` (the control stack's observer half through
    :mod:`pneumatic_control.nodes.observing`, with the node's stamp gate, measured supply and
    divergence guard): measurements in the order they were recorded; the first one and
    the one that confirms a gap or a restart of the stamps reset the observer, the others are
    updates with the nominal period; stamps the gate drops are dropped.

    Raises:
        BagError: no measurements or estimates, or no model parameters in the bag.
    """
    from pneumatic_control.core.model import DesignModel
    from pneumatic_control.nodes.guard import StampGate
    from pneumatic_control.nodes.observing import ObserverStream, rerun
    from pneumatic_msgs_py.samples import Measurement

    ns = namespace if namespace is not None else (bag.namespaces() or ["/"])[0]
    meas = _require(bag, "measurement", ns)
    est = _require(bag, "estimate", ns)
    plant, source = _plant_params(bag.run_info)
    if plant is None:
        raise BagError(f"{bag.path}: cannot rebuild the observer: the bag stores {source}")
    bw = _bandwidth(bag.run_info)
    rate = _rate(bag.run_info) or tp.RATE_HZ
    dt = 1.0 / rate
    # eso_node's observer half as the run describes it (divergence guard on)
    stream = ObserverStream.build(DesignModel.from_plant(plant), dt=dt, bandwidth=bw,
                                  adaptation=_flag(bag.run_info, "adaptation"),
                                  measured_supply=_flag(bag.run_info, "measured_supply", default=True))
    gate = StampGate(int(round(1e9 / rate)))
    recorded = ((int(s), Measurement(*row)) for s, row in zip(meas.stamp_ns, meas.values))
    stamps, offline = [], []
    for s, e in rerun(stream, gate, recorded):
        stamps.append(s)
        offline.append(tuple(e))
    resets = stream.resets
    st = np.asarray(stamps, dtype=np.int64)
    off_all = np.asarray(offline, dtype=float).reshape(len(offline), len(tp.ESTIMATE.fields))
    i, j = match_by_stamp(est.stamp_ns, st)
    rec = est.values[i]
    off = off_all[j]
    cmp = ObserverComparison(samples=int(len(i)), unmatched=int(len(est) - len(i)), resets=resets,
                             bandwidth=bw, dt=dt, source=source)
    for col, f in enumerate(tp.ESTIMATE.fields):
        a, b = off[:, col], rec[:, col]
        both_nan = np.isnan(a) & np.isnan(b)
        d = np.where(both_nan, 0.0, a - b)
        tol = RERUN_ABS_TOL[f] + RERUN_REL_TOL * np.abs(np.nan_to_num(b))
        cmp.max_abs[f] = float(np.max(np.abs(d))) if d.size else math.nan
        cmp.rms[f] = float(np.sqrt(np.mean(d * d))) if d.size else math.nan
        cmp.tolerance[f] = RERUN_ABS_TOL[f]
        cmp.failed[f] = int(np.sum(~(np.abs(d) <= tol)))
    return cmp


def match_by_stamp(base: np.ndarray, other: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i, j)`` with ``base[i] == other[j]`` (run_metrics.match_stamps)."""
    from pneumatic_control.harness.run_metrics import match_stamps
    return match_stamps(base, other)


def plot_bag(bag: Bag, path: str | Path, *, namespace: str | None = None,
             result: AnalysisResult | None = None) -> Path:
    """Figure of the recorded run (tracking, error, voltage, estimates vs the plant's truth, the
    flow-gain estimate when the controller adapted)."""
    from pneumatic_control.cli.plotting import plot_run

    ns = namespace if namespace is not None else (bag.namespaces() or ["/"])[0]
    t, signals = plot_signals(bag, ns)
    title = f"{bag.path.name}: " + ", ".join(f"{k} {v}" for k, v in bag.run_info.items()
                                            if k in ("case", "controller"))
    if result is not None:
        title += f" -- RMSE {result.metrics.get('rmse_m', math.nan) * 1e3:.3f} mm"
    return plot_run(path, t, signals, title=title)


def plot_signals(bag: Bag, ns: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Time (s) and the signals :func:`plot_bag` draws, one value per measurement (SI units; NaN
    where a topic has no sample): ``position``, ``ref_position``, ``voltage``, ``est_*``,
    ``true_*`` and, from ``controller/diagnostics`` with adaptation on, ``flow_gain`` (1) and
    ``coulomb_friction`` (N)."""
    arrays = run_arrays(bag, ns)
    stamps = arrays["stamp_ns"]
    signals: dict[str, np.ndarray] = {"position": arrays["position"],
                                      "ref_position": arrays["reference"],
                                      "voltage": arrays["voltage"]}
    for name, prefix, fields in (("estimate", "est_", {"position": "position", "velocity": "velocity",
                                                      "acceleration": "acceleration",
                                                      "disturbance": "disturbance",
                                                      "disturbance_force": "force"}),
                                 ("plant/truth", "true_", {"position": "position",
                                                           "velocity": "velocity",
                                                           "acceleration": "acceleration"})):
        s = _optional(bag, name, ns)
        if s is None or not len(s):
            continue
        i, j = match_by_stamp(stamps, s.stamp_ns)
        for src, dst in fields.items():
            col = np.full(len(stamps), np.nan)
            col[i] = s.column(src)[j]
            signals[prefix + dst] = col
    diag = _optional(bag, tp.CONTROLLER_DIAGNOSTICS.name, ns)
    for field in (tp.FLOW_GAIN_FIELD[0], tp.FRICTION_FIELD[0]):  # (adaptation on)
        if diag is not None and len(diag) and field in diag.fields:
            i, j = match_by_stamp(stamps, diag.stamp_ns)
            col = np.full(len(stamps), np.nan)
            col[i] = diag.column(field)[j]
            signals[field] = col
    return arrays["t"], signals
