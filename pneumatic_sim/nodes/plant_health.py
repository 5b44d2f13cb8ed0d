"""plant_node's health on ``/diagnostics`` (pure Python: fills
:class:`pneumatic_control.nodes.diagnostics.Status`; the node's Updater publishes it at 1 Hz).

Tasks (one ``DiagnosticStatus`` each, named ``"<node>: <task>"``):

* ``valve``: the valve driver: state, held command and output (V), watchdog trips (by which
  check, and how late the valve went safe), e-stops, resets, samples at 0 V, slew-limited samples.
  OK while commanded, idle or finished; WARN while tripped (it releases on a fresh command);
  ERROR while latched (e-stop or latched trip: only ``~/reset`` releases it).
* ``loop``: samples published and their rate, commands answered / late / lost, command latency,
  catch-up samples, lockstep timeouts. WARN when late or lost commands went up since the last report;
  ERROR ``overloaded: ...`` (with the cause: the host's load) while commands are persistently late
  and the plant holds the valve safe for it (:class:`Overload`; logged when it starts and ends).
* ``commander``: who commands the valve, the publishers of ``valve_command``, refused sources,
  duplicate node names. WARN on more than one publisher; ERROR once a source was refused or two
  nodes share a name (someone else is trying to command this valve).
* ``device`` (backend ``device`` only): the I/O driver: ERROR ``I/O fault (REASON): ...`` while
  a fault is latched (valve safe, commands refused until ``~/reset`` reopens the device), else
  OK; faults by reason, reopens, the I/O time per sample (p50, p99).
* ``faults``: injected faults applied and pending; WARN while one is in effect (a test, not a
  nominal run).
"""
from __future__ import annotations

import math
import os
from collections import deque
from typing import Any, Mapping, Sequence

from pneumatic_control.nodes.diagnostics import ERROR, OK, WARN, Status


def valve_status(st: Status, valve: Any) -> None:
    """The ``valve`` task (``valve``: a :class:`~pneumatic_sim.nodes.valve.ValveDriver`)."""
    state = valve.state
    if state == "latched":
        st.summary(ERROR, "valve held at 0 V by an emergency stop until ~/reset" if valve.estopped
                   else "valve held at 0 V by a latched watchdog trip until ~/reset")
    elif state == "tripped":
        st.summary(WARN, "watchdog tripped: valve at 0 V until a fresh command")
    else:
        st.summary(OK, {"idle": "valve at 0 V until the first command", "on": "commanded",
                        "finished": "run finished: valve at 0 V"}[state])
    st.add("state", state)
    st.add("held command (V)", valve.voltage)
    st.add("held command answers sample", valve.index)
    st.add("output (V)", valve.output)
    st.add("watchdog trips", valve.trips)
    for by, n in sorted(valve.trips_by.items()):
        st.add(f"watchdog trips ({by})", n)
    late = valve.trip_late_ns
    st.add("safe after the deadline, latest (ms)", late[-1] / 1e6 if late else math.nan)
    st.add("safe after the deadline, max (ms)", valve.trip_late_max_ns / 1e6 if late else math.nan)
    st.add("samples at 0 V", valve.safe_samples)
    st.add("emergency stops", valve.estops)
    st.add("resets", valve.resets)
    st.add("resumes after a gap", valve.gaps)
    st.add("samples slew-limited", valve.slewed_samples)
    st.add("latch faults", valve.latch_faults)


def device_status(st: Status, device: Any) -> None:
    """The ``device`` task (``device``: a :class:`~pneumatic_sim.nodes.backend.DeviceBackend`)."""
    fault = device.fault
    if fault is not None:
        st.summary(ERROR, f"I/O fault ({fault.reason}): {fault.detail}; valve at 0 V, commands refused "
                          f"until ~/reset")
    else:
        st.summary(OK, "device answering")
    st.add("device", device.name)
    st.add("fault reason", fault.reason if fault is not None else "")
    st.add("I/O faults", device.faults)
    for reason, n in sorted(device.faults_by.items()):
        st.add(f"I/O faults ({reason})", n)
    st.add("reopens", device.reopens)
    p50, p99 = device.step_percentiles()
    st.add("I/O time per sample p50 (ms)", p50 * 1e3)
    st.add("I/O time per sample p99 (ms)", p99 * 1e3)


class Overload:
    """Commands persistently late: the host cannot run the loop at its rate (too much else on the
    CPU). The plant then holds its valve safe (a loop whose commands come late cannot vouch for
    them: a controller acting on states tens of ms old drives the piston into its stops) and says
    why, until the commands are on time again.

    Fed with the outcome of each sample whose command came (``late``: after the next tick), and
    of each sample the controller skipped within ``command_timeout`` before one it answered (late:
    it runs behind, answering only its newest); a command that never came otherwise is an outage
    (a dead or stopped controller), which the valve's watchdog handles, not a loop running behind.
    Overloaded once at least ``enter_fraction`` of the last ``window`` samples were late (at
    200 Hz, 50 % of 200: late or skipped samples for a second; a stall with no answer in it is
    the valve watchdog's to bridge); no longer once, from then on, at most ``leave_fraction`` of
    ``clear_window`` samples in a row were late (at 200 Hz a second with at most a quarter late:
    a loop that ran with some late commands before the load, as four processes beside a recorder
    on a slow host do, gets its valve back once the load goes; a 2 % bar kept such a graph held
    for good).

    Args:
        window, enter_fraction: samples looked at, and the late fraction (0-1) that enters.
        clear_window, leave_fraction: samples on time it takes to leave, and the late fraction
            (0-1) still allowed among them.
        loadavg: () -> the 1-minute load average (os.getloadavg()[0]); cpus: cores (for the cause).
    """

    def __init__(self, *, window: int = 200, enter_fraction: float = 0.5, clear_window: int = 200,
                 leave_fraction: float = 0.25, loadavg: Any = None, cpus: int | None = None) -> None:
        if not (0.0 <= leave_fraction < enter_fraction <= 1.0 and 1 <= window and 1 <= clear_window):
            raise ValueError("need 0 <= leave_fraction < enter_fraction <= 1 and windows >= 1, got "
                             f"{leave_fraction}, {enter_fraction}, {window}, {clear_window}")
        self.window, self.clear_window = int(window), int(clear_window)
        self.enter_late = enter_fraction * self.window
        self.leave_late = leave_fraction * self.clear_window
        self.loadavg = loadavg or (lambda: os.getloadavg()[0])
        self.cpus = cpus or os.cpu_count() or 1
        self.active = False  #: overloaded now
        self.episodes = 0  #: times it became overloaded
        self.samples_overloaded = 0  #: samples judged while overloaded
        self.text = ""  #: why, while active (the ERROR line of the loop task and the log)
        self._recent: deque[bool] = deque(maxlen=self.window)
        self._late = 0  # late samples in _recent
        self._since = 0  # samples since it entered
        self._late_since = 0  # of those, late

    def sample(self, late: bool) -> str | None:
        """One sample's outcome. Returns "enter" or "leave" when the state changes, else None."""
        late = bool(late)
        if len(self._recent) == self.window:
            self._late -= self._recent[0]
        self._recent.append(late)
        self._late += late
        if self.active:
            self.samples_overloaded += 1
            self._since += 1
            self._late_since += late
            if self._late_since > self.leave_late:  # not yet: count again from here
                self._since, self._late_since = 0, 0
            elif self._since >= self.clear_window:
                self.active, self.text = False, ""
                return "leave"
            return None
        if len(self._recent) < self.window or self._late < self.enter_late:
            return None
        self.active, self.episodes, self._since, self._late_since = True, self.episodes + 1, 0, 0
        load = self.loadavg()
        cause = (f"the host's CPU is overloaded: load average {load:.1f} on {self.cpus} cores"
                 if load >= 0.9 * self.cpus else
                 f"the loop's processes do not get the CPU in time (load average {load:.1f} on "
                 f"{self.cpus} cores: other work at a higher priority, or a slow host)")
        self.text = (f"overloaded: {100.0 * self._late / self.window:.0f} % of the last {self.window} "
                     f"valve commands missed their sample's tick; {cause}; the valve is held at 0 V "
                     f"until the commands are on time again for {self.clear_window} samples")
        return "enter"


class LoopStatus:
    """The ``loop`` task: publication and command timing (WARN when late/lost commands went up).

    Args:
        node: the plant node (``k``, ``tracker``, ``catch_up_published``, ``sim_clock``).
        clock: monotonic time source, s.
    """

    def __init__(self, node: Any, *, clock: Any) -> None:
        self.node, self.clock = node, clock
        self._prev = (clock(), 0, 0, 0)

    def __call__(self, st: Status) -> None:
        n, t = self.node, self.node.tracker
        now = self.clock()
        t0, k0, late0, lost0 = self._prev
        self._prev = (now, n.k, t.late, t.lost)
        rate = (n.k - k0) / (now - t0) if now > t0 else math.nan
        st.summary(OK, "publishing" if n.grid is not None else "waiting for the graph")
        st.add("samples published", n.k)
        st.add("sample rate (Hz)", rate)
        st.add("commands answered", t.answered)
        st.add("commands late", t.late)
        st.add("commands lost", t.lost)
        p50, p99, pmax = (1e3 * v for v in t.latency_percentiles())
        st.add("command latency p50 (ms)", p50)
        st.add("command latency p99 (ms)", p99)
        st.add("command latency max (ms)", pmax)
        st.add("samples caught up", n.catch_up_published)
        if n.sim_clock is not None:
            st.add("lockstep timeouts", n.sim_clock.timeouts)
        risen = [w for w, a, b in (("late", t.late, late0), ("lost", t.lost, lost0)) if a > b]
        if risen:
            st.merge(WARN, f"commands {' and '.join(risen)} since the last report")
        ov = getattr(n, "overload", None)
        if ov is not None:
            st.add("overloaded", ov.active)
            st.add("overload episodes", ov.episodes)
            if ov.active:
                st.merge(ERROR, ov.text)


def commander_status(st: Status, gate: Any, publishers: Mapping[bytes, str], duplicates: Sequence[str],
                     *, attributed: bool) -> None:
    """The ``commander`` task (``gate``: a :class:`~pneumatic_sim.nodes.commander.CommanderGate`;
    ``publishers``: GID -> node of ``valve_command`` now; ``attributed``: GIDs per message)."""
    from pneumatic_sim.nodes.commander import gid_text

    h = gate.holder
    st.summary(OK, f"{h.name} commands the valve" if h is not None else "no commander yet")
    st.add("commander", f"{h.name} (gid {gid_text(h.gid)})" if h is not None else "none")
    st.add("publishers of valve_command", len(publishers))
    for gid, name in sorted(publishers.items(), key=lambda kv: kv[1]):
        st.add(f"publisher {gid_text(gid)}", name)
    st.add("source per message (publisher gid)", attributed)
    st.add("allowed sources", ", ".join(gate.allowed) or "any (the first)")
    st.add("handovers (restarts)", gate.handovers)
    refused = gate.refused
    for src, n in sorted(refused.items()):
        st.add(f"refused from {src}", n)
    if gate.forgotten:
        st.add("sources forgotten (left the graph)", gate.forgotten)
        st.add("refused from forgotten sources", gate.refused_forgotten)
    if len(publishers) > 1:
        st.merge(WARN, f"{len(publishers)} publishers of valve_command")
    if refused:
        st.merge(ERROR, f"commands refused from {len(refused)} other source(s)")
    if duplicates:
        st.add("duplicate node names", ", ".join(duplicates))
        st.merge(ERROR, f"two or more nodes named {', '.join(duplicates)}")


def faults_status(st: Status, faults: Any) -> None:
    """The ``faults`` task (``faults``: a :class:`~pneumatic_sim.nodes.faults.FaultInjector`)."""
    st.summary(WARN if faults.active else OK,
               "fault injected: " + ", ".join(str(f) for _, f in list(faults.applied)[-3:]) if faults.active
               else "no fault in effect")
    st.add("faults applied", faults.applied_count)
    for k, f in faults.applied:  # (the last APPLIED_HISTORY)
        st.add(f"applied at sample {k}", str(f))
    st.add("faults pending", ", ".join(str(f) for f in faults.pending) or "none")
    for name, v in faults.plant_changes.items():
        st.add(f"plant {name}", v)
    if faults.command_delay_ns:
        st.add("command delay (ms)", faults.command_delay_ns / 1e6)
