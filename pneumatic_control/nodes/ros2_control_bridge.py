"""``ros2_control_bridge``: a ros2_control hardware interface as the graph's plant.

``ros2 run pneumatic_control ros2_control_bridge --ros-args -p joint_name:=cylinder_joint``

A bench run by ros2_control (a hardware interface exporting the cylinder's position and the
valve's voltage command, see ``docs/hardware/ros2_control.md``) takes the place of ``plant_node``:

* **in**: the cylinder joint's position (m) from ``sensor_msgs/JointState`` (joint_state_broadcaster)
  and the chamber pressures (Pa, absolute) from two ``sensor_msgs/FluidPressure`` topics (three
  with ``supply_topic``). Each joint state is the sample instant: with the newest pressure of each
  channel, stamped within ``max_age_s`` of it, it becomes one ``measurement`` stamped with the
  joint state's stamp. A part that is missing, stale or non-finite drops the sample (counted by
  reason): no measurement goes out, so the controllers send nothing and the valve goes safe.
* **out**: each ``valve_command`` (the graph's) becomes a ``std_msgs/Float64MultiArray`` with one
  entry, the voltage clipped to ``voltage_limit``, for a ``forward_command_controller``. A command
  that is non-finite, off the contract or older than ``max_age_s`` behind the newest measurement
  is dropped. When no command was forwarded for ``command_timeout_s``, the bridge sends 0 V every
  period (a forward_command_controller holds its last command for ever).

``applied_voltage`` of the measurement is the valve voltage the hardware reports as the position
of joint ``applied_voltage_joint`` in the same joint state (a state interface of the hardware),
or, when that parameter is empty, the last voltage the bridge forwarded.
"""
from __future__ import annotations

import math
import time
from typing import Any, Mapping, Sequence

from rclpy.node import Node

from pneumatic_control.nodes import diagnostics as dg
from pneumatic_control.nodes.guard import DropLog, GuardedInput
from pneumatic_control.nodes.params import ParameterTable, ParamSpec, exit_process, run_node
from pneumatic_msgs_py import topics as tp
from pneumatic_msgs_py.samples import Measurement

NODE_NAME = "ros2_control_bridge"
#: Channels of the pressure topics, in Measurement order.
CHANNELS = ("pressure_1", "pressure_2", "supply_pressure")


def _topic_name(value: str, *, optional: bool = False) -> str | None:
    """Why ``value`` is not a usable topic name, or None."""
    if optional and value == "":
        return None
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_topic_name import validate_topic_name

    try:
        validate_topic_name(value)
    except InvalidTopicNameException as exc:
        return f"{value!r} is not a topic name: {str(exc).splitlines()[0]}"
    return None


class MeasurementAssembler:
    """Joint state + pressures -> :class:`Measurement` (pure; the node feeds it).

    Args:
        joint: name of the cylinder joint in the joint states.
        applied_joint: joint whose position is the applied valve voltage, V ("" = the last command).
        max_age_ns: largest |pressure stamp - joint state stamp|, ns.
        supply: a supply-pressure topic is read (else the measurement's supply is NaN).
        drops: the node's drop counter.
    """

    def __init__(self, *, joint: str, applied_joint: str, max_age_ns: int, supply: bool,
                 drops: DropLog) -> None:
        self.joint = joint
        self.applied_joint = applied_joint
        self.max_age_ns = int(max_age_ns)
        self.channels = CHANNELS if supply else CHANNELS[:2]
        self.drops = drops
        self.pressures: dict[str, tuple[int, float]] = {}
        self.last_stamp: int | None = None
        self.commanded = 0.0  #: the last voltage forwarded, V

    def pressure(self, channel: str, stamp_ns: int, value: float) -> None:
        """Keep the newest finite, positive pressure (Pa) of ``channel``."""
        if not (math.isfinite(value) and value > 0.0):
            self.drops.drop(channel, "non_finite" if not math.isfinite(value) else "out_of_range",
                            f"{value} Pa")
            return
        self.pressures[channel] = (int(stamp_ns), float(value))

    def joint_state(self, stamp_ns: int, names: Sequence[str], positions: Sequence[float]) -> Measurement | None:
        """The measurement of one joint state, or None (dropped, counted by reason)."""
        topic = tp.JOINT_STATES.name
        found = self._position(names, positions, self.joint)
        if found is None:
            self.drops.drop(topic, "missing_joint", f"no position of joint {self.joint!r} in {list(names)}")
            return None
        applied = self.commanded
        if self.applied_joint:
            applied = self._position(names, positions, self.applied_joint)
            if applied is None:
                self.drops.drop(topic, "missing_joint", f"no position of joint {self.applied_joint!r}")
                return None
        if not (math.isfinite(found) and math.isfinite(applied)):
            self.drops.drop(topic, "non_finite", f"position {found}, applied voltage {applied}")
            return None
        if stamp_ns <= 0 or (self.last_stamp is not None and stamp_ns <= self.last_stamp):
            self.drops.drop(topic, "past", f"stamp {stamp_ns} ns, newest {self.last_stamp} ns")
            return None
        values = {}
        for ch in self.channels:
            got = self.pressures.get(ch)
            if got is None or abs(got[0] - stamp_ns) > self.max_age_ns:
                self.drops.drop(topic, f"stale_{ch}", "no sample" if got is None else
                                f"{(stamp_ns - got[0]) / 1e6:+.1f} ms from the joint state")
                return None
            values[ch] = got[1]
        self.last_stamp = stamp_ns
        return Measurement(found, values["pressure_1"], values["pressure_2"], applied,
                           values.get("supply_pressure", math.nan))

    @staticmethod
    def _position(names: Sequence[str], positions: Sequence[float], joint: str) -> float | None:
        try:
            i = list(names).index(joint)
            return float(positions[i])
        except (ValueError, IndexError):
            return None


class Ros2ControlBridge(Node):
    """The bridge; ``**kwargs`` go to ``Node`` (``context=``, ``parameter_overrides=``)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.params = ParameterTable(self, check=_check)
        p = self.params.declare(PARAMETERS)
        self.drops = DropLog(self.get_logger().warning)
        self.assembler = MeasurementAssembler(
            joint=p["joint_name"], applied_joint=p["applied_voltage_joint"],
            max_age_ns=int(p["max_age_s"] * 1e9), supply=bool(p["supply_topic"]), drops=self.drops)
        self.cmd_in = GuardedInput(tp.VALVE_COMMAND, self.drops)
        self.published = 0
        self.forwarded = 0
        self.safe_sent = 0
        self._last_forward = -math.inf
        self.meas_pub = self.create_publisher(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name, tp.PUBLISHER_QOS)
        self.cmd_pub = self.create_publisher(tp.FORWARD_COMMANDS.msg_type, p["command_topic"],
                                             tp.FORWARD_COMMANDS.qos)
        self.create_subscription(tp.JOINT_STATES.msg_type, p["joint_states_topic"], self.on_joint_state,
                                 tp.JOINT_STATES.qos)
        topics = dict(zip(CHANNELS, (p["pressure_1_topic"], p["pressure_2_topic"], p["supply_topic"])))
        for ch in self.assembler.channels:
            self.create_subscription(tp.PRESSURE_1.msg_type, topics[ch],
                                     lambda msg, ch=ch: self.on_pressure(ch, msg), tp.PRESSURE_1.qos)
        self.create_subscription(tp.VALVE_COMMAND.msg_type, tp.VALVE_COMMAND.name, self.on_command,
                                 tp.subscription_qos(real_time=True))
        self.create_timer(1.0 / p["rate_hz"], self.watchdog)
        self.params.on_change(self._changed)
        self.diag = dg.Updater(self, hardware_id=f"pneumatic cylinder {self.get_namespace()}")
        self.diag.add("bridge", self._report)
        self.get_logger().info(
            f"bridging {p['joint_states_topic']} ({p['joint_name']}) and "
            f"{', '.join(topics[ch] for ch in self.assembler.channels)} -> {tp.MEASUREMENT.name}; "
            f"{tp.VALVE_COMMAND.name} -> {p['command_topic']} (0 V while no command comes)")

    # --- inputs ----------------------------------------------------------------------------
    def on_pressure(self, channel: str, msg: Any) -> None:
        self.assembler.pressure(channel, tp.stamp_to_ns(msg.header.stamp), msg.fluid_pressure)

    def on_joint_state(self, msg: Any) -> None:
        stamp = tp.stamp_to_ns(msg.header.stamp)
        m = self.assembler.joint_state(stamp, msg.name, msg.position)
        if m is not None:
            self.meas_pub.publish(tp.encode(tp.MEASUREMENT, m, stamp))
            self.published += 1

    def on_command(self, msg: Any) -> None:
        got = self.cmd_in.take(msg)
        if got is None:
            return
        newest = self.assembler.last_stamp
        if newest is None or newest - got.stamp_ns > self.assembler.max_age_ns:
            self.drops.drop(tp.VALVE_COMMAND.name, "stale", f"stamp {got.stamp_ns} ns, newest measurement "
                            f"{newest} ns")
            return
        lim = self.params.values["voltage_limit"]
        self._forward(min(max(got.row.voltage, -lim), lim))
        self._last_forward = time.monotonic()
        self.forwarded += 1

    def watchdog(self) -> None:
        """0 V to the valve while no command was forwarded for ``command_timeout_s``."""
        if time.monotonic() - self._last_forward > self.params.values["command_timeout_s"]:
            self._forward(0.0)
            self.safe_sent += 1

    def _forward(self, voltage: float) -> None:
        msg = tp.FORWARD_COMMANDS.msg_type()
        msg.data = [float(voltage)]
        self.cmd_pub.publish(msg)
        self.assembler.commanded = float(voltage)

    def _changed(self, changed: Mapping[str, Any]) -> None:
        if "max_age_s" in changed:
            self.assembler.max_age_ns = int(changed["max_age_s"] * 1e9)

    def _report(self, st: Any) -> None:
        timed_out = time.monotonic() - self._last_forward > self.params.values["command_timeout_s"]
        level = dg.WARN if timed_out or self.drops.total else dg.OK
        st.summary(level, "no valve command: 0 V sent" if timed_out else
                   (self.drops.describe("inputs dropped") if self.drops.total else "OK"))
        st.add("measurements published", self.published)
        st.add("commands forwarded", self.forwarded)
        st.add("safe commands sent", self.safe_sent)
        for reason, n in sorted(self.drops.counts.items()):
            st.add(f"dropped ({reason})", n)

    def summary(self) -> str:
        return (f"{self.published} measurements, {self.forwarded} commands forwarded, {self.safe_sent} "
                f"safe (0 V) commands, {self.drops.describe('inputs dropped')}")


PARAMETERS = (
    ParamSpec("joint_name", "cylinder_joint", "joint of the cylinder in the joint states (position, m)",
              validate=lambda v: None if v else "joint_name must not be empty"),
    ParamSpec("applied_voltage_joint", "", "joint whose position is the valve voltage the hardware "
              "applied, V ('' = the last command forwarded)"),
    ParamSpec("joint_states_topic", tp.JOINT_STATES.name, "sensor_msgs/JointState topic (joint_state_broadcaster)",
              validate=_topic_name),
    ParamSpec("pressure_1_topic", tp.PRESSURE_1.name, "sensor_msgs/FluidPressure topic of the cap-side "
              "chamber (absolute, Pa)", validate=_topic_name),
    ParamSpec("pressure_2_topic", tp.PRESSURE_2.name, "sensor_msgs/FluidPressure topic of the rod-side "
              "chamber (absolute, Pa)", validate=_topic_name),
    ParamSpec("supply_topic", "", "sensor_msgs/FluidPressure topic of the supply pressure (absolute, Pa; "
              "'' = not measured: NaN)", validate=lambda v: _topic_name(v, optional=True)),
    ParamSpec("command_topic", tp.FORWARD_COMMANDS.name, "std_msgs/Float64MultiArray topic of the "
              "forward_command_controller (one entry: the valve voltage, V)", validate=_topic_name),
    ParamSpec("max_age_s", 0.02, "largest time between a joint state and the pressures it is "
              "combined with, and between the newest measurement and a command, s", 0.0005, 1.0,
              read_only=False),
    ParamSpec("command_timeout_s", 0.025, "no command forwarded for this long: 0 V sent every period, s",
              0.001, 10.0, read_only=False),
    ParamSpec("voltage_limit", 10.0, "commands clipped to +- this, V", 0.1, 100.0, read_only=False),
    ParamSpec("rate_hz", tp.RATE_HZ, "rate of the command watchdog (it checks once per 1 / rate_hz), Hz", 1.0, 2000.0),
)


def _check(values: Mapping[str, Any]) -> str | None:
    """The parameters together: the applied-voltage joint is another joint."""
    if values.get("applied_voltage_joint") and values.get("applied_voltage_joint") == values.get("joint_name"):
        return "applied_voltage_joint must differ from joint_name"
    return None


def main(args: list[str] | None = None) -> int:
    """Entry point (``python -m pneumatic_control.nodes.ros2_control_bridge --ros-args ...``)."""
    return run_node(Ros2ControlBridge, NODE_NAME, args)


if __name__ == "__main__":
    exit_process(main())
