"""``pneumatic run --rt-priority N --cpu-affinity LIST``: bad values are one line and exit status 2;
good ones reach every node as its ``rt_priority`` / ``cpu_affinity`` parameters (separate
processes: ``-p``; composed: the graph_node params file)."""
from __future__ import annotations

import subprocess
from pathlib import Path
import sys

import pytest
import yaml

from pneumatic_control.errors import UsageError
from pneumatic_control.harness import forkserver
from pneumatic_control.harness.graph import _node_commands, _plan
from pneumatic_control.nodes.realtime import present_cpus

NODES = ("plant_node", "eso_node", "reference_node", "controller_node")
ABSENT = max(present_cpus()) + 1


def run(*args: str) -> subprocess.CompletedProcess:
    return forkserver.run([sys.executable, "-m", "pneumatic_control.cli", "run", *args],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args, message", [
    (("--rt-priority", "100"), "argument --rt-priority: must be in 0..99 (0 = normal scheduler), got 100"),
    (("--rt-priority", "-1"), "argument --rt-priority: must be in 0..99 (0 = normal scheduler), got -1"),
    (("--rt-priority", "high"), "argument --rt-priority: 'high' is not an integer"),
    (("--cpu-affinity", "0;1"), "argument --cpu-affinity: '0;1' is not a CPU list like '0', '0,1' or '0-3'"),
    (("--cpu-affinity", "1-0"), "argument --cpu-affinity: '1-0': the range 1-0 is empty (write low-high)"),
    (("--cpu-affinity", f"0,{ABSENT}"), f"argument --cpu-affinity: '0,{ABSENT}': CPU {ABSENT} not present"),
])
def test_bad_realtime_arguments_one_line_exit_2(args, message):
    r = run(*args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert lines[-1].startswith("pneumatic run: error: ") and message in lines[-1], r.stderr
    assert "Traceback" not in r.stderr


def test_help_says_the_meaning_and_the_capability():
    r = run("--help")
    text = " ".join(r.stdout.split())
    assert r.returncode == 0
    assert "SCHED_FIFO priority 1-99" in text and "root or CAP_SYS_NICE" in text and "0, 0,1 or 0-1" in text


def _plan_with(tmp_path, **kw):
    return _plan("1", "bsmc", duration=1.0, seed=0, preset=None, rate_hz=200.0, namespace="/", params=None,
                 params_file=None, recording=False, env=None, domain_id=None, start_delay=0.0,
                 python=sys.executable, **kw)


@pytest.mark.parametrize("composed", [False, True])
def test_the_values_reach_every_node_as_parameters(tmp_path, composed):
    plan = _plan_with(tmp_path, rt_priority=10, cpu_affinity="0", composed=composed)
    cmds = _node_commands(plan, tmp_path)
    assert set(cmds) == ({"graph_node"} if composed else set(NODES))
    got = {}
    for cmd in cmds.values():  # (every node's own entries, in a params file of its process)
        for path in (cmd[i + 1] for i, a in enumerate(cmd) if a == "--params-file"):
            doc = yaml.safe_load(Path(path).read_text())
            got.update({k.removeprefix("/**/"): v["ros__parameters"] for k, v in doc.items()})
    assert set(got) == set(NODES)
    for name in NODES:
        assert (got[name]["rt_priority"], str(got[name]["cpu_affinity"])) == (10, "0"), name


def test_the_defaults_add_no_parameter(tmp_path):
    plan = _plan_with(tmp_path, rt_priority=None)
    assert not any("rt_priority" in p or "cpu_affinity" in p for p in plan.node_params.values())


@pytest.mark.parametrize("kw, match", [
    ({"rt_priority": 100}, r"rt_priority = 100 is above its range \[0, 99\]"),
    ({"rt_priority": 10, "cpu_affinity": "x"}, "cpu_affinity 'x' is not a CPU list"),
    ({"rt_priority": 0, "cpu_affinity": str(ABSENT)}, f"CPU {ABSENT} not present"),
])
def test_run_graph_refuses_bad_values(tmp_path, kw, match):
    with pytest.raises(UsageError, match=match):
        _plan_with(tmp_path, **kw)


@pytest.mark.parametrize("args, composed", [([], True), (["--composed"], True), (["--separate"], False)])
def test_run_is_composed_by_default_and_separate_one_option_away(args, composed):
    from pneumatic_control.cli.main import build_parser

    assert build_parser().parse_args(["run", *args]).composed is composed


def test_run_refuses_composed_and_separate_together():
    res = run("--composed", "--separate")
    assert res.returncode == 2 and "not allowed with argument" in res.stderr
