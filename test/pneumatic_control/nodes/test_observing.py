"""The observer's per-sample rules (eso_node and the bag analyser): resets on gaps and restarts,
the divergence guard, and that the guard never fires in a nominal run of any case."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pneumatic_control.core.controllers import ESO_BANDWIDTH_PRESETS
from pneumatic_control.core.eso import DIVERGENCE_SAMPLES, DIVERGENCE_THRESHOLD, ESO, DivergenceGuard
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.scenarios import SCENARIO_NAMES, get_scenario
from pneumatic_control.core.simulate import simulate
from pneumatic_control.nodes.guard import StampGate
from pneumatic_control.nodes.observing import ObserverStream, rerun
from pneumatic_msgs_py.samples import Measurement

P = 5_000_000


def _stream(case="1", **guard):
    sc = get_scenario(case)
    eso = ESO(DesignModel.from_plant(sc.plant), bandwidth=ESO_BANDWIDTH_PRESETS[sc.controller_preset], dt=sc.dt)
    return ObserverStream(eso, divergence=DivergenceGuard(**guard))


def _measurements(res):
    u = res["voltage"]
    applied = np.concatenate([[0.0], u[:-1]])  # held over the interval that ended at sample k
    return [(k * P, Measurement(float(y), float(p1), float(p2), float(a)))
            for k, (y, p1, p2, a) in enumerate(zip(res["position"], res["pressure_1"], res["pressure_2"], applied))]


@pytest.mark.parametrize("case", SCENARIO_NAMES)
@pytest.mark.parametrize("controller", ["bsmc", "pid"])
def test_the_divergence_guard_never_fires_in_a_nominal_run(case, controller):
    res = simulate(get_scenario(case), controller, adaptation=False)  # (the stream has no estimator)
    stream = _stream(case)
    out = list(rerun(stream, StampGate(P), _measurements(res)))
    assert len(out) == len(res["t"])
    assert stream.divergence_resets == 0 and stream.resets == 1
    if controller == "bsmc":  # the same observer as the offline loop's
        est = np.array([e.position for _, e in out])
        assert np.max(np.abs(est - res["est_position"])) < 1e-9
    # The margin, by the guard's own rule (an error *held* for `samples` samples): a guard at a
    # tenth of the default threshold still never fires. The error of a sample alone peaks higher,
    # for a few samples at each friction reversal (up to 1.0 mm with the 40 rad/s observer of the
    # 200hz presets, case ident), and stays below half the threshold.
    tight = _stream(case, threshold=0.1 * DIVERGENCE_THRESHOLD)
    assert len(list(rerun(tight, StampGate(P), _measurements(res)))) == len(out)
    assert tight.divergence_resets == 0
    assert stream.residual_max < 0.5 * DIVERGENCE_THRESHOLD, stream.residual_max


def _longest_run_over(residuals, threshold):
    longest = run = 0
    for r in residuals:
        run = run + 1 if not abs(r) <= threshold else 0
        longest = max(longest, run)
    return longest


@pytest.mark.parametrize("case", ["1", "ident"])
def test_the_default_guard_resets_an_observer_that_really_diverges(case):
    """The default guard (5 mm held for 20 samples) and the case's observer (40 rad/s) on a design
    model with 1/100 of the plant's mass: its pneumatic spring R1 is 100x the plant's, beyond what
    a 5 ms prediction can integrate, so the estimate runs away (without the guard it overflows)."""
    sc = get_scenario(case)
    res = simulate(sc, "bsmc")
    model = DesignModel.from_plant(dataclasses.replace(sc.plant, mass=sc.plant.mass / 100))
    eso = ESO(model, bandwidth=ESO_BANDWIDTH_PRESETS[sc.controller_preset], dt=sc.dt)
    unguarded = ObserverStream(eso)
    est = np.array([e.position for _, e in rerun(unguarded, StampGate(P), _measurements(res))])
    assert not np.all(np.isfinite(est))
    stream = ObserverStream(ESO(model, bandwidth=eso.bandwidth, dt=sc.dt), divergence=DivergenceGuard())
    residuals, published = [], []
    for k, meas in _measurements(res):
        e, diverged = stream.step(meas, "first" if k == 0 else "next")
        residuals.append(stream.residual)
        published.append(e.position)
        if diverged:  # reset at the measured position
            assert e.position == pytest.approx(meas.position, abs=1e-12)
    assert stream.divergence_resets >= 10 and np.all(np.isfinite(published))
    # never more than `samples` samples in a row beyond the threshold: each episode ends in a reset
    assert _longest_run_over(residuals, DIVERGENCE_THRESHOLD) < DIVERGENCE_SAMPLES
    # and no absurd estimate reaches the controller while an episode lasts (reset at once beyond
    # IMMEDIATE_FACTOR x the threshold): within the error that triggered the reset of the stroke
    assert max(abs(p - m.position) for p, (_, m) in zip(published, _measurements(res))) \
        <= DivergenceGuard.IMMEDIATE_FACTOR * DIVERGENCE_THRESHOLD


@pytest.mark.parametrize("residuals, reset_at", [
    ([0.006] * 25, 19),  # above the threshold: the 20th sample resets
    ([0.006] * 3 + [0.051], 3),  # beyond 10x the threshold: at once
    ([-0.06], 0),
    ([math.nan], 0),
    ([0.049] * 10 + [0.0] + [0.049] * 25, 30),  # a sample back within restarts the count
])
def test_the_guard_resets_after_n_samples_or_at_once_on_an_absurd_error(residuals, reset_at):
    guard = DivergenceGuard(threshold=0.005, samples=20)
    fired = [guard.update(r) for r in residuals]
    assert fired.index(True) == reset_at and guard.episodes >= 1


def test_gaps_and_restarts_reset_the_observer_from_the_measurement():
    stream = _stream()
    m = Measurement(0.01, 3e5, 3e5, 0.0)
    samples = [(k * P, m) for k in range(10)] + [(k * P, m) for k in range(20, 30)]  # 10 lost
    samples += [(10**12 + 17 + k * P, m._replace(position=0.05)) for k in range(5)]  # a new time base
    out = list(rerun(stream, StampGate(P), samples))
    assert stream.resets == 3  # first, gap, restart
    assert out[-1][1].position == pytest.approx(0.05, abs=1e-6)
    assert len(out) == 10 + 9 + 3  # a gap is confirmed by its 2nd sample, a new time base by its 3rd


def test_a_diverging_observer_is_reset_after_n_samples():
    stream = _stream(threshold=0.001, samples=5)
    m = Measurement(0.0, 3e5, 3e5, 0.0)
    stream.step(m, "first")
    stream.eso.L = -stream.eso.L  # a broken observer: its error grows every sample
    stream.step(m._replace(position=0.002), "next")  # a 2 mm step the broken observer cannot follow
    diverged = [stream.step(m._replace(position=0.002), "next")[1] for _ in range(40)]
    first = diverged.index(True)
    # (the error grows about 4x a sample: past 10x the threshold, the reset comes at once)
    assert 1 <= first <= 5 and stream.divergence_resets >= 1
    assert stream.residual == pytest.approx(0.0, abs=1e-12)  # reset: at the measured position


def test_a_non_finite_estimate_is_reset_at_once():
    stream = _stream()
    m = Measurement(0.0, 3e5, 3e5, 0.0)
    stream.step(m, "first")
    stream.eso._z[:] = math.inf
    est, diverged = stream.step(m, "next")
    assert diverged and math.isfinite(est.position)


@pytest.mark.parametrize("kwargs, match", [({"threshold": 0.0}, "threshold must be finite and > 0"),
                                           ({"threshold": math.nan}, "threshold must be finite"),
                                           ({"samples": 0}, "samples must be >= 1")])
def test_divergence_guard_refuses_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DivergenceGuard(**kwargs)


def test_the_stream_feeds_the_measured_supply_and_drops_an_unusable_one():
    """eso_node's rule: a finite, plausible supply goes into the observer's model; NaN or an
    absurd value is dropped (``supply_reason``, counted by the node) and the model is unchanged;
    the estimates equal an observer built with that supply."""
    from pneumatic_control.core.supply import IMPLAUSIBLE, MISSING, MeasuredSupply

    sc = get_scenario("1")
    low = 3.0e6 + 101_325.0
    res = simulate(sc, "bsmc", plant=sc.plant.replace(supply_pressure=low), duration=2.0)
    meas = [(s, m._replace(supply_pressure=low)) for s, m in _measurements(res)]
    model = DesignModel.from_plant(sc.plant)
    supply = MeasuredSupply(model)
    stream = ObserverStream(ESO(model, bandwidth=40.0, dt=sc.dt), supply=supply)
    want = ObserverStream(ESO(DesignModel.from_plant(sc.plant.replace(supply_pressure=low)), bandwidth=40.0,
                              dt=sc.dt))
    bad = {50: math.nan, 51: 5e7, 52: -1.0}
    reasons = []
    for k, (_, m) in enumerate(meas):
        event = "first" if k == 0 else "next"
        got, _ = stream.step(m._replace(supply_pressure=bad.get(k, m.supply_pressure)), event)
        reasons.append(stream.supply_reason)
        assert got == want.step(m, event)[0]
    assert supply.value == low and supply.changes == 1 and supply.dropped == 3
    assert [r for r in reasons if r] == [MISSING, IMPLAUSIBLE, IMPLAUSIBLE]


def _adapting_stream(sc):
    from pneumatic_control.core.adaptation import FlowGainEstimator

    model = DesignModel.from_plant(sc.plant)
    eso = ESO(model, bandwidth=ESO_BANDWIDTH_PRESETS[sc.controller_preset], dt=sc.dt)
    return ObserverStream(eso, adaptation=FlowGainEstimator(model)), model


def test_observer_stream_with_adaptation_equals_the_offline_loop():
    """eso_node's rule with adaptation over the offline run's measurements: the same estimates
    (observer and flow gain) as the compiled loop, sample by sample."""
    sc = get_scenario("1")
    plant = sc.plant.replace(sonic_conductance=0.7 * sc.plant.sonic_conductance)
    off = simulate(sc, "bsmc", plant=plant, adaptation=True, duration=3.0)
    stream, model = _adapting_stream(sc)
    applied = np.concatenate([[0.0], off["voltage"][:-1]])
    theta, z = [], []
    for k in range(len(off.data)):
        m = Measurement(off["position"][k], off["pressure_1"][k], off["pressure_2"][k], applied[k])
        est, _ = stream.step(m, "first" if k == 0 else "next")
        z.append(est.velocity)
        theta.append(model.flow_gain)
    # column flow_gain is the estimate in force at sample k: the one after measurement k
    np.testing.assert_allclose(theta, off["flow_gain"], rtol=1e-12, atol=0)
    np.testing.assert_allclose(z, off["est_velocity"], rtol=0, atol=1e-9)
    assert theta[-1] < 0.8


def test_a_gap_keeps_the_flow_gain_estimate_and_starts_a_new_interval():
    sc = get_scenario("1")
    stream, model = _adapting_stream(sc)
    model.set_flow_gain(0.8)
    stream.adaptation.state[0] = 0.8
    stream.step(Measurement(0.0, 1.0e6, 1.0e6, 0.0), "first")
    stream.step(Measurement(0.0, 1.0e6, 1.0e6, 0.0), "gap")
    assert stream.adaptation.value == 0.8 and stream.adaptation._last is not None
    assert stream.adaptation.updates == 0  # (no interval spans the gap)
