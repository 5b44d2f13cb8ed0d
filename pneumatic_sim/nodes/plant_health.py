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
  (:class:`Overload`; logged when it starts and ends).
* ``commander``: who commands the valve, the publishers of ``valve_command``, refused sources,
  duplicate node names. WARN on more than one publisher; ERROR once a source was refused or two
  nodes share a name (someone else is trying to command this valve).
* ``faults``: injected faults applied and pending; WARN while one is in effect (a test, not a
  nominal run).
"""
from __future__ import annotations

import math
import os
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


class Overload:
    """Commands persistently late: the host cannot run the loop at its rate (too much else on the
    CPU), said with its cause.

    Fed once per report period (1 s) with the samples published and the commands that missed
    their tick (late or never came) in it: overloaded once ``periods`` periods in a row had at
    least ``enter_fraction`` of their commands late, no longer once ``periods`` periods in a row
    had at most ``leave_fraction``. Meanwhile the valve's watchdog keeps the valve safe (0 V
    once the newest command is ``command_timeout`` old) and the graph comes back by its bumpless
    path when the load goes; this only says why.

    Args:
        enter_fraction, leave_fraction: late fractions (0-1) that enter and leave the state.
        periods: report periods in a row needed to enter or leave.
        loadavg: () -> the 1-minute load average (os.getloadavg()[0]); cpus: cores.
    """

    def __init__(self, *, enter_fraction: float = 0.2, leave_fraction: float = 0.02, periods: int = 2,
                 loadavg: Any = None, cpus: int | None = None) -> None:
        if not 0.0 <= leave_fraction < enter_fraction <= 1.0 or periods < 1:
            raise ValueError("need 0 <= leave_fraction < enter_fraction <= 1 and periods >= 1, got "
                             f"{leave_fraction}, {enter_fraction}, {periods}")
        self.enter_fraction, self.leave_fraction, self.periods = enter_fraction, leave_fraction, int(periods)
        self.loadavg = loadavg or (lambda: os.getloadavg()[0])
        self.cpus = cpus or os.cpu_count() or 1
        self.active = False  #: overloaded now
        self.episodes = 0  #: times it became overloaded
        self.periods_overloaded = 0  #: report periods spent overloaded
        self.text = ""  #: why, while active (the ERROR line of the loop task and the log)
        self._run = 0  # periods in a row that point the other way
        self._late: list[float] = []

    def update(self, samples: int, late: int) -> str | None:
        """One report period: ``samples`` published, ``late`` commands that missed their tick.

        Returns:
            "enter" or "leave" when the state changes (log it), else None.
        """
        if samples <= 0:  # (not publishing: nothing to judge)
            return None
        frac = min(1.0, max(0, late) / samples)
        self._late = (self._late + [frac])[-self.periods:]
        self.periods_overloaded += self.active
        if self.active:
            self._run = self._run + 1 if frac <= self.leave_fraction else 0
            if self._run >= self.periods:
                self.active, self._run, self.text = False, 0, ""
                return "leave"
            return None
        self._run = self._run + 1 if frac >= self.enter_fraction else 0
        if self._run < self.periods:
            return None
        self.active, self._run, self.episodes = True, 0, self.episodes + 1
        load = self.loadavg()
        cause = (f"the host's CPU is overloaded: load average {load:.1f} on {self.cpus} cores"
                 if load >= 0.9 * self.cpus else
                 f"the loop's processes do not get the CPU in time (load average {load:.1f} on "
                 f"{self.cpus} cores: other work at a higher priority, or a slow host)")
        pct = 100.0 * sum(self._late) / len(self._late)
        self.text = (f"overloaded: {pct:.0f} % of the valve commands of the last {self.periods} s missed "
                     f"their sample's tick; {cause}; the valve's watchdog holds it safe (0 V) whenever "
                     f"the newest command is too old, and the loop resumes bumplessly when the load goes")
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
        if ov is None or n.sim_clock is not None:  # (lockstep: the world waits, nothing is late)
            return
        change = ov.update(n.k - k0, t.late - late0)
        if change == "enter":
            n.get_logger().error(ov.text)
        elif change == "leave":
            n.get_logger().info(f"no longer overloaded: valve commands on time again for "
                                f"{ov.periods} s")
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
