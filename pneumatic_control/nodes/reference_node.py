"""``reference_node``: the desired trajectory (``ros2 run pneumatic_control reference_node``).

On each ``measurement`` it publishes the case's reference (position and its first three
derivatives) evaluated at ``tau = stamp - t0`` and stamped with the measurement's stamp, so the
reference runs on the plant's time base (the node's clock is not read: it works the same on
``use_sim_time``). ``t0`` is the first measurement's stamp, or the parameter ``time_origin`` (s,
on the node clock) when it is > 0. ``tau`` of sample ``k`` is computed as ``k * Ts`` (``Ts = 1 /
rate_hz``), the offline simulator's ``t_k``, so both evaluate the reference at the same double.
"""
from __future__ import annotations

from typing import Any

from rclpy.node import Node

from pneumatic_control.nodes.hotloop import HotGroup
from pneumatic_control.nodes.params import ParameterTable, ParamSpec, run_node
from pneumatic_control.core.scenarios import SCENARIO_NAMES, get_scenario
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
            ParamSpec("rate_hz", tp.RATE_HZ, "sample rate of the measurements, Hz", 1.0, 2000.0)])
        self.trajectory = get_scenario(p["case"]).reference
        self.trajectory.sample(0.0)  # compile the kernel now, not on the first sample
        self.t0 = int(round(p["time_origin"] * 1e9)) if p["time_origin"] > 0 else None
        self.period_ns = int(round(1e9 / p["rate_hz"]))
        self.dt = self.period_ns / 1e9
        self.published = 0
        self.pub = self.create_publisher(tp.REFERENCE.msg_type, tp.REFERENCE.name, tp.CONTROL_QOS)
        self.create_subscription(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name, self.on_measurement,
                                 tp.CONTROL_QOS, callback_group=HotGroup())

    def on_measurement(self, msg: Any) -> None:
        stamp = tp.stamp_to_ns(msg.header.stamp)
        if self.t0 is None:
            self.t0 = stamp
        k, rest = divmod(stamp - self.t0, self.period_ns)
        ref = self.trajectory.sample(k * self.dt + rest / 1e9)
        self.pub.publish(tp.encode(tp.REFERENCE, ref, stamp))
        self.published += 1

    def summary(self) -> str:
        return f"{self.published} reference samples"


def main(args: list[str] | None = None) -> int:
    """Entry point (``python -m pneumatic_control.nodes.reference_node --ros-args ...``)."""
    return run_node(ReferenceNode, "reference_node", args)


if __name__ == "__main__":
    raise SystemExit(main())
