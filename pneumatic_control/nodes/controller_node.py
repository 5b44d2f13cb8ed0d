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

Fail-safe behaviour (issue 7): every input passes the guard (:mod:`pneumatic_control.nodes.guard`;
dropped, counted, logged at most once a second per reason); a restart of the measurement stream
clears the matcher, of the reference stream its buffer. After a stall (a backlog of samples
complete in one wake-up of the loop) the samples more than ``stale_after`` periods older than the
newest are not answered but counted as ``backlog``; a sample more than ``resume_after`` periods
after the previous answered one resumes the controller (PID: integrator kept, derivative
restarted, nominal ``dt``: nothing integrated over the gap), and if the piston is then more than
1 mm from the reference (it stood still while the reference moved on, or a restarted node starts
far from it) the controller is given a reference that blends from the measured position into the
live one over ``resume_blend`` s (:mod:`pneumatic_control.core.resume`): no catch-up at full
valve. The same re-entry follows a *hold*: when ``hold_after`` measurements in a row report 0 V
applied (the valve's safe state: its watchdog, an emergency stop, or this controller's commands
refused, as a restarted one's are until the plant takes it as the commander) the controller holds
the piston where it is (the blend anchored at the measured position every sample) and re-enters
from there once the valve applies a voltage again. The BSMC's design model takes the measured supply pressure
(``measured_supply``, :mod:`pneumatic_control.core.supply`). Health on ``/diagnostics`` (``inputs``, ``control``).
"""
from __future__ import annotations

from typing import Any, Mapping

from rclpy.node import Node

from pneumatic_control.core.controllers import CONTROLLER_NAMES, GAIN_UNITS, PRESETS, resolve_gains
from pneumatic_control.errors import UsageError
from pneumatic_control.core.model_file import MODEL_FILE_HELP, design_model
from pneumatic_control.core.resume import HOLD_AFTER, RESUME_AFTER, RESUME_BLEND_S, ResumeBlend, ValveHold
from pneumatic_control.nodes import diagnostics as dg
from pneumatic_control.nodes.guard import RESTART, DropLog, GuardedInput, StampGate
from pneumatic_control.nodes.matching import Ready, SampleMatcher
from pneumatic_control.nodes.hotloop import HotGroup
from pneumatic_control.nodes.intra import first_hold_help, hot_publisher, hot_subscription
from pneumatic_control.nodes.params import ParameterTable, ParamSpec, exit_process, run_node
from pneumatic_control.core.scenarios import SCENARIO_NAMES, get_scenario
from pneumatic_control.core.stack import ControllerHalf
from pneumatic_control.core.supply import MEASURED_SUPPLY_HELP
from pneumatic_control.core.adaptation import ADAPTATION_HELP, DEFAULT as ADAPTATION_DEFAULT
from pneumatic_control.core.adaptation import (FRICTION_DEFAULT, FRICTION_HELP, LAW_HELP,
                                               LAW_SELECTION_DEFAULT, choice as adaptation_choice)
from pneumatic_msgs_py import cdr
from pneumatic_msgs_py import topics as tp


#: Allowed range of each gain (the unit is controllers.GAIN_UNITS[name]).
GAIN_RANGES = {"k1": (0.0, 1e4), "k2": (0.0, 1e4), "k3": (1e-3, 1e4), "c1": (0.0, 1e8),
               "c2": (0.0, 1e4), "friction_velocity": (0.0, 1.0),
               "kp": (0.0, 1e6), "ki": (0.0, 1e7), "kd": (0.0, 1e5),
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
                      "forward rather than wait"),
            ParamSpec("resume_after", RESUME_AFTER, "a sample more than this many periods after the previous "
                      "answered one resumes the controller (no integration over the gap)", 1, 1000),
            ParamSpec("resume_blend", RESUME_BLEND_S, "s over which the reference is blended from the measured "
                      "position into the live one after a resume more than 1 mm off it (0 = off)",
                      0.0, 10.0),
            ParamSpec("hold_after", HOLD_AFTER, "measurements in a row with 0 V applied (the valve's safe "
                      "state) while the newest command was not 0 V, after which the controller "
                      "holds the piston where it is until the valve applies a voltage again", 1, 1000),
            ParamSpec("measured_supply", True, MEASURED_SUPPLY_HELP),
            ParamSpec("adaptation", ADAPTATION_DEFAULT, ADAPTATION_HELP + " (bsmc only)"),
            ParamSpec("friction_adaptation", FRICTION_DEFAULT, FRICTION_HELP),
            ParamSpec("valve_law_selection", LAW_SELECTION_DEFAULT, LAW_HELP),
            ParamSpec("stale_after", 20, "samples of a backlog more than this many periods older "
                      "than its newest are not answered (20 = 0.1 s, the plant's command_timeout)",
                      0, 100000),
            ParamSpec("first_sample_subscribers", 0, first_hold_help(tp.VALVE_COMMAND.name), 0, 1000)])
        self.name_, sc = p["controller"], get_scenario(p["case"])
        defaults = resolve_gains(self.name_, p["preset"] or sc.controller_preset)
        self.gain_params = {f"{self.name_}.{g}": g for g in defaults}
        values = self.params.declare([
            ParamSpec(f"{self.name_}.{g}", float(v), f"{g}, {GAIN_UNITS[g]}", *GAIN_RANGES[g],
                      read_only=False) for g, v in defaults.items()])
        # the control stack's controller half (core/stack.py), on its own copy of the design model:
        # measured supply and flow-gain estimate (bsmc only; the rules eso_node's half runs on the
        # same measurements), then the law
        self.half = ControllerHalf(self.name_, design_model(sc, p["model_file"]), self._gains(values),
                                   dt=1.0 / p["rate_hz"], measured_supply=p["measured_supply"],
                                   adaptation=adaptation_choice(p["adaptation"], p["friction_adaptation"],
                                              p["valve_law_selection"]))
        self.model, self.supply, self.adaptation = self.half.model, self.half.supply, self.half.adaptation
        self.ctl = self.half.ctl
        self.params.on_change(self._apply_gains)
        self.dt = 1.0 / p["rate_hz"]
        self.period_ns = int(round(1e9 / p["rate_hz"]))
        self.resume_ns = p["resume_after"] * self.period_ns
        self.blend = ResumeBlend(duration=p["resume_blend"])
        self.hold = ValveHold(samples=p["hold_after"])
        self.stale_ns = p["stale_after"] * self.period_ns
        self.inactive_parameters = [f"{c}.{g}" for c, table in PRESETS.items() if c != self.name_
                                    for g in next(iter(table.values()))]
        self.matcher = SampleMatcher(needs_estimate=self.ctl.needs_estimate,
                                     exact_reference=p["exact_reference"])
        self.drops = DropLog(self.get_logger().warning)
        real_time = not self.get_parameter("use_sim_time").value  # best effort on a real-time clock
        qos, hot = tp.subscription_qos(real_time=real_time), HotGroup(on_drained=self._drained)  # the 200 Hz path: HotLoop
        self.pub_cmd = hot_publisher(self, tp.VALVE_COMMAND, tp.PUBLISHER_QOS, hot)
        self.pub_cmd.hold_first(p["first_sample_subscribers"], warn=self.get_logger().warning)
        self.pub_diag = hot_publisher(self, tp.CONTROLLER_DIAGNOSTICS, tp.PUBLISHER_QOS, hot)
        m = self.matcher
        inputs = [(tp.REFERENCE, m.reference), (tp.MEASUREMENT, m.measurement)]  # (the order served)
        inputs += [(tp.ESTIMATE, m.estimate)] if self.ctl.needs_estimate else []
        self.inputs, self.health = {}, {}
        for topic, add in inputs:
            inp = GuardedInput(topic, self.drops, gate=StampGate(self.period_ns))
            mon = dg.InputMonitor(topic.name, rate_hz=p["rate_hz"])
            self.inputs[topic.name], self.health[topic.name] = inp, mon
            hot_subscription(self, topic, lambda msg, inp=inp, mon=mon, add=add: self._take(inp, mon, add, msg),
                             qos, hot, event_callbacks=mon.event_callbacks())
        self.pending: list[Ready] = []
        self.prev_stamp: int | None = None
        self.failed = self.backlog = self.resumes = 0
        self.window = {"answered": 0, "saturated": 0}
        self.last_voltage = float("nan")
        self.diag = dg.Updater(self, hardware_id=f"pneumatic cylinder {self.get_namespace()}")
        order = sorted(self.health.values(), key=lambda mon: mon.topic != tp.MEASUREMENT.name)
        self.diag.add("inputs", dg.InputsTask(order, self.drops,
                                              {n: i.gate for n, i in self.inputs.items()},
                                              real_time=lambda: not self.get_parameter("use_sim_time").value))
        self.diag.add("control", self._control_status)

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

    def _take(self, inp: GuardedInput, mon: dg.InputMonitor, add: Any, msg: Any) -> None:
        got = inp.take(msg)
        if got is None:
            return
        mon.tick()
        if got.event == RESTART:  # a new time base: nothing of the old one is worth keeping
            if inp.topic is tp.MEASUREMENT:
                self.matcher.reset()
                self.hold.reset()
                self.pending.clear()
            elif inp.topic is tp.REFERENCE:
                self.matcher.references.clear()
        self.pending += add(got.stamp_ns, got.row)

    def _drained(self) -> None:
        """End of a wake-up of the loop: answer what completed, in stamp order, except a stale
        backlog: samples more than ``stale_after`` periods older than the newest complete one (the
        node was stopped or starved) are counted as ``backlog``, not answered."""
        if not self.pending:
            return
        ready, self.pending = sorted(self.pending, key=lambda r: r.stamp_ns), []
        oldest = ready[-1].stamp_ns - self.stale_ns
        fresh = [r for r in ready if r.stamp_ns >= oldest]
        self.backlog += len(ready) - len(fresh)
        for r in fresh:
            self._answer(r)

    def _answer(self, r: Ready) -> None:
        gap = None if self.prev_stamp is None else r.stamp_ns - self.prev_stamp
        self.prev_stamp = r.stamp_ns
        outage = gap is None or gap > self.resume_ns or gap <= 0  # start, or after an outage
        held = self.hold.update(r.measurement.applied_voltage, self.last_voltage)
        if outage or held:  # (held: anchored at the measured position again every sample)
            self.ctl.resume()
            self.resumes += outage and gap is not None
            self.blend.start(r.stamp_ns * 1e-9, r.measurement.position, r.reference, count=not held,
                             at_rest=r.measurement.applied_voltage == 0.0)  # (valve safe: from rest)
        dt = self.dt if outage else gap / 1e9  # (as the offline loop: lockstep runs equal it)
        ref = self.blend.apply(r.stamp_ns * 1e-9, r.reference)
        try:  # (new interval of the flow-gain estimate: not one period on, as eso_node's gate; no
            # friction feedforward while the blend runs: from the standing piston it is a step)
            out = self.half.control(ref, r.measurement, r.estimate, dt,
                                    new_interval=outage or gap != self.period_ns,
                                    friction_feedforward=not self.blend.active)
        except ValueError as exc:  # non-finite input (the guards make this unlikely)
            out = None
            self.failed += 1
            self.drops.note("failed", f"sample not answered: {exc}")
        if self.half.supply_reason:
            self.drops.drop_value(tp.MEASUREMENT.name, "supply_pressure", self.half.supply_reason,
                                  f"{r.measurement.supply_pressure} Pa; the model keeps {self.supply.value:.6g} Pa")
        if out is None:
            return
        self.window["answered"] += 1
        self.window["saturated"] += out.voltage != out.unsaturated_voltage
        self.last_voltage = out.voltage
        self.pub_cmd.publish(cdr.encode(tp.VALVE_COMMAND, (out.voltage, out.unsaturated_voltage), r.stamp_ns))
        if self.pub_diag.wanted():  # (with adaptation: the flow-gain factor this command used)
            values, fields = out.diagnostics, self.ctl.diagnostic_fields
            if self.adaptation is not None:
                values = (*values, self.adaptation.value, self.model.coulomb_friction)
                fields = (*fields, tp.FLOW_GAIN_FIELD[0], tp.FRICTION_FIELD[0])
            self.pub_diag.publish(cdr.encode(tp.CONTROLLER_DIAGNOSTICS, values, r.stamp_ns, fields=fields))

    def _control_status(self, st: dg.Status) -> None:
        n, sat = self.window["answered"], self.window["saturated"]
        prev = self.window.get("reported", (0, 0, 0))
        now = (self.backlog, self.resumes, self.failed)
        self.window.update(answered=0, saturated=0, reported=now)
        st.summary(dg.OK, f"{self.name_} answering" if n else f"{self.name_}: no sample answered")
        risen = [k for k, a, b in zip(("backlog dropped", "resumed", "failed"), now, prev) if a > b]
        if risen:
            st.merge(dg.WARN, "since the last report: " + ", ".join(risen))
        if self.hold.held:
            st.merge(dg.WARN, "valve in its safe state (0 V applied): holding the piston where it "
                              "is until the valve applies a command again")
        if n and sat / n > 0.5:
            st.merge(dg.WARN, f"valve saturated in {100.0 * sat / n:.0f} % of the samples")
        st.add("answered", self.matcher.answered)
        st.add("answered in the last report period", n)
        st.add("saturated (%)", 100.0 * sat / n if n else 0.0)
        st.add("command (V)", self.last_voltage)
        st.add("backlog dropped", self.backlog)
        st.add("resumed after a gap", self.resumes)
        st.add("resume blends", self.blend.blends)
        st.add("valve holds (0 V applied)", self.hold.holds)
        st.add("reference extrapolated", self.matcher.extrapolated)
        st.add("waiting for inputs", self.matcher.waiting)
        st.add("failed", self.failed)
        st.add("model supply pressure (Pa)", self.supply.value)
        st.add("adaptation", self.adaptation is not None)
        if self.adaptation is not None:
            for k, v in self.adaptation.status().items():
                st.add(k, v)

    def summary(self) -> str:
        m = self.matcher
        d = self.drops
        return (f"{self.name_}: {m.answered - self.backlog} samples answered, {self.backlog} backlog "
                f"dropped, {self.resumes} resumes ({self.blend.blends} blended), {self.hold.holds} valve holds "
                f"({self.hold.held_samples} samples), reference extrapolated for {m.extrapolated}, "
                f"{m.waited} waited for a reference, {m.skipped} skipped, {m.stale} stale inputs, "
                f"{self.failed} failed, {d.describe('inputs dropped')}")


def main(args: list[str] | None = None) -> int:
    """Entry point (``python -m pneumatic_control.nodes.controller_node --ros-args ...``)."""
    return run_node(ControllerNode, "controller_node", args)


if __name__ == "__main__":
    exit_process(main())
