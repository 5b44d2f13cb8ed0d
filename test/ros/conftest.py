"""Fixtures of the ROS graph tests: real rclpy + Fast DDS, isolated per test.

Run the suite inside a loopback-only network namespace (``unshare -n sh -c 'ip link set lo up &&
exec pytest'``); every node here, in-process or in a subprocess, uses
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of its own.
"""
from __future__ import annotations

import pytest

from rostest_helpers import child_env  # noqa: F401  (sets the discovery range first)

# domain_id and ros_context: test/conftest.py


@pytest.fixture
def node_env(domain_id: int) -> dict[str, str]:
    """Environment of node subprocesses on this test's domain."""
    return child_env(domain_id)
