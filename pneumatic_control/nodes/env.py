"""Environment for processes that start ROS nodes from this package's tools.

DDS discovery stays on this host unless told otherwise: the harness, the recorder and the tests
start every ROS process with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and their own
``ROS_DOMAIN_ID``, so parallel runs do not see each other. Nodes themselves hard-code nothing:
started by hand on a real network they discover peers as usual.
"""
from __future__ import annotations

import os
import random
from typing import Mapping

#: Domain IDs the tools pick from (0 is left to the user's own graph; <= 101 keeps ports valid).
DOMAIN_RANGE = (1, 101)


#: Environment variable that narrows :data:`DOMAIN_RANGE` (``LO-HI``, inclusive): runners that start
#: graphs side by side (test workers, CI jobs on one host) give each its own range.
RANGE_VARIABLE = "PNEUMATIC_DOMAIN_RANGE"


def domain_range(environ: Mapping[str, str] | None = None) -> tuple[int, int]:
    """The domain IDs to pick from: ``$PNEUMATIC_DOMAIN_RANGE`` if set, else :data:`DOMAIN_RANGE`.

    Raises:
        ValueError: the variable is not ``LO-HI`` with integers inside :data:`DOMAIN_RANGE`.
    """
    text = (os.environ if environ is None else environ).get(RANGE_VARIABLE, "").strip()
    if not text:
        return DOMAIN_RANGE
    try:
        lo, hi = (int(v) for v in text.split("-"))
    except ValueError:
        raise ValueError(f"{RANGE_VARIABLE} must be LO-HI (two integers), got {text!r}") from None
    if not DOMAIN_RANGE[0] <= lo <= hi <= DOMAIN_RANGE[1]:
        raise ValueError(f"{RANGE_VARIABLE} must lie within {DOMAIN_RANGE[0]}-{DOMAIN_RANGE[1]}, got {text!r}")
    return lo, hi


def pick_domain_id(rng: random.Random | None = None) -> int:
    """A random domain ID in :func:`domain_range` (a new one per harness run)."""
    r = rng or random.SystemRandom()
    return r.randint(*domain_range())


def isolated_env(domain_id: int | None = None, *, base: Mapping[str, str] | None = None,
                 localhost_only: bool = True) -> dict[str, str]:
    """Environment for a child process that starts ROS nodes.

    Args:
        domain_id: ``ROS_DOMAIN_ID``; picked at random when None.
        base: environment to start from (default: ``os.environ``).
        localhost_only: set ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
    """
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(pick_domain_id() if domain_id is None else int(domain_id))
    if localhost_only:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


def apply_isolated_env(domain_id: int | None = None) -> int:
    """Put this process itself on an isolated domain (before ``rclpy.init``); returns the ID."""
    env = isolated_env(domain_id)
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    return int(env["ROS_DOMAIN_ID"])
