"""Metrics and loop timing of one graph run, from per-sample arrays (pure Python, no rclpy).

The live harness (:mod:`pneumatic_control.harness`) and the bag analyser
(:mod:`pneumatic_control.bag.analyze`) both call :func:`metrics_from_arrays`, so a live run and
its bag give the same numbers.

Arrays (``arrays`` mapping; all SI):

* ``t`` (s from the first kept stamp), ``stamp_ns``, ``position`` (measured, m), ``reference``
  (m), ``voltage`` (commanded, V): one entry per measurement that has a reference and a valve
  command of the same stamp (:func:`arrays_from_samples` builds them);
* ``measurements``: number of measurements received;
* ``timing``: ``{field: array}`` of the ``plant/timing`` rows (:class:`~pneumatic_msgs_py.samples.Timing`);
  optional ``timing_stamp_ns``;
* optional ``measurement_receive_ns``: receive time of each measurement at the subscriber that
  collected them (monitor node or recorder), ns.

Timing summary (keys carry their unit):

* ``rate_hz``: measurements per second at the receiver, ``(n - 1) / (last - first receive time)``;
  without receive times, from the plant's publication times (stamp + tick lateness);
* ``latency_p50_ms`` / ``latency_p99_ms`` / ``latency_max_ms``: from publishing measurement ``k``
  to the plant receiving the command that answers it, over the commands that came;
* ``late_fraction``: commands that missed the next plant tick (lost ones included), over all
  timing rows; ``late_commands``, ``lost_commands``;
* ``period_std_ms`` / ``period_p99_ms`` / ``period_max_ms``: the plant timer's callback period;
  ``jitter_p99_ms``: p99 of ``|period - Ts|``; ``stalls``: periods longer than 2 Ts;
* ``lateness_p99_ms``: how late after its grid instant a sample went out; ``catch_up_samples``:
  samples published by a later tick than their own (after a stall);
* ``missing_samples``: holes in the measurement stamps (lost in transport or never published).
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from pneumatic_control.core.metrics import tracking_metrics
from pneumatic_msgs_py.samples import Timing

#: Units of the timing summary keys (for printing).
TIMING_UNITS = {
    "rate_hz": "Hz", "nominal_rate_hz": "Hz", "latency_p50_ms": "ms", "latency_p99_ms": "ms",
    "latency_max_ms": "ms", "late_fraction": "1", "late_commands": "1", "lost_commands": "1",
    "timing_rows": "1", "period_std_ms": "ms", "period_p99_ms": "ms", "period_max_ms": "ms",
    "jitter_p99_ms": "ms", "stalls": "1", "lateness_p99_ms": "ms", "catch_up_samples": "1",
    "missing_samples": "1", "measurements": "1",
}


def match_stamps(base: np.ndarray, other: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i, j)`` with ``base[i] == other[j]`` (first occurrence in ``other``)."""
    base = np.asarray(base, dtype=np.int64)
    other = np.asarray(other, dtype=np.int64)
    if not len(other) or not len(base):
        return np.zeros(0, int), np.zeros(0, int)
    order = np.argsort(other, kind="stable")
    so = other[order]
    pos = np.clip(np.searchsorted(so, base), 0, len(so) - 1)
    hit = so[pos] == base
    return np.nonzero(hit)[0], order[pos[hit]]


def arrays_from_samples(measurements: Sequence[tuple[int, Any]], references: Sequence[tuple[int, Any]],
                        commands: Sequence[tuple[int, Any]], timing: Sequence[tuple[int, Timing]] = (),
                        *, measurement_receive_ns: Sequence[int] | None = None) -> dict[str, Any]:
    """The arrays of :func:`metrics_from_arrays` from ``(stamp_ns, row)`` lists of NamedTuples.

    Raises:
        ValueError: fewer than 2 measurements have a reference and a command of the same stamp.
    """
    ms = np.array([s for s, _ in measurements], dtype=np.int64)
    order = np.argsort(ms, kind="stable")
    ms = ms[order]
    pos = np.array([measurements[i][1].position for i in order], dtype=float)
    rs = np.array([s for s, _ in references], dtype=np.int64)
    rp = np.array([r.position for _, r in references], dtype=float)
    cs = np.array([s for s, _ in commands], dtype=np.int64)
    cv = np.array([c.voltage for _, c in commands], dtype=float)
    i_r, j_r = match_stamps(ms, rs)
    i_c, j_c = match_stamps(ms, cs)
    ref = np.full(len(ms), np.nan)
    ref[i_r] = rp[j_r]
    volt = np.full(len(ms), np.nan)
    volt[i_c] = cv[j_c]
    keep = np.isfinite(ref) & np.isfinite(volt)
    if keep.sum() < 2:
        raise ValueError(f"fewer than 2 measurements have a reference and a valve command of the same "
                         f"stamp ({len(ms)} measurements, {len(rs)} references, {len(cs)} commands)")
    stamps = ms[keep]
    out: dict[str, Any] = {
        "stamp_ns": stamps, "t": (stamps - stamps[0]) / 1e9, "position": pos[keep],
        "reference": ref[keep], "voltage": volt[keep], "measurements": len(ms),
        "measurement_stamp_ns": ms,
    }
    if timing:
        ts = np.array([s for s, _ in timing], dtype=np.int64)
        rows = np.array([tuple(r) for _, r in timing], dtype=float).reshape(len(timing), len(Timing._fields))
        o = np.argsort(ts, kind="stable")
        out["timing_stamp_ns"] = ts[o]
        out["timing"] = {f: rows[o, i] for i, f in enumerate(Timing._fields)}
    if measurement_receive_ns is not None:
        out["measurement_receive_ns"] = np.asarray(measurement_receive_ns, dtype=np.int64)
    return out


def _ms(x: float) -> float:
    return 1e3 * float(x)


def timing_summary(arrays: Mapping[str, Any], *, rate_hz: float | None = None) -> dict[str, float]:
    """Loop timing of a run (see the module docstring); empty without ``timing`` rows.

    Args:
        arrays: as for :func:`metrics_from_arrays`.
        rate_hz: nominal sample rate, Hz (default: from the median spacing of the stamps).
    """
    out: dict[str, float] = {}
    stamps = arrays.get("measurement_stamp_ns", arrays.get("stamp_ns"))
    stamps = np.sort(np.asarray(stamps if stamps is not None else [], dtype=np.int64))
    if rate_hz is None and len(stamps) >= 2:
        rate_hz = 1e9 / float(np.median(np.diff(stamps)))
    ts = 1.0 / rate_hz if rate_hz else math.nan
    out["measurements"] = float(arrays.get("measurements", len(stamps)))
    if rate_hz:
        out["nominal_rate_hz"] = float(rate_hz)
    if len(stamps) >= 2 and rate_hz:
        expected = int(round((stamps[-1] - stamps[0]) * 1e-9 * rate_hz)) + 1
        out["missing_samples"] = float(expected - len(np.unique(stamps)))
    rx = arrays.get("measurement_receive_ns")
    if rx is not None and len(rx) >= 2:
        rx = np.sort(np.asarray(rx, dtype=np.int64))
        out["rate_hz"] = (len(rx) - 1) / ((rx[-1] - rx[0]) * 1e-9)
    timing = arrays.get("timing")
    if not timing:
        return out
    lat = np.asarray(timing["command_latency"], float)
    late = np.asarray(timing["command_late"], float)
    lateness = np.asarray(timing["tick_lateness"], float)
    period = np.asarray(timing["tick_period"], float)
    n = len(lat)
    out["timing_rows"] = float(n)
    ok = lat[np.isfinite(lat)]
    out["lost_commands"] = float(n - ok.size)
    out["late_commands"] = float(np.nansum(late))
    out["late_fraction"] = float(np.nansum(late) / n) if n else math.nan
    if ok.size:
        out["latency_p50_ms"] = _ms(np.percentile(ok, 50))
        out["latency_p99_ms"] = _ms(np.percentile(ok, 99))
        out["latency_max_ms"] = _ms(ok.max())
    tstamps = arrays.get("timing_stamp_ns")
    if "rate_hz" not in out and tstamps is not None and n >= 2:
        pub = np.asarray(tstamps, dtype=np.int64) * 1e-9 + lateness  # publication, s (node clock)
        span = float(pub.max() - pub.min())
        idx_span = (int(np.max(tstamps)) - int(np.min(tstamps))) * 1e-9 * rate_hz if rate_hz else n - 1
        if span > 0:
            out["rate_hz"] = float(idx_span / span)
    # timer callbacks: period 0 marks a catch-up sample published by the same callback
    per = period[np.isfinite(period) & (period > 0)][1:]
    if per.size:
        out["period_std_ms"] = _ms(per.std())
        out["period_p99_ms"] = _ms(np.percentile(per, 99))
        out["period_max_ms"] = _ms(per.max())
        if math.isfinite(ts):
            out["jitter_p99_ms"] = _ms(np.percentile(np.abs(per - ts), 99))
            out["stalls"] = float(np.sum(per > 2.0 * ts))
    fin = lateness[np.isfinite(lateness)]
    if fin.size:
        out["lateness_p99_ms"] = _ms(np.percentile(fin, 99))
        if math.isfinite(ts):
            out["catch_up_samples"] = float(np.sum(fin >= ts))
    return out


def metrics_from_arrays(arrays: Mapping[str, Any], *, u_max: float = 10.0,
                        rate_hz: float | None = None) -> tuple[dict[str, float], dict[str, float]]:
    """``(tracking metrics, timing summary)`` of one run.

    Tracking metrics are :func:`pneumatic_control.core.metrics.tracking_metrics` of the measured
    position against the reference, with the commanded voltage, over the samples of ``arrays``
    (the function ``pneumatic simulate`` uses).
    """
    m = tracking_metrics(arrays["t"], arrays["position"], arrays["reference"], arrays["voltage"],
                         u_max=u_max)
    return m, timing_summary(arrays, rate_hz=rate_hz)
