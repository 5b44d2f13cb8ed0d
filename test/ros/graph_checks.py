"""Exact checks of a graph run (:class:`~pneumatic_control.harness.RunResult`) against the pure
core: what each node published must be what the core computes from the node's inputs, sample by
sample, whatever the timing was.

* reference: the case's trajectory at each measurement's time (stamp - first stamp);
* estimate: a fresh observer half (:class:`~pneumatic_control.core.stack.ObserverHalf`: the
  case's model, the preset's bandwidth, the measured supply, the flow-gain estimate when the run
  had it) fed the recorded measurements with eso_node's rules (reset on the first one, and
  where the node restarted after a gap);
* valve_command: the control law (the case's preset, on a model that takes the measured supply
  and the flow-gain estimate as controller_node's does) on the measurement and estimate of each
  answered stamp and the reference the controller held (its own, or an earlier one carried to
  the stamp: the controller does not wait for a late reference).

A late or shifted reference, a mis-set observer or a controller with other gains fails these by
orders of magnitude more than their tolerance (1e-9 in SI units).
"""
from __future__ import annotations

import bisect
import copy
import math

import numpy as np

from pneumatic_control.core.controllers import ESO_BANDWIDTH_PRESETS, ControllerSpec, make_controller, pid_law
from pneumatic_control.core.stack import ControllerHalf, ObserverHalf
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.resume import HOLD_AFTER, RESUME_AFTER, RESUME_BLEND_S, ResumeBlend, ValveHold
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.nodes.matching import extrapolate

#: Tolerance of the exact checks: m for the reference, relative for the estimate, V for the
#: command. The nodes run the same float64 kernels on the same inputs: the differences are 0.
TOL = 1e-9
COMMAND_TOL = 1e-9
# controller_node's ``resume_after`` (a sample more than this many periods after the previous
# answered one resumes the controller: PID derivative restarted, nominal dt), ``resume_blend`` (s)
# and ``hold_after`` (samples) defaults: the node's own constants (core/resume.py), so a changed
# default cannot leave this checker modelling the old one.


def _by_stamp(rows):
    return {int(s): r for s, r in rows}


def reference_error(res) -> float:
    """max |published reference - trajectory(t_k)| over the run, m (t_k from the stamps)."""
    sc = get_scenario(res.case)
    meas = sorted(int(s) for s, _ in res.samples["measurement"])
    t0 = meas[0]
    worst = 0.0
    for s, r in res.samples["reference"]:
        want = sc.reference.sample((int(s) - t0) * 1e-9)
        worst = max(worst, max(abs(a - b) for a, b in zip(r, want)))
    return worst


def _close(a, b, scale) -> bool:
    return all(abs(x - y) <= TOL * max(abs(y), sc) for x, y, sc in zip(a, b, scale))


def estimate_check(res) -> tuple[int, float]:
    """Re-run the observer on the measurements: ``(restarts, worst relative error)``.

    Each published estimate must be the update of the offline observer half (eso_node's rules:
    measured supply, and the flow-gain estimate when the run had it) from the previous sample, or
    a reset at that measurement (eso_node restarts after a gap in its input): the first is the
    normal case, the second is counted. The error is relative to the field's scale over the run.
    """
    sc = get_scenario(res.case)
    dt = 1.0 / res.rate_hz
    half = ObserverHalf.build(DesignModel.from_plant(sc.plant), dt=dt, bandwidth=ESO_BANDWIDTH_PRESETS[res.preset],
                              adaptation=getattr(res, "adaptation", False), divergence=False)
    published = _by_stamp(res.samples["estimate"])
    scale = np.abs(np.array([tuple(e)[:4] for e in published.values()])).max(axis=0)
    restarts, worst, started = 0, 0.0, False
    for s, m in sorted(res.samples["measurement"], key=lambda x: x[0]):
        if int(s) not in published:
            continue  # the node never saw it: its next sample is a reset (a gap)
        got = tuple(published[int(s)])[:4]
        upd = None
        if started:
            before = copy.deepcopy(half)  # (an update that does not match is taken back)
            upd = tuple(half.observe(m)[0])[:4]
        if upd is None or not _close(got, upd, scale):
            if upd is not None:
                half = before
            rst = tuple(half.observe(m, restart=True)[0])[:4]
            restarts += 1
            if not _close(got, rst, scale):
                err = upd if upd is not None else rst
                return restarts, float(max(abs(x - y) / sc for x, y, sc in zip(got, err, scale)))
        started = True
    return restarts, worst


def _candidates(refs: dict, stamps: list[int], s: int, depth: int = 64):
    """The reference the controller may have used at stamp ``s``: its own, or an earlier one
    (the newest it held when it answered) carried to ``s`` (matching.extrapolate); ``depth`` is
    the controller's reference buffer (matching.ReferenceBuffer)."""
    if s in refs:
        yield refs[s]
    i = bisect.bisect_left(stamps, s)
    for k in stamps[max(0, i - depth):i][::-1]:
        yield extrapolate(refs[k], (s - k) * 1e-9)


def _controller_half(res, model: DesignModel, gains) -> ControllerHalf:
    """controller_node's half as a fresh process of the run starts it."""
    return ControllerHalf(res.controller, model, gains, dt=1.0 / res.rate_hz,
                          adaptation=getattr(res, "adaptation", False))


def command_error(res) -> float:
    """max over the answered stamps of |published command - the law on its inputs|, V, for the
    best of the references the controller could have held (see :func:`_candidates`), with the
    node's re-entry rules: a resume after a gap (PID derivative restarted, nominal dt) and the
    valve hold (5 measurements at 0 V applied while the newest command was not 0 V) anchor the
    resume blend at the measured position (core/resume.py, as controller_node). The PID's state
    and the blend follow the matching candidate."""
    sc = get_scenario(res.case)
    model = DesignModel.from_plant(sc.plant)
    ctl = make_controller(res.controller, model=model, preset=res.preset)
    # a BSMC's own model takes the measured supply and (when the run had them) the flow-gain and
    # Coulomb friction estimates, sample by sample, as controller_node's half does; they depend on
    # the measurements and estimates only, so they are applied once per stamp, before the candidates
    half = _controller_half(res, model, ctl.gains)
    refs, meas = _by_stamp(res.samples["reference"]), _by_stamp(res.samples["measurement"])
    ests = _by_stamp(res.samples["estimate"])
    stamps = sorted(refs)
    g = ControllerSpec(res.controller, ctl.gains).array()
    state = np.zeros(4)
    blend, hold = ResumeBlend(duration=RESUME_BLEND_S), ValveHold(samples=HOLD_AFTER)
    worst, prev, last_voltage = 0.0, None, math.nan
    for s, cmd in sorted(res.samples["valve_command"], key=lambda x: x[0]):
        s = int(s)
        m = meas[s]
        period = 1e9 / res.rate_hz
        gap = None if prev is None else s - prev
        prev = s
        outage = gap is None or gap > RESUME_AFTER * period or gap <= 0  # as the node: start or outage
        held = hold.update(m.applied_voltage, last_voltage)
        if outage or held:
            state = state.copy()
            state[1:] = 0.0  # PID.resume: the integral kept, the derivative restarted
        dt = 1.0 / res.rate_hz if outage else gap / 1e9  # as the node: from the stamps
        # after an outage the node may be a restarted process, whose model starts again from the
        # design model (flow gain 1): both are tried, as the references are
        halves = [half] + ([_controller_half(res, model, ctl.gains)] if outage and gap is not None
                           and half.adaptation is not None else [])
        for h in halves:
            h.supply.update(m.supply_pressure)
            if h.adaptation is not None:
                if outage or gap != round(period):
                    h.adaptation.restart()
                h.adaptation.update(m.position, m.pressure_1, m.pressure_2, m.applied_voltage, 1.0 / res.rate_hz)
                if s in ests:  # the Coulomb friction estimate, on the estimate the node got
                    h.adaptation.update_friction(m.position, m.pressure_1, m.pressure_2, ests[s].velocity,
                                                 ests[s].acceleration, m.applied_voltage, 1.0 / res.rate_hz)
        best, best_state, best_blend, best_half = math.inf, state, blend, half
        for h, ref in ((h, ref) for h in halves for ref in _candidates(refs, stamps, s)):
            b = copy.deepcopy(blend)
            if outage or held:
                b.start(s * 1e-9, m.position, ref, count=not held, at_rest=m.applied_voltage == 0.0)
            r = b.apply(s * 1e-9, ref)
            if res.controller == "bsmc":  # (no friction feedforward while the blend runs)
                u = h.ctl.step(r, m, ests[s], 1.0 / res.rate_hz, friction_feedforward=not b.active).voltage
                st = state
            else:
                st = state.copy()
                u = pid_law(st, g, r.position - m.position, dt, model.u_max)[0]
            if abs(u - cmd.voltage) < best:
                best, best_state, best_blend, best_half = abs(u - cmd.voltage), st, b, h
            if best == 0.0:
                break
        state, blend, last_voltage, half = best_state, best_blend, cmd.voltage, best_half
        worst = max(worst, best)
    return worst
