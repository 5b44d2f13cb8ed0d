"""Fixtures shared by the ROS tests (test/ros, test/bag): a ROS domain of the test's own and a
real rclpy context on it. Every rclpy context here discovers on localhost only.

Node, recorder and tool processes started as ``python -m MODULE`` (or ``python SCRIPT.py``) are
forked from one warm parent per pytest process (:mod:`pneumatic_control.harness.forkserver`):
the real ``main`` of each, in a process of its own, without the interpreter start and the
imports (about 1 s of CPU each). ``PNEUMATIC_TEST_FORK=0`` starts them as fresh interpreters
instead; tests of how an executable starts (``ros2 run``, ``--help``, exit statuses) always do."""
from __future__ import annotations

import os
from typing import Iterator

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before any rclpy context starts

from pneumatic_control.nodes.env import DOMAIN_RANGE, RANGE_VARIABLE, pick_domain_id  # noqa: E402

#: Test modules that assert timing or real-time tracking (latency, late fraction, rates, the
#: watchdog's deadline, RMSE of a real-time run): ``make test`` runs them after the rest (which
#: runs on two pytest-xdist workers, ``-m "not realtime"``: deterministic graph tests (lockstep),
#: stop and parameter tests, the recorder's completeness, the pure tests; also a test of these
#: modules marked ``load_tolerant``, a lockstep case), two at a time with a core each
#: (``PNEUMATIC_PIN_WORKERS=1``: the test and every process it starts on that core).
REALTIME_MODULES = frozenset({
    "test_ros_bumpless.py", "test_ros_diagnostics.py", "test_ros_plant.py",
    "test_ros_plant_inputs.py", "test_ros_pure.py", "test_bag_analyze.py", "test_bag_ident_live.py",
    "test_bag_replay.py", "test_ros_device.py",
})
#: Real-time modules that run a whole graph (a topic's rate within 2 %, latency, a graph across
#: two network namespaces, the installed executables, the bumpless resume after an outage): run
#: last, one at a time, with the whole machine (marker ``exclusive``, also set on single tests of
#: other modules; four node processes and the test's monitor take most of a core of this VM: a
#: graph on one core had its rate 2.5 % off, and two side by side ran so late that the plant held
#: its valve for overload, docs/TESTING.md).
EXCLUSIVE_MODULES = frozenset({
    "test_ros_graph.py", "test_ros_composed.py", "test_ros_two_hosts.py", "test_ros_run_install.py",
    "test_ros_bumpless.py",
})


def _pin_worker() -> None:
    """With ``PNEUMATIC_PIN_WORKERS=1`` under pytest-xdist, worker k runs on CPU k only (and so
    does every process it starts: affinity is inherited), so two real-time tests side by side
    each have a core of their own."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if os.environ.get("PNEUMATIC_PIN_WORKERS") != "1" or not worker.startswith("gw"):
        return
    cpus = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpus[int(worker[2:]) % len(cpus)]})


def _worker_domain_range() -> None:
    """Under pytest-xdist, give each worker its own slice of the domain IDs (graphs of two workers
    must never share a domain); subprocesses inherit it through the environment."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not worker.startswith("gw") or RANGE_VARIABLE in os.environ:
        return
    n = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    k = int(worker[2:]) % n  # (a worker that replaces a crashed one, gw2 of two, takes its slice)
    lo, hi = DOMAIN_RANGE
    size = (hi - lo + 1) // n
    os.environ[RANGE_VARIABLE] = f"{lo + k * size}-{lo + (k + 1) * size - 1}"


_worker_domain_range()
_pin_worker()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Set the ``realtime`` / ``exclusive`` markers from the module lists; then put the ``slow``
    tests first, last-collected first (the longest, the tutorial's, is collected last), the rest
    in collection order. pytest-xdist's load scheduler deals the first quarter of the tests out
    in order, so the long ones start at once on both workers instead of at the end on one of
    them (the tutorial's minute, collected last, left the other worker idle for about as long)."""
    for item in items:
        name = item.path.name
        if item.get_closest_marker("load_tolerant") is not None:
            continue
        if name in EXCLUSIVE_MODULES:
            item.add_marker(pytest.mark.exclusive)
        if name in REALTIME_MODULES or item.get_closest_marker("exclusive") is not None:
            item.add_marker(pytest.mark.realtime)
    slow = [item for item in items if item.get_closest_marker("slow") is not None]
    rest = [item for item in items if item.get_closest_marker("slow") is None]
    items[:] = slow[::-1] + rest


@pytest.fixture(scope="session", autouse=True)
def _shared_memory_left_as_found() -> Iterator[None]:
    """The Fast DDS segments of the processes the tests kill are removed when the session ends
    (set up before the fork server, so torn down after it: every node process has exited)."""
    from pneumatic_control.harness import shm

    before = shm.segment_names()
    yield
    shm.remove_zombie_segments(before)


@pytest.fixture(scope="session", autouse=True)
def _fork_server() -> Iterator[object]:
    if os.environ.get("PNEUMATIC_TEST_FORK", "1") == "0":
        yield None
        return
    from pneumatic_control.harness import forkserver

    with forkserver.ForkServer() as server, forkserver.use(server):
        yield server


@pytest.fixture
def domain_id() -> int:
    """A fresh ROS domain for this test."""
    return pick_domain_id()


@pytest.fixture
def ros_context(domain_id: int) -> Iterator[object]:
    """An initialised rclpy context on ``domain_id`` (shut down afterwards)."""
    import rclpy
    from rclpy.context import Context

    # rclpy.init(context=ctx) without its logging set-up (a context other than the default one
    # installs no signal handlers either): with it, the teardown's try_shutdown hung once in CI
    # inside rclpy_logging_fini (2026-12-24, a realtime test on one worker, every thread of the
    # worker idle). Node loggers still print to the console through rcutils.
    ctx = Context()
    ctx.init(domain_id=domain_id, initialize_logging=False)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
