"""launch/pneumatic.launch.py (launch / launch_ros are not on PyPI: what can be checked here is).

With launch_ros importable (a ROS 2 install) the file builds its LaunchDescription. Without it,
the file is parsed: its arguments and their choices, the executables it starts (installed by
setup.py) and every parameter it sets, which the node it goes to must declare. That the file is
installed in share/pneumatic_control/launch: test/ros/test_ros_run_install.py.
"""
from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
LAUNCH = REPO / "launch" / "pneumatic.launch.py"
ARGUMENTS = {"case", "controller", "namespace", "lockstep", "composed", "params_file", "rt_priority",
             "cpu_affinity"}


def _tree() -> ast.Module:
    return ast.parse(LAUNCH.read_text(), filename=str(LAUNCH))


def _calls(name: str) -> list[ast.Call]:
    return [n for n in ast.walk(_tree()) if isinstance(n, ast.Call)
            and getattr(n.func, "id", getattr(n.func, "attr", None)) == name]


def _kw(call: ast.Call, key: str) -> ast.AST | None:
    return next((k.value for k in call.keywords if k.arg == key), None)


def _assigned(name: str) -> ast.AST:
    for n in ast.walk(_tree()):
        if isinstance(n, ast.Assign) and any(getattr(t, "id", None) == name for t in n.targets):
            return n.value
    raise AssertionError(f"{name} is not assigned in {LAUNCH.name}")


def test_declares_the_arguments_with_the_packages_choices():
    from pneumatic_control.core.controllers import CONTROLLER_NAMES
    from pneumatic_control.core.scenarios import SCENARIO_NAMES

    args = {ast.literal_eval(c.args[0]): c for c in _calls("DeclareLaunchArgument")}
    assert set(args) == ARGUMENTS
    assert sorted(ast.literal_eval(_kw(args["case"], "choices"))) == sorted(SCENARIO_NAMES)
    assert sorted(ast.literal_eval(_kw(args["controller"], "choices"))) == sorted(CONTROLLER_NAMES)
    assert ast.literal_eval(_kw(args["lockstep"], "default_value")) == "false"
    assert ast.literal_eval(_kw(args["composed"], "default_value")) == "true"  # (as `pneumatic run`)
    assert ast.literal_eval(_kw(args["rt_priority"], "default_value")) == "0"
    assert ast.literal_eval(_kw(args["cpu_affinity"], "default_value")) == ""
    for c in args.values():
        assert _kw(c, "description") is not None


def _shared_launch_configuration(name: str) -> str | None:
    """The launch argument a ``shared`` parameter takes (``ParameterValue(LaunchConfiguration(X))``)."""
    d = _assigned("shared")
    value = next(v for k, v in zip(d.keys, d.values) if k.value == name)
    inner = value.args[0] if isinstance(value, ast.Call) and value.args else None
    if isinstance(inner, ast.Call) and getattr(inner.func, "id", None) == "LaunchConfiguration":
        return ast.literal_eval(inner.args[0])
    return None


def test_every_node_gets_rt_priority_and_cpu_affinity_from_their_arguments():
    """In ``shared``: every separate node and the composed graph_node (``composed_params``) get them."""
    for name in ("rt_priority", "cpu_affinity"):
        assert _shared_launch_configuration(name) == name
    composed = _assigned("composed_params")
    assert "shared" in {n.id for n in ast.walk(composed) if isinstance(n, ast.Name)}
    separate = _assigned("separate")
    assert "shared" in {n.id for n in ast.walk(separate) if isinstance(n, ast.Name)}


def test_starts_installed_executables():
    setup = ast.parse((REPO / "setup.py").read_text())
    installed = next(ast.literal_eval(n.value) for n in ast.walk(setup) if isinstance(n, ast.Assign)
                     and any(getattr(t, "id", None) == "NODE_EXECUTABLES" for t in n.targets))
    exes = set(ast.literal_eval(_assigned("NODES"))) | {"graph_node"}
    assert exes <= set(installed), exes
    assert [ast.literal_eval(_kw(c, "executable")) for c in _calls("Node")
            if isinstance(_kw(c, "executable"), ast.Constant)] == ["graph_node"]


@pytest.mark.ros
def test_every_parameter_it_sets_is_declared_by_its_node(ros_context):
    from rclpy.parameter import Parameter

    from pneumatic_control.nodes.graph_node import NODE_CLASSES
    from pneumatic_control.nodes.params import PROCESS_PARAMETERS

    by_run_node = {s.name for s in PROCESS_PARAMETERS}  # (every executable declares these in run_node)

    shared = {k.value for k in _assigned("shared").keys}
    extra = {k.value: {kk.value for kk in v.keys} for k, v in zip(_assigned("extra").keys, _assigned("extra").values)}
    classes = {cls.__name__: cls for cls in NODE_CLASSES}
    by_node = {"plant_node": "PlantNode", "eso_node": "EsoNode", "reference_node": "ReferenceNode",
               "controller_node": "ControllerNode"}
    assert set(extra) == set(by_node)
    for node_name, cls_name in by_node.items():
        node = classes[cls_name](context=ros_context, parameter_overrides=[Parameter("case", value="1")])
        try:
            for name in (shared | extra[node_name]) - by_run_node:
                assert node.has_parameter(name), f"{node_name} has no parameter {name}"
            assert {"rt_priority", "cpu_affinity"} <= shared & by_run_node
        finally:
            node.destroy_node()


def test_builds_a_launch_description_where_launch_ros_is_installed():
    if importlib.util.find_spec("launch_ros") is None:
        pytest.skip("launch_ros is not installed here (not on PyPI); the file is checked by parsing")
    from launch import LaunchDescription

    spec = importlib.util.spec_from_file_location("pneumatic_launch", LAUNCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ld = mod.generate_launch_description()
    assert isinstance(ld, LaunchDescription)
    assert {a.name for a in ld.get_launch_arguments()} == ARGUMENTS
