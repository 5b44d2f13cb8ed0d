"""``controller_node``: BSMC or PID (``ros2 run pneumatic_control controller_node``).

Answers each sample once its inputs are in (:mod:`pneumatic_control.nodes.matching`): the PID
answers the ``measurement``, the BSMC the ``estimate`` (with the measurement of the same stamp for
the pressures); the ``reference`` is taken for the measurement's time (exact stamp, else Taylor
extrapolation of the newest earlier sample). Publishes ``valve_command`` and
``controller/diagnostics`` stamped with the measurement they answer.

With ``exact_reference`` (lockstep runs on simulated time) a sample waits for the reference
stamped at it instead. The sample time of the PID is the stamp difference (the nominal one for the
first sample): stamps, not the node's clock, so it runs the same on ``use_sim_time``.

Parameters ``controller`` (``bsmc``/``pid``), ``case``, ``preset``, ``rate_hz`` and
``exact_reference`` are fixed at start; the gains (``bsmc.k1`` ... or ``pid.kp`` ..., defaults from the preset) can be changed
while running and apply from the next sample (the PID keeps its integrator).
"""
from __future__ import annotations

from typing import Any, Mapping

from rclpy.node import Node

from pneumatic_control.core.controllers import (
    CONTROLLER_NAMES, GAIN_UNITS, PRESETS, make_controller, resolve_gains)
from pneumatic_control.errors import UsageError
from pneumatic_control.core.model_file import MODEL_FILE_HELP, design_model
from pneumatic_control.nodes.matching import Ready, SampleMatcher
from pneumatic_control.nodes.hotloop import HotGroup
from pneumatic_control.nodes.params import ParameterTable, ParamSpec, run_node
from pneumatic_control.core.scenarios import SCENARIO_NAMES, get_scenario
from pneumatic_msgs_py import topics as tp
from pneumatic_msgs_py.samples import Estimate, Measurement, Reference

#: Allowed range of each gain (the unit is controllers.GAIN_UNITS[name]).
GAIN_RANGES = {"k1": (0.0, 1e4), "k2": (0.0, 1e4), "k3": (1e-3, 1e4), "c1": (0.0, 1e8),
               "c2": (0.0, 1e4), "kp": (0.0, 1e6), "ki": (0.0, 1e7), "kd": (0.0, 1e5),
               "derivative_filter": (1e-5, 10.0), "tracking_time": (1e-4, 100.0)}
ALL_PRESETS = tuple(sorted(set(PRESETS["bsmc"]) | set(PRESETS["pid"])))


class ControllerNode(Node):
    """Controller adapter; ``**kwargs`` go to ``Node`` (``context=``, ``parameter_overrides=``)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("controller_node", **kwargs)
        self.params = ParameterTable(self, check=self._check_gains)
        p = self.params.declare([
            ParamSpec("controller", "bsmc", "control law", choices=CONTROLLER_NAMES),
            ParamSpec("case", "1", "scenario whose plant is the design model", choices=SCENARIO_NAMES),
            ParamSpec("model_file", "", MODEL_FILE_HELP),
            ParamSpec("preset", "", "gain preset ('' = the case's)", choices=("",) + ALL_PRESETS),
            ParamSpec("rate_hz", tp.RATE_HZ, "nominal sample rate, Hz", 1.0, 2000.0),
            ParamSpec("exact_reference", False, "answer each sample with the reference stamped at "
                      "it, waiting for it (lockstep runs); false: carry the newest earlier one "
                      "forward rather than wait")])
        self.name_, sc = p["controller"], get_scenario(p["case"])
        self.model = design_model(sc, p["model_file"])
        defaults = resolve_gains(self.name_, p["preset"] or sc.controller_preset)
        self.gain_params = {f"{self.name_}.{g}": g for g in defaults}
        values = self.params.declare([
            ParamSpec(f"{self.name_}.{g}", float(v), f"{g}, {GAIN_UNITS[g]}", *GAIN_RANGES[g],
                      read_only=False) for g, v in defaults.items()])
        self.ctl = make_controller(self.name_, model=self.model, gains=self._gains(values))
        self.ctl.step(Reference(0.0, 0.0, 0.0, 0.0), Measurement(0.0, 3e5, 3e5, 0.0),
                      Estimate(0.0, 0.0, 0.0, 0.0, 0.0), 1.0 / p["rate_hz"])  # compile now
        self.ctl.reset()
        self.params.on_change(self._apply_gains)
        self.dt = 1.0 / p["rate_hz"]
        self.matcher = SampleMatcher(needs_estimate=self.ctl.needs_estimate,
                                     exact_reference=p["exact_reference"])
        qos, hot = tp.CONTROL_QOS, HotGroup()  # the 200 Hz path: served by HotLoop
        self.pub_cmd = self.create_publisher(tp.VALVE_COMMAND.msg_type, tp.VALVE_COMMAND.name, qos)
        self.pub_diag = self.create_publisher(tp.CONTROLLER_DIAGNOSTICS.msg_type,
                                              tp.CONTROLLER_DIAGNOSTICS.name, qos)
        m = self.matcher
        inputs = [(tp.REFERENCE, m.reference), (tp.MEASUREMENT, m.measurement)]
        inputs += [(tp.ESTIMATE, m.estimate)] if self.ctl.needs_estimate else []
        for topic, add in inputs:
            self.create_subscription(
                topic.msg_type, topic.name,
                lambda msg, topic=topic, add=add: self._answer(add(*tp.decode(topic, msg))),
                qos, callback_group=hot)
        self.prev_stamp: int | None = None
        self.failed = 0

    def _gains(self, values: Mapping[str, float]) -> dict[str, float]:
        return {self.gain_params[k]: v for k, v in values.items() if k in self.gain_params}

    def _check_gains(self, proposed: Mapping[str, Any]) -> str | None:
        if not hasattr(self, "gain_params"):
            return None
        gains = self._gains(proposed)
        if len(gains) < len(self.gain_params):  # still declaring: make_controller checks them all
            return None
        try:
            resolve_gains(self.name_, None, gains)
        except UsageError as exc:
            return str(exc)
        return None

    def _apply_gains(self, changed: Mapping[str, Any]) -> None:
        self.ctl.set_gains(self._gains({k: self.params.values[k] for k in self.gain_params}))
        self.get_logger().info(f"gains changed: {dict(changed)}")  # (the PID keeps its integrator)

    def _answer(self, ready: list[Ready]) -> None:
        for r in ready:
            dt = self.dt if self.prev_stamp is None else (r.stamp_ns - self.prev_stamp) / 1e9
            self.prev_stamp = r.stamp_ns
            try:
                out = self.ctl.step(r.reference, r.measurement, r.estimate, dt)
            except ValueError as exc:  # non-finite input
                self.failed += 1
                self.get_logger().warning(f"sample not answered: {exc}", throttle_duration_sec=1.0)
                continue
            self.pub_cmd.publish(tp.encode(tp.VALVE_COMMAND, (out.voltage, out.unsaturated_voltage),
                                           r.stamp_ns))
            self.pub_diag.publish(tp.encode(tp.CONTROLLER_DIAGNOSTICS, out.diagnostics, r.stamp_ns,
                                            fields=self.ctl.diagnostic_fields))

    def summary(self) -> str:
        m = self.matcher
        return (f"{self.name_}: {m.answered} samples answered, reference extrapolated for "
                f"{m.extrapolated}, {m.waited} waited for the first reference, {m.skipped} skipped, "
                f"{m.stale} stale inputs, {self.failed} failed")


def main(args: list[str] | None = None) -> int:
    """Entry point (``python -m pneumatic_control.nodes.controller_node --ros-args ...``)."""
    return run_node(ControllerNode, "controller_node", args)


if __name__ == "__main__":
    raise SystemExit(main())
