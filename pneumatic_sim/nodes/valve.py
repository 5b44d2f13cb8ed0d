"""The valve driver of the simulated plant and its watchdog (pure Python, no rclpy).

:class:`ValveDriver` is what a proportional 5/3 valve's driver electronics do: it takes voltage
commands (each stamped with the sample it answers), holds the newest one, and puts the valve in
its safe state (0 V: the closed centre, the piston held by the trapped air) whenever it cannot
vouch for the command. The simulated plant integrates the driver's output over each sample
(:meth:`ValveDriver.interval`), so what the driver does is what the cylinder sees.

Fail-safes, each one an *episode* (one :class:`ValveEvent`, one log line):

* **watchdog** (``timeout``): a command is good for ``timeout`` s after the measurement it answers
  was published (monotonic clock). Two things keep that deadline independently of the plant's
  sample loop, so the valve goes safe even when the loop itself has stopped (a stall, a clock
  jump, a ``use_sim_time`` flip): an ``external`` watchdog
  (:class:`~pneumatic_sim.nodes.valve_watchdog.WatchdogProcess`, a process of its own, which no
  thread of the plant can hold up) whose trip the driver takes as the moment the valve went safe,
  and :class:`Watchdog`, a thread that logs the trip at the deadline (and trips by itself if there
  is no external watchdog). The sample loop checks the same age in samples (``timeout`` /
  ``period``) as it integrates, so a running loop never integrates a stale command.
  The time the valve went safe and how long after the deadline are recorded (``trip_late_ns``:
  the last :data:`TRIP_HISTORY` trips, and ``trip_late_max_ns``: the largest of all).
  A fresh command (one whose sample is at most half the timeout old, :data:`RELEASE_AGE`)
  releases it, unless ``latch_faults``: then it stays safe until :meth:`reset`.
* **emergency stop** (:meth:`emergency_stop`): safe at once, latched until :meth:`reset`.
* **resume slew limit** (``slew_rate``, V/s): after an outage (watchdog trip, reset, or a gap of
  more than ``gap_samples`` samples between two commands) the output moves to the command at most
  ``slew_rate * period`` V per sample until the command has stayed within that of the output for
  :data:`SETTLE_SAMPLES` samples; inactive otherwise, so a nominal run is untouched.

Thread-safe: commands and :meth:`interval` come from the sample loop, :meth:`expire` from the
watchdog thread, :meth:`emergency_stop` / :meth:`reset` from the service thread.
"""
from __future__ import annotations

import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

#: Valve command of the safe state, V (closed centre of a 5/3 proportional valve).
SAFE_VOLTAGE = 0.0

#: Driver states: no command yet / commanded / safe until a fresh command / safe until reset /
#: the run is over.
STATES = ("idle", "on", "tripped", "latched", "finished")

#: Reasons a command is not applied (counted in ``ValveDriver.refused``): not finite, beyond
#: u_max, not newer than the held one, latched, the run is over, its deadline already passed,
#: too old to release a tripped watchdog.
REFUSALS = ("non_finite", "out_of_range", "old", "latched", "finished", "expired", "too_old_to_resume")

#: A tripped watchdog is released only by a command whose sample is at most RELEASE_AGE of the
#: timeout old (so that it is good for at least the rest: a backlog answered after an outage does
#: not release it just to trip again), or, without a timeout (lockstep), one answering one of the
#: newest RELEASE_WINDOW + 1 published samples.
RELEASE_AGE = 0.5
RELEASE_WINDOW = 2
#: The resume slew limit stays active until it has left the command unchanged for this many
#: consecutive samples (the controller's recovery after an outage can move faster than the limit
#: after it first caught up: no step larger than the limit while it settles).
SETTLE_SAMPLES = 40
#: Watchdog trips whose lateness is kept one by one (``ValveDriver.trip_late_ns``); older ones
#: count only in ``trips`` and ``trip_late_max_ns`` (memory must not grow with the run).
TRIP_HISTORY = 16


@dataclass(frozen=True)
class ValveEvent:
    """One episode of the driver (a trip, a release, an e-stop, a reset, the end of the run)."""

    kind: str  #: "trip", "release", "estop", "reset", "finished"
    at_ns: int  #: monotonic ns
    sample: int  #: sample the newest applied command answers (-1: none yet)
    late_ns: int = 0  #: trip: ns from the deadline to the valve being safe
    detail: str = ""  #: what happened, for the log line
    interval: int = -1  #: first sample interval integrated after the event


class ValveDriver:
    """Held valve command with watchdog, e-stop latch and resume slew limit.

    Args:
        period: sample period, s.
        u_max: largest valid command magnitude, V (larger ones are refused, not clamped).
        timeout: s a command stays good after its measurement was published (None = forever).
        latch_faults: a watchdog trip latches like an e-stop (safe until :meth:`reset`).
        slew_rate: V/s limit of the output on resume after an outage (0 = no limit).
        gap_samples: a command more than this many samples after the previous one is a resume
            (None = only trips and resets are).
        clock: monotonic clock, ns (for tests).
        on_event: called with each :class:`ValveEvent` (from the thread that caused it).
        external: an independent watchdog (``arm(deadline_ns)``, ``disarm()``, ``tripped_at()``),
            e.g. :class:`~pneumatic_sim.nodes.valve_watchdog.WatchdogProcess`; None: only the
            in-process checks.

    Raises:
        ValueError: a non-finite or non-positive period, timeout, u_max, or a negative slew rate.
    """

    def __init__(self, *, period: float, u_max: float, timeout: float | None, latch_faults: bool = False,
                 slew_rate: float = 0.0, gap_samples: int | None = None,
                 clock: Callable[[], int] = time.monotonic_ns,
                 on_event: Callable[[ValveEvent], None] | None = None, external: Any = None) -> None:
        for name, v in (("period", period), ("u_max", u_max)) + ((("timeout", timeout),) if timeout is not None else ()):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not (math.isfinite(slew_rate) and slew_rate >= 0.0):
            raise ValueError(f"slew_rate must be finite and >= 0 V/s, got {slew_rate}")
        if gap_samples is not None and gap_samples < 1:
            raise ValueError(f"gap_samples must be >= 1 or None, got {gap_samples}")
        self.period, self.u_max = float(period), float(u_max)
        self.timeout_ns = None if timeout is None else int(round(timeout * 1e9))
        self.timeout_samples = None if timeout is None else max(1, int(round(timeout / period)))
        self.latch_faults = bool(latch_faults)
        self.step = slew_rate * period if slew_rate > 0.0 else math.inf  # V per sample on resume
        self.gap_samples = gap_samples
        self.clock = clock
        self.on_event = on_event
        self.external = external
        self.cond = threading.Condition(threading.RLock())  # the watchdog waits on it
        with self.cond:
            self._clear()

    def _clear(self) -> None:
        self.state = "idle"
        self.voltage, self.index = SAFE_VOLTAGE, -1  # the newest applied command and its sample
        self.deadline_ns: int | None = None  #: monotonic ns the held command expires (None: unarmed)
        self.output = SAFE_VOLTAGE  #: V over the interval integrated last
        self.last_interval = -1  #: the interval integrated last
        self.slewing = False  #: the resume slew limit is active
        self.settled = 0  #: consecutive samples the limit has not changed the output (while active)
        self.estopped = False  #: the latch is an e-stop (not a latched watchdog trip)
        self.safe_at_ns: int | None = None  #: monotonic ns the valve last went safe
        self.trips = 0  #: watchdog trips
        self.trips_by = {"wall clock": 0, "samples": 0}  #: which check saw it first
        #: ns from the deadline to safe (wall clock), of the last TRIP_HISTORY trips (bounded)
        self.trip_late_ns: deque[int] = deque(maxlen=TRIP_HISTORY)
        self.trip_late_max_ns = 0  #: the largest of every trip, ns (0 before the first)
        self.releases = 0
        self.estops = 0
        self.resets = 0
        self.gaps = 0  #: resumes after a gap in the commands (no trip)
        self.safe_samples = 0  #: intervals integrated at the safe voltage after the first command
        self.slewed_samples = 0  #: intervals whose output the slew limit changed
        self.refused = dict.fromkeys(REFUSALS, 0)  #: commands not applied, by reason

    # --- the sample loop ----------------------------------------------------------------

    def command(self, k: int, voltage: float, *, published_ns: int, newest: int | None = None) -> str | None:
        """A command answering sample ``k`` (published at monotonic ``published_ns``; ``newest``:
        the newest sample published so far) arrived.

        Returns:
            None if it is now the held command, else why not (one of :data:`REFUSALS`).
        """
        if not math.isfinite(voltage):
            return self._refuse("non_finite")
        if abs(voltage) > self.u_max * (1.0 + 1e-9):
            return self._refuse("out_of_range")
        external_trip = self._sync_external()  # (the valve went safe before this came)
        event = None
        with self.cond:
            reason = self._refusal(k, published_ns, newest)
            if reason is None:
                event = self._hold(k, voltage, published_ns)
            else:
                self.refused[reason] += 1
        self._emit(external_trip)
        self._emit(event)
        return reason

    def _refusal(self, k: int, published_ns: int, newest: int | None) -> str | None:
        if self.state in ("latched", "finished"):
            return self.state
        if k <= self.index:
            return "old"
        if self.timeout_ns is not None and published_ns + self.timeout_ns <= self.clock():
            return "expired"
        if self.state == "tripped":
            if self.timeout_ns is not None:
                if self.clock() - published_ns > RELEASE_AGE * self.timeout_ns:
                    return "too_old_to_resume"
            elif newest is not None and newest - k > RELEASE_WINDOW:
                return "too_old_to_resume"
        return None

    def _hold(self, k: int, voltage: float, published_ns: int) -> ValveEvent | None:
        """Make the command answering ``k`` the held one (under the lock); the release event, if any."""
        event = None
        if self.state == "tripped":
            self.slewing, self.settled = True, 0
            self.releases += 1
            event = ValveEvent("release", self.clock(), int(k), detail=(
                f"valve command back (sample {k}): watchdog released"
                + (", slew-limited" if self.step < math.inf else "")))
        elif self.state == "on" and self.gap_samples is not None and k - self.index > self.gap_samples:
            self.slewing, self.settled = True, 0
            self.gaps += 1
        was_idle = self.state == "idle"
        self.state = "on"
        self.voltage, self.index = float(voltage), int(k)
        self.deadline_ns = None if self.timeout_ns is None else int(published_ns) + self.timeout_ns
        if self.external is not None and self.deadline_ns is not None:
            self.external.arm(self.deadline_ns)
        if was_idle:
            self.cond.notify_all()  # the watchdog has a deadline now
        return event

    def interval(self, j: int) -> float:
        """The voltage held over ``[t_j, t_j+1]``, V: the plant integrates it at the tick of ``j + 1``.

        Checks the held command's age in samples (a running loop never integrates a stale
        command, whatever the watchdog thread's timing) and applies the resume slew limit.
        """
        event = self._sync_external(j)
        with self.cond:
            self.last_interval = int(j)
            if (self.state == "on" and self.timeout_samples is not None
                    and j - self.index > self.timeout_samples):
                event = self._trip(self.clock(), "samples", j)
                self._disarm_external()
            if self.state != "on":
                target = SAFE_VOLTAGE
                self.safe_samples += int(self.state not in ("idle", "finished"))
                self.output = target  # safe at once, never slewed
            else:
                target = self.voltage
                out = target
                if self.slewing:
                    delta = target - self.output  # (the command itself once within a step: exact)
                    out = target if abs(delta) <= self.step else self.output + math.copysign(self.step, delta)
                    self.slewed_samples += int(out != target)
                    self.settled = self.settled + 1 if out == target else 0
                    self.slewing = self.settled < SETTLE_SAMPLES
                self.output = out
            out = self.output
        self._emit(event)
        return out

    # --- the watchdog thread ----------------------------------------------------------------

    def expire(self, now_ns: int | None = None) -> bool:
        """Trip if the held command's deadline has passed (the watchdog's check); True if it did."""
        event = self._sync_external()
        if event is not None:
            self._emit(event)
            return True
        now = self.clock() if now_ns is None else int(now_ns)
        with self.cond:
            if self.state != "on" or self.deadline_ns is None or now < self.deadline_ns:
                return False
            event = self._trip(now, "wall clock", self.last_interval + 1)
            self._disarm_external()
        self._emit(event)
        return True

    def _sync_external(self, interval: int | None = None) -> ValveEvent | None:
        """Take the external watchdog's trip of the current deadline, if it saw one: the valve
        went safe when it did (returns the event to emit)."""
        if self.external is None:
            return None
        with self.cond:
            if self.state != "on" or self.deadline_ns is None:
                return None
            at = self.external.tripped_at()
            if at is None:
                return None
            event = self._trip(at, "watchdog process", self.last_interval + 1 if interval is None else interval)
            self._disarm_external()
            return event

    def _disarm_external(self) -> None:
        if self.external is not None:
            self.external.disarm()

    def trip(self, by: str) -> bool:
        """Trip now on a timeout of the caller's (lockstep's wall-clock wait); True if it did."""
        with self.cond:
            if self.state != "on":
                return False
            event = self._trip(self.clock(), by, self.last_interval + 1)
            self._disarm_external()
        self._emit(event)
        return True

    def _trip(self, now: int, by: str, interval: int) -> ValveEvent:
        late = max(0, now - self.deadline_ns) if self.deadline_ns is not None else 0
        self.trips += 1
        self.trips_by[by] = self.trips_by.get(by, 0) + 1
        self.trip_late_ns.append(late)
        self.trip_late_max_ns = max(self.trip_late_max_ns, late)
        self.safe_at_ns = now
        self.deadline_ns = None
        latch = self.latch_faults
        self.state = "latched" if latch else "tripped"
        self.estopped = False
        why = (f"no fresh valve command for {self.timeout_ns / 1e9:g} s" if self.timeout_ns is not None
               else by)
        return ValveEvent("trip", now, self.index, late, (
            f"watchdog: {why} (newest command answers sample {self.index}): valve to "
            f"{SAFE_VOLTAGE:g} V from sample {interval}, {late / 1e6:.1f} ms after the deadline ({by}), "
            + ("latched until ~/reset" if latch else "until a fresh command")), interval)

    # --- services ----------------------------------------------------------------------------

    def emergency_stop(self) -> str:
        """Valve to the safe state now, latched until :meth:`reset`; returns what was done."""
        with self.cond:
            if self.state == "finished":
                return "the run is over: valve already at 0 V"
            now = self.clock()
            self.estops += 1
            self.state, self.estopped, self.deadline_ns = "latched", True, None
            self._disarm_external()
            self.safe_at_ns = now
            event = ValveEvent("estop", now, self.index, detail=(
                f"emergency stop: valve to {SAFE_VOLTAGE:g} V from sample {self.last_interval + 1}, "
                f"latched until ~/reset"), interval=self.last_interval + 1)
        self._emit(event)
        return event.detail

    def reset(self) -> tuple[bool, str]:
        """Clear a latched e-stop or watchdog trip: the valve stays safe until a fresh command,
        then resumes slew-limited. Returns (something was latched, what was done)."""
        with self.cond:
            if self.state != "latched":
                return False, f"nothing latched (valve {self.state})"
            what = "emergency stop" if self.estopped else "latched watchdog trip"
            self.resets += 1
            self.state, self.estopped = "tripped", False
            event = ValveEvent("reset", self.clock(), self.index, detail=(
                f"reset ({what}): valve stays at {SAFE_VOLTAGE:g} V until a fresh command"))
        self._emit(event)
        return True, event.detail

    def finish(self) -> None:
        """The run is over: valve safe, watchdog disarmed, later commands refused."""
        with self.cond:
            self.state, self.deadline_ns = "finished", None
            self._disarm_external()
            self.safe_at_ns = self.clock()
            self.cond.notify_all()

    # --- helpers -------------------------------------------------------------------------------

    @property
    def safe(self) -> bool:
        """The valve is (or goes, from the next interval) at the safe voltage."""
        return self.state != "on"

    @property
    def latched(self) -> bool:
        return self.state == "latched"

    def _refuse(self, reason: str) -> str:
        with self.cond:
            self.refused[reason] += 1
        return reason

    def _emit(self, event: ValveEvent | None) -> None:
        if event is not None and self.on_event is not None:
            self.on_event(event)


class Watchdog:
    """A thread that trips ``driver`` at its deadline (:meth:`ValveDriver.expire`), independently
    of the sample loop. ``start()`` / ``stop()``; a daemon thread (it never blocks exit).

    Args:
        driver: the valve driver.
        priority: SCHED_FIFO priority of the thread (1-99; 0 = the normal scheduler), so that
            other processes on the machine do not delay it; if the system refuses (no
            CAP_SYS_NICE), the thread runs normally and :attr:`priority_error` says why.
    """

    def __init__(self, driver: ValveDriver, *, priority: int = 0, name: str = "valve-watchdog") -> None:
        if not 0 <= priority <= 99:
            raise ValueError(f"priority must be in 0..99, got {priority}")
        self.driver = driver
        self.priority = int(priority)
        self.priority_error: str | None = None
        self._started = threading.Event()
        self._stop = False
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        """Start the thread (returns once it runs, at its priority)."""
        self.thread.start()
        self._started.wait(5.0)

    def stop(self, timeout: float = 1.0) -> None:
        d = self.driver
        with d.cond:
            self._stop = True
            d.cond.notify_all()
        if self.thread.is_alive():
            self.thread.join(timeout)

    def _run(self) -> None:
        if self.priority:
            try:  # (Linux: pid 0 = this thread)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            except (OSError, AttributeError) as exc:
                self.priority_error = str(exc)
        self._started.set()
        d = self.driver
        while True:
            with d.cond:
                if self._stop:
                    return
                deadline = d.deadline_ns if d.state == "on" else None
                wait = 1.0 if deadline is None else (deadline - d.clock()) / 1e9
                if wait > 0.0:
                    d.cond.wait(min(wait, 1.0))  # re-read: the deadline moves with each command
                    continue
            d.expire()
