"""PNEUMATIC_PROFILE: a real composed graph writes where its 200 Hz loop spent its time."""
from __future__ import annotations

import json

import pytest

from pneumatic_control.harness import run_graph
from pneumatic_control.nodes.profiling import PROFILE_ENV
from rostest_helpers import child_env

pytestmark = pytest.mark.ros


@pytest.mark.parametrize("composed", [True, False])
def test_each_node_process_writes_its_profile(domain_id, tmp_path, composed):
    env = child_env(domain_id)
    env[PROFILE_ENV] = str(tmp_path / "prof")
    res = run_graph("1", "bsmc", duration=1.5, lockstep=True, composed=composed, env=env, log_dir=tmp_path / "logs")
    assert res.clean_stop
    files = sorted((tmp_path / "prof").glob("*.json"))
    assert len(files) == (1 if composed else 4), files
    nodes = {}
    for f in files:
        rep = json.loads(f.read_text())
        assert rep["loop_thread_cpu_s"] > 0 and rep["executor_thread_cpu_s"] >= 0
        nodes.update(rep["nodes"])
    for node in ("plant_node", "eso_node", "reference_node", "controller_node"):
        assert nodes[node]["compute"] > 0 and nodes[node]["callback"] > 0 and nodes[node]["encode"] > 0, nodes
