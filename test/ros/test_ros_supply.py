"""The measured supply pressure in eso_node and controller_node (real rclpy nodes in-process, own
context; the messages are the contract's bytes, handed to the nodes' own callbacks): a usable
supply goes into the design model, a missing, NaN or absurd one is dropped and counted and the
model keeps its last good value, the measurement itself is still used; ``measured_supply:=false``
keeps the model's own supply."""
from __future__ import annotations

import math

import pytest
from rclpy.parameter import Parameter

from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.supply import IMPLAUSIBLE, MISSING
from pneumatic_control.nodes.controller_node import ControllerNode
from pneumatic_control.nodes.eso_node import EsoNode
from pneumatic_msgs_py import cdr
from pneumatic_msgs_py import topics as tp

pytestmark = pytest.mark.ros

P = 5_000_000  # ns
T0 = 1_000 * 1_000_000_000
NOMINAL = get_scenario("1").plant.supply_pressure
LOW = 3.0e6 + 101_325.0


def _meas(k, supply):
    return cdr.encode(tp.MEASUREMENT, (0.001 * k, 1.2e6, 1.0e6, 0.5, supply), T0 + k * P)


def _legacy(k):
    """A 4-label measurement (as recorded before the supply was in the contract): supply unknown."""
    from rclpy.serialization import serialize_message

    m = tp.encode(tp.MEASUREMENT, (0.001 * k, 1.2e6, 1.0e6, 0.5, 0.0), T0 + k * P)
    m.name, m.position = list(m.name[:4]), list(m.position[:4])
    return serialize_message(m)


def _feed_eso(node, msgs):
    for m in msgs:
        node.on_measurement(m)


def _feed_controller(node, msgs):
    for k, m in enumerate(msgs):
        stamp = T0 + k * P
        for name, add, data in ((tp.REFERENCE.name, node.matcher.reference,
                                 cdr.encode(tp.REFERENCE, (0.001 * k, 0.0, 0.0, 0.0), stamp)),
                                (tp.MEASUREMENT.name, node.matcher.measurement, m),
                                (tp.ESTIMATE.name, node.matcher.estimate,
                                 cdr.encode(tp.ESTIMATE, (0.001 * k, 0.0, 0.0, 0.0, 0.0), stamp))):
            if name in node.inputs:  # (the PID takes no estimate)
                node._take(node.inputs[name], node.health[name], add, data)
        node._drained()


def _answered(node):
    return node.stream.updates + node.stream.resets if isinstance(node, EsoNode) else node.matcher.answered


NODES = {"eso": (EsoNode, _feed_eso), "controller": (ControllerNode, _feed_controller)}


@pytest.mark.parametrize("kind", sorted(NODES))
@pytest.mark.parametrize("bad, reason", [(math.nan, MISSING), (math.inf, MISSING), (5.0e7, IMPLAUSIBLE),
                                         (-1.0, IMPLAUSIBLE), (1.0e5, IMPLAUSIBLE), ("legacy", MISSING)])
def test_an_unusable_supply_is_dropped_counted_and_the_model_unchanged(ros_context, kind, bad, reason):
    cls, feed = NODES[kind]
    node = cls(context=ros_context)
    try:
        assert node.get_parameter("measured_supply").value is True
        assert node.supply.value == NOMINAL
        msgs = [_meas(0, LOW), _legacy(1) if bad == "legacy" else _meas(1, bad), _meas(2, LOW)]
        feed(node, msgs)
        assert node.supply.value == LOW and node.supply.changes == 1
        assert node.drops.counts == {reason: 1}  # the supply value, not the message
        assert _answered(node) == 3  # every measurement was used
        assert f"{reason} 1" in node.drops.describe()
    finally:
        node.destroy_node()


@pytest.mark.parametrize("kind", sorted(NODES))
def test_measured_supply_off_keeps_the_models_own(ros_context, kind):
    cls, feed = NODES[kind]
    node = cls(context=ros_context, parameter_overrides=[Parameter("measured_supply", value=False)])
    try:
        feed(node, [_meas(0, LOW), _meas(1, math.nan), _meas(2, LOW)])
        assert node.supply.value == NOMINAL and node.drops.total == 0 and _answered(node) == 3
    finally:
        node.destroy_node()


def test_the_pid_has_no_model_to_feed(ros_context):
    node = ControllerNode(context=ros_context, parameter_overrides=[Parameter("controller", value="pid")])
    try:
        _feed_controller(node, [_meas(0, LOW), _meas(1, math.nan)])
        assert node.matcher.answered == 2 and node.drops.total == 0 and node.supply.value == NOMINAL
    finally:
        node.destroy_node()


def test_measured_supply_is_a_startup_bool(ros_context):
    with pytest.raises(ValueError, match="measured_supply must be a bool"):
        EsoNode(context=ros_context, parameter_overrides=[Parameter("measured_supply", value="yes")])
