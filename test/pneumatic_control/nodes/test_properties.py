"""Property tests (hypothesis): the topic encode/decode round trip and its malformed layouts, the
input guard, the stamp gate, the sample matcher and the plant's valve driver, with random
stamps, orders, values, layouts, outages, e-stops and resets."""
from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pneumatic_control.nodes import guard as g
from pneumatic_control.nodes.guard import DropLog, GuardedInput, StampGate
from pneumatic_control.nodes.matching import SampleMatcher
from pneumatic_msgs_py import topics as tp
from pneumatic_msgs_py.samples import Estimate, Measurement, Reference
from pneumatic_sim.nodes.valve import RELEASE_AGE, RELEASE_WINDOW, REFUSALS, SETTLE_SAMPLES, ValveDriver

P = 5_000_000
ROW_TOPICS = [t for t in tp.TOPICS if t.row is not None]
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
stamps = st.integers(min_value=0, max_value=2**62)
SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(topic=st.sampled_from(ROW_TOPICS), data=st.data(), stamp=stamps)
def test_encode_decode_round_trip(topic, data, stamp):
    values = data.draw(st.lists(finite, min_size=len(topic.fields), max_size=len(topic.fields)))
    got_stamp, row = tp.decode(topic, tp.encode(topic, values, stamp))
    assert got_stamp == stamp and list(row) == values and type(row) is topic.row


@SETTINGS
@given(topic=st.sampled_from(ROW_TOPICS), names=st.lists(st.text(max_size=12), max_size=10),
       values=st.lists(st.floats(width=64), max_size=10), sec=st.integers(-2**31, 2**31 - 1),
       nsec=st.integers(0, 2**32 - 1))
def test_the_guard_takes_exactly_the_well_formed_messages(topic, names, values, sec, nsec):
    """Any layout: accepted iff the labels are the contract's, values finite and the stamp sane;
    never an exception."""
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
    msg.name, msg.position = names, values
    drops = DropLog()
    got = GuardedInput(topic, drops).take(msg)
    ok = (tuple(names) == topic.fields and len(values) == len(names) and sec >= 0
          and nsec < 10**9 and all(math.isfinite(v) for v in values))
    assert (got is not None) == ok
    assert drops.total == (0 if ok else 1)
    if ok:
        assert got.stamp_ns == sec * 10**9 + nsec and list(got.row) == list(values)


def _stream(first: int, n: int) -> list[int]:
    return [first + k * P for k in range(n)]


@SETTINGS
@given(first=st.integers(0, 2**60), n=st.integers(10, 60), strays=st.lists(
    st.tuples(st.integers(0, 59), st.one_of(stamps, st.integers(-10**12, 10**12))), max_size=8))
def test_stray_stamps_never_take_a_live_stream_and_cost_no_real_sample(first, n, strays):
    """A live stream with up to 8 stray stamps anywhere (after its first sample): every real sample
    is accepted, no stray is, and the gate never restarts."""
    real = _stream(first, n)
    seq = list(real)
    for pos, s in sorted(strays, reverse=True):
        stray = s if s >= 0 else first + s
        if stray < 0 or stray in real:
            continue
        seq.insert(min(max(1, pos), len(seq)), stray)
    gate = StampGate(P)
    accepted = [s for s in seq if gate.admit(s)[0] is not None]
    assert accepted == real
    assert gate.restarts == 0 and gate.gaps == 0


@SETTINGS
@given(first=st.integers(0, 2**60), second=st.integers(0, 2**60), n=st.integers(1, 40),
       bogus=st.one_of(st.none(), stamps))
def test_a_new_time_base_is_followed_within_three_samples(first, second, n, bogus):
    """Whatever the old stream (or a bogus first message) was, a new stream that keeps coming is
    followed from its third sample on (its sixth if it repeats the old one's last stamps), and
    every later sample is accepted."""
    gate = StampGate(P)
    old = [bogus] if bogus is not None else _stream(first, n)
    for s in old:
        gate.admit(s)
    new = _stream(second, 20)
    events = [gate.admit(s)[0] for s in new]
    taken = next(i for i, e in enumerate(events) if e is not None)
    repeats = bogus is None and any(0 <= (old[-1] - s) <= 100 * P and (old[-1] - s) % P == 0 for s in new[:3])
    assert taken <= (5 if repeats else 2), (taken, repeats)
    assert all(e is not None for e in events[taken:])


@SETTINGS
@given(n=st.integers(1, 30), order=st.randoms(use_true_random=False), bsmc=st.booleans(),
       dup=st.lists(st.integers(0, 29), max_size=10))
def test_the_matcher_answers_each_sample_once_in_stamp_order(n, order, bsmc, dup):
    """Inputs of n samples in any order (with duplicates): each sample is answered at most once,
    in increasing stamp order, with its own inputs; every sample after the last reference-less
    start is answered."""
    m = SampleMatcher(needs_estimate=bsmc, exact_reference=False)
    events = []
    for k in range(n):
        events += [("m", k), ("r", k)] + ([("e", k)] if bsmc else [])
    events += [(kind, k) for kind, k in events if k in dup]
    order.shuffle(events)
    out = []
    for kind, k in events:
        s = (k + 1) * P
        if kind == "m":
            out += m.measurement(s, Measurement(k * 1e-3, 3e5, 3e5, 0.0))
        elif kind == "e":
            out += m.estimate(s, Estimate(k * 1e-3, 0.0, 0.0, 0.0, 0.0))
        else:
            out += m.reference(s, Reference(k * 1e-3, 0.0, 0.0, 0.0))
    answered = [r.stamp_ns for r in out]
    assert answered == sorted(set(answered))
    for r in out:
        k = r.stamp_ns // P - 1
        assert r.measurement.position == pytest.approx(k * 1e-3)
        if bsmc:
            assert r.estimate.position == pytest.approx(k * 1e-3)
    # the newest sample always gets answered once all of its inputs are in
    assert answered and answered[-1] == n * P


PERIOD = 0.005
VOLTS = st.one_of(st.floats(-10.0, 10.0), st.sampled_from([0.0, 10.0, -10.0]), st.floats(-20.0, 20.0),
                  st.floats(width=64))
#: What happens to the driver: a controller answering each sample (volts per sample, latency
#: ns), samples with no command, one command for any recent sample published any time ago, a
#: wait with the watchdog's check, an e-stop, a reset.
OPS = st.one_of(
    st.tuples(st.just("run"), st.lists(VOLTS, min_size=1, max_size=80), st.integers(0, 4_000_000)),
    st.tuples(st.just("silence"), st.integers(1, 40)),
    st.tuples(st.just("command"), st.integers(-30, 3), VOLTS,
              st.one_of(st.integers(0, 300_000_000), st.integers(20_000_000, 60_000_000))),
    st.tuples(st.just("wait"), st.integers(0, 200_000_000)),
    st.tuples(st.just("estop")), st.tuples(st.just("reset")))


class ValveModel:
    """What the valve driver promises, as the test tracks it from the outside (its events, the
    commands it took, the outputs it gave)."""

    def __init__(self, driver: ValveDriver, *, latch: bool, slew_rate: float, gap: int | None) -> None:
        self.v, self.latch, self.gap = driver, latch, gap
        self.step = slew_rate * PERIOD if slew_rate else math.inf
        self.safe_until_release = self.latched = False
        self.published: int | None = None  # when the measurement the held command answers was published
        self.prev_out, self.slewing, self.settled = 0.0, False, 0

    def took(self, k: int, published_ns: int, prev_index: int, was_on: bool) -> None:
        assert not self.latched
        self.published = published_ns
        if was_on and self.gap is not None and k - prev_index > self.gap:
            self.slewing, self.settled = True, 0  # a resume after a gap in the commands

    def events(self, kinds: list[str]) -> None:
        for kind in kinds:
            if kind in ("trip", "estop"):
                self.safe_until_release = True
                self.latched = self.latched or kind == "estop" or self.latch
            elif kind == "reset":
                assert self.latched
                self.latched = False
            elif kind == "release":
                assert self.safe_until_release and not self.latched
                self.safe_until_release, self.slewing, self.settled = False, True, 0

    def output(self, j: int, out: float) -> None:
        v = self.v
        assert math.isfinite(out) and abs(out) <= 10.0
        if self.safe_until_release or self.latched:
            assert out == 0.0
        if out != 0.0:  # a running loop never integrates a stale command
            assert v.state == "on" and (v.timeout_samples is None or j - v.index <= v.timeout_samples)
        if v.state != "on":  # safe at once (never slewed); a release resumes again
            self.slewing = False
        if self.slewing:  # resuming: no step larger than the limit until it has settled
            assert abs(out - self.prev_out) <= self.step + 1e-12, (self.prev_out, out)
            self.settled = self.settled + 1 if out == v.voltage else 0
            self.slewing = self.settled < SETTLE_SAMPLES
        self.prev_out = out

    def waited(self, now_ns: int) -> None:
        v = self.v
        if v.timeout_ns is not None and self.published is not None and self.published + v.timeout_ns <= now_ns:
            assert v.safe  # the watchdog's check at (or after) the deadline: safe


@settings(SETTINGS, max_examples=1000)  # (many operations per example: 1000 find what 200 miss)
@given(timeout=st.sampled_from([None, 0.05, 0.1]), latch=st.booleans(), slew_rate=st.sampled_from([0.0, 100.0, 400.0]),
       gap=st.sampled_from([None, 4]), ops=st.lists(OPS, max_size=120))
def test_valve_driver_is_safe_whatever_comes(timeout, latch, slew_rate, gap, ops):
    """Commands for random samples (recent or stale, published long ago or just now, any value),
    runs of intervals, waits with the watchdog's check, e-stops and resets in random order: the
    output is always finite and within u_max; a refused command changes nothing; after a trip or an
    e-stop the valve is at 0 V until a release, and a latch is released only after a reset; a
    running loop never integrates a command older than the timeout; the watchdog's check at the
    deadline makes the valve safe; at resume (a release, or a gap in the commands) the output
    moves at most ``slew_rate * period`` per sample until it has followed the command for
    ``SETTLE_SAMPLES`` samples."""
    clock = [10**12]
    events: list[str] = []
    v = ValveDriver(period=PERIOD, u_max=10.0, timeout=timeout, latch_faults=latch, slew_rate=slew_rate,
                    gap_samples=gap, clock=lambda: clock[0], on_event=lambda e: events.append(e.kind))
    model = ValveModel(v, latch=latch, slew_rate=slew_rate, gap=gap)
    j = 0  # the newest sample published; interval j is integrated at the tick of j + 1

    def command(k: int, volts: float, published: int) -> None:
        seen = len(events)
        held, was_on = (v.voltage, v.index), v.state == "on"
        reason = v.command(k, volts, published_ns=published, newest=j)
        model.events(events[seen:])
        if reason is None:  # valid, newer than the held one, not expired; a release only when fresh
            assert math.isfinite(volts) and abs(volts) <= 10.0 and k > held[1] and (v.voltage, v.index) == (volts, k)
            if timeout is not None:
                age = clock[0] - published
                assert age < v.timeout_ns and ("release" not in events[seen:] or age <= RELEASE_AGE * v.timeout_ns)
            else:
                assert "release" not in events[seen:] or j - k <= RELEASE_WINDOW
            model.took(k, published, held[1], was_on)
        else:
            assert reason in REFUSALS and (v.voltage, v.index) == held
            assert (reason in ("non_finite", "out_of_range")) == (not (math.isfinite(volts) and abs(volts) <= 10.0))

    def tick() -> int:
        nonlocal j
        seen = len(events)
        clock[0] = published = clock[0] + int(PERIOD * 1e9)
        out = v.interval(j)
        model.events(events[seen:])
        model.output(j, out)
        j += 1
        return published

    for op in ops:
        seen = len(events)
        if op[0] == "run":
            for volts in op[1]:
                published = tick()
                clock[0] += op[2]  # the controller's latency
                command(j, volts, published)
        elif op[0] == "silence":
            for _ in range(op[1]):
                tick()
        elif op[0] == "command":
            command(j + op[1], op[2], clock[0] - op[3])
        elif op[0] == "wait":
            clock[0] += op[1]
            v.expire()
            model.events(events[seen:])
            model.waited(clock[0])
        else:
            v.emergency_stop() if op[0] == "estop" else v.reset()
            model.events(events[seen:])
        assert v.latched == model.latched
