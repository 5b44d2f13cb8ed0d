"""A lockstep start: a node's first sample waits for its readers (``first_sample_subscribers``, which
``run_graph`` sets in lockstep), so a reader that matches after the input of sample 0 arrived still
gets sample 0; without the wait it never does (the nodes' subscriptions are volatile).

A real reference_node process on simulated time; this test is its plant (one measurement) and
its two readers, the second created after the measurement was sent.
"""
from __future__ import annotations

import subprocess
import time

import pytest

from pneumatic_control.harness.processes import stop_processes
from rostest_helpers import child_env, node_cmd

from pneumatic_msgs_py import cdr
from pneumatic_msgs_py import topics as tp


def _wait(cond, what: str, timeout: float, spin) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"{what} within {timeout:g} s"
        spin()


@pytest.mark.parametrize("wait_for, late_reader_gets_it", [(2, True), (0, False)])
def test_a_reader_matched_after_sample_0_gets_it_when_the_node_waits(ros_context, domain_id, wait_for,
                                                                      late_reader_gets_it):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    node = subprocess.Popen(node_cmd("pneumatic_control.nodes.reference_node", "-p", "case:=1",
                                     "-p", "use_sim_time:=true", "-p", f"first_sample_subscribers:={wait_for}"),
                            env=child_env(domain_id), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    me = Node("lockstep_start_test", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(me)
    got: dict[str, list] = {"early": [], "late": []}
    qos = tp.subscription_qos(real_time=False)  # (what the controller asks for in lockstep)
    try:
        meas = me.create_publisher(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name, tp.PUBLISHER_QOS)
        early = me.create_subscription(tp.REFERENCE.msg_type, tp.REFERENCE.name,
                                       lambda m: got["early"].append(m.header.stamp.nanosec), qos)
        spin = lambda: ex.spin_once(timeout_sec=0.01)  # noqa: E731
        _wait(lambda: meas.get_subscription_count() >= 1 and early.get_publisher_count() >= 1,
              "reference_node up and matched", 60.0, lambda: (spin(), node.poll() is None or pytest.fail("node exited")))
        meas.publish(cdr.encode(tp.MEASUREMENT, (0.0, 3e5, 3e5, 0.0, 5e5), 5_000_000))
        t_sent = time.monotonic()
        while time.monotonic() - t_sent < 0.5:  # (the sample is held: one reader of two)
            spin()
        assert got["early"] == ([] if wait_for else [5_000_000])
        me.create_subscription(tp.REFERENCE.msg_type, tp.REFERENCE.name,
                               lambda m: got["late"].append(m.header.stamp.nanosec), qos)
        if late_reader_gets_it:
            _wait(lambda: got["early"] and got["late"], "sample 0 at both readers", 10.0, spin)
            assert got == {"early": [5_000_000], "late": [5_000_000]}
        else:
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.5:
                spin()
            assert got == {"early": [5_000_000], "late": []}
    finally:
        ex.shutdown()
        me.destroy_node()
        stop_processes({"node": node}, grace=20.0)
