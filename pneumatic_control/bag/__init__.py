"""Recording, replay, recovery and offline analysis of rosbag2 MCAP bags.

Modules: :mod:`.format` (what a bag is on disk), :mod:`.writer` (MCAP + metadata.yaml writer with a
writer thread), :mod:`.reader` (checked reading, damage reports), :mod:`.recorder` (the recording
node, ``python -m pneumatic_control.bag.recorder``), :mod:`.recover` (rebuild a bag after a crash),
:mod:`.replay` (publish a bag with its timing), :mod:`.analyze` (metrics and observer re-run from a
bag). See docs/BAGS.md.
"""
from __future__ import annotations
