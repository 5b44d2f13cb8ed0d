"""``plant_node``: the simulated cylinder at ``rate_hz`` (``ros2 run pneumatic_control plant_node``).

A timer advances :class:`~pneumatic_sim.plant.Plant` by one sample with the output of its valve
driver (:class:`~pneumatic_sim.nodes.valve.ValveDriver`: the newest valve command, 0 V until one
arrives) and publishes ``measurement``, ``plant/truth`` and (once the command answering it
arrives) ``plant/timing``, all stamped ``t_first + k / rate_hz`` (see
:mod:`pneumatic_sim.nodes.sampling`). The plant starts when ``measurement`` has
``wait_for_subscribers`` subscribers (and ``valve_command`` a publisher), plus ``start_delay`` s;
after ``duration`` s (0 = forever) it stops publishing and puts the valve at 0 V.

Catch-up (``catch_up``): when the plant's own tick comes late (its process, or the whole
machine, stalled), the samples it missed are published in ``lockstep`` by default: each one once
the command answering the previous one has come (or ``catch_up_wait`` s have passed; a loop that
had stopped answering before is not waited for), so a stall of the simulator is a pause of the
simulated world, not a stretch of held commands the controller never had a chance to answer.
``hold`` integrates every missed sample at once with the held command (what a physical plant
would do if its controller froze). Only the plant's own lateness triggers this. A ``device``
backend (a real bench, or a twin) is read when a caught-up sample goes out: its sample is then
later than its stamp by the tick's lateness (reported in ``plant/timing``).

A ``device`` backend whose driver writes and reads in two calls (``write`` / ``read``, both
drivers of the package) gets each valve command written the moment it is taken (not held to the
next tick); the tick reads the sample. A device-paced driver (the serial board, which streams
its samples on its own clock) has its sample 0 read before the grid starts, and the grid is
put just before the board's frames: each tick then finds its frame in (or waits a fraction of a
millisecond for it) instead of waiting up to a period. Each tick publishes one sample, the
board's newest frame: a tick late by more than a period takes the newest of the frames waiting
(the older ones count as lost in the driver's sequence gaps) and does not catch up; a tick that
waited more than ``PHASE_SLIP_S`` for its frame (the ticks slipped ahead of the board's frames
after a stall) restarts the sample timer from that frame. The board's
clock and the host's drift apart slowly (crystals: tens of ppm); a tick that would stamp a frame
before its sample's instant publishes nothing and the next tick takes the board's newer frame.

Inputs are untrusted. A ``valve_command`` is applied only if it decodes, is finite and within
``+-u_max``, is stamped with one of the last ``command_timeout`` s of published samples, and comes
from the one commander (:mod:`pneumatic_sim.nodes.commander`; ``command_sources`` is an optional
allow-list); anything else is dropped and counted by reason, one log line per reason per second.

Fail-safe (:mod:`pneumatic_sim.nodes.valve`): the valve goes to 0 V when the held command's sample
is ``command_timeout`` s old, checked by a watchdog thread on its own deadline (so also when this
node's sample loop stops), until a fresh command comes (``latch_faults``: until ``~/reset``).
``~/emergency_stop`` and ``~/reset`` (std_srvs/srv/Trigger) latch and clear the safe state. On
resume the command is slew-limited (``resume_slew_rate``). Faults are injected with the ``faults``
parameter (:mod:`pneumatic_sim.nodes.faults`).

Clock (``clock``): ``realtime`` as above, or ``lockstep``: simulated time, sample ``k`` stamped
``k / rate_hz``, ``/clock`` published before each measurement, sample ``k + 1`` computed once the
command answering sample ``k`` is in (no timer paces it; ``lockstep_timeout`` s of wall time
without that command: the watchdog path, the valve safe, counted); see
:mod:`pneumatic_sim.nodes.clock`. In lockstep the simulated world waits with the loop, so the
valve's wall-clock watchdog is ``lockstep_timeout``'s. The plant is the clock source: it refuses
``use_sim_time``.
"""
from __future__ import annotations

import math
import time
from typing import Any, Mapping

from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_srvs.srv import Trigger

from pneumatic_control.errors import UsageError
from pneumatic_control.nodes import diagnostics as dg
from pneumatic_control.nodes.guard import DropLog, GuardedInput
from pneumatic_control.nodes.hotloop import HotGroup
from pneumatic_control.nodes.intra import LocalSubscription, hot_publisher, hot_subscription
from pneumatic_control.nodes.params import ParameterTable, ParamSpec, exit_process, run_node
from pneumatic_control.core.scenarios import SCENARIO_NAMES, get_scenario
from pneumatic_msgs_py import cdr
from pneumatic_msgs_py import topics as tp
from pneumatic_control.plant.contract import PlantIOError
from pneumatic_sim.nodes.backend import BACKENDS, DeviceBackend
from pneumatic_sim.nodes.clock import (
    CLOCK_MODES, DEFAULT_LOCKSTEP_TIMEOUT, LockstepGate, sim_time_refusal)
from pneumatic_sim.nodes.commander import UNKNOWN, CommanderGate, SourceTaker, duplicate_names
from pneumatic_sim.nodes.faults import FaultError, FaultInjector, parse_faults
from pneumatic_sim.nodes.plant_health import (
    LoopStatus, Overload, commander_status, device_status, faults_status, valve_status)
from pneumatic_sim.nodes.sampling import CommandTracker, PublishedSamples, SampleGrid
from pneumatic_sim.nodes.valve import ValveDriver, ValveEvent, Watchdog
from pneumatic_sim.nodes.valve_watchdog import WatchdogProcess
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
    ParamSpec("clock", "realtime", "time source: realtime (the system clock paces the samples) or "
              "lockstep (simulated time: publishes /clock, sample k+1 once the command answering "
              "sample k is in)", choices=CLOCK_MODES),
    ParamSpec("lockstep_timeout", DEFAULT_LOCKSTEP_TIMEOUT, "lockstep: longest wall-clock wait for "
              "the command of a sample before it goes with the valve safe, s", 0.001, 60.0),
)
SAFETY_PARAMS = (
    ParamSpec("command_timeout", 0.1, "valve to 0 V once the newest command's sample is this old, s "
              "(0 = hold the last command forever); also the stamp window of a command", 0.0, 10.0),
    ParamSpec("latch_faults", False, "a watchdog trip latches: valve at 0 V until ~/reset", read_only=False),
    ParamSpec("resume_slew_rate", 200.0, "largest rate of the valve command on resume after an "
              "outage (trip, reset, gap), V/s (0 = no limit)", 0.0, 1.0e5),
    ParamSpec("resume_gap", 0.02, "a command this long after the previous one's sample is a resume, s",
              0.0, 10.0),
    ParamSpec("watchdog_rt_priority", 20, "SCHED_FIFO priority of the valve's watchdog process and "
              "thread (0 = normal scheduling; needs CAP_SYS_NICE, else normal)", 0, 99),
    ParamSpec("command_sources", "", "allow-list: comma-separated fully qualified node names that "
              "may command the valve ('' = the first publisher)"),
    ParamSpec("faults", "", "faults to inject: KIND@TIME[:ARGS] separated by ';' (TIME: s of plant "
              "time; see docs/RELIABILITY.md)", read_only=False),
)

#: Lockstep catch-up waits for the command of sample k - 1 only if one of the LOCKSTEP_WINDOW
#: samples before it was answered (the loop is alive).
LOCKSTEP_WINDOW = 3
#: A device-paced backend (a board streaming its samples): the grid's sample 0 is stamped this
#: long before the board's first frame was read, s (the ticks then run just after the board's
#: frames, never before their sample's instant)
PHASE_MARGIN_S = 0.0005
#: ... and a tick that waited longer than this for its frame has slipped ahead of the board's
#: frames (after a stall of the host or the board): the timer restarts from that frame, s
PHASE_SLIP_S = 0.002
#: Seconds between two log lines of the same dropped-input reason.
DROP_LOG_PERIOD = 1.0


class PlantNode(Node):
    """Simulated plant + sensors; ``**kwargs`` go to ``Node`` (``context=``, ``parameter_overrides=``)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("plant_node", **kwargs)
        self._refuse_sim_time()
        self.params = ParameterTable(self, check=_check_faults)
        p = self.params.declare([
            ParamSpec("case", "1", "scenario whose plant is simulated", choices=SCENARIO_NAMES),
            ParamSpec("plant_preset", "", "plant preset instead of the case's ('' = the case's)",
                      choices=("",) + tuple(sorted(PLANT_PRESETS))),
            ParamSpec("backend", "sim", "what the node samples: sim (the simulated cylinder) or device (a "
                      "bench's I/O driver, from device_file; no plant/truth)", choices=BACKENDS),
            ParamSpec("device_file", "", "backend device: the device file (YAML: driver, addresses, "
                      "scaling; docs/HARDWARE.md)"),
            ParamSpec("io_timeout", 0.0, "backend device: a sample whose I/O takes longer is a timeout "
                      "fault, s (0 = one period)", 0.0, 1.0)])
        base = plant_preset(p["plant_preset"]) if p["plant_preset"] else get_scenario(p["case"]).plant
        p.update(self.params.declare(
            [ParamSpec(n, float(getattr(base, n)), d, lo, hi) for n, d, lo, hi in PLANT_FIELDS]
            + list(LOOP_PARAMS) + list(SAFETY_PARAMS)))
        self.device: DeviceBackend | None = None
        if p["backend"] == "device":
            self.plant = self.device = self._open_device(p, base.replace(**{n: p[n] for n, *_ in PLANT_FIELDS}))
        else:
            self.plant = Plant(base.replace(**{n: p[n] for n, *_ in PLANT_FIELDS}),
                               seed=p["seed"], substeps=p["substeps"])
            self.plant.step(0.0, 1.0 / p["rate_hz"]), self.plant.truth  # compile the kernels now,
            self.plant.reset()  # not on the first tick
        self.cfg = p
        self.n_samples = int(round(p["duration"] * p["rate_hz"])) if p["duration"] > 0 else None
        self.tracker = CommandTracker()
        self.grid: SampleGrid | None = None
        self.gate: PublishedSamples | None = None
        self.k = 0  # next sample to publish
        self._setup_safety(p)
        self.last_tick, self.ready_at = None, None
        self.written = -1  # newest sample whose command is on the device's valve already (split I/O)
        self.phase_resets = 0  # sample timer restarted on a board's frame
        self.first_sample: Any = None  # a device-paced backend's sample 0, read before the grid
        self.lockstep = p["catch_up"] == "lockstep"
        self.wait_ns = int(p["catch_up_wait"] * 1e9)
        self.catch_up_published = 0
        self.hot = HotGroup()  # the 200 Hz path: served by HotLoop
        qos = tp.subscription_qos(real_time=p["clock"] == "realtime")  # best effort in real time
        self.pub_clock = (hot_publisher(self, tp.CLOCK_TOPIC, tp.CLOCK_QOS, self.hot, ClockMsg)
                          if self.sim_clock is not None else None)
        self.pub_meas = hot_publisher(self, tp.MEASUREMENT, tp.PUBLISHER_QOS, self.hot)
        self.pub_truth = (hot_publisher(self, tp.TRUTH, tp.PUBLISHER_QOS, self.hot)
                          if self.device is None else None)  # (no truth on a bench)
        self.pub_timing = hot_publisher(self, tp.TIMING, tp.PUBLISHER_QOS, self.hot)
        self.sub_cmd = hot_subscription(self, tp.VALVE_COMMAND, self.on_command, qos, self.hot,
                                        event_callbacks=self.cmd_health.event_callbacks(), with_source=True)
        self.taker: SourceTaker | None = None
        self.attributed = isinstance(self.sub_cmd, LocalSubscription)  # (the bus names each source)
        if not self.attributed:
            try:  # the publisher's GID with each command (one commander)
                self.taker = SourceTaker(self.sub_cmd)
                self.sub_cmd.hot_take = self.taker.take
                self.attributed = True
            except (OSError, AttributeError) as exc:
                self.get_logger().warning(f"no publisher GID per command ({exc}): a second commander is "
                                          f"detected from the graph only")
        self.create_service(Trigger, "~/emergency_stop", self._on_estop)
        self.create_service(Trigger, "~/reset", self._on_reset)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.5, self._watch_graph, clock=steady)
        self._setup_diagnostics()
        self.timer = None  # the sample timer, once the graph is up
        self.wait_timer = self.create_timer(0.01, self.wait_for_graph, callback_group=self.hot)
        self.watchdog.start()
        if self.watchdog.priority_error:
            self.get_logger().info(f"watchdog thread at normal priority ({self.watchdog.priority_error})")

    # --- set-up ------------------------------------------------------------------------------

    def _open_device(self, p: Mapping[str, Any], params: Any) -> DeviceBackend:
        if not p["device_file"]:
            raise UsageError("backend device needs device_file (the device's YAML file)")
        try:
            dev = DeviceBackend(p["device_file"], params=params, period=p["io_timeout"] or 1.0 / p["rate_hz"])
        except PlantIOError as exc:
            raise UsageError(f"device_file {p['device_file']}: cannot open the device: {exc}") from exc
        self.get_logger().info(f"backend device: {dev.name}")
        return dev

    def _refuse_sim_time(self) -> None:
        refused = sim_time_refusal("use_sim_time", self.get_parameter("use_sim_time").value)
        if refused:
            raise UsageError(refused)
        self.add_on_set_parameters_callback(_refuse_sim_time)  # runs before the TimeSource's

    def _setup_safety(self, p: Mapping[str, Any]) -> None:
        rate, timeout = p["rate_hz"], p["command_timeout"]
        self.sim_clock = (LockstepGate(timeout=p["lockstep_timeout"], period=1.0 / rate)
                          if p["clock"] == "lockstep" else None)
        if self.sim_clock is not None:  # the world waits with the loop: lockstep_timeout is the watchdog
            timeout = 0.0
        gap = int(round(p["resume_gap"] * rate))
        self.external = None  # the valve's watchdog process (none needed in lockstep: the world waits)
        if timeout > 0:
            try:
                self.external = WatchdogProcess(priority=p["watchdog_rt_priority"])
            except OSError as exc:
                self.get_logger().warning(f"no watchdog process ({exc}): the watchdog thread alone keeps "
                                          f"the deadline")
        self.valve = ValveDriver(period=1.0 / rate, u_max=self.plant.params.u_max,
                                 timeout=timeout if timeout > 0 else None, latch_faults=p["latch_faults"],
                                 slew_rate=p["resume_slew_rate"], gap_samples=gap if gap >= 1 else None,
                                 on_event=self._on_valve_event, external=self.external)
        self.window = max(1, int(round(p["command_timeout"] * rate))) if p["command_timeout"] > 0 else self.tracker.max_wait
        self.watchdog = Watchdog(self.valve, priority=p["watchdog_rt_priority"])
        self.commander = CommanderGate(allowed=tuple(s.strip() for s in p["command_sources"].split(",") if s.strip()))
        self.faults = FaultInjector(supply_pressure=self.plant.params.supply_pressure,
                                    load_force=self.plant.params.load_force, rate_hz=rate,
                                    sonic_conductance=self.plant.params.sonic_conductance,
                                    paper_flow_gain=self.plant.params.paper_flow_gain)
        self.faults.schedule(parse_faults(p["faults"]))
        self.nominal_params, self._plant_changes = self.plant.params, {}
        self.delayed: list[tuple[int, int, float, int]] = []  # (release ns, k, V, published ns)
        self.clock_offset_ns = 0  # clock_jump faults
        self.drops = DropLog(self.get_logger().warning)
        self.cmd_in = GuardedInput(tp.VALVE_COMMAND, self.drops)  # decode; the stamp: our own grid
        self.cmd_health = dg.InputMonitor(tp.VALVE_COMMAND.name, rate_hz=rate)
        self._cmd_publishers: dict[bytes, str] = {}
        self._duplicates: list[str] = []
        self._dup_reported: set[str] = set()
        self._graph_looked = -1.0
        self.params.on_change(self._on_params)

    def _setup_diagnostics(self) -> None:
        self.diag = dg.Updater(self, hardware_id=f"pneumatic cylinder {self.get_namespace()}")
        inputs = dg.InputsTask([self.cmd_health], self.drops)

        def inputs_status(st: dg.Status) -> None:
            inputs(st)
            if self.valve.state == "finished":  # (no command is expected any more)
                st.summary(dg.OK, f"run finished after {self.k} samples")

        self.diag.add("inputs", inputs_status)
        self.diag.add("valve", lambda st: valve_status(st, self.valve))
        self.overload = Overload()
        self.diag.add("loop", LoopStatus(self, clock=time.monotonic))
        self.diag.add("commander", lambda st: commander_status(
            st, self.commander, self._cmd_publishers, self._duplicates, attributed=self.attributed))
        self.diag.add("faults", lambda st: faults_status(st, self.faults))
        if self.device is not None:
            self.diag.add("device", lambda st: device_status(st, self.device))

    def _on_params(self, changed: Mapping[str, Any]) -> None:
        if "faults" in changed:
            self.faults.schedule(parse_faults(changed["faults"]))
            self.get_logger().info(f"faults scheduled: {changed['faults'] or '(none)'}")
        if "latch_faults" in changed:
            self.valve.latch_faults = bool(changed["latch_faults"])

    # --- the sample loop -------------------------------------------------------------------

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
        # lockstep: sim time from 0; realtime: the node's clock, sample 0 one period from now; a
        # device-paced board: sample 0 is its next frame, read now (the ticks follow its frames)
        lockstep = self.sim_clock is not None
        t_first = self._now_ns() + int(round(1e9 / rate))
        paced = self.device is not None and self.device.device_paced and not lockstep
        if paced:  # (the timer at once: its ticks one period after this frame, just after the next)
            self.first_sample = self._device_sample(0)
            t_first = self._now_ns() - int(PHASE_MARGIN_S * 1e9)
            self.timer = self.create_timer(1.0 / rate, self.on_tick, callback_group=self.hot)
        self.grid = SampleGrid(0 if lockstep else t_first, rate)
        self.gate = PublishedSamples(self.grid, self.window)
        # (the stamp of sample 0 numbers the samples of the log lines for anyone reading the topics)
        self.get_logger().info(f"starting: {rate:g} Hz, {self.plant.params.supply_pressure:.4g} Pa supply, "
                               f"clock {self.cfg['clock']}, sample 0 stamped {self.grid.t_first_ns} ns")
        if lockstep:  # a steady-clock timer only for the timeout
            self.timer = self.create_timer(self.grid.period, self.on_lockstep_timer, callback_group=self.hot,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))
            self._lockstep_next()
            return
        if not paced:
            self.timer = self.create_timer(self.grid.period, self.on_tick, callback_group=self.hot)
        if self.first_sample is not None:
            self.on_tick()  # (sample 0 is in: publish it now)

    @staticmethod
    def _now_ns() -> int:
        """The node's ROS time, ns: the system clock (the plant refuses ``use_sim_time``, and rcl's
        ROS time without an override reads CLOCK_REALTIME, as ``time.time_ns`` does). Not
        rclpy's ``Clock.now``: 49 us a call inside the composed graph's tick (line profile),
        2.4 us in a loop of its own; ``time.time_ns`` 0.06 us."""
        return time.time_ns()

    def on_tick(self) -> None:
        mono = time.monotonic_ns()
        period = (mono - self.last_tick) / 1e9 if self.last_tick is not None else self.grid.period
        self.last_tick = mono
        self._publish_due(period)

    def _publish_due(self, period: float) -> None:
        """Publish every sample whose instant has passed; in lockstep catch-up, stop at the first
        one whose previous command has not come yet (on_command resumes)."""
        now_ns = self._now_ns() + self.clock_offset_ns
        due = self.grid.due(now_ns)
        if self.device is not None and self.device.device_paced and self.k > 0:
            # the board paces: one sample a tick, its newest frame (never two reads in one tick: the
            # second would wait a period for the board's next frame, and every later tick with it)
            due = self.k if self.grid.stamp(self.k) <= now_ns else self.k - 1
        while self.k <= due:
            if self.n_samples is not None and self.k >= self.n_samples:
                self._finish()
                return
            if self.lockstep and self.k < due and self.k - 1 - LOCKSTEP_WINDOW <= self.valve.index < self.k - 1:
                # behind, and the loop answered one of the last few samples: give it its chance to
                # answer k - 1 (a loop that is not answering at all is not waited for)
                waited = time.monotonic_ns() - self.tracker.published_at(self.k - 1)
                if waited < self.wait_ns:
                    return
            self.catch_up_published += int(self.k < due)
            if self._inject(self.k):  # a plant_stall / clock_jump fault: start over
                return
            self._publish_sample(self.k, lateness=(now_ns - self.grid.stamp(self.k)) / 1e9, period=period)
            period = 0.0
            self.k += 1

    def _finish(self) -> None:
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None
            self.valve.finish()
            if self.device is not None:
                self.device.safe()
            self.get_logger().info(f"finished: {self.k} samples published, valve at 0 V")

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
                    f"{self.cfg['lockstep_timeout']:g} s: valve to 0 V, advancing at "
                    f"{self.cfg['rate_hz']:g} Hz until the loop answers again")
            self.valve.trip("lockstep timeout")  # (the watchdog path: one episode)
            self._lockstep_next()

    def _lockstep_next(self) -> None:
        """Lockstep: publish the next sample now."""
        if self.n_samples is not None and self.k >= self.n_samples:
            self._finish()
            return
        self._inject(self.k)  # (plant_stall pauses sim time with the loop; clock_jump: no effect)
        mono = time.monotonic_ns()
        period = (mono - self.last_tick) / 1e9 if self.last_tick is not None else 0.0
        self.last_tick = mono
        self.pub_clock.publish(tp.clock_message(self.grid.stamp(self.k)))
        self._publish_sample(self.k, lateness=0.0, period=period)
        self.sim_clock.published(self.k, time.monotonic_ns())
        self.k += 1

    def _publish_sample(self, k: int, *, lateness: float, period: float) -> None:
        self._release_delayed()
        self._publish_timing(self.tracker.tick(k))
        if self.device is not None:
            meas = self._device_sample(k)
            if meas is None:  # (a latched I/O fault: no sample to vouch for)
                return
        else:
            meas = self.plant.reset() if k == 0 else self.plant.step(self.valve.interval(k - 1), self.grid.period)
        stamp = self.grid.stamp(k)
        if self.faults.publishes(k):  # (an encoder dropout publishes no measurement)
            mono = time.monotonic_ns()
            self.tracker.published(k, mono, lateness=lateness, period=period)
            self.gate.published(k, mono)
            self.pub_meas.publish(cdr.encode(tp.MEASUREMENT, self.faults.sense(k, meas), stamp))
        if self.pub_truth is not None and self.pub_truth.wanted():  # (evaluation topics: built only while someone listens)
            self.pub_truth.publish(cdr.encode(tp.TRUTH, self.plant.truth, stamp))

    def _publish_timing(self, rows: list, *, answered: bool = False) -> None:
        """The settled samples' timing rows: to ``plant/timing`` (if someone listens) and, in real
        time, to the overload check (which holds the valve safe while commands come late).

        ``answered``: the rows end with the sample a command just answered (the ones before it
        were skipped). A skipped sample within ``command_timeout`` of that answer counts as late
        there: the controller runs behind and answers only the newest of its samples (a controller
        starved of the CPU answered 4 % of them, and the check, fed those alone, never filled).
        One given up on (no answer within ``max_wait`` samples) or skipped further back is an
        outage, the valve watchdog's, not a loop running behind: a controller stopped or
        restarted for a second, then on time again."""
        if not rows:
            return
        if self.pub_timing.wanted():
            for j, row in rows:
                self.pub_timing.publish(cdr.encode(tp.TIMING, row, self.grid.stamp(j)))
        if self.sim_clock is None:
            near = rows[-1][0] - self.window if answered else math.inf
            for j, row in rows:
                if row.command_latency != row.command_latency and j < near:  # NaN: lost
                    continue
                change = self.overload.sample(row.command_late)
                if change == "enter":
                    self.get_logger().error(self.overload.text)
                    self.valve.trip("overload")
                elif change == "leave":
                    self.get_logger().info(f"no longer overloaded: valve commands on time again for "
                                           f"{self.overload.clear_window} samples; the valve takes them again")

    # --- the device backend ------------------------------------------------------------------

    def _device_sample(self, k: int) -> Any:
        """Sample ``k`` from the device (its valve written with the interval's command), or None
        while an I/O fault is latched (the valve safe, commands refused, until ~/reset)."""
        dev = self.device
        if k == 0 and self.first_sample is not None:
            first, self.first_sample = self.first_sample, None
            return first
        if dev.fault is not None:
            if self.written < k - 1:
                self.valve.interval(k - 1)  # (the valve driver's bookkeeping; the device stays safe)
            return None
        try:
            if k == 0:
                return dev.reset()
            if self.written == k - 1:  # (its command was written when it came)
                t0 = time.monotonic()
                meas = dev.read()
                waited = time.monotonic() - t0
                if dev.device_paced and waited > PHASE_SLIP_S and self.timer is not None:
                    self.timer.reset()  # (the ticks had slipped ahead of the board's frames)
                    self.phase_resets += 1
                return meas
            return dev.step(self.valve.interval(k - 1), self.grid.period)
        except PlantIOError as exc:
            self.valve.trip(f"I/O fault ({exc.reason})")
            self.get_logger().error(f"device I/O fault at sample {k}: {exc}: valve to 0 V, commands refused "
                                    f"until ~/reset")
            return None

    def _device_write(self, k: int) -> None:
        """Write the valve's voltage of interval ``k`` now (a split driver: the command of the
        newest sample, the moment it is taken), not at the next tick."""
        self.written = k
        try:
            self.device.write(self.valve.interval(k))
        except PlantIOError as exc:
            self.valve.trip(f"I/O fault ({exc.reason})")
            self.get_logger().error(f"device I/O fault at sample {k} (writing its command): {exc}: valve "
                                    f"to 0 V, commands refused until ~/reset")

    # --- valve commands --------------------------------------------------------------------

    def on_command(self, got: Any) -> None:
        received = time.monotonic_ns()
        msg, gid = got if isinstance(got, tuple) else (got, None)
        taken = self.cmd_in.take(msg)  # labels, lengths, finite values, a sane stamp
        if taken is None:
            return
        stamp, cmd = taken.stamp_ns, taken.row
        if self.device is not None and self.device.fault is not None:
            self.drops.drop(tp.VALVE_COMMAND.name, "io_fault", f"device I/O fault ({self.device.fault.reason})")
            return
        where = self.gate.check(stamp) if self.gate is not None else "before_start"
        if isinstance(where, str):
            newest = self.gate.newest if self.gate is not None else -1
            self.drops.drop(tp.VALVE_COMMAND.name, where, f"stamp {stamp} ns is not one of the last "
                            f"{self.window} samples' (newest published: {newest})")
            return
        k, published_ns = where
        ok, line = self.commander.offer(gid, self._source_name(gid))
        if not ok:
            if line:
                self.get_logger().error(line)
            self.drops.drop(tp.VALVE_COMMAND.name, "source")
            return
        if line:
            self.get_logger().info(line)
        self.cmd_health.tick()
        if self.faults.command_delay_ns:
            self.delayed.append((received + self.faults.command_delay_ns, k, cmd.voltage, published_ns))
            return
        self._apply(k, cmd.voltage, published_ns, received)

    def _apply(self, k: int, voltage: float, published_ns: int, received: int) -> None:
        refused = ("overloaded" if self.overload.active else
                   self.valve.command(k, voltage, published_ns=published_ns, newest=self.gate.newest))
        if refused is not None:
            self.drops.drop(tp.VALVE_COMMAND.name, refused, f"{voltage!r} V for sample {k}")
        else:
            self.commander.commander_applied()
            if self.device is not None and k == self.k - 1 and k > self.written and self.device.split:
                self._device_write(k)
        self._publish_timing(self.tracker.received(k, received), answered=True)
        if self.sim_clock is not None:
            was_answering = self.sim_clock.answering
            go = self.timer is not None and self.sim_clock.answered(k)
            if not was_answering:
                self.get_logger().info(f"lockstep: a valve command came again (sample {k}): waiting "
                                       f"for the newest sample's, lockstep resumes with it")
            if go:
                self._lockstep_next()  # lockstep on sim time: the next sample now
        elif (self.lockstep and self.timer is not None and k == self.k - 1
              and not (self.device is not None and self.device.device_paced)):  # (the board paces)
            self._publish_due(0.0)  # lockstep catch-up: the next missed sample can go now

    def _release_delayed(self) -> None:
        now = time.monotonic_ns()
        while self.delayed and self.delayed[0][0] <= now:
            _, k, v, pub = self.delayed.pop(0)
            self._apply(k, v, pub, now)

    def _source_name(self, gid: bytes | None) -> str:
        name = self.commander.name_of(gid)
        now = time.monotonic()
        if name is None and gid is not None and now - self._graph_looked >= 0.05:
            self._graph_looked = now  # a publisher the graph did not name yet: look again
            self._watch_graph(report=False)
            name = self.commander.name_of(gid)
        return name or UNKNOWN

    # --- faults ------------------------------------------------------------------------------

    def _inject(self, k: int) -> bool:
        """Apply the faults due at sample ``k``; True if the loop must look at the clock again."""
        again = False
        for f in self.faults.due(k):
            self.get_logger().warning(f"fault injected at sample {k}: {f}")
            if f.kind == "plant_stall":
                time.sleep(f.value / 1e3)  # (the fault: this loop stops; the watchdog must not)
                again = True
            elif f.kind == "clock_jump":
                self.clock_offset_ns += int(round(f.value * 1e9))
                again = True
        changes = self.faults.plant_changes
        if changes != self._plant_changes and self.device is None:  # a supply-pressure, load or flow-gain step
            self._plant_changes = changes
            self.plant.set_params(self.nominal_params.replace(**changes))
        return again

    # --- safety services, graph, events --------------------------------------------------

    def _on_estop(self, _req: Any, resp: Any) -> Any:
        resp.success, resp.message = True, self.valve.emergency_stop()
        if self.device is not None:
            self.device.safe()  # (now, not at the next sample)
        return resp

    def _on_reset(self, _req: Any, resp: Any) -> Any:
        if self.device is not None and self.device.fault is not None:
            try:
                text = self.device.reopen()
            except PlantIOError as exc:
                resp.success, resp.message = False, f"device I/O fault stays latched: {exc}"
                self.get_logger().error(resp.message)
                return resp
            self.get_logger().info(f"reset: {text}; the valve resumes with a fresh command")
            latched, more = self.valve.reset()
            resp.success, resp.message = True, text + (f"; {more}" if latched else "")
            return resp
        latched, text = self.valve.reset()
        forgiven = self.commander.forgive()
        if forgiven:
            text += f"; {forgiven} refused source(s) may command again"
            self.get_logger().info(f"reset: {forgiven} refused source(s) forgotten")
        resp.success, resp.message = latched or forgiven > 0, text
        return resp

    def _on_valve_event(self, ev: ValveEvent) -> None:
        log = self.get_logger()
        if ev.kind in ("trip", "estop") and self.device is not None:
            self.device.safe()  # (the valve written safe now, from the thread that tripped)
        if ev.kind == "trip":
            self.commander.commander_silent()
            log.warning(ev.detail)
        elif ev.kind == "estop":
            log.error(ev.detail)
        else:
            log.info(ev.detail)

    def _watch_graph(self, report: bool = True) -> None:
        try:
            infos = self.get_publishers_info_by_topic(self.sub_cmd.topic_name)
            names = self.get_node_names_and_namespaces()
        except Exception:  # noqa: BLE001  (the context is shutting down)
            return
        pubs = {bytes(i.endpoint_gid): _fq(i.node_namespace, i.node_name) for i in infos}
        self._cmd_publishers = pubs
        for line in self.commander.graph(pubs):
            self.get_logger().warning(line)
        if report:
            self._duplicates = duplicate_names(names)
            for dup in self._duplicates:
                if dup not in self._dup_reported:
                    self._dup_reported.add(dup)
                    self.get_logger().error(f"two or more nodes are named {dup} on this ROS domain")

    def stopped(self) -> None:
        """The node no longer spins (``run_node``, before the summary line): the run is over for
        the valve too (0 V, the watchdog disarmed: no trip of a loop that was stopped on purpose)."""
        self.valve.finish()
        if self.device is not None:
            self.device.close()

    def summary(self) -> str:
        t, v = self.tracker, self.valve
        p50, p99, pmax = (1e3 * x for x in t.latency_percentiles())
        late = v.trip_late_max_ns / 1e6
        return (f"{self.k} samples, {t.answered} commands ({t.late} late, {t.lost} lost, "
                f"{t.unmatched} unmatched), latency p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {pmax:.3f} ms; "
                f"{self.drops.describe('inputs dropped')}; watchdog tripped {v.trips} times (at most "
                f"{late:.1f} ms after its deadline), {v.safe_samples} samples at 0 V, {v.estops} e-stops, "
                f"{v.resets} resets, {v.slewed_samples} samples slew-limited; "
                f"{self.catch_up_published} samples caught up ({'lockstep' if self.lockstep else 'hold'}); "
                f"overloaded {self.overload.episodes} times ({self.overload.samples_overloaded} samples)"
                + self._clock_summary() + self._device_summary())

    def _device_summary(self) -> str:
        if self.device is None:
            return ""
        paced = (f", sample timer restarted on the board's frame {self.phase_resets} times"
                 if self.device.device_paced else "")
        return f"; {self.device.summary()}{paced}"

    def _clock_summary(self) -> str:
        if self.sim_clock is None:
            return ""
        return (f"; clock lockstep (sim time): {self.sim_clock.timeouts} samples advanced on the "
                f"{self.cfg['lockstep_timeout']:g} s wall-clock timeout, valve at 0 V")

    def destroy_node(self) -> None:
        self.watchdog.stop()
        if self.device is not None:
            self.device.close()
        if self.external is not None:
            self.external.close()
        if self.taker is not None:
            self.sub_cmd.hot_take = None
        super().destroy_node()
        if self.taker is not None:
            self.taker.close()


def _fq(namespace: str, name: str) -> str:
    if "_NODE_NAME_UNKNOWN_" in name:  # (the endpoint is known before its node)
        return UNKNOWN
    return namespace.rstrip("/") + "/" + name


def _refuse_sim_time(params: list) -> Any:
    """On-set callback: the plant never runs on ``use_sim_time`` (it is the clock)."""
    from rcl_interfaces.msg import SetParametersResult

    for p in params:
        reason = sim_time_refusal(p.name, p.value)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
    return SetParametersResult(successful=True)


def _check_faults(proposed: Mapping[str, Any]) -> str | None:
    try:
        parse_faults(str(proposed.get("faults", "")))
    except FaultError as exc:
        return str(exc)
    return None


def main(args: list[str] | None = None) -> int:
    """Entry point (``python -m pneumatic_sim.nodes.plant_node --ros-args ...``)."""
    return run_node(PlantNode, "plant_node", args)


if __name__ == "__main__":
    exit_process(main())
