"""Property tests (hypothesis): the topic encode/decode round trip and its malformed layouts, the
input guard, the stamp gate, the sample matcher and the plant's command hold, with random stamps,
orders, values and layouts."""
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


CommandHold = getattr(__import__("pneumatic_sim.nodes.sampling", fromlist=["x"]), "CommandHold", None)


@pytest.mark.skipif(CommandHold is None, reason="sampling.CommandHold replaced (see the plant's valve tests)")
@SETTINGS
@given(timeout=st.integers(1, 30), cmds=st.lists(st.tuples(st.integers(0, 200), st.floats(width=64)),
                                                 max_size=60))
def test_command_hold_holds_the_newest_finite_command_or_safe(timeout, cmds):
    """Commands for random samples, in random order, some non-finite: the held voltage is always
    finite and is the newest finite command, or safe once it is older than the timeout."""
    hold = CommandHold(timeout)
    newest = None
    for k, (idx, v) in enumerate(cmds):
        hold.command(idx, v)
        if math.isfinite(v) and (newest is None or idx > newest[0]):
            newest = (idx, v)
        u, _ = hold.held(k)
        assert math.isfinite(u)
        if newest is None or k - newest[0] > timeout:
            assert u == hold.safe
        else:
            assert u == newest[1]
