"""``eso_node``: the extended state observer (``ros2 run pneumatic_control eso_node``).

On each ``measurement``: the first one resets the observer, each later one is an update with the
sample period (the measurement's ``applied_voltage`` is what the plant held over the interval, so
no ``valve_command`` subscription is needed); the ``estimate`` goes out with the measurement's
stamp. A gap in the stamps (samples lost in transport) restarts the observer from the new
measurement, as :func:`pneumatic_control.bag.analyze.rerun_eso` does; a stamp that is not newer
than the previous one is dropped. Both are counted and logged at shutdown.
"""
from __future__ import annotations

from typing import Any

from rclpy.node import Node

from pneumatic_control.core.controllers import ESO_BANDWIDTH_PRESETS
from pneumatic_control.core.eso import ESO
from pneumatic_control.core.model_file import MODEL_FILE_HELP, design_model
from pneumatic_control.nodes.hotloop import HotGroup
from pneumatic_control.nodes.params import ParameterTable, ParamSpec, run_node
from pneumatic_control.core.scenarios import SCENARIO_NAMES, get_scenario
from pneumatic_msgs_py import topics as tp
from pneumatic_msgs_py.samples import Measurement


class EsoNode(Node):
    """ESO adapter; ``**kwargs`` go to ``Node`` (``context=``, ``parameter_overrides=``)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("eso_node", **kwargs)
        self.params = ParameterTable(self)
        p = self.params.declare([
            ParamSpec("case", "1", "scenario whose plant is the design model", choices=SCENARIO_NAMES),
            ParamSpec("model_file", "", MODEL_FILE_HELP),
            ParamSpec("preset", "", "gain preset whose observer bandwidth is the default "
                      "('' = the case's)", choices=("",) + tuple(sorted(ESO_BANDWIDTH_PRESETS)))])
        sc = get_scenario(p["case"])
        w_o = ESO_BANDWIDTH_PRESETS[p["preset"] or sc.controller_preset]
        p.update(self.params.declare([
            ParamSpec("bandwidth", float(w_o), "observer bandwidth w_o, rad/s", 1.0, 2000.0),
            ParamSpec("rate_hz", tp.RATE_HZ, "sample rate of the measurements, Hz", 1.0, 2000.0)]))
        self.dt = 1.0 / p["rate_hz"]
        self.eso = ESO(design_model(sc, p["model_file"]), bandwidth=p["bandwidth"], dt=self.dt)
        warm = Measurement(0.0, 3e5, 3e5, 0.0)  # compile the kernels now, not on the first sample
        self.eso.reset(warm), self.eso.update(warm, self.dt), self.eso.reset()
        self.last_stamp: int | None = None
        self.updates = self.resets = self.dropped = 0
        self.pub = self.create_publisher(tp.ESTIMATE.msg_type, tp.ESTIMATE.name, tp.CONTROL_QOS)
        self.create_subscription(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name, self.on_measurement,
                                 tp.CONTROL_QOS, callback_group=HotGroup())

    def on_measurement(self, msg: Any) -> None:
        stamp, meas = tp.decode(tp.MEASUREMENT, msg)
        last, self.last_stamp = self.last_stamp, stamp
        try:
            if last is not None and stamp <= last:
                self.last_stamp = last
                self.dropped += 1
                return
            if last is None or abs((stamp - last) * 1e-9 - self.dt) > 0.01 * self.dt:
                est = self.eso.reset(meas)
                self.resets += 1
            else:
                est = self.eso.update(meas, self.dt)
                self.updates += 1
        except ValueError as exc:  # non-finite measurement
            self.dropped += 1
            self.get_logger().warning(f"measurement dropped: {exc}", throttle_duration_sec=1.0)
            return
        self.pub.publish(tp.encode(tp.ESTIMATE, est, stamp))

    def summary(self) -> str:
        return f"{self.updates} updates, {self.resets} resets, {self.dropped} dropped"


def main(args: list[str] | None = None) -> int:
    """Entry point (``python -m pneumatic_control.nodes.eso_node --ros-args ...``)."""
    return run_node(EsoNode, "eso_node", args)


if __name__ == "__main__":
    raise SystemExit(main())
