"""pneumatic_msgs_py.cdr: the contract's messages as CDR bytes, checked against rclpy's own
serialisation (the bytes must mean exactly the message topics.encode builds)."""
from __future__ import annotations

import math
import random

import pytest
from rclpy.serialization import deserialize_message, serialize_message

from pneumatic_msgs_py import cdr
from pneumatic_msgs_py import topics as tp

CASES = [(t, None) for t in tp.TOPICS if t.row is not None] + [
    (tp.CONTROLLER_DIAGNOSTICS, tuple(f for f, _ in fl)) for fl in tp.DIAGNOSTIC_FIELDS.values()]
IDS = [f"{t.name}:{len(f or t.fields)}" for t, f in CASES]


def _sample(topic, fields, rng):
    n = len(fields or topic.fields)
    return [rng.choice([rng.uniform(-1e6, 1e6), 0.0, -0.0, 1e-300, math.inf]) for _ in range(n)]


@pytest.mark.parametrize("topic, fields", CASES, ids=IDS)
def test_bytes_deserialize_to_the_contract_message(topic, fields):
    rng = random.Random(1)
    for stamp in (0, 5_000_000, 1_797_141_471_123_456_789, 2**31 * 10**9 - 1):
        values = _sample(topic, fields, rng)
        msg = deserialize_message(cdr.encode(topic, values, stamp, fields), topic.msg_type)
        want = tp.encode(topic, values, stamp, fields)
        assert msg == want


@pytest.mark.parametrize("topic, fields", CASES, ids=IDS)
def test_decode_equals_topics_decode_on_both_paths(topic, fields, monkeypatch):
    rng = random.Random(2)
    values = _sample(topic, fields, rng)
    msg = tp.encode(topic, values, 123_456_789_000, fields)
    want = tp.decode(topic, msg)
    assert cdr.decode(topic, serialize_message(msg), fields) == want  # rclpy's bytes
    import rclpy.serialization

    def no(*_a):  # the bytes of cdr.encode take the fast path: no deserialisation
        raise AssertionError("deserialized")
    monkeypatch.setattr(rclpy.serialization, "deserialize_message", no)
    assert cdr.decode(topic, cdr.encode(topic, values, 123_456_789_000, fields), fields) == want


def test_other_layouts_go_through_rclpy_with_the_same_result_and_errors():
    m = tp.encode(tp.MEASUREMENT, (0.01, 3e5, 2.9e5, 1.0, 4.1e6), 7)
    m.header.frame_id = "cylinder"  # a different layout, still the contract's message
    assert cdr.decode(tp.MEASUREMENT, serialize_message(m)) == tp.decode(tp.MEASUREMENT, m)
    wrong = tp.encode(tp.REFERENCE, (0.0, 0.0, 0.0, 0.0), 7)  # other labels
    with pytest.raises(tp.ContractError, match="labels"):
        cdr.decode(tp.MEASUREMENT, serialize_message(wrong))
    with pytest.raises(ValueError, match="not a serialized sensor_msgs/msg/JointState"):
        cdr.decode(tp.MEASUREMENT, cdr.encode(tp.MEASUREMENT, (0.0,) * 5, 7)[:20])
    with pytest.raises(tp.ContractError, match="4 values for 5 fields"):
        cdr.encode(tp.MEASUREMENT, (0.0,) * 4, 7)  # (a writer sends every field)


def test_nan_survives():
    (_, row) = cdr.decode(tp.TIMING, cdr.encode(tp.TIMING, (math.nan, 1.0, 0.0, 0.005), 0))
    assert math.isnan(row.command_latency) and row.tick_period == 0.005


def _legacy_measurement(values, stamp=7):
    """A measurement as bags recorded before the supply pressure was in the contract have it."""
    m = tp.encode(tp.MEASUREMENT, (*values, 0.0), stamp)
    m.name, m.position = list(m.name[:4]), list(m.position[:4])
    return m


def test_the_measurement_carries_the_supply_pressure():
    assert tp.MEASUREMENT.fields[-1] == "supply_pressure" and tp.MEASUREMENT.units[-1] == "Pa"
    (stamp, row) = cdr.decode(tp.MEASUREMENT, cdr.encode(tp.MEASUREMENT, (0.01, 3e5, 2.9e5, 1.0, 4.1e6), 7))
    assert stamp == 7 and row.supply_pressure == 4.1e6 and row.core() == (0.01, 3e5, 2.9e5, 1.0)
    (_, row) = cdr.decode(tp.MEASUREMENT, cdr.encode(tp.MEASUREMENT, (0.01, 3e5, 2.9e5, 1.0, math.nan), 7))
    assert math.isnan(row.supply_pressure)  # not measured


def test_a_legacy_four_label_measurement_still_decodes_with_the_supply_unknown():
    m = _legacy_measurement((0.01, 3e5, 2.9e5, 1.0))
    for stamp, row in (tp.decode(tp.MEASUREMENT, m), cdr.decode(tp.MEASUREMENT, serialize_message(m))):
        assert stamp == 7 and row.core() == (0.01, 3e5, 2.9e5, 1.0) and math.isnan(row.supply_pressure)


@pytest.mark.parametrize("names, match", [
    (["position", "pressure_1", "pressure_2"], r"labels \['position', 'pressure_1', 'pressure_2'\]"),
    (["position", "pressure_1", "pressure_2", "applied_voltage", "supply"], r"labels .*'supply'\]"),
    (["position", "velocity", "acceleration", "jerk"], r"labels \['position', 'velocity'"),
])
def test_other_label_sets_are_refused(names, match):
    m = tp.encode(tp.MEASUREMENT, (0.0,) * 5, 7)
    m.name, m.position = names, [0.0] * len(names)
    with pytest.raises(tp.ContractError, match=match):
        tp.decode(tp.MEASUREMENT, m)
    with pytest.raises(tp.ContractError, match=match):
        cdr.decode(tp.MEASUREMENT, serialize_message(m))
