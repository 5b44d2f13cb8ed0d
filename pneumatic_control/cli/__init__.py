"""The ``pneumatic`` command line: :mod:`.main` (entry point), :mod:`.sim` (simulate, compare,
tune), :mod:`.run` (the ROS graph headless), :mod:`.bag` (record, replay, analyze, recover),
:mod:`.plotting` (the paper's figures)."""
from __future__ import annotations

from pneumatic_control.cli.main import main

__all__ = ["main"]
