"""The composed graph (graph_node: the four nodes in one process, one hot loop) over real DDS:
the same node names, parameters and topics as four processes, every message seen once outside."""
from __future__ import annotations

import re

import pytest
from rclpy.parameter import Parameter

from pneumatic_control.harness import run_graph
from pneumatic_control.nodes.graph_node import NODE_CLASSES, make_graph
from pneumatic_msgs_py import topics as tp
from rostest_helpers import REPO, child_env

pytestmark = pytest.mark.ros

PUBLISHERS = {"measurement": "plant_node", "plant/truth": "plant_node", "plant/timing": "plant_node",
              "estimate": "eso_node", "reference": "reference_node", "valve_command": "controller_node",
              "controller/diagnostics": "controller_node"}


def test_composed_graph_runs_in_real_time_with_the_same_topics(domain_id, tmp_path):
    res = run_graph("1", "bsmc", duration=3.0, seed=3, composed=True, namespace="/cyl_c",
                    env=child_env(domain_id), log_dir=tmp_path)
    assert [n.name for n in res.nodes] == ["graph_node"] and res.composed
    assert not res.nodes[0].traceback, open(res.nodes[0].log).read()[-3000:]
    n = 600
    for name, pub in PUBLISHERS.items():
        st = res.topics[name]
        assert st.name == f"/cyl_c/{name}" and st.publishers == [pub], st
        assert st.type_names == [tp.TOPICS_BY_NAME[name].type_name], st
        # every message once: not lost, not doubled by the in-process hand-over
        assert st.count == n, st
    assert res.topics["measurement"].rate_hz == pytest.approx(200.0, rel=0.05)  # real time
    assert res.timing["missing_samples"] == 0
    assert res.metrics["max_error_m"] < 0.01  # tracks the 200 mm sine (the figures: bench_loop.py)
    # built plant, reference, observer, controller: each sample's reference is there before its
    # estimate, so the controller answers with the sample's own reference, never an extrapolated one
    log = open(res.nodes[0].log).read()
    assert re.search(r"controller_node\] \w+: \d+ samples answered.*reference extrapolated for 0,", log), log[-3000:]


@pytest.mark.parametrize("yaml", ["case_3.yaml"])
def test_composed_nodes_take_their_parameters_like_separate_ones(ros_context, yaml):
    """One params file with /**/<node> sections sets each node; a shared name sets all of them."""
    path = REPO / "config" / yaml
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, args=["graph_node", "--ros-args", "--params-file", str(path),
                                  "-p", "duration:=2.5", "-r", "__ns:=/cyl_b"], domain_id=ros_context.get_domain_id())
    try:
        nodes = make_graph(context=ctx)
        try:
            assert [n.get_fully_qualified_name() for n in nodes] == [
                f"/cyl_b/{cls.__name__.replace('Node', '').lower()}_node" for cls in NODE_CLASSES]
            assert {n.get_parameter("case").value for n in nodes} == {"3"}
            plant = nodes[0]
            assert plant.get_parameter("duration").value == 2.5  # global -p, only the plant declares it
            assert not any(n.has_parameter("duration") for n in nodes[1:])
            (r,) = nodes[3].set_parameters([Parameter("bsmc.k3", value=80.0)])  # one node's gain
            assert r.successful and nodes[3].ctl.gains["k3"] == 80.0
        finally:
            for n in nodes:
                n.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_a_refused_parameter_destroys_the_nodes_already_built(ros_context):
    with pytest.raises(ValueError, match="controller = 'lqr' is not one of"):
        make_graph(context=ros_context, parameter_overrides=[Parameter("controller", value="lqr")])


def test_use_sim_time_for_the_process_leaves_the_plant_on_its_own_clock(ros_context):
    """The composed lockstep graph: -p use_sim_time:=true goes to every node of the process; the
    plant, the clock source, keeps its own (it would refuse it as a separate node)."""
    nodes = make_graph(context=ros_context, parameter_overrides=[Parameter("use_sim_time", value=True),
                                                                 Parameter("clock", value="lockstep")])
    try:
        assert [n.get_parameter("use_sim_time").value for n in nodes] == [False, True, True, True]
        assert nodes[0].get_parameter("clock").value == "lockstep"
    finally:
        for n in nodes:
            n.destroy_node()


def test_the_composed_graph_is_closed_an_outside_publisher_is_named_and_never_heard(ros_context, domain_id,
                                                                                    tmp_path):
    """Commands that the plant would apply if it heard them (+10 V, stamped with the newest
    sample) and measurements from a publisher outside the process: the composed graph takes its
    topics from its own nodes only, names the outsider once per topic, and tracks."""
    import threading
    import time

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    out: dict = {}

    def run() -> None:
        try:
            out["res"] = run_graph("1", "bsmc", duration=4.0, seed=3, composed=True,
                                   env=child_env(domain_id), log_dir=tmp_path, start_delay=0.5)
        except BaseException as exc:  # reported below
            out["res"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    node = Node("rogue", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        stamps: list = []
        node.create_subscription(JointState, tp.MEASUREMENT.name, lambda m: stamps.append(m.header.stamp),
                                 tp.listener_qos(depth=1000))
        cmd = node.create_publisher(tp.VALVE_COMMAND.msg_type, tp.VALVE_COMMAND.name, tp.PUBLISHER_QOS)
        est = node.create_publisher(tp.ESTIMATE.msg_type, tp.ESTIMATE.name, tp.PUBLISHER_QOS)
        deadline = time.monotonic() + 120
        while "res" not in out and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.005)
            if stamps:
                m = JointState(name=list(tp.VALVE_COMMAND.fields), position=[10.0, 10.0])
                m.header.stamp = stamps[-1]
                cmd.publish(m)
                b = JointState(name=list(tp.ESTIMATE.fields), position=[0.05, 5.0, 50.0, 1e4, 1e3])
                b.header.stamp = stamps[-1]
                est.publish(b)
    finally:
        thread.join(timeout=120)
        ex.shutdown()
        node.destroy_node()
    res = out["res"]
    assert not isinstance(res, BaseException), res
    log = open(res.nodes[0].log).read()
    assert res.clean_stop, log[-2000:]
    assert len(stamps) > 400  # the rogue published all along the run
    for name in (tp.VALVE_COMMAND.name, tp.ESTIMATE.name):
        line = f"/{name}: a publisher outside this process (/rogue) is ignored"
        assert log.count(line) == 1, log[-3000:]
    # the truth (only the plant publishes it) against the reference: +10 V would have thrown the
    # piston at its stop ((the harness's own arrays mix in the rogue's messages: it cannot tell)
    ref = dict(res.samples["reference"])
    err = [abs(row.position - ref[s].position) for s, row in res.samples["plant/truth"] if s in ref]
    assert len(err) > 700 and max(err) < 0.01, max(err)
    assert sorted(res.topics["valve_command"].publishers) == ["controller_node", "rogue"]


def test_publisher_gid_is_the_graphs_endpoint_gid(ros_context):
    import time

    from rclpy.node import Node

    from pneumatic_control.nodes.intra import publisher_gid

    node = Node("gid_probe", context=ros_context)
    try:
        pub = node.create_publisher(tp.VALVE_COMMAND.msg_type, "gid_probe_topic", 10)
        gid = publisher_gid(pub)
        assert gid is not None and len(gid) == 16
        deadline = time.monotonic() + 10
        while not node.get_publishers_info_by_topic("/gid_probe_topic") and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [bytes(i.endpoint_gid) for i in node.get_publishers_info_by_topic("/gid_probe_topic")] == [gid]
    finally:
        node.destroy_node()
