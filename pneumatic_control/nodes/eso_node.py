"""``eso_node``: the extended state observer (``ros2 run pneumatic_control eso_node``).

On each ``measurement`` that passes the input guard (:mod:`pneumatic_control.nodes.guard`:
malformed, non-finite, off-grid or out-of-window stamps are dropped, counted and logged at most
once a second per reason) the observer steps by the rules of the control stack's observer half
(:class:`pneumatic_control.core.stack.ObserverHalf`, through
:class:`pneumatic_control.nodes.observing.ObserverStream`): the first sample, and the one that
confirms a gap or a restart of the stamps, reset the observer from the measurement; the others
are updates with the sample period (the measured supply pressure, when finite and plausible, is
the design model's supply: :mod:`pneumatic_control.core.supply`, parameter ``measured_supply``) (the measurement's ``applied_voltage`` is what the plant held
over the interval, so no ``valve_command`` subscription is needed); the divergence guard resets it
when ``|y - z1_hat|`` stays above ``divergence_threshold`` for ``divergence_samples`` samples. The
``estimate`` goes out with the measurement's stamp. Health on ``/diagnostics`` (tasks ``inputs``
and ``observer``), counters at shutdown.
"""
from __future__ import annotations

from typing import Any

from rclpy.node import Node

from pneumatic_control.core.adaptation import ADAPTATION_HELP, DEFAULT as ADAPTATION_DEFAULT
from pneumatic_control.core.adaptation import (FRICTION_DEFAULT, FRICTION_HELP, LAW_HELP,
                                               LAW_SELECTION_DEFAULT, choice as adaptation_choice)
from pneumatic_control.core.controllers import ESO_BANDWIDTH_PRESETS, preset_eso_bandwidth
from pneumatic_control.core.eso import DIVERGENCE_SAMPLES, DIVERGENCE_THRESHOLD
from pneumatic_control.core.model_file import MODEL_FILE_HELP, design_model
from pneumatic_control.core.scenarios import SCENARIO_NAMES, get_scenario
from pneumatic_control.core.supply import MEASURED_SUPPLY_HELP
from pneumatic_control.nodes import diagnostics as dg
from pneumatic_control.nodes.guard import DropLog, GuardedInput, StampGate
from pneumatic_control.nodes.hotloop import HotGroup
from pneumatic_control.nodes.intra import first_hold_help, hot_publisher, hot_subscription
from pneumatic_control.nodes.observing import ObserverStream
from pneumatic_control.nodes.params import ParameterTable, ParamSpec, exit_process, run_node
from pneumatic_msgs_py import cdr
from pneumatic_msgs_py import topics as tp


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
        w_o = preset_eso_bandwidth(p["preset"] or sc.controller_preset)
        p.update(self.params.declare([
            ParamSpec("bandwidth", float(w_o), "observer bandwidth w_o, rad/s", 1.0, 2000.0),
            ParamSpec("rate_hz", tp.RATE_HZ, "sample rate of the measurements, Hz", 1.0, 2000.0),
            ParamSpec("divergence_threshold", DIVERGENCE_THRESHOLD, "the observer is reset from the "
                      "measurement when the position error (measured - estimated) stays above this, m",
                      1e-5, 1.0),
            ParamSpec("divergence_samples", DIVERGENCE_SAMPLES, "samples the position error must "
                      "stay above divergence_threshold before the observer is reset", 1, 10000),
            ParamSpec("measured_supply", True, MEASURED_SUPPLY_HELP),
            ParamSpec("adaptation", ADAPTATION_DEFAULT, ADAPTATION_HELP),
            ParamSpec("friction_adaptation", FRICTION_DEFAULT, FRICTION_HELP),
            ParamSpec("valve_law_selection", LAW_SELECTION_DEFAULT, LAW_HELP),
            ParamSpec("first_sample_subscribers", 0, first_hold_help(tp.ESTIMATE.name), 0, 1000)]))
        dt = 1.0 / p["rate_hz"]
        # the control stack's observer half (core/stack.py), on its own copy of the design model
        self.stream = ObserverStream.build(
            design_model(sc, p["model_file"]), dt=dt, bandwidth=p["bandwidth"],
            measured_supply=p["measured_supply"],
            adaptation=adaptation_choice(p["adaptation"], p["friction_adaptation"],
                                              p["valve_law_selection"]),
            divergence_threshold=p["divergence_threshold"], divergence_samples=p["divergence_samples"])
        self.eso, self.supply, self.adaptation = self.stream.eso, self.stream.supply, self.stream.adaptation
        self.drops = DropLog(self.get_logger().warning)
        self.gate = StampGate(int(round(1e9 / p["rate_hz"])))
        self.meas_in = GuardedInput(tp.MEASUREMENT, self.drops, gate=self.gate)
        self.health = dg.InputMonitor(tp.MEASUREMENT.name, rate_hz=p["rate_hz"])
        hot = HotGroup()  # the 200 Hz path (and its QoS events): served by HotLoop
        self.pub = hot_publisher(self, tp.ESTIMATE, tp.PUBLISHER_QOS, hot)
        self.pub.hold_first(p["first_sample_subscribers"], warn=self.get_logger().warning)
        hot_subscription(self, tp.MEASUREMENT, self.on_measurement, tp.subscription_qos(real_time=self._real_time()),
                         hot, event_callbacks=self.health.event_callbacks())
        self.diag = dg.Updater(self, hardware_id=f"pneumatic cylinder {self.get_namespace()}")
        self.diag.add("inputs", dg.InputsTask([self.health], self.drops, {"measurement": self.gate},
                                              real_time=self._real_time))
        self.diag.add("observer", self._observer_status)

    def _real_time(self) -> bool:
        return not self.get_parameter("use_sim_time").value

    def on_measurement(self, msg: Any) -> None:
        got = self.meas_in.take(msg)
        if got is None:
            return
        self.health.tick()
        est, diverged = self.stream.step(got.row, got.event)
        if self.stream.supply_reason:
            self.drops.drop_value(tp.MEASUREMENT.name, "supply_pressure", self.stream.supply_reason,
                                  f"{got.row.supply_pressure} Pa; the model keeps {self.supply.value:.6g} Pa")
        if diverged:
            self.drops.note("divergence", f"observer diverged (|y - z1_hat| > "
                            f"{self.stream.divergence.threshold:g} m for {self.stream.divergence.samples} "
                            f"samples, or not finite): reset from the measurement at stamp {got.stamp_ns} ns")
        self.pub.publish(cdr.encode(tp.ESTIMATE, est, got.stamp_ns))

    def _observer_status(self, st: dg.Status) -> None:
        s = self.stream
        before = getattr(self, "_diverged_reported", 0)
        self._diverged_reported = s.divergence_resets
        if s.divergence_resets > before:
            st.summary(dg.WARN, f"diverged and reset {s.divergence_resets - before} times since the last report")
        else:
            st.summary(dg.OK, "tracking the measurement")
        st.add("residual max (m)", s.take_residual_max())
        st.add("residual (m)", s.residual)
        st.add("updates", s.updates)
        st.add("resets", s.resets)
        st.add("divergence resets", s.divergence_resets)
        st.add("bandwidth (rad/s)", s.eso.bandwidth)
        st.add("model supply pressure (Pa)", self.supply.value)
        st.add("adaptation", self.adaptation is not None)
        if self.adaptation is not None:
            for k, v in self.adaptation.status().items():
                st.add(k, v)

    def summary(self) -> str:
        s, d = self.stream, self.drops
        return (f"{s.updates} updates, {s.resets} resets ({self.gate.gaps} gaps, {self.gate.restarts} "
                f"restarts), {s.divergence_resets} divergence resets, {d.describe()}")


def main(args: list[str] | None = None) -> int:
    """Entry point (``python -m pneumatic_control.nodes.eso_node --ros-args ...``)."""
    return run_node(EsoNode, "eso_node", args)


if __name__ == "__main__":
    exit_process(main())
