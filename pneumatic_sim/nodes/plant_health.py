"""plant_node's health on ``/diagnostics`` (pure Python: fills
:class:`pneumatic_control.nodes.diagnostics.Status`; the node's Updater publishes it at 1 Hz).

Tasks (one ``DiagnosticStatus`` each, named ``"<node>: <task>"``):

* ``valve``: the valve driver: state, held command and output (V), watchdog trips (by which
  check, and how late the valve went safe), e-stops, resets, samples at 0 V, slew-limited samples.
  OK while commanded, idle or finished; WARN while tripped (it releases on a fresh command);
  ERROR while latched (e-stop or latched trip: only ``~/reset`` releases it).
* ``loop``: samples published and their rate, commands answered / late / lost, command latency,
  catch-up samples, lockstep timeouts. WARN when late or lost commands went up since the last report.
* ``commander``: who commands the valve, the publishers of ``valve_command``, refused sources,
  duplicate node names. WARN on more than one publisher; ERROR once a source was refused or two
  nodes share a name (someone else is trying to command this valve).
* ``faults``: injected faults applied and pending; WARN while one is in effect (a test, not a
  nominal run).
"""
from __future__ import annotations

import math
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
