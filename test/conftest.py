"""Fixtures shared by the ROS tests (test/ros, test/bag): a ROS domain of the test's own and a
real rclpy context on it. Every rclpy context here discovers on localhost only."""
from __future__ import annotations

import os
from typing import Iterator

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before any rclpy context starts

from pneumatic_control.nodes.env import DOMAIN_RANGE, RANGE_VARIABLE, pick_domain_id  # noqa: E402

#: Test modules that assert timing or real-time tracking (latency, late fraction, rates, the
#: watchdog's deadline, RMSE of a real-time run): ``make test`` runs them one at a time after the
#: rest, which runs on two pytest-xdist workers (``-m "not realtime"``). Deterministic graph tests
#: (lockstep), stop and parameter tests, the recorder's completeness and the pure tests may share
#: the machine.
REALTIME_MODULES = frozenset({
    "test_ros_bumpless.py", "test_ros_composed.py", "test_ros_diagnostics.py", "test_ros_graph.py",
    "test_ros_guards.py", "test_ros_plant.py", "test_ros_plant_inputs.py", "test_ros_pure.py",
    "test_ros_two_hosts.py", "test_ros_run_install.py", "test_ros_node_cli.py", "test_ros_model_file.py",
    "test_bag_analyze.py", "test_bag_ident_live.py", "test_bag_replay.py",
})


def _worker_domain_range() -> None:
    """Under pytest-xdist, give each worker its own slice of the domain IDs (graphs of two workers
    must never share a domain); subprocesses inherit it through the environment."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not worker.startswith("gw") or RANGE_VARIABLE in os.environ:
        return
    k, n = int(worker[2:]), max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    lo, hi = DOMAIN_RANGE
    size = (hi - lo + 1) // n
    os.environ[RANGE_VARIABLE] = f"{lo + k * size}-{lo + (k + 1) * size - 1}"


_worker_domain_range()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.name in REALTIME_MODULES:
            item.add_marker(pytest.mark.realtime)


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
