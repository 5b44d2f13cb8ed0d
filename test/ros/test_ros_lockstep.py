"""Lockstep on simulated time: the graph over real DDS computes exactly what the offline loop does.

``run_graph(lockstep=True)`` (plant ``clock:=lockstep``, the other nodes on ``use_sim_time``) is
recorded to a bag; the bag, read back, must equal ``pneumatic simulate`` for the same case,
controller and seed: RMSE within 1e-9 m, and every sample's position, pressures, applied voltage,
command, estimate, flow-gain factor and Coulomb friction within 1e-6 (SI units). The loop time is printed, not asserted (the
benchmark, ``bench/bench_loop.py --lockstep``, reports it); how fast a lockstep run goes never
changes what it computes.
"""
from __future__ import annotations

import numpy as np
import pytest

from pneumatic_control.bag.analyze import analyze_bag
from pneumatic_control.bag.reader import open_bag
from pneumatic_control.core.controllers import ESO_BANDWIDTH_PRESETS
from pneumatic_control.core.stack import ObserverHalf
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate
from pneumatic_control.harness import run_graph
from pneumatic_msgs_py import topics as tp
from pneumatic_msgs_py.samples import Measurement
from rostest_helpers import child_env

pytestmark = pytest.mark.ros

TOL = 1e-6  #: per-sample tolerance, SI units (m, Pa, V, m/s ...)
RMSE_TOL = 1e-9  #: m


def _offline_estimates(off) -> np.ndarray:
    """The observer half over the offline loop's measurements, as eso_node runs it (the offline PID
    loop does not run the ESO; the graph's eso_node does, whatever the controller, with its
    defaults: measured supply and the flow-gain estimate on)."""
    sc = get_scenario(off.scenario)
    half = ObserverHalf.build(DesignModel(off.model.params), dt=sc.dt, bandwidth=ESO_BANDWIDTH_PRESETS[off.preset])
    applied = np.concatenate([[0.0], off["voltage"][:-1]])
    rows = []
    for k in range(len(off.data)):
        m = Measurement(off["position"][k], off["pressure_1"][k], off["pressure_2"][k], applied[k],
                        off.plant.supply_pressure)
        rows.append(tuple(half.observe(m, restart=k == 0)[0])[:4])
    return np.asarray(rows)


SUPPLY_3MPA = 3.0e6 + 101_325.0  #: Pa absolute


@pytest.mark.slow
@pytest.mark.parametrize("case, controller, duration, composed, supply, valve", [
    # case 1 through its first reversal (at 5 s), four processes (bench_loop.py's lockstep row: 20 s)
    ("1", "bsmc", 10.0, False, None, None),
    ("1", "bsmc", 5.0, True, None, None),  # ... and composed (graph_node: one process, one hot loop)
    ("1", "pid", 3.0, False, None, None),
    ("3", "bsmc", 3.0, False, None, None),
    ("3", "pid", 3.0, True, None, None),
    ("1", "bsmc", 3.0, False, SUPPLY_3MPA, None),  # the plant's supply off the design model's: measured
    # adaptation on (eso_node and controller_node each estimate the flow gain): a valve 0.7x the
    # design model's from the first sample, four processes and composed
    ("1", "bsmc", 3.0, False, None, 0.7),
    ("1", "bsmc", 3.0, True, None, 0.7),
])
def test_lockstep_bag_equals_offline(domain_id, tmp_path, case, controller, duration, composed, supply, valve):
    params: dict = {"plant_node": {"supply_pressure": supply}} if supply else {}
    if valve is not None:
        params["plant_node"] = {**params.get("plant_node", {}), "faults": f"flow_gain@0:{valve:g}"}
        params["eso_node"] = {"adaptation": True}
        params["controller_node"] = {"adaptation": True}
    params = params or None
    res = run_graph(case, controller, duration=duration, seed=7, lockstep=True, composed=composed,
                    params=params, env=child_env(domain_id), record_dir=tmp_path / "bag",
                    log_dir=tmp_path / "logs")
    print(f"case {case} {controller}{' composed' if composed else ''}: {duration:g} s of plant time in "
          f"{res.loop_s:.2f} s of loop time ({duration / res.loop_s:.1f}x real time), {res.wall_s:.1f} s wall")
    assert res.lockstep and not any(node.traceback for node in res.nodes), res.nodes
    sc = get_scenario(case)
    plant = sc.plant.replace(supply_pressure=supply) if supply else None
    if valve is not None:
        plant = sc.plant.replace(sonic_conductance=valve * sc.plant.sonic_conductance,
                                 paper_flow_gain=valve * sc.plant.paper_flow_gain)
    # (supply measured and the flow gain estimated: the defaults, as the nodes')
    off = simulate(sc, controller, seed=7, duration=duration, plant=plant)
    if valve is not None:  # the estimate moved: the check below is of an adapting loop
        assert abs(off["flow_gain"][-1] - valve) < 0.05
    assert off.model.params.supply_pressure == (supply or sc.plant.supply_pressure)
    n = len(off.data)
    bag = open_bag(tmp_path / "bag")
    meas, cmd, est, ref = (bag.samples(t) for t in ("measurement", "valve_command", "estimate", "reference"))
    period = int(round(get_scenario(case).dt * 1e9))
    # sim time: sample k stamped k Ts, every sample exactly once, in order
    for s in (meas, cmd, est, ref):
        assert s.stamp_ns.tolist() == [k * period for k in range(n)], s.name
    # the reference at t_k = k Ts, the same double as offline: exactly equal
    for label in ("position", "velocity", "acceleration", "jerk"):
        assert np.array_equal(ref.column(label), off[f"ref_{label}"]), label
    for label, col in (("position", "position"), ("pressure_1", "pressure_1"), ("pressure_2", "pressure_2")):
        np.testing.assert_allclose(meas.column(label), off[col], rtol=0, atol=TOL, err_msg=label)
    applied = np.concatenate([[0.0], off["voltage"][:-1]])  # held over [t_k-1, t_k]: command k-1
    np.testing.assert_allclose(meas.column("applied_voltage"), applied, rtol=0, atol=TOL)
    assert (meas.column("supply_pressure") == off.plant.supply_pressure).all()
    np.testing.assert_allclose(cmd.column("voltage"), off["voltage"], rtol=0, atol=TOL)
    np.testing.assert_allclose(cmd.column("unsaturated_voltage"), off["unsaturated_voltage"], rtol=0, atol=TOL)
    diag = bag.samples("controller/diagnostics")
    if controller == "bsmc":  # the flow-gain factor and the Coulomb friction each command used,
        # recorded: the offline estimates (the friction's moves once both directions are seen)
        np.testing.assert_allclose(diag.column(tp.FLOW_GAIN_FIELD[0]), off["flow_gain"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(diag.column(tp.FRICTION_FIELD[0]), off["coulomb_friction"], rtol=0, atol=TOL)
        if case == "1" and duration >= 3.0:
            assert off["coulomb_friction"][-1] != sc.plant.coulomb_friction
    else:  # (the PID has no model, so no flow gain)
        assert tp.FLOW_GAIN_FIELD[0] not in diag.fields and tp.FRICTION_FIELD[0] not in diag.fields
    z = _offline_estimates(off) if controller == "pid" else np.column_stack(
        [off[c] for c in ("est_position", "est_velocity", "est_acceleration", "est_disturbance")])
    for i, label in enumerate(("position", "velocity", "acceleration", "disturbance")):
        np.testing.assert_allclose(est.column(label), z[:, i], rtol=0, atol=TOL, err_msg=f"estimate {label}")
    live = analyze_bag(bag)
    assert abs(live.metrics["rmse_m"] - off.metrics["rmse_m"]) <= RMSE_TOL
    assert abs(res.metrics["rmse_m"] - off.metrics["rmse_m"]) <= RMSE_TOL  # the harness's own view
    # no sample waited out the wall-clock timeout (that would apply 0 V: not the offline loop)
    assert live.timing["late_commands"] == 0 and live.timing["lost_commands"] == 0
    plant_log = (tmp_path / "logs" / ("graph_node.log" if composed else "plant_node.log")).read_text()
    assert "0 samples advanced on the" in plant_log, plant_log[-2000:]


@pytest.mark.parametrize("node_name", ["eso_node", "controller_node", "reference_node"])
def test_nodes_on_sim_time_follow_clock_in_the_hot_loop(ros_context, node_name):
    """use_sim_time: the node's clock follows /clock, served by the hot loop (no executor spins
    the node here), and the executor would not be woken for it (moved out of its group)."""
    import threading
    import time

    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from pneumatic_control.nodes.hotloop import HotGroup, HotLoop
    from pneumatic_control.nodes.controller_node import ControllerNode
    from pneumatic_control.nodes.eso_node import EsoNode
    from pneumatic_control.nodes.reference_node import ReferenceNode
    from pneumatic_msgs_py import topics as tp

    cls = {"eso_node": EsoNode, "controller_node": ControllerNode, "reference_node": ReferenceNode}[node_name]
    node = cls(context=ros_context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    source = Node("clock_source", context=ros_context)
    pub = source.create_publisher(Clock, tp.CLOCK_TOPIC, tp.CLOCK_QOS)
    loop = HotLoop(node, timeout_sec=0.02)
    thread = threading.Thread(target=loop.spin, daemon=True)
    thread.start()
    try:
        want = 1_234_500_000_000  # 1234.5 s of sim time
        deadline = time.monotonic() + 20.0
        while node.get_clock().now().nanoseconds != want:
            assert time.monotonic() < deadline, node.get_clock().now()
            pub.publish(tp.clock_message(want))
            time.sleep(0.02)
        clock_subs = [s for s in node.subscriptions if s.topic_name == tp.CLOCK_TOPIC]
        assert len(clock_subs) == 1 and isinstance(clock_subs[0].callback_group, HotGroup)
    finally:
        loop.stop()
        thread.join(timeout=5.0)
        loop.close()
        source.destroy_node()
        node.destroy_node()
