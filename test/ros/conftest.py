"""Fixtures of the ROS graph tests: real rclpy + Fast DDS, isolated per test.

Run the suite inside a loopback-only network namespace (``unshare -n sh -c 'ip link set lo up &&
exec pytest'``); every node here, in-process or in a subprocess, uses
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of its own.
"""
from __future__ import annotations

from typing import Iterator

import pytest

from rostest_helpers import child_env  # noqa: F401  (sets the discovery range first)
from pneumatic_control.ros_env import pick_domain_id


@pytest.fixture
def domain_id() -> int:
    """A fresh ROS domain for this test."""
    return pick_domain_id()


@pytest.fixture
def node_env(domain_id: int) -> dict[str, str]:
    """Environment of node subprocesses on this test's domain."""
    return child_env(domain_id)


@pytest.fixture
def ros_context(domain_id: int) -> Iterator[object]:
    """An initialised rclpy context on ``domain_id`` (shut down afterwards)."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
