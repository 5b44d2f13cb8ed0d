"""``plant_node``: the simulated cylinder at ``rate_hz`` (``ros2 run pneumatic_control plant_node``).

A timer advances :class:`~pneumatic_sim.plant.Plant` by one sample with the latest valve command
held (0 V until one arrives) and publishes ``measurement``, ``plant/truth`` and (once the command
answering it arrives) ``plant/timing``, all stamped ``t_first + k / rate_hz`` (see
:mod:`pneumatic_sim.nodes.sampling`). The plant starts when ``measurement`` has
``wait_for_subscribers`` subscribers (and ``valve_command`` a publisher), plus ``start_delay`` s;
after ``duration`` s (0 = forever) it stops publishing.

Catch-up (``catch_up``): when the plant's own tick comes late (its process, or the whole
machine, stalled), the samples it missed are published in ``lockstep`` by default: each one once
the command answering the previous one has come (or ``catch_up_wait`` s have passed; a loop that
had stopped answering before is not waited for), so a stall
of the simulator is a pause of the simulated world, not a stretch of held commands the controller
never had a chance to answer. ``hold`` integrates every missed sample at once with the held
command (what a physical plant would do if its controller froze). Only the plant's own lateness
triggers this: with the plant on time, a late command is applied late either way.

Fail-safe: if no fresh command has come for ``command_timeout`` s of samples (the controller or
the observer died, or stalls), the valve goes to 0 V (closed centre) until one comes
(:class:`~pneumatic_sim.nodes.sampling.CommandHold`); each trip is logged and counted.

Clock (``clock``): ``realtime`` as above, or ``lockstep``: simulated time, sample ``k`` stamped
``k / rate_hz``, ``/clock`` published before each measurement, sample ``k + 1`` computed once the
command answering sample ``k`` is in (no timer paces it; ``lockstep_timeout`` s of wall time
without that command: the sample goes with the valve safe, counted); see
:mod:`pneumatic_sim.nodes.clock`. The plant is the clock source: it refuses ``use_sim_time``.
"""
from __future__ import annotations

import time
from typing import Any

from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from pneumatic_control.nodes.hotloop import HotGroup
from pneumatic_control.errors import UsageError
from pneumatic_control.nodes.params import ParameterTable, ParamSpec, exit_process, run_node
from pneumatic_control.core.scenarios import SCENARIO_NAMES, get_scenario
from pneumatic_msgs_py import cdr
from pneumatic_msgs_py import topics as tp
from pneumatic_sim.nodes.clock import (
    CLOCK_MODES, DEFAULT_LOCKSTEP_TIMEOUT, LockstepGate, sim_time_refusal)
from pneumatic_sim.nodes.sampling import CommandHold, CommandTracker, SampleGrid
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
    ParamSpec("catch_up", "lockstep", "after a late tick of the plant itself: lockstep (each missed "
              "sample waits for the previous one's command) or hold (all at once, held command)",
              choices=("lockstep", "hold")),
    ParamSpec("catch_up_wait", 0.005, "longest wait for a command during lockstep catch-up, s",
              0.0, 1.0),
    ParamSpec("command_timeout", 0.1, "valve to 0 V after this long without a fresh command, s "
              "(0 = hold the last command forever)", 0.0, 10.0),
    ParamSpec("clock", "realtime", "time source: realtime (the system clock paces the samples) or "
              "lockstep (simulated time: publishes /clock, sample k+1 once the command answering "
              "sample k is in)", choices=CLOCK_MODES),
    ParamSpec("lockstep_timeout", DEFAULT_LOCKSTEP_TIMEOUT, "lockstep: longest wall-clock wait for "
              "the command of a sample before it goes with the valve safe, s", 0.001, 60.0),
)


#: Lockstep catch-up waits for the command of sample k - 1 only if one of the LOCKSTEP_WINDOW
#: samples before it was answered (the loop is alive).
LOCKSTEP_WINDOW = 3


class PlantNode(Node):
    """Simulated plant + sensors; ``**kwargs`` go to ``Node`` (``context=``, ``parameter_overrides=``)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("plant_node", **kwargs)
        refused = sim_time_refusal("use_sim_time", self.get_parameter("use_sim_time").value)
        if refused:
            raise UsageError(refused)
        self.add_on_set_parameters_callback(_refuse_sim_time)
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
        timeout = int(round(p["command_timeout"] * p["rate_hz"]))
        self.hold = CommandHold(max(1, timeout) if p["command_timeout"] > 0 else None)
        self.last_tick, self.ready_at = None, None
        self.lockstep = p["catch_up"] == "lockstep"
        self.wait_ns = int(p["catch_up_wait"] * 1e9)
        self.catch_up_published = 0
        self.sim_clock = (LockstepGate(timeout=p["lockstep_timeout"], period=1.0 / p["rate_hz"])
                          if p["clock"] == "lockstep" else None)
        qos, self.hot = tp.CONTROL_QOS, HotGroup()  # the 200 Hz path: served by HotLoop
        self.pub_clock = (self.create_publisher(ClockMsg, tp.CLOCK_TOPIC, tp.CLOCK_QOS, callback_group=self.hot)
                          if self.sim_clock is not None else None)
        self.pub_meas = self.create_publisher(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name, tp.PUBLISHER_QOS,
                                              callback_group=self.hot)
        self.pub_truth = self.create_publisher(tp.TRUTH.msg_type, tp.TRUTH.name, tp.PUBLISHER_QOS,
                                               callback_group=self.hot)
        self.pub_timing = self.create_publisher(tp.TIMING.msg_type, tp.TIMING.name, tp.PUBLISHER_QOS,
                                                callback_group=self.hot)
        self.sub_cmd = self.create_subscription(tp.VALVE_COMMAND.msg_type, tp.VALVE_COMMAND.name,
                                                self.on_command, qos, callback_group=self.hot, raw=True)
        self.timer = None  # the sample timer, once the graph is up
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
        self.get_logger().info(f"starting: {rate:g} Hz, {self.plant.params.supply_pressure:.4g} Pa supply, "
                               f"clock {self.cfg['clock']}")
        if self.sim_clock is not None:  # sim time from 0; a steady-clock timer only for the timeout
            self.grid = SampleGrid(0, rate)
            self.timer = self.create_timer(self.grid.period, self.on_lockstep_timer, callback_group=self.hot,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))
            self._lockstep_next(safe=False)
            return
        self.grid = SampleGrid(self.get_clock().now().nanoseconds + int(round(1e9 / rate)), rate)
        self.timer = self.create_timer(self.grid.period, self.on_tick, callback_group=self.hot)

    def on_tick(self) -> None:
        mono = time.monotonic_ns()
        period = (mono - self.last_tick) / 1e9 if self.last_tick is not None else self.grid.period
        self.last_tick = mono
        self._publish_due(period)

    def _publish_due(self, period: float) -> None:
        """Publish every sample whose instant has passed; in lockstep catch-up, stop at the first
        one whose previous command has not come yet (on_command resumes)."""
        now_ns = self.get_clock().now().nanoseconds
        due = self.grid.due(now_ns)
        while self.k <= due:
            if self.n_samples is not None and self.k >= self.n_samples:
                self._finish()
                return
            if self.lockstep and self.k < due and self.k - 1 - LOCKSTEP_WINDOW <= self.hold.index < self.k - 1:
                # behind, and the loop answered one of the last few samples: give it its chance to
                # answer k - 1 (a loop that is not answering at all is not waited for)
                waited = time.monotonic_ns() - self.tracker.published_at(self.k - 1)
                if waited < self.wait_ns:
                    return
            self.catch_up_published += int(self.k < due)
            self._publish_sample(self.k, lateness=(now_ns - self.grid.stamp(self.k)) / 1e9, period=period)
            period = 0.0
            self.k += 1

    def _finish(self) -> None:
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None
            self.get_logger().info(f"finished: {self.k} samples published")

    def on_lockstep_timer(self) -> None:
        """Lockstep: the command of the newest sample is overdue (wall clock): advance, valve safe."""
        now, answering = time.monotonic_ns(), self.sim_clock.answering
        if self.n_samples is not None and self.k >= self.n_samples:  # the last sample's command
            if self.sim_clock.overdue(now):
                self._finish()
            return
        if self.sim_clock.expired(now):
            if answering:
                self.get_logger().warning(
                    f"lockstep: no valve command for sample {self.k - 1} within "
                    f"{self.cfg['lockstep_timeout']:g} s: valve to {self.hold.safe:g} V, advancing at "
                    f"{self.cfg['rate_hz']:g} Hz until the loop answers again")
            self._lockstep_next(safe=True)

    def _lockstep_next(self, *, safe: bool) -> None:
        """Lockstep: publish the next sample now (``safe``: without its command, valve safe)."""
        if self.n_samples is not None and self.k >= self.n_samples:
            self._finish()
            return
        mono = time.monotonic_ns()
        period = (mono - self.last_tick) / 1e9 if self.last_tick is not None else 0.0
        self.last_tick = mono
        self.pub_clock.publish(tp.clock_message(self.grid.stamp(self.k)))
        self._publish_sample(self.k, lateness=0.0, period=period, safe=safe)
        self.sim_clock.published(self.k, time.monotonic_ns())
        self.k += 1

    def _publish_sample(self, k: int, *, lateness: float, period: float, safe: bool = False) -> None:
        for j, row in self.tracker.tick(k):
            self.pub_timing.publish(cdr.encode(tp.TIMING, row, self.grid.stamp(j)))
        if k == 0:
            meas = self.plant.reset()
        else:
            u, tripped = self.hold.held(k - 1)
            if tripped:
                self.get_logger().warning(
                    f"no fresh valve command for {self.hold.timeout_samples} samples (newest answers "
                    f"sample {self.hold.index}): valve to {self.hold.safe:g} V until one comes")
            meas = self.plant.step(self.hold.safe if safe else u, self.grid.period)
        stamp = self.grid.stamp(k)
        self.tracker.published(k, time.monotonic_ns(), lateness=lateness, period=period)
        self.pub_meas.publish(cdr.encode(tp.MEASUREMENT, meas, stamp))
        self.pub_truth.publish(cdr.encode(tp.TRUTH, self.plant.truth, stamp))

    def on_command(self, msg: Any) -> None:
        received = time.monotonic_ns()
        stamp, cmd = cdr.decode(tp.VALVE_COMMAND, msg)
        k = self.grid.index(stamp) if self.grid is not None else None
        if k is None:
            self.tracker.unmatched += 1
            return
        was_tripped = self.hold.tripped
        if self.hold.command(k, cmd.voltage) and was_tripped:  # the newest finite command wins
            self.get_logger().info(f"valve command back (sample {k}): watchdog released")
        for j, row in self.tracker.received(k, received):
            self.pub_timing.publish(cdr.encode(tp.TIMING, row, self.grid.stamp(j)))
        if self.sim_clock is not None:
            was_answering = self.sim_clock.answering
            go = self.timer is not None and self.sim_clock.answered(k)
            if not was_answering:
                self.get_logger().info(f"lockstep: a valve command came again (sample {k}): waiting "
                                       f"for the newest sample's, lockstep resumes with it")
            if go:
                self._lockstep_next(safe=False)  # lockstep on sim time: the next sample now
        elif self.lockstep and self.timer is not None and k == self.k - 1:
            self._publish_due(0.0)  # lockstep catch-up: the next missed sample can go now

    def summary(self) -> str:
        t = self.tracker
        p50, p99, pmax = (1e3 * v for v in t.latency_percentiles())
        h = self.hold
        return (f"{self.k} samples, {t.answered} commands ({t.late} late, {t.lost} lost, "
                f"{t.unmatched} unmatched, {h.refused} non-finite refused), latency p50 {p50:.3f} ms, "
                f"p99 {p99:.3f} ms, max {pmax:.3f} ms; watchdog tripped {h.trips} times, "
                f"{h.safe_samples} samples at {h.safe:g} V; {self.catch_up_published} samples caught "
                f"up ({'lockstep' if self.lockstep else 'hold'})" + self._clock_summary())

    def _clock_summary(self) -> str:
        if self.sim_clock is None:
            return ""
        return (f"; clock lockstep (sim time): {self.sim_clock.timeouts} samples advanced on the "
                f"{self.cfg['lockstep_timeout']:g} s wall-clock timeout, valve at {self.hold.safe:g} V")


def _refuse_sim_time(params: list) -> Any:
    """On-set callback: the plant never runs on ``use_sim_time`` (it is the clock)."""
    from rcl_interfaces.msg import SetParametersResult

    for p in params:
        reason = sim_time_refusal(p.name, p.value)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
    return SetParametersResult(successful=True)


def main(args: list[str] | None = None) -> int:
    """Entry point (``python -m pneumatic_sim.nodes.plant_node --ros-args ...``)."""
    return run_node(PlantNode, "plant_node", args)


if __name__ == "__main__":
    exit_process(main())
