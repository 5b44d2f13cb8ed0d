"""The whole graph as separate processes over Fast DDS (pneumatic_control.harness): topic types
and rates, BSMC and PID tracking, clean SIGINT stop, two graphs side by side in namespaces."""
from __future__ import annotations

import threading

import pytest

from pneumatic_control.harness import run_graph
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate
from pneumatic_msgs_py import topics as tp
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
    for name, pub in PUBLISHERS.items():
        st = res.topics[name]
        assert st.type_names == [tp.TOPICS_BY_NAME[name].type_name], st
        assert st.publishers == [pub], st
        if pub == "plant_node":  # the source: every sample reaches the harness
            assert st.count == n, st
        else:  # a node stopped by the host for > 0.5 s (its 100-sample history) restarts from
            # the newest sample; seen once on the development VM (estimate 564 of 600)
            assert st.count >= 0.9 * n, (st, _logs(res))
        assert st.rate_hz == pytest.approx(200.0, rel=0.05), st
    assert res.timing["missing_samples"] == 0
    assert res.timing["rate_hz"] == pytest.approx(200.0, rel=0.02)
    # generous: the benchmark measures the real figure. The development VM stalls every process
    # (a bare sleep loop wakes > 10 ms late ~2 % of the time: bench_loop.py's baseline), and each
    # stall makes a run of commands late: 5 % late has been seen there.
    assert res.timing["late_fraction"] < 0.2
    diag = res.samples["controller/diagnostics"]
    assert tuple(diag[0][1]) == tuple(f for f, _ in tp.DIAGNOSTIC_FIELDS[controller])


@pytest.mark.parametrize("controller", ["bsmc", "pid"])
def test_graph_tracks_case_1(domain_id, controller, tmp_path):
    res = run_graph("1", controller, duration=DURATION, seed=3, env=child_env(domain_id), log_dir=tmp_path)
    n = int(DURATION * 200)
    _check_run(res, controller, n)
    offline = simulate(get_scenario("1"), controller, seed=3, duration=DURATION).metrics
    # same kernels and noise: only late commands or extrapolated references make them differ
    # (a wrong sign or a lost link would be 10-100x; the 20 s figure is in bench_loop.py)
    assert res.metrics["rmse_m"] <= 2.5 * offline["rmse_m"]
    assert res.metrics["max_error_m"] < 0.01  # tracks a 200 mm sine within 10 mm
    assert len(res.arrays["t"]) >= 0.9 * n  # samples with measurement, reference and command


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
        # tracks (a mixed-up pair of graphs is off by 10-100s of mm); 2 s runs of two graphs on 2
        # cores: one stall of the host is a large part of the run (6x the offline RMSE seen)
        offline = simulate(get_scenario(case), ctl, seed=1, duration=2.0).metrics
        assert res.metrics["rmse_m"] <= 10.0 * offline["rmse_m"]
        assert res.metrics["max_error_m"] < 0.02
