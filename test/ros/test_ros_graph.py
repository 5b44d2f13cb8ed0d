"""The whole graph as separate processes over Fast DDS in real time (pneumatic_control.harness):
topic types and rates, nothing lost, loop timing, every published value exactly what the core
computes from that node's inputs (graph_checks.py), clean SIGINT stop, two graphs side by side in
namespaces. Tracking figures are asserted on simulated time (test_ros_lockstep.py)."""
from __future__ import annotations

import threading

import pytest

from pneumatic_control.harness import run_graph
from pneumatic_msgs_py import topics as tp
from graph_checks import COMMAND_TOL, TOL, command_error, estimate_check, reference_error
from rostest_helpers import child_env

pytestmark = pytest.mark.ros

DURATION = 3.0  # s of plant time per run
PUBLISHERS = {"measurement": "plant_node", "plant/truth": "plant_node", "plant/timing": "plant_node",
              "estimate": "eso_node", "reference": "reference_node", "valve_command": "controller_node",
              "controller/diagnostics": "controller_node"}


def _logs(res) -> str:
    return "\n".join(f"--- {node.name}\n" + open(node.log).read()[-2000:] for node in res.nodes)


def _check_run(res, controller: str, n: int) -> None:
    # every node stopped on SIGINT, within 2 s, status 0, no traceback in its output
    for node in res.nodes:
        assert node.signal == "SIGINT" and node.returncode == 0, node
        assert node.stop_s < 2.0, node
        assert not node.traceback, open(node.log).read()
    # each topic: the contract's type, its publisher, every sample, about 200 Hz
    eso_restarts, eso_error = estimate_check(res) if controller == "bsmc" else (1, 0.0)
    restarted = eso_restarts > 1  # eso_node restarted after a gap in its input
    for name, pub in PUBLISHERS.items():
        st = res.topics[name]
        assert st.type_names == [tp.TOPICS_BY_NAME[name].type_name], st
        assert st.publishers == [pub], st
        if pub == "plant_node" or not restarted:  # nothing lost: every sample answered once
            assert st.count == n, (st, _logs(res))
        else:  # a node stopped by the host for > 0.5 s (its 100-sample history) restarts from
            # the newest sample and says so (its estimate starts again at rest)
            assert st.count < n, st
        assert st.rate_hz == pytest.approx(200.0, rel=0.05), st
    assert res.timing["missing_samples"] == 0
    assert res.timing["lost_commands"] == 0, _logs(res)
    assert res.timing["rate_hz"] == pytest.approx(200.0, rel=0.02)
    # timing: the median is the graph's own cost (four processes: 0.7 ms in a fast hour of this
    # VM, 1.3-2.1 ms in a slow one, 3.1 ms once in a CI run of a slow hour; the bound catches a
    # loop that waits a period per hop, not the VM's speed); the tail is the host's (a bare
    # sleep loop on the development VM is > 2.5 ms late on 0.25-1.7 % of its wake-ups, and the
    # four-process BSMC graph alone had 1-6.2 % of its commands late in slow hours). A loop that
    # waits a period per hop makes every command late; the bound is a quarter, not the hour's
    # share (docs/ROS.md has the measured shares, with the bare loop beside them)
    assert res.timing["latency_p50_ms"] < 5.0, res.timing
    assert res.timing["late_fraction"] < 0.25, res.timing
    diag = res.samples["controller/diagnostics"]
    flow_gain = ((tp.FLOW_GAIN_FIELD[0], tp.FRICTION_FIELD[0])  # (the default)
                 if controller == "bsmc" and res.adaptation else ())
    assert tuple(diag[0][1]) == tuple(f for f, _ in tp.DIAGNOSTIC_FIELDS[controller]) + flow_gain
    # values, whatever the timing: each node published what the core computes from its inputs
    assert reference_error(res) <= TOL, "reference is not the case's trajectory at the measurement's time"
    assert eso_error <= TOL, "estimate is not the case's ESO on the measurements"
    assert command_error(res) <= COMMAND_TOL, "valve command is not the controller's law on its inputs"


@pytest.mark.parametrize("controller", ["bsmc", "pid"])
def test_graph_tracks_case_1(domain_id, controller, tmp_path):
    """Real time: timing within bounds, nothing lost, and every published value exact. How well
    it tracks is not asserted here: it depends on how late commands were; on simulated time a
    graph run equals the offline loop (test_ros_lockstep.py)."""
    res = run_graph("1", controller, duration=DURATION, seed=3, env=child_env(domain_id), log_dir=tmp_path)
    n = int(DURATION * 200)
    _check_run(res, controller, n)
    assert len(res.arrays["t"]) == n  # every sample has its measurement, reference and command


def test_two_graphs_side_by_side_in_namespaces(domain_id):
    """Two cylinders on one domain: /cyl_a (BSMC, case 1) and /cyl_b (PID, case 4) do not mix."""
    env = child_env(domain_id)
    out: dict[str, object] = {}

    def run(ns: str, case: str, ctl: str) -> None:
        try:
            out[ns] = run_graph(case, ctl, duration=2.0, namespace=ns, env=env, seed=1)
        except BaseException as exc:  # reported below
            out[ns] = exc

    threads = [threading.Thread(target=run, args=a) for a in (("/cyl_a", "1", "bsmc"), ("/cyl_b", "4", "pid"))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    for ns, case, ctl in (("/cyl_a", "1", "bsmc"), ("/cyl_b", "4", "pid")):
        res = out[ns]
        assert not isinstance(res, BaseException), res
        assert res.topics["measurement"].name == f"{ns}/measurement"
        assert res.topics["valve_command"].publishers == ["controller_node"]  # one per namespace
        assert res.topics["measurement"].count == 400  # nothing from the other cylinder
        assert res.clean_stop
        # each graph's nodes computed from their own inputs only, exactly (a mixed-up pair of
        # graphs fails by the whole reference); /clock is global, so this test stays on real time
        assert reference_error(res) <= TOL
        assert command_error(res) <= COMMAND_TOL
