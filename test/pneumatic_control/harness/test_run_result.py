"""What a graph run reports about its nodes' settings."""
from __future__ import annotations

import dataclasses

from pneumatic_control.core import adaptation
from pneumatic_control.harness.graph import RunResult, _adaptation


def test_the_run_results_adaptation_default_is_the_nodes():
    """The harness does not import the numba core for a default; its literal must equal it."""
    field = next(f for f in dataclasses.fields(RunResult) if f.name == "adaptation")
    assert field.default == adaptation.DEFAULT


class _Plan:
    def __init__(self, eso: dict) -> None:
        self.node_params = {"eso_node": eso}


def test_a_runs_adaptation_is_eso_nodes_parameter_or_the_default():
    assert _adaptation(_Plan({})) is adaptation.DEFAULT
    assert _adaptation(_Plan({"adaptation": False})) is False
    assert _adaptation(_Plan({"adaptation": True})) is True
