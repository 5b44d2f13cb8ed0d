"""The ``model_file`` parameter of eso_node and controller_node: the file is the design model;
a bad file is refused at startup with one line (exit status 2 from the executable)."""
from __future__ import annotations


import pytest

from pneumatic_control.harness import forkserver
from rclpy.parameter import Parameter

from pneumatic_control.core.model_file import write_model_file
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.nodes.controller_node import ControllerNode
from pneumatic_control.nodes.eso_node import EsoNode

from rostest_helpers import node_cmd

pytestmark = pytest.mark.ros


def _make(cls, ctx, **overrides):
    return cls(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


@pytest.fixture
def heavy_file(tmp_path):
    return write_model_file(tmp_path / "plant.yaml", get_scenario("1").plant.replace(mass=6.4, sonic_conductance=1.4e-8))


def test_model_file_is_the_design_model_of_both_nodes(ros_context, heavy_file):
    eso = _make(EsoNode, ros_context, model_file=str(heavy_file))
    ctl = _make(ControllerNode, ros_context, model_file=str(heavy_file))
    try:
        for model in (eso.eso.model, ctl.model):
            assert (model.params.mass, model.params.sonic_conductance) == (6.4, 1.4e-8)
        assert eso.describe_parameters(["model_file"])[0].read_only
    finally:
        eso.destroy_node()
        ctl.destroy_node()
    plain = _make(EsoNode, ros_context, case="3")
    try:
        assert plain.eso.model.params == get_scenario("3").plant  # '' = the case's plant
    finally:
        plain.destroy_node()


@pytest.mark.parametrize("cls", [EsoNode, ControllerNode])
def test_bad_model_file_is_refused(ros_context, tmp_path, cls):
    (tmp_path / "bad.yaml").write_text("parameters: {mas: 2.0}\n")
    with pytest.raises(ValueError, match=r"bad\.yaml: unknown plant parameter 'mas'; did you mean 'mass'\?"):
        _make(cls, ros_context, model_file=str(tmp_path / "bad.yaml"))


@pytest.mark.parametrize("module", ["pneumatic_control.nodes.eso_node", "pneumatic_control.nodes.controller_node"])
def test_executable_with_a_missing_model_file_exits_with_one_line(node_env, tmp_path, module):
    r = forkserver.run(node_cmd(module, "-p", f"model_file:={tmp_path / 'none.yaml'}"), env=node_env,
                       capture_output=True, text=True, timeout=60)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and "cannot read the model file" in lines[0], r.stderr
    assert "Traceback" not in r.stderr + r.stdout
