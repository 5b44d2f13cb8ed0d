"""``plant_node``: the simulated cylinder at ``rate_hz`` (``ros2 run pneumatic_control plant_node``).

A timer advances :class:`~pneumatic_sim.plant.Plant` by one sample with the latest valve command
held (0 V until one arrives) and publishes ``measurement``, ``plant/truth`` and (once the command
answering it arrives) ``plant/timing``, all stamped ``t_first + k / rate_hz`` (see
:mod:`pneumatic_sim.nodes.sampling`). The plant starts when ``measurement`` has
``wait_for_subscribers`` subscribers (and ``valve_command`` a publisher), plus ``start_delay`` s;
after ``duration`` s (0 = forever) it stops publishing.
"""
from __future__ import annotations

import math
import time
from typing import Any

from rclpy.node import Node

from pneumatic_control.nodes.hotloop import HotGroup
from pneumatic_control.ros_params import ParameterTable, ParamSpec, run_node
from pneumatic_control.scenarios import SCENARIO_NAMES, get_scenario
from pneumatic_msgs_py import topics as tp
from pneumatic_sim.nodes.sampling import CommandTracker, SampleGrid
from pneumatic_sim.params import PLANT_PRESETS, plant_preset
from pneumatic_sim.plant import DEFAULT_SUBSTEPS, Plant

#: Plant fields settable as parameters: (name, description with unit, low, high).
PLANT_FIELDS = (
    ("supply_pressure", "absolute supply pressure, Pa", 1.2e5, 2.0e7),
    ("load_force", "constant load opposing extension, N", -1.0e4, 1.0e4),
    ("disturbance_amplitude", "sinusoidal disturbance force amplitude, N", 0.0, 1.0e4),
    ("disturbance_frequency", "disturbance frequency, Hz", 0.0, 100.0),
    ("pressure_noise_std", "pressure sensor noise (1 sigma), Pa", 0.0, 1.0e5),
    ("initial_position", "initial piston position (0 = mid-stroke), m", -1.0, 1.0),
)
LOOP_PARAMS = (
    ParamSpec("seed", 0, "seed of the pressure-sensor noise", 0, 2**31 - 1),
    ParamSpec("substeps", DEFAULT_SUBSTEPS, "RK4 sub-steps per sample", 1, 100),
    ParamSpec("rate_hz", tp.RATE_HZ, "sample rate, Hz", 1.0, 2000.0),
    ParamSpec("wait_for_subscribers", 0, "start once measurement has this many subscribers", 0, 1000),
    ParamSpec("start_delay", 0.0, "extra wait after the subscribers are there, s", 0.0, 600.0),
    ParamSpec("duration", 0.0, "stop publishing after this long, s (0 = run forever)", 0.0, 1.0e6),
)


class PlantNode(Node):
    """Simulated plant + sensors; ``**kwargs`` go to ``Node`` (``context=``, ``parameter_overrides=``)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("plant_node", **kwargs)
        self.params = ParameterTable(self)
        p = self.params.declare([
            ParamSpec("case", "1", "scenario whose plant is simulated", choices=SCENARIO_NAMES),
            ParamSpec("plant_preset", "", "plant preset instead of the case's ('' = the case's)",
                      choices=("",) + tuple(sorted(PLANT_PRESETS)))])
        base = plant_preset(p["plant_preset"]) if p["plant_preset"] else get_scenario(p["case"]).plant
        p.update(self.params.declare(
            [ParamSpec(n, float(getattr(base, n)), d, lo, hi) for n, d, lo, hi in PLANT_FIELDS]
            + list(LOOP_PARAMS)))
        self.plant = Plant(base.replace(**{n: p[n] for n, *_ in PLANT_FIELDS}),
                           seed=p["seed"], substeps=p["substeps"])
        self.plant.step(0.0, 1.0 / p["rate_hz"]), self.plant.truth  # compile the kernels now,
        self.plant.reset()  # not on the first tick
        self.cfg = p
        self.n_samples = int(round(p["duration"] * p["rate_hz"])) if p["duration"] > 0 else None
        self.tracker = CommandTracker()
        self.grid: SampleGrid | None = None
        self.k = 0  # next sample to publish
        self.u, self.u_index, self.last_tick, self.ready_at = 0.0, -1, None, None
        qos, self.hot = tp.CONTROL_QOS, HotGroup()  # the 200 Hz path: served by HotLoop
        self.pub_meas = self.create_publisher(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name, qos)
        self.pub_truth = self.create_publisher(tp.TRUTH.msg_type, tp.TRUTH.name, qos)
        self.pub_timing = self.create_publisher(tp.TIMING.msg_type, tp.TIMING.name, qos)
        self.sub_cmd = self.create_subscription(tp.VALVE_COMMAND.msg_type, tp.VALVE_COMMAND.name,
                                                self.on_command, qos, callback_group=self.hot)
        self.wait_timer = self.create_timer(0.01, self.wait_for_graph, callback_group=self.hot)

    def wait_for_graph(self) -> None:
        need = self.cfg["wait_for_subscribers"]
        if need and (self.pub_meas.get_subscription_count() < need or self.sub_cmd.get_publisher_count() < 1):
            return
        now = time.monotonic()
        self.ready_at = self.ready_at or now
        if now - self.ready_at < self.cfg["start_delay"]:
            return
        self.destroy_timer(self.wait_timer)
        rate = self.cfg["rate_hz"]
        self.get_logger().info(f"starting: {rate:g} Hz, {self.plant.params.supply_pressure:.4g} Pa supply")
        self.grid = SampleGrid(self.get_clock().now().nanoseconds + int(round(1e9 / rate)), rate)
        self.timer = self.create_timer(self.grid.period, self.on_tick, callback_group=self.hot)

    def on_tick(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        mono = time.monotonic_ns()
        period = (mono - self.last_tick) / 1e9 if self.last_tick is not None else self.grid.period
        self.last_tick = mono
        due = self.grid.due(now_ns)
        while self.k <= due:
            if self.n_samples is not None and self.k >= self.n_samples:
                self.timer.cancel()
                self.get_logger().info(f"finished: {self.k} samples published")
                return
            self._publish_sample(self.k, now_ns, period)
            period = 0.0
            self.k += 1

    def _publish_sample(self, k: int, now_ns: int, period: float) -> None:
        for j, row in self.tracker.tick(k):
            self.pub_timing.publish(tp.encode(tp.TIMING, row, self.grid.stamp(j)))
        meas = self.plant.reset() if k == 0 else self.plant.step(self.u, self.grid.period)
        stamp = self.grid.stamp(k)
        self.tracker.published(k, time.monotonic_ns(), lateness=(now_ns - stamp) / 1e9, period=period)
        self.pub_meas.publish(tp.encode(tp.MEASUREMENT, meas, stamp))
        self.pub_truth.publish(tp.encode(tp.TRUTH, self.plant.truth, stamp))

    def on_command(self, msg: Any) -> None:
        received = time.monotonic_ns()
        stamp, cmd = tp.decode(tp.VALVE_COMMAND, msg)
        k = self.grid.index(stamp) if self.grid is not None else None
        if k is None:
            self.tracker.unmatched += 1
            return
        if k > self.u_index and math.isfinite(cmd.voltage):  # the newest command wins
            self.u, self.u_index = float(cmd.voltage), k
        for j, row in self.tracker.received(k, received):
            self.pub_timing.publish(tp.encode(tp.TIMING, row, self.grid.stamp(j)))

    def summary(self) -> str:
        t = self.tracker
        p50, p99, pmax = (1e3 * v for v in t.latency_percentiles())
        return (f"{self.k} samples, {t.answered} commands ({t.late} late, {t.lost} lost, "
                f"{t.unmatched} unmatched), latency p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {pmax:.3f} ms")


def main(args: list[str] | None = None) -> int:
    """Entry point (``python -m pneumatic_sim.nodes.plant_node --ros-args ...``)."""
    return run_node(PlantNode, "plant_node", args)


if __name__ == "__main__":
    raise SystemExit(main())
