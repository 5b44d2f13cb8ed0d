"""Helpers of the ROS graph tests (imported by conftest.py and the tests)."""
from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # before any rclpy context starts

from pneumatic_control.nodes.env import isolated_env  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


def child_env(domain_id: int) -> dict[str, str]:
    """Environment of a node subprocess on ``domain_id`` (the package importable from the checkout)."""
    env = isolated_env(domain_id)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    return env


def node_cmd(module: str, *ros_args: str) -> list[str]:
    """``python -m module --ros-args ...`` with this interpreter."""
    return [sys.executable, "-m", module, *(("--ros-args", *ros_args) if ros_args else ())]
