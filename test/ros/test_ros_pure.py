"""Pure parts of the graph (no rclpy): sample matching, reference extrapolation, plant command
bookkeeping and the run metrics (the valve driver: test/pneumatic_sim/nodes/test_valve.py)."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from pneumatic_control.nodes.matching import ReferenceBuffer, SampleMatcher, extrapolate
from pneumatic_control.harness.run_metrics import arrays_from_samples, metrics_from_arrays
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_msgs_py.samples import Command, Estimate, Measurement, Reference, Timing
from pneumatic_sim.nodes.sampling import CommandTracker, SampleGrid

TS = 5_000_000


@pytest.mark.parametrize("case", ["1", "2", "3", "sim"])
def test_extrapolation_matches_the_trajectory(case):
    traj = get_scenario(case).reference
    for t in (0.3, 1.7, 5.05):
        got = extrapolate(traj.sample(t), 0.005)
        want = traj.sample(t + 0.005)
        assert got.position == pytest.approx(want.position, abs=1e-7)


def test_reference_buffer_exact_and_nearest_earlier():
    buf = ReferenceBuffer(4)
    assert buf.at(0) is None
    for k in range(6):
        buf.add(k * TS, Reference(float(k), 1.0, 0.0, 0.0))
    assert len(buf) == 4
    assert buf.at(5 * TS) == (Reference(5.0, 1.0, 0.0, 0.0), True)
    ref, exact = buf.at(7 * TS)
    assert not exact and ref.position == pytest.approx(5.0 + 2 * 0.005)


@pytest.mark.parametrize("order", list(itertools.permutations("mer")))
def test_matcher_answers_once_whatever_the_arrival_order(order):
    m = SampleMatcher(needs_estimate=True)
    meas, est, ref = Measurement(0.1, 3e5, 3e5, 0.0), Estimate(0.1, 0, 0, 0, 0), Reference(0.2, 0, 0, 0)
    out = []
    for kind in order:
        out += {"m": lambda: m.measurement(TS, meas), "e": lambda: m.estimate(TS, est),
                "r": lambda: m.reference(TS, ref)}[kind]()
    assert len(out) == 1 and out[0].stamp_ns == TS
    assert out[0].exact_reference  # before its inputs, or waited for (empty buffer at start-up)
    assert m.waited == int(order[-1] == "r")
    assert m.measurement(TS, meas) == [] and m.stale == 1


def test_pid_matcher_extrapolates_when_the_reference_is_behind():
    m = SampleMatcher(needs_estimate=False)
    m.reference(0, Reference(0.0, 1.0, 0.0, 0.0))
    (r,) = m.measurement(TS, Measurement(0.0, 3e5, 3e5, 0.0))
    assert not r.exact_reference and r.reference.position == pytest.approx(0.005)
    assert m.extrapolated == 1


@pytest.mark.parametrize("needs_estimate", [True, False])
def test_exact_reference_matcher_waits_for_the_reference_of_the_sample(needs_estimate):
    """Lockstep: never carried forward, however many references are buffered before."""
    m = SampleMatcher(needs_estimate=needs_estimate, exact_reference=True)
    assert m.reference(0, Reference(0.0, 1.0, 0.0, 0.0)) == []
    out = m.measurement(TS, Measurement(0.0, 3e5, 3e5, 0.0))
    out += m.estimate(TS, Estimate(0.0, 0, 0, 0, 0))
    assert out == []  # the reference of TS is not there yet
    (r,) = m.reference(TS, Reference(0.5, 1.0, 0.0, 0.0))
    assert r.exact_reference and r.reference.position == 0.5 and r.stamp_ns == TS
    assert m.extrapolated == 0 and m.reference(TS, Reference(0.5, 1.0, 0.0, 0.0)) == []  # once


def test_command_tracker_late_and_lost():
    tr = CommandTracker()
    for k in range(3):
        tr.tick(k)
        tr.published(k, k * TS, lateness=0.0, period=0.005)
    (row0,) = tr.received(0, 1_000_000)  # before tick 1? no: tick(1) and tick(2) already ran
    assert row0[1].command_late == 1.0 and row0[1].command_latency == pytest.approx(0.001)
    rows = tr.received(2, 2 * TS + 500_000)  # 1 never came
    assert [k for k, _ in rows] == [1, 2]
    assert math.isnan(rows[0][1].command_latency) and rows[1][1].command_late == 0.0
    assert (tr.answered, tr.lost, tr.late) == (2, 1, 2)


def test_grid_index_and_due():
    g = SampleGrid(1_000, 200.0)
    assert g.stamp(3) == 1_000 + 3 * TS and g.index(g.stamp(3)) == 3 and g.index(g.stamp(3) + 1) is None
    assert g.due(1_000 - 1) == -1 and g.due(1_000 + 2 * TS + 7) == 2


def test_run_metrics_from_samples():
    n = 200
    meas = [(k * TS, Measurement(0.001 * (k % 2), 3e5, 3e5, 0.0)) for k in range(n)]
    ref = [(k * TS, Reference(0.0, 0.0, 0.0, 0.0)) for k in range(n) if k != 5]
    cmd = [(k * TS, Command(1.0, 1.0)) for k in range(n)]
    tim = [(k * TS, Timing(0.001 if k != 7 else math.nan, float(k in (7, 9)), 1e-4, 0.005 + (0.02 if k == 50 else 0)))
           for k in range(n)]
    arrays = arrays_from_samples(meas, ref, cmd, tim, measurement_receive_ns=[s + 10 for s, _ in meas])
    m, t = metrics_from_arrays(arrays, rate_hz=200.0)
    assert len(arrays["t"]) == n - 1  # the sample without a reference is left out
    assert m["rmse_m"] == pytest.approx(np.sqrt(0.5) * 1e-3, rel=0.02)
    assert t["late_commands"] == 2 and t["lost_commands"] == 1 and t["late_fraction"] == pytest.approx(0.01)
    assert t["latency_p50_ms"] == pytest.approx(1.0) and t["stalls"] == 1
    assert t["rate_hz"] == pytest.approx(200.0) and t["missing_samples"] == 0


def test_extrapolation_is_exact_for_a_cubic():
    """The third-order Taylor expansion carries a cubic exactly: p(t) = 1 + 2t + 3t^2 + 4t^3."""
    def cubic(t):
        return Reference(1 + 2 * t + 3 * t**2 + 4 * t**3, 2 + 6 * t + 12 * t**2, 6 + 24 * t, 24.0)
    for t0, dt in ((0.0, 0.005), (0.3, 0.02), (1.0, -0.01)):
        got, want = extrapolate(cubic(t0), dt), cubic(t0 + dt)
        np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-14)


def test_matcher_keeps_later_samples_while_answering_one():
    """Measurements k and k+1 arrive before estimate k: answering k must keep k+1 cached."""
    m = SampleMatcher(needs_estimate=True)
    m.reference(0, Reference(0.0, 0.0, 0.0, 0.0))
    meas, est = Measurement(0.1, 3e5, 3e5, 0.0), Estimate(0.1, 0, 0, 0, 0)
    assert m.measurement(TS, meas) == [] and m.measurement(2 * TS, meas) == []
    assert [r.stamp_ns for r in m.estimate(TS, est)] == [TS]
    assert [r.stamp_ns for r in m.estimate(2 * TS, est)] == [2 * TS]
    assert m.answered == 2 and m.skipped == 0


def test_matcher_counts_a_skipped_sample():
    """Sample k never completes (its estimate is lost); answering k+1 drops k and counts it."""
    m = SampleMatcher(needs_estimate=True)
    m.reference(0, Reference(0.0, 0.0, 0.0, 0.0))
    meas, est = Measurement(0.1, 3e5, 3e5, 0.0), Estimate(0.1, 0, 0, 0, 0)
    m.measurement(TS, meas)
    m.measurement(2 * TS, meas)
    assert [r.stamp_ns for r in m.estimate(2 * TS, est)] == [2 * TS]
    assert m.skipped == 1 and m.answered == 1
    assert m.estimate(TS, est) == [] and m.stale == 1  # too late now


def test_reference_buffer_default_capacity_is_64_samples():
    buf = ReferenceBuffer()
    for k in range(65):
        buf.add(k * TS, Reference(float(k), 0.0, 0.0, 0.0))
    assert len(buf) == 64 and buf.at(0) == (Reference(1.0, 0.0, 0.0, 0.0), False)


def test_grid_period_and_bad_rates():
    g = SampleGrid(1_000, 200.0)
    assert g.period_ns == 5_000_000 and g.period == 0.005
    assert g.index(1_000) == 0 and g.index(1_000 - TS) is None  # before sample 0: not a sample
    for rate in (0.0, -200.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="rate must be finite and > 0 Hz"):
            SampleGrid(0, rate)


def test_tracker_latency_percentiles_nearest_rank():
    t = CommandTracker()
    assert all(math.isnan(v) for v in t.latency_percentiles())
    for k in range(200):  # latencies 1 .. 200 ms
        t.published(k, 0, lateness=0.0, period=0.005)
        t.received(k, (k + 1) * 1_000_000)
    p50, p99, pmax = t.latency_percentiles()
    res = 1.001 * t.latency.resolution  # (a histogram: p50, p99 within it (0.1 s: a bin's edge, the bound), max exact)
    assert p50 == pytest.approx(0.1, rel=res) and p99 == pytest.approx(0.198, rel=res) and pmax == 0.2
    assert p50 != pytest.approx(0.099, rel=res) and p99 != pytest.approx(0.197, rel=res)  # ranks ceil(0.5 n), ceil(0.99 n)


def test_tracker_marks_only_earlier_samples_late_and_gives_up_after_max_wait():
    t = CommandTracker(max_wait=3)
    for k in range(3):
        t.published(k, 1_000, lateness=0.0, period=0.005)
    assert t.published_at(1) == 1_000 and t.published_at(7) == 0
    assert t.tick(1) == []  # sample 0 is late now, 1 and 2 are not
    rows = dict(t.received(1, 2_000) + t.received(2, 3_000))
    assert rows[1].command_late == 0.0 and rows[2].command_late == 0.0
    assert rows[0].command_late == 1.0 and math.isnan(rows[0].command_latency)  # lost: 1 came first
    t.published(3, 0, lateness=0.0, period=0.005)
    assert t.tick(6) == [] and t.pending == 1  # 3 < 6 - 3 is False: still waited for
    (j, row), = t.tick(7)
    assert j == 3 and row.command_late == 1.0 and t.lost == 2


def test_matcher_keeps_capacity_samples_waiting_and_options_are_keyword_only():
    m = SampleMatcher(needs_estimate=True, capacity=3)
    m.reference(0, Reference(0.0, 0.0, 0.0, 0.0))
    for k in (1, 2, 3):  # three measurements wait for their estimates: all kept
        m.measurement(k * TS, Measurement(0.1, 3e5, 3e5, 0.0))
    assert [r.stamp_ns for r in m.estimate(TS, Estimate(0.1, 0, 0, 0, 0))] == [TS]
    with pytest.raises(TypeError):
        SampleMatcher(True)


def test_reference_buffer_of_one():
    buf = ReferenceBuffer(1)
    buf.add(TS, Reference(1.0, 0.0, 0.0, 0.0))
    buf.add(2 * TS, Reference(2.0, 0.0, 0.0, 0.0))
    assert len(buf) == 1 and buf.at(2 * TS) == (Reference(2.0, 0.0, 0.0, 0.0), True)
    with pytest.raises(ValueError, match="capacity must be >= 1"):
        ReferenceBuffer(0)


# --- matcher survivors of the mutation run (bench/mutate.py --only matching) --------------------
@pytest.mark.parametrize("max_extrapolation, after_ns, answered", [
    (0.05, 50_000_000, True), (0.05, 50_000_001, False), (0.05, 60_000_000, False),
    (1.0, 1_000_000_000, True), (1.0, 1_000_000_001, False), (0.0, 1, False)])
def test_reference_extrapolated_up_to_max_extrapolation(max_extrapolation, after_ns, answered):
    """The nearest earlier reference is extrapolated up to ``max_extrapolation`` s, not beyond
    (default 50 ms); 0 means exact stamps only."""
    buf = ReferenceBuffer(4, max_extrapolation=max_extrapolation)
    buf.add(TS, Reference(1.0, 2.0, 0.0, 0.0))
    got = buf.at(TS + after_ns)
    if answered:
        ref, exact = got
        assert not exact and ref.position == pytest.approx(1.0 + 2.0 * after_ns * 1e-9, rel=1e-12)
    else:
        assert got is None
    assert buf.at(TS) == (Reference(1.0, 2.0, 0.0, 0.0), True)


def test_reference_buffer_defaults_and_refusals():
    assert ReferenceBuffer().max_extrapolation_ns == 50_000_000
    assert SampleMatcher(needs_estimate=False).capacity == 64
    for bad in (-1e-9, float("nan")):
        with pytest.raises(ValueError, match="max_extrapolation must be >= 0 s"):
            ReferenceBuffer(4, max_extrapolation=bad)
    with pytest.raises(TypeError):
        ReferenceBuffer(4, 0.05)  # max_extrapolation is keyword-only


@pytest.mark.parametrize("needs_estimate", [True, False])
def test_exact_reference_matcher_answers_consecutive_samples(needs_estimate):
    """Lockstep, sample after sample: each answered when its own reference comes."""
    m = SampleMatcher(needs_estimate=needs_estimate, exact_reference=True)
    for k in (1, 2, 3):
        m.measurement(k * TS, Measurement(0.0, 3e5, 3e5, 0.0))
        m.estimate(k * TS, Estimate(0.0, 0, 0, 0, 0))
        (r,) = m.reference(k * TS, Reference(0.1 * k, 0.0, 0.0, 0.0))
        assert r.stamp_ns == k * TS and r.reference.position == pytest.approx(0.1 * k)
    assert m.reference(2 * TS, Reference(0.0, 0.0, 0.0, 0.0)) == []  # an old one: nothing
    assert m.answered == 3 and m.extrapolated == 0


# --- command tracker survivors of the mutation run (bench/mutate.py --only sampling) ------------
def test_tracker_latency_is_received_minus_published_and_duplicates_are_unmatched():
    t = CommandTracker()
    assert t.unmatched == 0 and t.max_wait == 200  # 1 s at 200 Hz before a command is lost
    t.published(0, 7_000_000, lateness=0.0, period=0.005)
    ((k, row),) = t.received(0, 8_500_000)
    assert k == 0 and row.command_latency == pytest.approx(0.0015, rel=1e-12)
    assert t.received(0, 9_000_000) == [] and t.unmatched == 1  # a duplicate
    assert t.received(5, 9_000_000) == [] and t.unmatched == 2  # never published
    with pytest.raises(TypeError):
        CommandTracker(10)
    with pytest.raises(TypeError):
        t.published(1, 0, 0.0, 0.005)


def test_tracker_p99_of_two():
    t = CommandTracker()
    for k, lat_ms in enumerate((1, 3)):
        t.published(k, 0, lateness=0.0, period=0.005)
        t.received(k, lat_ms * 1_000_000)
    assert t.latency_percentiles() == pytest.approx((0.001, 0.003, 0.003), rel=t.latency.resolution)
