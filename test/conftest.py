"""Fixtures shared by the ROS tests (test/ros, test/bag): a ROS domain of the test's own and a
real rclpy context on it. Every rclpy context here discovers on localhost only."""
from __future__ import annotations

import os
from typing import Iterator

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before any rclpy context starts

from pneumatic_control.nodes.env import pick_domain_id  # noqa: E402


@pytest.fixture
def domain_id() -> int:
    """A fresh ROS domain for this test."""
    return pick_domain_id()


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
