"""The QoS of the contract (pneumatic_msgs_py/topics.py): what publishers offer, what the nodes'
subscriptions request on each clock, what the listeners request, and that each pair matches."""
from __future__ import annotations

import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

from pneumatic_msgs_py import topics as tp


def test_publishers_are_reliable_transient_local_and_deep():
    q = tp.PUBLISHER_QOS
    assert (q.reliability, q.durability, q.history, q.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, HistoryPolicy.KEEP_LAST, tp.PUBLISHER_DEPTH)
    assert q.deadline == tp.CONTROL_QOS.deadline and q.liveliness_lease_duration == tp.CONTROL_QOS.liveliness_lease_duration


@pytest.mark.parametrize("real_time, reliability", [
    (True, ReliabilityPolicy.BEST_EFFORT),  # a resumed node takes the newest sample at once
    (False, ReliabilityPolicy.RELIABLE),  # lockstep: every sample, in order
])
def test_node_subscriptions_are_best_effort_only_on_a_real_time_clock(real_time, reliability):
    q = tp.subscription_qos(real_time=real_time)
    assert q.reliability == reliability
    assert (q.durability, q.history, q.depth) == (DurabilityPolicy.VOLATILE, HistoryPolicy.KEEP_LAST, 100)
    # deadline and liveliness requested: both ends carry them, or a subscriber gets nothing
    assert q.deadline == tp.CONTROL_QOS.deadline and q.liveliness == tp.CONTROL_QOS.liveliness
    assert q.liveliness_lease_duration == tp.CONTROL_QOS.liveliness_lease_duration


def test_the_real_time_profile_does_not_change_the_lockstep_one():
    tp.subscription_qos(real_time=True)
    assert tp.CONTROL_QOS.reliability == ReliabilityPolicy.RELIABLE


def test_listeners_are_reliable_and_transient_local_without_deadline():
    q = tp.listener_qos(depth=500)
    assert (q.reliability, q.durability, q.depth) == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, 500)
    assert q.deadline.nanoseconds == 0
