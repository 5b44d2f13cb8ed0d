"""The offered QoS a bag records: the contract's deadline and liveliness lease, so that a player
offering the recorded profiles (``ros2 bag play``) reaches nodes that request them."""
from __future__ import annotations

import pytest

from pneumatic_control.bag import format as fmt
from pneumatic_msgs_py import topics as tp


@pytest.mark.parametrize("deadline, lease, want_deadline, want_lease", [
    (0.0, 0.0, {"sec": 0, "nsec": 0}, {"sec": 0, "nsec": 0}),
    (tp.DEADLINE_S, tp.LIVELINESS_LEASE_S, {"sec": 0, "nsec": 25_000_000}, {"sec": 1, "nsec": 0}),
    (2.5, 0.001, {"sec": 2, "nsec": 500_000_000}, {"sec": 0, "nsec": 1_000_000}),
])
def test_qos_dict_durations(deadline, lease, want_deadline, want_lease):
    q = fmt.qos_dict(depth=100, deadline_s=deadline, lease_s=lease)
    assert q["deadline"] == want_deadline and q["liveliness_lease_duration"] == want_lease
    assert (q["depth"], q["reliability"], q["liveliness"]) == (100, "reliable", "automatic")


def test_the_contract_offers_what_the_nodes_request():
    q = tp.control_qos(depth=1000)
    assert q.depth == 1000 and q.deadline == tp.CONTROL_QOS.deadline
    assert q.liveliness_lease_duration == tp.CONTROL_QOS.liveliness_lease_duration
    listener = tp.listener_qos(depth=10)
    assert listener.deadline.nanoseconds == 0  # asks for nothing: matches any publisher
