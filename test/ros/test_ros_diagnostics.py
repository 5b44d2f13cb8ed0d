"""Health on /diagnostics over DDS (issue 7 point 6): a controller that gets measurements but no
estimates says so (ERROR on /diagnostics, one WARN line in its log) instead of idling silently;
with the observer there, every node reports OK."""
from __future__ import annotations

import signal
import subprocess
import time

import pytest

from pneumatic_control.core.adaptation import FRICTION_REASONS, REASONS
from pneumatic_control.core.eso import DIVERGENCE_THRESHOLD

from pneumatic_control.harness import forkserver
from rostest_helpers import node_cmd
from pneumatic_msgs_py import topics as tp

pytestmark = pytest.mark.ros

ERROR, OK = bytes([2]), bytes([0])


def _collect(ctx, until, procs, timeout=90.0, seen_ok: set | None = None) -> dict:
    """Latest DiagnosticStatus per name (and, in ``seen_ok``, the names reported OK at least once
    after starting up), until ``until(latest)`` or the timeout."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    node = Node("diag_listener", context=ctx)
    latest: dict = {}
    node.create_subscription(tp.DIAGNOSTICS.msg_type, tp.DIAGNOSTICS.name,
                             lambda m: _take(m, latest, seen_ok), tp.DIAGNOSTICS.qos)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        deadline = time.monotonic() + timeout
        while not until(latest) and time.monotonic() < deadline:
            assert all(p.poll() is None for p in procs), [p.poll() for p in procs]
            ex.spin_once(timeout_sec=0.05)
        return latest
    finally:
        ex.shutdown()
        node.destroy_node()


def _take(msg, latest: dict, seen_ok: set | None) -> None:
    for s in msg.status:
        latest[s.name] = s
        if seen_ok is not None and s.level == OK and s.message != "Node starting up":
            seen_ok.add(s.name)


def _stop(procs) -> list[str]:
    outs = []
    for p in procs:
        p.send_signal(signal.SIGINT)
    for p in procs:
        outs.append(p.communicate(timeout=30)[1])
        assert p.returncode == 0, outs[-1][-1500:]
    return outs


def test_a_controller_without_estimates_says_so(ros_context, node_env):
    plant = forkserver.popen(node_cmd("pneumatic_sim.nodes.plant_node"), env=node_env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    ctl = forkserver.popen(node_cmd("pneumatic_control.nodes.controller_node"), env=node_env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    name = "/controller_node: inputs"

    def full_window(d) -> bool:  # ERROR, reported over a window with the measurement in all along
        # (the first report may come just after the plant's first sample: a rate of 1 Hz)
        values = {kv.key: kv.value for kv in d[name].values} if name in d else {}
        return d.get(name) is not None and d[name].level == ERROR and float(values.get("measurement rate (Hz)", 0)) > 100.0

    try:
        latest = _collect(ros_context, full_window, [plant, ctl])
        st = latest.get(name)
        assert st is not None and st.level == ERROR, latest
        assert "no estimate yet while measurement comes" in st.message, st.message
        values = {kv.key: kv.value for kv in st.values}
        assert float(values["measurement rate (Hz)"]) > 100.0 and values["estimate messages"] == "0"
        assert st.hardware_id
    finally:
        _, err = _stop([plant, ctl])
    warned = [ln for ln in err.splitlines() if "[controller_node]: inputs: ERROR: " in ln and "no estimate" in ln]
    assert len(warned) == 1, err[-2000:]  # once per episode, not once per report


def test_a_complete_loop_reports_ok(ros_context, node_env):
    mods = ["pneumatic_sim.nodes.plant_node", "pneumatic_control.nodes.eso_node",
            "pneumatic_control.nodes.reference_node", "pneumatic_control.nodes.controller_node"]
    procs = [forkserver.popen(node_cmd(m), env=node_env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True) for m in mods]
    want = {"/eso_node: inputs", "/eso_node: observer", "/reference_node: inputs",
            "/controller_node: inputs", "/controller_node: control"}
    ok: set = set()
    try:  # every task reports OK (a stall of a loaded host can make a single report WARN)
        latest = _collect(ros_context, lambda d: want <= ok, procs, seen_ok=ok)
    finally:
        outs = _stop(procs)
    logs = "\n".join(o[-1500:] for o in outs)
    assert want <= ok, (sorted(want - ok), {n: latest[n].message for n in want if n in latest}, logs)
    observer = {kv.key: kv.value for kv in latest["/eso_node: observer"].values}
    # (nominal: the 40 rad/s observer's error peaks at about 1 mm at a friction reversal offline,
    # more when a loaded host delays a sample; the guard acts at 5 mm held for 20 samples)
    assert float(observer["residual max (m)"]) < DIVERGENCE_THRESHOLD and observer["divergence resets"] == "0"


def test_both_nodes_report_the_flow_gain_estimate(ros_context, node_env):
    """adaptation:=true on eso_node and controller_node, the plant's valve 0.7x the model's:
    both tasks report the estimate, and both have learnt it (within 10 % of 0.7)."""
    adapt = ("-p", "adaptation:=true")
    cmds = [node_cmd("pneumatic_sim.nodes.plant_node", "-p", "faults:=flow_gain@0:0.7"),
            node_cmd("pneumatic_control.nodes.eso_node", *adapt),
            node_cmd("pneumatic_control.nodes.reference_node"),
            node_cmd("pneumatic_control.nodes.controller_node", *adapt)]
    procs = [forkserver.popen(c, env=node_env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for c in cmds]
    names = ("/eso_node: observer", "/controller_node: control")
    key = "flow gain estimate (x the model's)"

    def values(d, name) -> dict:
        return {kv.key: kv.value for kv in d[name].values} if name in d else {}

    def learnt(d) -> bool:
        return all(key in values(d, n) and abs(float(values(d, n)[key]) / 0.7 - 1.0) < 0.1 for n in names)

    try:
        latest = _collect(ros_context, learnt, procs, timeout=120.0)
    finally:
        _stop(procs)
    for n in names:
        v = values(latest, n)
        assert v.get("adaptation") == "true", (n, v)
        assert abs(float(v[key]) / 0.7 - 1.0) < 0.1, (n, v)
        assert int(v["flow gain updates"]) > 0 and v["flow gain last sample"] in REASONS, (n, v)
        assert float(v["coulomb friction estimate (N)"]) > 0.0, (n, v)  # (friction_adaptation: default)
        assert v["coulomb friction last sample"] in FRICTION_REASONS, (n, v)
        assert v["valve law in use"] == "gas" and v["valve law switches"] == "0", (n, v)  # (its own law)
