"""Input guards (pure): decode checks, the stamp gate on start-up, restarts and attacks, and the
rate-limited drop log."""
from __future__ import annotations

import math

import pytest

from pneumatic_control.nodes import guard as g
from pneumatic_control.nodes.guard import DropLog, GuardedInput, StampGate, check_message, grid_offset
from pneumatic_msgs_py import topics as tp
from pneumatic_msgs_py.samples import Measurement

P = 5_000_000  # ns, 200 Hz
T0 = 1_700_000_000_000_000_000  # a wall-clock-like first stamp, ns
HOUR = 3600 * 1_000_000_000
FIELDS = tp.MEASUREMENT.fields


@pytest.mark.parametrize("names, values, sec, nsec, want", [
    (FIELDS, (0.0, 3e5, 3e5, 0.0, 4.1e6), 1, 0, None),
    (("position", "p1", "pressure_2", "applied_voltage", "supply_pressure"), (0.0, 3e5, 3e5, 0.0, 4.1e6), 1, 0,
     g.LABELS),
    (FIELDS, (0.0, 3e5, 3e5, 0.0), 1, 0, g.LENGTH),
    (FIELDS[:3], (0.0, 3e5, 3e5), 1, 0, g.LENGTH),
    (FIELDS[:4], (0.0, 3e5, 3e5, 0.0), 1, 0, g.LENGTH),  # (the legacy set, unless the topic names it)
    (FIELDS + ("extra",), (0.0, 3e5, 3e5, 0.0, 4.1e6, 1.0), 1, 0, g.LENGTH),
    (FIELDS, (math.nan, 3e5, 3e5, 0.0, 4.1e6), 1, 0, g.NON_FINITE),
    (FIELDS, (0.0, math.inf, 3e5, 0.0, 4.1e6), 1, 0, g.NON_FINITE),
    (FIELDS, (0.0, 3e5, 3e5, 0.0, math.nan), 1, 0, g.NON_FINITE),  # (unless the topic makes it optional)
    (FIELDS, (0.0, 3e5, 3e5, 0.0, 4.1e6), -1, 0, g.BAD_STAMP),
    (FIELDS, (0.0, 3e5, 3e5, 0.0, 4.1e6), 1, 1_000_000_000, g.BAD_STAMP),
])
def test_check_message(names, values, sec, nsec, want):
    assert check_message(FIELDS, sec, nsec, names, values) == want


@pytest.mark.parametrize("names, values, want", [
    (FIELDS, (0.0, 3e5, 3e5, 0.0, math.nan), None),  # supply not measured: the message is kept
    (FIELDS, (0.0, 3e5, 3e5, 0.0, -math.inf), None),
    (FIELDS, (math.nan, 3e5, 3e5, 0.0, math.nan), g.NON_FINITE),  # the other values stay required
    (FIELDS, (0.0, 3e5, 3e5, math.inf, 4.1e6), g.NON_FINITE),
    (FIELDS[:4], (0.0, 3e5, 3e5, 0.0), None),  # a bag recorded before the supply was in the contract
    (FIELDS[:4], (0.0, math.nan, 3e5, 0.0), g.NON_FINITE),
    (FIELDS[:3], (0.0, 3e5, 3e5), g.LENGTH),
    (FIELDS[:3] + ("supply_pressure",), (0.0, 3e5, 3e5, 4.1e6), g.LENGTH),
])
def test_check_message_with_the_measurements_optional_and_legacy_labels(names, values, want):
    got = check_message(FIELDS, 1, 0, names, values, optional=tp.MEASUREMENT.optional,
                        legacy=tp.MEASUREMENT.legacy)
    assert got == want


def test_check_message_allows_nan_where_asked_and_free_labels():
    assert check_message(None, 0, 0, ("a", "b"), (1.0, math.nan), allow_non_finite=True) is None
    assert check_message(None, 0, 0, ("a",), (1.0, 2.0)) == g.LENGTH


@pytest.mark.parametrize("stamp, anchor, tol, want", [
    (T0 + 3 * P, T0, 0, 3), (T0 - 2 * P, T0, 0, -2), (T0 + P + 1, T0, 0, None),
    (T0 + P + 10, T0, 10, 1), (T0 + P - 10, T0, 10, 1), (T0 + P // 2, T0, 10, None)])
def test_grid_offset(stamp, anchor, tol, want):
    assert grid_offset(stamp, anchor, P, tolerance_ns=tol) == want


@pytest.mark.parametrize("offset, want", [(None, g.OFF_GRID), (1, g.FUTURE), (0, None), (-5, None),
                                          (-6, g.PAST)])
def test_window_reason(offset, want):
    assert g.window_reason(offset, future=0, past=5) == want


@pytest.mark.parametrize("kwargs, match", [
    ({"period_ns": 0}, "period must be > 0"), ({"period_ns": P, "confirm": 1}, "confirm >= 2"),
    ({"period_ns": P, "tolerance_ns": P}, "tolerance must be in"),
])
def test_gate_refuses_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        StampGate(**kwargs)


def test_drop_log_refuses_bad_interval():
    with pytest.raises(ValueError, match="interval must be finite"):
        DropLog(interval=math.nan)


def feed(gate: StampGate, stamps):
    """[(stamp, event or None, reason or None)] for each stamp."""
    return [(s, *gate.admit(s)) for s in stamps]


def accepted(rows):
    return [s for s, ev, _ in rows if ev is not None]


def test_nominal_stream_is_untouched():
    gate = StampGate(P)
    rows = feed(gate, [T0 + k * P for k in range(1000)])
    assert [ev for _, ev, _ in rows] == ["first"] + ["next"] * 999
    assert (gate.gaps, gate.restarts, gate.accepted) == (0, 0, 1000)


REAL = [T0 + k * P for k in range(40)]


@pytest.mark.parametrize("bogus, at", [
    (T0 + HOUR, 10), (T0 + 10**6 * P, 10), (T0 + 12 * P, 10), (T0 + 11 * P + 1, 10),
    (T0 - HOUR, 10), (T0 + 3 * P, 10), (0, 10), (T0 + 11 * P, 10)])
def test_one_bad_stamp_mid_run_changes_nothing_later(bogus, at):
    """A stray stamp (future, past, off the grid, a duplicate) is dropped; every real sample after
    it is accepted as usual."""
    gate = StampGate(P)
    rows = feed(gate, REAL[:at] + [bogus] + REAL[at:])
    if bogus != REAL[at]:  # (T0 + 10 P is the real next sample, sent twice: a duplicate)
        assert rows[at][1] is None and rows[at][2] in (g.FUTURE, g.PAST, g.OFF_GRID), rows[at]
    assert accepted(rows) == REAL
    assert gate.restarts == 0 and gate.gaps == 0


@pytest.mark.parametrize("bogus", [T0 + HOUR, T0 + 100 * P, T0 - HOUR, T0 + 3 * P + 7])
def test_a_bogus_first_message_does_not_capture_the_gate(bogus):
    """The first message is taken at once (nominal start-up), but a real stream replaces it after
    two of its samples: the sample after that is accepted as usual."""
    gate = StampGate(P)
    rows = feed(gate, [bogus] + REAL)
    assert rows[0][1] == "first"
    assert rows[1][1] is None  # real sample 0: dropped, a candidate
    assert rows[2][1] == "restart" and rows[2][0] == REAL[1]
    assert [ev for _, ev, _ in rows[3:]] == ["next"] * (len(REAL) - 2)
    assert gate.restarts == 1


def test_a_bogus_chain_cannot_take_over_a_live_stream():
    """Even three consecutive bogus samples, interleaved with the live stream, never take over."""
    gate = StampGate(P)
    stamps = REAL[:10]
    for k in range(10, 30):
        stamps += [REAL[k], T0 + HOUR + k * P]
    rows = feed(gate, stamps)
    assert accepted(rows) == REAL[:30] and gate.restarts == 0


@pytest.mark.parametrize("new_first, event, lost", [
    (REAL[-1] + 37 * P + 1_234, "restart", 2),  # plant restarted: a new phase
    (REAL[-1] + 5 * P, "gap", 1),  # samples lost in transport
    (REAL[-1] + 150 * P, "gap", 2),  # the node was stopped > its 100-sample history
    (T0 - HOUR, "restart", 2),  # a bag replayed from an earlier time
])
def test_a_new_time_base_is_followed_within_three_samples(new_first, event, lost):
    gate = StampGate(P)
    new = [new_first + k * P for k in range(10)]
    rows = feed(gate, REAL + new)
    tail = rows[len(REAL):]
    assert [r[1] for r in tail[:lost]] == [None] * lost
    assert tail[lost][1] == event
    assert [r[1] for r in tail[lost + 1:]] == ["next"] * (len(new) - lost - 1)
    assert (gate.gaps, gate.restarts) == ((1, 0) if event == "gap" else (0, 1))


def test_a_second_publisher_of_the_same_stream_is_dropped_not_followed():
    gate = StampGate(P)
    rows = feed(gate, [s for s in REAL for _ in range(2)])  # every sample twice
    assert accepted(rows) == REAL
    assert gate.restarts == 0


def test_a_second_publisher_on_another_phase_does_not_ping_pong():
    gate = StampGate(P)
    other = [s + P // 3 for s in REAL]
    rows = feed(gate, [s for pair in zip(REAL, other) for s in pair])
    assert accepted(rows) == REAL and gate.restarts == 0


class _Msg:  # the attributes of sensor_msgs/JointState the guard reads
    def __init__(self, stamp, names, values):
        sec, nsec = divmod(stamp, 1_000_000_000)
        self.header = type("H", (), {"stamp": type("S", (), {"sec": sec, "nanosec": nsec})()})()
        self.name, self.position = list(names), list(values)


def test_guarded_input_takes_real_messages_and_counts_drops():
    lines = []
    drops = DropLog(lines.append, clock=lambda: 0.0)
    inp = GuardedInput(tp.MEASUREMENT, drops, gate=StampGate(P))
    ok = tp.encode(tp.MEASUREMENT, Measurement(0.01, 3e5, 2e5, 1.0, 4.1e6), T0)
    assert inp.take(ok) == (T0, Measurement(0.01, 3e5, 2e5, 1.0, 4.1e6), "first")
    assert inp.take(_Msg(T0 + P, FIELDS, (math.nan, 3e5, 2e5, 1.0, 4.1e6))) is None
    assert inp.take(_Msg(T0 + P, FIELDS[::-1], (0.0, 3e5, 2e5, 1.0, 4.1e6))) is None
    assert inp.take(_Msg(T0 + P, FIELDS, (0.0, 3e5))) is None
    assert inp.take(object()) is None
    assert inp.take(_Msg(T0 + HOUR, FIELDS, (0.0, 3e5, 2e5, 1.0, 4.1e6))) is None
    assert inp.take(tp.encode(tp.MEASUREMENT, Measurement(0.02, 3e5, 2e5, 1.0, 4.1e6), T0 + P)).event == "next"
    assert drops.counts == {g.NON_FINITE: 1, g.LABELS: 1, g.LENGTH: 2, g.FUTURE: 1}
    assert drops.total == 5
    assert len(lines) == 4 and all(ln.startswith("measurement: message dropped (") for ln in lines)


def test_drop_log_is_rate_limited_per_reason():
    now = [0.0]
    lines = []
    drops = DropLog(lines.append, clock=lambda: now[0])
    for i in range(1000):  # 5 s of drops at 200 Hz, two reasons
        now[0] = i * 0.005
        drops.drop("measurement", g.NON_FINITE)
        drops.drop("estimate", g.FUTURE)
    assert drops.counts == {g.NON_FINITE: 1000, g.FUTURE: 1000}
    assert len(lines) == 10  # one per second per reason
    assert "(and 199 more since the last line)" in lines[-1]


def test_guarded_input_takes_serialized_bytes_like_messages():
    """raw=True subscriptions: the contract's own bytes (fast path) and anyone else's (rclpy's
    serialisation, another layout) give the same sample, and the same drops, as the message."""
    from rclpy.serialization import serialize_message

    from pneumatic_msgs_py import cdr

    values = (0.01, 3.1e5, 2.9e5, 1.5, 4.1e6)
    msg = tp.encode(tp.MEASUREMENT, values, T0)
    want = GuardedInput(tp.MEASUREMENT, DropLog()).take(msg)
    for data in (cdr.encode(tp.MEASUREMENT, values, T0), serialize_message(msg)):
        assert GuardedInput(tp.MEASUREMENT, DropLog()).take(data) == want
    other = tp.encode(tp.MEASUREMENT, values, T0)
    other.name = ["position", "velocity", "acceleration", "jerk", "supply_pressure"]  # other labels
    bad = {g.LABELS: serialize_message(other), g.NON_FINITE: cdr.encode(tp.MEASUREMENT, (math.nan, 0, 0, 0, 0), T0),
           g.LENGTH: cdr.encode(tp.MEASUREMENT, values, T0)[:30]}  # cut: not a JointState
    for reason, data in bad.items():
        drops = DropLog()
        assert GuardedInput(tp.MEASUREMENT, drops).take(data) is None
        assert drops.counts == {reason: 1}, (reason, drops.counts)


def test_guarded_input_keeps_a_measurement_without_a_supply_and_decodes_legacy_ones():
    """A NaN supply ("not measured") is the subscriber's to judge: the message is kept; a legacy
    4-label measurement (a bag recorded before the field, replayed) decodes with the supply NaN."""
    from rclpy.serialization import serialize_message

    from pneumatic_msgs_py import cdr

    drops = DropLog()
    inp = GuardedInput(tp.MEASUREMENT, drops, gate=StampGate(P))
    got = inp.take(cdr.encode(tp.MEASUREMENT, (0.01, 3e5, 2e5, 1.0, math.nan), T0))
    assert got.row.core() == (0.01, 3e5, 2e5, 1.0) and math.isnan(got.row.supply_pressure)
    legacy = tp.encode(tp.MEASUREMENT, (0.02, 3e5, 2e5, 1.0, 0.0), T0 + P)
    legacy.name, legacy.position = list(legacy.name[:4]), list(legacy.position[:4])
    for m in (legacy, serialize_message(legacy)):
        inp.gate.reset()
        got = inp.take(m)
        assert got.row.core() == (0.02, 3e5, 2e5, 1.0) and math.isnan(got.row.supply_pressure)
    assert drops.total == 0


def test_drop_log_counts_a_dropped_value_of_a_kept_message():
    lines = []
    drops = DropLog(lines.append, clock=lambda: 0.0)
    drops.drop_value("measurement", "supply_pressure", "supply_missing", "nan Pa")
    drops.drop_value("measurement", "supply_pressure", "supply_missing", "nan Pa")
    assert drops.counts == {"supply_missing": 2} and drops.describe() == "2 dropped (supply_missing 2)"
    assert lines == ["measurement: supply_pressure dropped (supply_missing), the message kept: nan Pa"]


def test_drop_log_describes_the_total_and_each_reason():
    drops = DropLog()
    assert drops.describe("inputs dropped") == "0 inputs dropped"
    for reason in ("labels", "future", "labels"):
        drops.drop("measurement", reason)
    assert drops.describe() == "3 dropped (future 1, labels 2)"
