"""Node executables with bad input: one line on stderr, exit status 2, no traceback; and the
shipped params files load."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from pneumatic_control.harness import forkserver
import yaml

from rostest_helpers import REPO, node_cmd

pytestmark = pytest.mark.ros

CONFIG = REPO / "config"
PLANT = "pneumatic_sim.nodes.plant_node"
CONTROLLER = "pneumatic_control.nodes.controller_node"
ESO = "pneumatic_control.nodes.eso_node"


def _run(cmd: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return forkserver.run(cmd, env=env, capture_output=True, text=True, timeout=60)


def _bad_yaml(tmp: Path) -> str:
    p = tmp / "bad.yaml"
    p.write_text("controller_node:\n  ros__parameters:\n    bsmc: [1, 2\n")
    return str(p)


def _bad_layout(tmp: Path) -> str:
    p = tmp / "layout.yaml"
    p.write_text("controller_node:\n  k3: 80.0\n")
    return str(p)


def _empty_value(tmp: Path) -> str:
    p = tmp / "empty.yaml"
    p.write_text("controller_node:\n  ros__parameters:\n    controller:\n")
    return str(p)


@pytest.mark.parametrize("module, args, match", [
    (CONTROLLER, ["-p", "controller:=lqr"], "controller = 'lqr' is not one of: bsmc, pid"),
    (CONTROLLER, ["-p", "bsmc.k3:=-5.0"], "bsmc.k3 out of range"),
    (CONTROLLER, ["-p", "controller:=pid", "-p", "pid.derivative_filter:=0.0"], "pid.derivative_filter out of range"),
    (PLANT, ["-p", "supply_pressure:=5e9"], "supply_pressure out of range"),
    (PLANT, ["-p", "use_sim_time:=true"], "plant_node is the clock source of the graph"),
    (ESO, ["-p", "case:=case9"], "case = 'case9' is not one of"),
    (CONTROLLER, ["--params-file", _bad_yaml], "not valid YAML at line 4"),
    (CONTROLLER, ["--params-file", _bad_layout], "a value outside ros__parameters"),
    (CONTROLLER, ["--params-file", _empty_value], "controller: no value"),
    (PLANT, ["--params-file", lambda tmp: str(tmp / "missing.yaml")], "no such file"),
    (ESO, ["-p", "rt_priority:=100"], "rt_priority out of range"),
    (ESO, ["-p", "rt_priority:=high"], "parameter rt_priority must be an integer, got 'high'"),
    (CONTROLLER, ["-p", "cpu_affinity:=0;1"], "cpu_affinity '0;1' is not a CPU list like '0', '0,1' or '0-3'"),
    (PLANT, ["-p", "cpu_affinity:=0,4096"], "cpu_affinity '0,4096': CPU 4096 not present"),
])
def test_bad_input_exits_with_one_line(node_env, tmp_path, module, args, match):
    args = [a(tmp_path) if callable(a) else a for a in args]
    r = _run(node_cmd(module, *args), node_env)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1, r.stderr
    assert match in lines[0], lines[0]
    assert "Traceback" not in r.stderr + r.stdout


@pytest.mark.parametrize("path", sorted(CONFIG.glob("case_*.yaml")), ids=lambda p: p.name)
def test_shipped_params_files_are_taken(ros_context, path):
    """Each case file, given as --params-file, sets the case and the plant of every node."""
    import rclpy
    from rclpy.context import Context

    from pneumatic_control.nodes.controller_node import ControllerNode
    from pneumatic_control.core.scenarios import get_scenario
    from pneumatic_sim.nodes.plant_node import PlantNode

    doc = yaml.safe_load(path.read_text())
    case = doc["/**"]["ros__parameters"]["case"]
    ctx = Context()
    rclpy.init(context=ctx, args=["x", "--ros-args", "-r", "__ns:=/cyl_a", "--params-file", str(path)],
               domain_id=int(ros_context.get_domain_id()))
    try:
        plant = PlantNode(context=ctx)
        ctl = ControllerNode(context=ctx)
        sc = get_scenario(case)
        assert plant.get_namespace() == "/cyl_a"
        assert plant.get_parameter("case").value == sc.name == ctl.get_parameter("case").value
        for f in ("supply_pressure", "load_force", "disturbance_amplitude", "disturbance_frequency"):
            assert getattr(plant.plant.params, f) == getattr(sc.plant, f), f
        assert ctl.get_parameter("preset").value == sc.controller_preset
        plant.destroy_node()
        ctl.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.parametrize("path", sorted(CONFIG.glob("case_*.yaml")), ids=lambda p: p.name)
def test_params_files_match_the_scenarios(path):
    from pneumatic_control.core.scenarios import get_scenario

    doc = yaml.safe_load(path.read_text())
    sc = get_scenario(doc["/**"]["ros__parameters"]["case"])
    assert path.name == f"case_{sc.name}.yaml"
    plant = doc["/**/plant_node"]["ros__parameters"]
    for k, v in plant.items():
        if k not in ("rate_hz", "seed"):
            assert v == pytest.approx(getattr(sc.plant, k)), k
    for node in ("/**/eso_node", "/**/controller_node"):
        assert doc[node]["ros__parameters"]["preset"] == sc.controller_preset


@pytest.mark.parametrize("composed", [False, True], ids=["separate", "composed"])
@pytest.mark.parametrize("law", ["pid", "bsmc"])
def test_run_graphs_law_outranks_a_params_file(ros_context, tmp_path, composed, law):
    """`run_graph(..., params_file=...)` with a case file, whose controller node entry names the
    BSMC: the controller node gets the law asked for (the harness's own entries come after it;
    a ``-p`` would lose to the file's, as rcl ranks them)."""
    import rclpy
    from rclpy.context import Context

    from pneumatic_control.harness.graph import _node_commands, _plan
    from pneumatic_control.nodes.controller_node import ControllerNode

    plan = _plan("3", law, duration=1.0, seed=0, preset=None, rate_hz=200.0, namespace="/cyl_a", params=None,
                 params_file=str(CONFIG / "case_3.yaml"), recording=False, env={"ROS_DOMAIN_ID": "0"}, domain_id=None,
                 start_delay=0.0, python="python3", rt_priority=None, composed=composed)
    cmd = _node_commands(plan, tmp_path)["graph_node" if composed else "controller_node"]
    ctx = Context()
    rclpy.init(context=ctx, args=["x", *cmd[cmd.index("--ros-args"):]], domain_id=int(ros_context.get_domain_id()))
    try:
        node = ControllerNode(context=ctx)
        assert (node.get_namespace(), node.get_parameter("controller").value) == ("/cyl_a", law)
        assert node.get_parameter("case").value == "3"
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
