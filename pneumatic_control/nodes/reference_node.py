"""``reference_node``: the desired trajectory (``ros2 run pneumatic_control reference_node``).

On each ``measurement`` that passes the input guard (:mod:`pneumatic_control.nodes.guard`) it
publishes the case's reference (position and its first three derivatives) evaluated at
``tau = stamp - t0`` and stamped with the measurement's stamp, so the reference runs on the
plant's time base (the node's clock is not read: it works the same on ``use_sim_time``). ``t0`` is
the first measurement's stamp, or the parameter ``time_origin`` (s, on the node clock) when it is
> 0. ``tau`` of sample ``k`` is computed as ``k * Ts`` (``Ts = 1 / rate_hz``), the offline
simulator's ``t_k``, so both evaluate the reference at the same double. When the measurement stream restarts on a new time base (the
plant restarted, a bag is replayed, or the first message was bogus) ``t0`` starts again from the
new stream unless ``time_origin`` fixes it. Health on ``/diagnostics`` (task ``inputs``).
"""
from __future__ import annotations

from typing import Any

from rclpy.node import Node

from pneumatic_control.core.scenarios import SCENARIO_NAMES, get_scenario
from pneumatic_control.nodes import diagnostics as dg
from pneumatic_control.nodes.guard import RESTART, DropLog, GuardedInput, StampGate
from pneumatic_control.nodes.hotloop import HotGroup
from pneumatic_control.nodes.intra import first_hold_help, hot_publisher, hot_subscription
from pneumatic_control.nodes.params import ParameterTable, ParamSpec, exit_process, run_node
from pneumatic_msgs_py import cdr
from pneumatic_msgs_py import topics as tp


class ReferenceNode(Node):
    """Reference adapter; ``**kwargs`` go to ``Node`` (``context=``, ``parameter_overrides=``)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("reference_node", **kwargs)
        self.params = ParameterTable(self)
        p = self.params.declare([
            ParamSpec("case", "1", "scenario whose reference is published", choices=SCENARIO_NAMES),
            ParamSpec("time_origin", 0.0, "time of tau = 0, s on the node clock (0 = the first "
                      "measurement's stamp)", 0.0, 1.0e10),
            ParamSpec("rate_hz", tp.RATE_HZ, "sample rate of the measurements, Hz", 1.0, 2000.0),
            ParamSpec("first_sample_subscribers", 0, first_hold_help(tp.REFERENCE.name), 0, 1000)])
        self.trajectory = get_scenario(p["case"]).reference
        self.trajectory.sample(0.0)  # compile the kernel now, not on the first sample
        self.fixed_t0 = p["time_origin"] > 0
        self.t0 = int(round(p["time_origin"] * 1e9)) if self.fixed_t0 else None
        self.period_ns = int(round(1e9 / p["rate_hz"]))
        self.dt = self.period_ns / 1e9
        self.published = 0
        self.drops = DropLog(self.get_logger().warning)
        self.gate = StampGate(self.period_ns)
        self.meas_in = GuardedInput(tp.MEASUREMENT, self.drops, gate=self.gate)
        self.health = dg.InputMonitor(tp.MEASUREMENT.name, rate_hz=p["rate_hz"])
        hot = HotGroup()  # the 200 Hz path (and its QoS events): served by HotLoop
        self.pub = hot_publisher(self, tp.REFERENCE, tp.PUBLISHER_QOS, hot)
        self.pub.hold_first(p["first_sample_subscribers"], warn=self.get_logger().warning)
        hot_subscription(self, tp.MEASUREMENT, self.on_measurement, tp.subscription_qos(real_time=self._real_time()),
                         hot, event_callbacks=self.health.event_callbacks())
        self.diag = dg.Updater(self, hardware_id=f"pneumatic cylinder {self.get_namespace()}")
        self.diag.add("inputs", dg.InputsTask([self.health], self.drops, {"measurement": self.gate},
                                              real_time=self._real_time))

    def _real_time(self) -> bool:
        return not self.get_parameter("use_sim_time").value

    def on_measurement(self, msg: Any) -> None:
        got = self.meas_in.take(msg)
        if got is None:
            return
        self.health.tick()
        if self.t0 is None or (got.event == RESTART and not self.fixed_t0):
            self.t0 = got.stamp_ns
        k, rest = divmod(got.stamp_ns - self.t0, self.period_ns)
        ref = self.trajectory.sample(k * self.dt + rest / 1e9)
        self.pub.publish(cdr.encode(tp.REFERENCE, ref, got.stamp_ns))
        self.published += 1

    def summary(self) -> str:
        return (f"{self.published} reference samples, {self.gate.restarts} restarts, "
                f"{self.drops.describe('inputs dropped')}")


def main(args: list[str] | None = None) -> int:
    """Entry point (``python -m pneumatic_control.nodes.reference_node --ros-args ...``)."""
    return run_node(ReferenceNode, "reference_node", args)


if __name__ == "__main__":
    exit_process(main())
