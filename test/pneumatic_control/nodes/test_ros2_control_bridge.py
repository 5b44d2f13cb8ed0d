"""The ros2_control bridge's pure part: joint state + pressures -> measurement (no ROS graph;
the node over real rclpy messages: test/ros/test_ros_ros2_control_bridge.py)."""
from __future__ import annotations

import math

import pytest

from pneumatic_control.nodes.guard import DropLog
from pneumatic_control.nodes.ros2_control_bridge import MeasurementAssembler

MS = 1_000_000
T = 10_000 * MS


def _asm(**kw) -> MeasurementAssembler:
    args = dict(joint="cyl", applied_joint="", max_age_ns=20 * MS, supply=False, drops=DropLog())
    args.update(kw)
    return MeasurementAssembler(**args)


def _fill(a: MeasurementAssembler, stamp: int = T) -> None:
    for ch, p in zip(a.channels, (2.0e6, 1.5e6, 4.1e6)):
        a.pressure(ch, stamp, p)


def test_a_complete_sample_is_one_measurement():
    a = _asm()
    _fill(a, T - 3 * MS)
    a.commanded = 1.5
    m = a.joint_state(T, ["other", "cyl"], [9.0, 0.012])
    assert tuple(m[:4]) == (0.012, 2.0e6, 1.5e6, 1.5) and math.isnan(m.supply_pressure)
    assert a.drops.total == 0 and a.last_stamp == T


def test_the_supply_and_the_applied_voltage_joint():
    a = _asm(supply=True, applied_joint="valve")
    _fill(a)
    m = a.joint_state(T, ["cyl", "valve"], [0.1, -2.5])
    assert (m.supply_pressure, m.applied_voltage) == (4.1e6, -2.5)


@pytest.mark.parametrize("setup, names, positions, stamp, reason", [
    pytest.param(lambda a: _fill(a), ["rod"], [0.0], T, "missing_joint", id="joint-missing"),
    pytest.param(lambda a: _fill(a), ["cyl"], [], T, "missing_joint", id="no-position"),
    pytest.param(lambda a: _fill(a), ["cyl"], [math.nan], T, "non_finite", id="nan-position"),
    pytest.param(lambda a: None, ["cyl"], [0.0], T, "stale_pressure_1", id="no-pressure-yet"),
    pytest.param(lambda a: a.pressure("pressure_1", T, 2e6), ["cyl"], [0.0], T, "stale_pressure_2",
                 id="one-pressure-missing"),
    pytest.param(lambda a: _fill(a, T - 21 * MS), ["cyl"], [0.0], T, "stale_pressure_1", id="old-pressures"),
    pytest.param(lambda a: _fill(a, T + 30 * MS), ["cyl"], [0.0], T, "stale_pressure_1", id="future-pressures"),
    pytest.param(lambda a: _fill(a), ["cyl"], [0.0], 0, "past", id="unstamped"),
])
def test_a_part_missing_or_bad_publishes_nothing(setup, names, positions, stamp, reason):
    a = _asm()
    setup(a)
    assert a.joint_state(stamp, names, positions) is None
    assert a.drops.counts == {reason: 1}


def test_a_joint_state_not_newer_than_the_last_is_dropped():
    a = _asm()
    _fill(a)
    assert a.joint_state(T, ["cyl"], [0.0]) is not None
    assert a.joint_state(T, ["cyl"], [0.0]) is None
    assert a.drops.counts == {"past": 1}


@pytest.mark.parametrize("value, reason", [(math.nan, "non_finite"), (math.inf, "non_finite"),
                                           (0.0, "out_of_range"), (-1.0e5, "out_of_range")])
def test_a_bad_pressure_is_dropped_and_the_last_good_one_kept(value, reason):
    a = _asm()
    _fill(a)
    a.pressure("pressure_1", T, value)
    assert a.drops.counts == {reason: 1}
    assert a.joint_state(T, ["cyl"], [0.0]).pressure_1 == 2.0e6


def test_a_missing_supply_stops_the_sample_when_the_supply_is_read():
    a = _asm(supply=True)
    a.pressure("pressure_1", T, 2e6)
    a.pressure("pressure_2", T, 2e6)
    assert a.joint_state(T, ["cyl"], [0.0]) is None
    assert a.drops.counts == {"stale_supply_pressure": 1}
