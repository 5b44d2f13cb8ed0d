"""Startup typos are not silent (issue 7 point 8): an override or params-file key that the node
does not declare, or a params file with no section for the node, gets one line naming it and the
nearest declared name; with ``strict_parameters`` the node refuses to start (exit status 2)."""
from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest

from pneumatic_control.harness import forkserver
from rostest_helpers import REPO, node_cmd

pytestmark = pytest.mark.ros

PLANT = "pneumatic_sim.nodes.plant_node"
CONTROLLER = "pneumatic_control.nodes.controller_node"


def _file(tmp: Path, text: str) -> str:
    p = tmp / "params.yaml"
    p.write_text(text)
    return str(p)


CASES = [
    (PLANT, lambda t: ["-p", "supply_presure:=3e6"],
     "parameter 'supply_presure' is not a parameter of /plant_node (did you mean 'supply_pressure'?)"),
    (PLANT, lambda t: ["--params-file", _file(t, "/**/plant_node:\n  ros__parameters:\n    lod_force: 80.0\n")],
     "parameter 'lod_force' is not a parameter of /plant_node (did you mean 'load_force'?)"),
    (PLANT, lambda t: ["--params-file", _file(t, "/**/plantnode:\n  ros__parameters:\n    load_force: 80.0\n")],
     "has no section for /plant_node (sections: /**/plantnode); did you mean '/**/plantnode'?"),
    (CONTROLLER, lambda t: ["-p", "bsmc.k33:=80.0"],
     "parameter 'bsmc.k33' is not a parameter of /controller_node (did you mean 'bsmc.k3'?)"),
]


@pytest.mark.parametrize("module, args, line", CASES)
def test_strict_parameters_refuse_a_typo(node_env, tmp_path, module, args, line):
    r = forkserver.run(node_cmd(module, *args(tmp_path), "-p", "strict_parameters:=true"), env=node_env,
                       capture_output=True, text=True, timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, r.stderr
    assert lines == [f"{module.rsplit('.', 1)[-1]}: error: " + lines[0].split(": error: ", 1)[-1]], r.stderr
    assert line in lines[0], lines[0]


@pytest.mark.parametrize("module, args, line", CASES[:1] + CASES[2:3])
def test_without_strict_a_typo_is_one_warning_and_the_node_runs(node_env, tmp_path, module, args, line):
    p = forkserver.popen(node_cmd(module, *args(tmp_path)), env=node_env, stderr=subprocess.PIPE,
                         stdout=subprocess.DEVNULL, text=True)
    try:
        first = p.stderr.readline()
        assert "warning: " in first and line in first, first
        time.sleep(0.5)  # (it keeps running: the warning is not an error)
        assert p.poll() is None
    finally:
        p.send_signal(signal.SIGINT)
        rest = p.communicate(timeout=30)[1]
    assert p.returncode == 0 and "Traceback" not in rest


def _wait_diagnostics(ctx, name: str, proc, timeout: float = 60.0) -> list:
    """The /diagnostics statuses of node ``name`` once it reports (it is up and running)."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from pneumatic_msgs_py import topics as tp

    node = Node("diag_listener", context=ctx)
    got: list = []
    node.create_subscription(tp.DIAGNOSTICS.msg_type, tp.DIAGNOSTICS.name,
                             lambda m: got.extend(s for s in m.status if s.name.startswith(name + ":")),
                             tp.DIAGNOSTICS.qos)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        deadline = time.monotonic() + timeout
        while not got and time.monotonic() < deadline and proc.poll() is None:
            ex.spin_once(timeout_sec=0.05)
        return got
    finally:
        ex.shutdown()
        node.destroy_node()


def test_the_other_controllers_gains_and_the_shipped_files_are_not_typos(ros_context, node_env):
    """pid.* gains given to a BSMC controller are known (inactive), and the shipped case files
    have a section for every node: with strict_parameters it starts and reports on /diagnostics."""
    p = forkserver.popen(node_cmd(CONTROLLER, "-p", "pid.kp:=100.0", "-p", "strict_parameters:=true",
                                  "--params-file", str(REPO / "config" / "case_1.yaml")),
                         env=node_env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        statuses = _wait_diagnostics(ros_context, "/controller_node", p)
        assert statuses, p.poll()
        assert {s.name for s in statuses} <= {"/controller_node: inputs", "/controller_node: control"}
        assert all(s.hardware_id for s in statuses)
    finally:
        p.send_signal(signal.SIGINT)
        err = p.communicate(timeout=30)[1]
    assert p.returncode == 0 and "not a parameter" not in err, err
