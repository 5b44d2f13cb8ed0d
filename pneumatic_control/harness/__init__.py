"""The graph run headless from Python (``run_graph``), as ``ros2 launch`` would start it.

Modules: :mod:`.graph` (``run_graph`` and its result), :mod:`.monitor` (the in-process reader of
every topic), :mod:`.processes` (start/stop of node processes), :mod:`.run_metrics` (tracking and
loop-timing metrics of a run, shared with ``pneumatic analyze``).
"""
from __future__ import annotations

from pneumatic_control.harness.graph import (
    NODE_MODULES, GraphError, NodeExit, RunResult, TopicStats, run_graph)

__all__ = ["GraphError", "NODE_MODULES", "NodeExit", "RunResult", "TopicStats", "run_graph"]
