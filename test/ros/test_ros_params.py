"""Node parameters in-process (real rclpy nodes, own context): descriptors, startup refusal,
runtime changes through ``set_parameters`` and through the parameter service."""
from __future__ import annotations

import re
import threading
import time

import pytest
from rclpy.parameter import Parameter

from pneumatic_control.core.controllers import resolve_gains
from pneumatic_control.nodes.controller_node import ControllerNode
from pneumatic_control.nodes.eso_node import EsoNode
from pneumatic_control.nodes.reference_node import ReferenceNode
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_sim.nodes.plant_node import PlantNode

pytestmark = pytest.mark.ros

NODES = {"plant": PlantNode, "eso": EsoNode, "controller": ControllerNode, "reference": ReferenceNode}


def _make(cls, ctx, **overrides):
    return cls(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


@pytest.mark.parametrize("kind", sorted(NODES))
def test_every_parameter_has_a_description_and_numbers_a_range(ros_context, kind):
    node = _make(NODES[kind], ros_context)
    try:
        names = [n for n in node.params.specs]
        assert names
        for d in node.describe_parameters(names):
            assert d.description, d.name
            if d.type == Parameter.Type.DOUBLE.value:
                assert len(d.floating_point_range) == 1, d.name
            if d.type == Parameter.Type.INTEGER.value:
                assert len(d.integer_range) == 1, d.name
    finally:
        node.destroy_node()


@pytest.mark.parametrize("cls, overrides, match", [
    (ControllerNode, {"controller": "lqr"}, r"controller = 'lqr' is not one of: bsmc, pid"),
    (ControllerNode, {"bsmc.k3": -5.0}, r"bsmc\.k3.*out of range"),
    (ControllerNode, {"bsmc.friction_velocity": -0.001}, r"bsmc\.friction_velocity.*out of range"),
    (ControllerNode, {"bsmc.friction_velocity": 5.0}, r"bsmc\.friction_velocity.*out of range"),
    (ControllerNode, {"controller": "pid", "pid.kp": 1e9}, r"pid\.kp.*out of range"),
    (ControllerNode, {"preset": "nope"}, r"preset = 'nope' is not one of"),
    (ControllerNode, {"bsmc.k1": "fast"}, r"bsmc\.k1 must be a float"),
    (ControllerNode, {"resume_blend": -0.1}, r"resume_blend.*out of range"),
    (ControllerNode, {"resume_blend": 11.0}, r"resume_blend.*out of range"),
    (ControllerNode, {"resume_blend": float("nan")}, r"resume_blend"),
    (ControllerNode, {"hold_after": 0}, r"hold_after.*out of range"),
    (ControllerNode, {"hold_after": 2.5}, r"hold_after must be an integer, got 2.5"),
    (ControllerNode, {"resume_after": 0}, r"resume_after.*out of range"),
    (PlantNode, {"supply_pressure": 1.0e9}, r"supply_pressure.*out of range"),
    (PlantNode, {"case": "7"}, r"case = '7' is not one of"),
    (PlantNode, {"initial_position": 0.3}, r"initial_position 0.3 m is outside the stroke"),
    (EsoNode, {"bandwidth": float("nan")}, r"bandwidth"),
    (EsoNode, {"friction_adaptation": "yes"}, r"friction_adaptation must be a bool"),
    (ControllerNode, {"friction_adaptation": 1.5}, r"friction_adaptation must be a bool"),
    (EsoNode, {"valve_law_selection": "no"}, r"valve_law_selection must be a bool"),
    (ControllerNode, {"valve_law_selection": 0}, r"valve_law_selection must be a bool"),
    (ReferenceNode, {"time_origin": -1.0}, r"time_origin.*out of range"),
    (ReferenceNode, {"first_sample_subscribers": -1}, r"first_sample_subscribers.*out of range"),
    (EsoNode, {"first_sample_subscribers": 1001}, r"first_sample_subscribers.*out of range"),
    (ControllerNode, {"first_sample_subscribers": 1.5}, r"first_sample_subscribers must be an integer"),
])
def test_bad_startup_parameter_is_refused(ros_context, cls, overrides, match):
    with pytest.raises(ValueError, match=match):  # UsageError or PlantError: one line in main()
        _make(cls, ros_context, **overrides)


def test_plant_refuses_use_sim_time_at_startup_and_at_runtime(ros_context):
    """The plant is the clock of the graph (clock:=lockstep publishes /clock)."""
    with pytest.raises(ValueError, match="plant_node is the clock source"):
        _make(PlantNode, ros_context, use_sim_time=True)
    node = _make(PlantNode, ros_context)
    try:
        (r,) = node.set_parameters([Parameter("use_sim_time", value=True)])
        assert not r.successful and "plant_node is the clock source" in r.reason
        assert node.get_parameter("use_sim_time").value is False
    finally:
        node.destroy_node()


@pytest.mark.parametrize("cls", [EsoNode, ControllerNode, ReferenceNode])
def test_other_nodes_accept_use_sim_time(ros_context, cls):
    node = _make(cls, ros_context, use_sim_time=True)
    try:
        assert node.get_parameter("use_sim_time").value is True
    finally:
        node.destroy_node()


@pytest.mark.parametrize("cls, overrides, reliability", [
    (EsoNode, {}, "BEST_EFFORT"), (EsoNode, {"use_sim_time": True}, "RELIABLE"),
    (ReferenceNode, {}, "BEST_EFFORT"), (ReferenceNode, {"use_sim_time": True}, "RELIABLE"),
    (ControllerNode, {}, "BEST_EFFORT"), (ControllerNode, {"use_sim_time": True}, "RELIABLE"),
    (PlantNode, {}, "BEST_EFFORT"), (PlantNode, {"clock": "lockstep"}, "RELIABLE"),
])
def test_subscriptions_are_best_effort_on_a_real_time_clock(ros_context, cls, overrides, reliability):
    """As the graph sees them (``ros2 topic info -v``): a real-time node takes the newest sample,
    a lockstep one every sample in order (topics.subscription_qos)."""
    node = _make(cls, ros_context, **overrides)
    try:
        topics = [t for t, _ in node.get_topic_names_and_types()
                  if t.rsplit("/", 1)[-1] in ("measurement", "valve_command", "estimate", "reference")]
        infos = [i for t in topics for i in node.get_subscriptions_info_by_topic(t)
                 if i.node_name == node.get_name()]
        assert infos, topics
        assert {i.qos_profile.reliability.name for i in infos} == {reliability}, infos
    finally:
        node.destroy_node()


def test_integer_override_of_a_double_and_a_string_is_accepted(ros_context):
    node = _make(ControllerNode, ros_context, case=3, **{"bsmc.k3": 80})
    try:
        assert node.get_parameter("case").value == "3"
        assert node.get_parameter("bsmc.k3").value == 80.0
        assert node.ctl.gains["k3"] == 80.0
    finally:
        node.destroy_node()


def test_defaults_come_from_the_case_and_preset(ros_context):
    node = _make(ControllerNode, ros_context, case="sim", controller="pid")
    try:
        want = resolve_gains("pid", get_scenario("sim").controller_preset)
        assert {g: node.get_parameter(f"pid.{g}").value for g in want} == pytest.approx(want)
    finally:
        node.destroy_node()
    plant = _make(PlantNode, ros_context, case="4")
    try:
        assert plant.plant.params.supply_pressure == get_scenario("4").plant.supply_pressure
    finally:
        plant.destroy_node()


@pytest.mark.parametrize("name, value, reason", [
    ("bsmc.k3", 1.0e9, "out of range"),
    ("bsmc.k3", float("nan"), "out of range|finite"),
    ("controller", "pid", "read-only"),
    ("case", "2", "read-only"),
])
def test_runtime_set_refused_keeps_old_value(ros_context, name, value, reason):
    node = _make(ControllerNode, ros_context)
    try:
        old = node.get_parameter(name).value
        gains = dict(node.ctl.gains)
        (res,) = node.set_parameters([Parameter(name, value=value)])
        assert not res.successful
        assert re.search(reason, res.reason), res.reason
        assert node.get_parameter(name).value == old
        assert node.ctl.gains == gains
    finally:
        node.destroy_node()


def test_runtime_gain_change_applies_and_pid_keeps_its_integrator(ros_context):
    from pneumatic_msgs_py.samples import Measurement, Reference

    node = _make(ControllerNode, ros_context, controller="pid")
    try:
        ref, meas = Reference(0.01, 0.0, 0.0, 0.0), Measurement(0.0, 3e5, 3e5, 0.0)
        for _ in range(10):
            node.ctl.step(ref, meas, None, 0.005)
        integral = float(node.ctl._state[0])
        assert integral != 0.0
        (res,) = node.set_parameters([Parameter("pid.kp", value=250.0)])
        assert res.successful, res.reason
        assert node.ctl.gains["kp"] == 250.0
        assert float(node.ctl._state[0]) == integral
    finally:
        node.destroy_node()


def test_parameter_service_refuses_out_of_range_with_reason(ros_context):
    """What ``ros2 param set /controller_node bsmc.k3 1e9`` does: the service answers no + reason."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter_client import AsyncParameterClient

    node = _make(ControllerNode, ros_context)
    client_node = Node("param_client", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(client_node)
    stop = threading.Event()
    th = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)])
    th.start()
    try:
        client = AsyncParameterClient(client_node, "controller_node")
        assert client.wait_for_services(timeout_sec=10.0)
        fut = client.set_parameters([Parameter("bsmc.k3", value=1.0e9), ])
        deadline = time.monotonic() + 10.0
        while not fut.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        (res,) = fut.result().results
        assert not res.successful and "out of range" in res.reason
        fut = client.set_parameters([Parameter("bsmc.k3", value=90.0)])
        while not fut.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        (res,) = fut.result().results
        assert res.successful, res.reason
        assert node.ctl.gains["k3"] == 90.0
    finally:
        stop.set()
        th.join()
        ex.shutdown()
        client_node.destroy_node()
        node.destroy_node()

