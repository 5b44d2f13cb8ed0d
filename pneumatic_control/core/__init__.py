"""The pure control core: no rclpy, numba kernels shared with the nodes.

Modules: :mod:`.model` (design model, R1..R3 of Eq. 10), :mod:`.eso` (observer, Eq. 12),
:mod:`.controllers` (BSMC Eq. 25, PID, presets), :mod:`.trajectories` (references),
:mod:`.scenarios` (the paper's cases), :mod:`.metrics` (Eqs. 33-35), :mod:`.simulate` (offline
closed loop at 200 Hz), :mod:`.stack` (observer + supply + adaptation + guard + controller, one
sample at a time: what the nodes run), :mod:`.tuning` (gain search on the batch simulator).

The names most scripts need are importable from here directly::

    from pneumatic_control.core import get_scenario, simulate, ControlStack, make_controller, ESO, DesignModel
"""
from __future__ import annotations

from typing import Any

#: Public name -> module that defines it (imported on first use: importing the package stays cheap).
_EXPORTS = {
    "DesignModel": "model", "ESO": "eso", "make_controller": "controllers", "BSMC": "controllers",
    "PID": "controllers", "resolve_gains": "controllers", "get_scenario": "scenarios",
    "SCENARIO_NAMES": "scenarios", "Scenario": "scenarios", "tracking_metrics": "metrics",
    "simulate": "simulate", "simulate_batch": "simulate", "SimResult": "simulate", "tune": "tuning",
    "ControlStack": "stack", "ObserverHalf": "stack", "ControllerHalf": "stack",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'pneumatic_control.core' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"pneumatic_control.core.{mod}"), name)
