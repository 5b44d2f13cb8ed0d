"""The harness monitor's decoding of what it received (harness/monitor.py decode_raw): the
messages the nodes' guards would drop are left out of a run's samples."""
from __future__ import annotations

import math

import pytest
from rclpy.serialization import serialize_message

from pneumatic_control.harness.monitor import decode_raw
from pneumatic_msgs_py import topics as tp

P = 5_000_000


def _raw(stamp_ns: int, values, names=None) -> bytes:
    return serialize_message(tp.encode(tp.MEASUREMENT, values, stamp_ns, fields=names))


GOOD = [0.01, 3e5, 3e5, 0.0, 4.1e6]


@pytest.mark.parametrize("rogue, why", [
    (_raw(1 * P, [0.05] + GOOD[1:]), "a stale copy of a stamp already received"),
    (_raw(3 * P, [math.nan] + GOOD[1:]), "a non-finite value (it does not take the stamp)"),
    (_raw(3 * P, GOOD, names=list(reversed(tp.MEASUREMENT.fields))), "wrong labels (nor does this)"),
])
def test_decode_raw_keeps_the_first_well_formed_message_of_each_stamp(rogue, why):
    raw = [(10, _raw(1 * P, GOOD)), (11, _raw(2 * P, GOOD)), (12, rogue), (13, _raw(3 * P, GOOD))]
    rows, rx = decode_raw(tp.MEASUREMENT, raw)
    assert [s for s, _ in rows] == [1 * P, 2 * P, 3 * P], why
    assert [r.position for _, r in rows] == [0.01] * 3, why
    assert rx == [10, 11, 13], why
