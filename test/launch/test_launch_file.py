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

from test.launch.launch_eval import evaluated as _evaluated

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


WAITS = ("wait_for_subscribers", "first_sample_subscribers")
NODE_NAMES = ("plant_node", "eso_node", "reference_node", "controller_node")


def _nodes(started) -> dict[str, dict]:
    """Each node's parameters, of whichever executable runs it (graph_node runs all four)."""
    return {n: s.node_params(n) for s in started.values() for n in (NODE_NAMES if s.executable == "graph_node"
                                                                      else (s.executable,))}


@pytest.mark.parametrize("controller", ["bsmc", "pid"])
def test_a_lockstep_launch_of_separate_processes_waits_as_pneumatic_run_does(controller):
    """Each node's lockstep parameters as `run_graph(..., lockstep=True)` gives them, less the
    harness's monitor (the one reader outside the graph without a recorder)."""
    from pneumatic_control.harness.graph import _plan

    plan = _plan("1", controller, duration=1.0, seed=0, preset=None, rate_hz=200.0, namespace="", params=None,
                 params_file=None, recording=False, env={"ROS_DOMAIN_ID": "0"}, domain_id=None,
                 start_delay=0.0, python="python3", rt_priority=None, lockstep=True)
    started = _evaluated(controller=controller, lockstep="true", composed="false")
    assert set(started) == set(NODE_NAMES)
    nodes = _nodes(started)
    for name in NODE_NAMES:
        want = {k: v - 1 if k in WAITS else v for k, v in plan.node_params[name].items()
                if k in (*WAITS, "clock", "use_sim_time", "exact_reference", "controller", "case")}
        got = {k: v for k, v in nodes[name].items() if k in want}
        assert got == want, name
    assert nodes["eso_node"]["first_sample_subscribers"] == int(controller == "bsmc")


@pytest.mark.parametrize("composed", ["true", "false"])
@pytest.mark.parametrize("controller", ["bsmc", "pid"])
def test_a_real_time_launch_waits_for_nothing(controller, composed):
    for name, params in _nodes(_evaluated(controller=controller, composed=composed)).items():
        assert {k: params[k] for k in WAITS if k in params} == {k: 0 for k in WAITS if k in params}, name
        assert params.get("clock", "realtime") == "realtime" and params.get("use_sim_time", False) is False


@pytest.mark.parametrize("controller, first", [("bsmc", 1), ("pid", 0)])
def test_a_composed_lockstep_launch_waits_where_every_output_has_a_reader(controller, first):
    started = _evaluated(controller=controller, lockstep="true")  # (composed: the default)
    assert list(started) == ["graph_node"]
    nodes = _nodes(started)
    assert nodes["plant_node"]["wait_for_subscribers"] == 3 and nodes["plant_node"]["clock"] == "lockstep"
    for name in ("eso_node", "reference_node", "controller_node"):
        assert nodes[name]["first_sample_subscribers"] == first and nodes[name]["use_sim_time"] is True


@pytest.mark.parametrize("composed", ["true", "false"])
@pytest.mark.parametrize("case, controller, law", [
    ("1", None, "bsmc"), ("1", "pid", "pid"), ("1", "bsmc", "bsmc"),
    ("ident", None, "pid"), ("ident", "bsmc", "bsmc"), ("3", "pid", "pid"),
])
def test_the_control_law_argument_outranks_the_case_file(case, controller, law, composed):
    """The case file names the case's law as the controller node's own entry; the launch's
    choice, another own entry after it, is the one the node gets (a dict's ``/**`` would lose)."""
    given = {"controller": controller} if controller else {}
    nodes = _nodes(_evaluated(case=case, composed=composed, **given))
    assert nodes["controller_node"]["controller"] == law
    assert nodes["controller_node"]["case"] == case


@pytest.mark.ros
@pytest.mark.parametrize("controller", ["pid", "bsmc"])
@pytest.mark.parametrize("with_template", [True, False], ids=["as-launched", "dict-only"])
def test_the_evaluators_ranking_is_rclpys(ros_context, tmp_path, controller, with_template):
    """The parameters rclpy gives a node from the launch's files, in order, equal the evaluator's:
    without the template the dict's law loses to the case file (the reason for the template)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    started = _evaluated(controller=controller, case="1", composed="false")["controller_node"]
    if not with_template:
        started.files = started.files[:1]
        started.params["controller"] = controller
    want = started.node_params("controller_node")
    ctx = Context()
    rclpy.init(context=ctx, args=["x", "--ros-args", *started.param_files(tmp_path)],
               domain_id=int(ros_context.get_domain_id()))
    try:
        node = Node("controller_node", context=ctx, automatically_declare_parameters_from_overrides=True)
        got = {name: node.get_parameter(name).value for name in want}
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert got == want
    assert got["controller"] == (controller if with_template else "bsmc")
