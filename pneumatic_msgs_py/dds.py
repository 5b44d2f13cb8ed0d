"""The DDS setting the topics' QoS cannot carry: the reliable writers' heartbeat period.

A reliable reader delivers its samples in order. When one sample does not reach it at the
transport (its process was stopped or starved of CPU while the writer went on: a shared-memory
port or socket buffer overflowed), it holds every later sample until it learns what it missed,
which it does from the writer's next *heartbeat*; only then does it ask for the repair. Fast DDS
sends a heartbeat every 3 s by default, so such a reader got nothing for up to 3 s (measured here:
a reader stopped 1.5 s resumed, took what its buffers held, then waited 2.67 s for new samples; in
lockstep, where the loop waits for every sample, that is a loop stalled for seconds). With a
heartbeat every :data:`HEARTBEAT_PERIOD_S` the same reader had new samples at once.

Fast DDS takes that period from an XML profile only (not from ROS QoS): :func:`use_profile` points
``FASTRTPS_DEFAULT_PROFILES_FILE`` at the package's profile (``fastdds_profiles.xml``: the default
data-writer profile, nothing else changed) before ``rclpy.init``, unless the environment names
a profiles file of the user's already (then that file rules; set ``heartbeatPeriod`` in it: see docs/ROS.md) or another RMW implementation is chosen.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping

#: s between two heartbeats of every reliable writer of the package's processes.
HEARTBEAT_PERIOD_S = 0.05
#: The environment variable Fast DDS 2.x reads its XML profiles from.
PROFILES_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: The package's profile (installed next to this module).
PROFILES_FILE = Path(__file__).with_name("fastdds_profiles.xml")


def use_profile(env: MutableMapping[str, str] | None = None) -> str | None:
    """Before ``rclpy.init`` of this process (``env`` = ``os.environ``) or in a child's environment:
    use the package's Fast DDS profile if nothing else is chosen.

    Returns the profiles file now in effect (the user's, or the package's), or None when the RMW
    implementation is not Fast DDS (``RMW_IMPLEMENTATION`` set to another one)."""
    env = os.environ if env is None else env
    rmw = env.get("RMW_IMPLEMENTATION", "")
    if rmw and rmw != "rmw_fastrtps_cpp":
        return None
    if env.get(PROFILES_ENV):
        return env[PROFILES_ENV]
    env[PROFILES_ENV] = str(PROFILES_FILE)
    return env[PROFILES_ENV]
