"""The plant node's clock: real time, or lockstep on simulated time (pure Python, no rclpy).

The plant is the time source of the graph (parameter ``clock``):

* ``realtime`` (default): samples on the plant node's system clock, one every ``1 / rate_hz`` s of
  wall time (:class:`~pneumatic_sim.nodes.sampling.SampleGrid` started at ``now + Ts``).
* ``lockstep``: simulated time. Sample ``k`` is stamped ``k * Ts`` (sim time starts at 0, as
  the offline simulator's ``t_k = k * Ts``), ``/clock`` carries that stamp just before measurement
  ``k`` goes out, and sample ``k + 1`` is computed only once the command answering sample ``k``
  is in -- so the graph runs as fast as its loop allows and computes exactly what
  ``pneumatic simulate`` computes. If that command has not come within ``lockstep_timeout`` s of
  wall time (a node died or hangs), the plant takes the watchdog path: it advances anyway with
  the valve at its safe state for that sample, counts it, and from then on advances one sample
  per ``Ts`` of wall time (real-time pace, valve safe) until a command comes again (for any
  sample: the loop is alive); the newest sample then waits the full timeout for its command, and
  lockstep resumes when it comes.

:class:`LockstepGate` is that rule. Nodes other than the plant may run on ``use_sim_time``; the
plant never does (:func:`sim_time_refusal`): it is the clock.
"""
from __future__ import annotations

import math

#: Values of the plant's ``clock`` parameter.
CLOCK_MODES = ("realtime", "lockstep")
#: Default wall-clock wait for the command of a sample in lockstep, s: far longer than any stall of
#: a loaded virtual machine (seen here: up to about 1 s with twenty busy processes on two cores),
#: so a nominal run stays exact; a dead node still stops the run only for seconds. (Simulated time
#: stands still while the plant waits: the wait itself costs the simulated cylinder nothing.)
DEFAULT_LOCKSTEP_TIMEOUT = 5.0


def sim_time_refusal(name: str, value: object) -> str | None:
    """Why the plant refuses parameter ``name`` = ``value`` (None: accepted).

    ``use_sim_time`` would make the plant's clock follow ``/clock``, which the plant itself
    publishes (lockstep) or nobody does (real time, the plant would never start).
    """
    if name == "use_sim_time" and value is True:
        return ("plant_node is the clock source of the graph and cannot run on use_sim_time; "
                "use clock:=lockstep for simulated time (it publishes /clock)")
    return None


class LockstepGate:
    """When a lockstep plant may publish its next sample.

    Times are monotonic wall-clock ns, given by the caller.

    Args:
        timeout: s of wall time to wait for the command answering a sample before advancing
            without it (valve safe).
        period: s of wall time between samples once the loop has stopped answering (the sample
            period: real-time pace).

    Raises:
        ValueError: ``timeout`` or ``period`` not finite and > 0.
    """

    def __init__(self, *, timeout: float, period: float) -> None:
        for what, v in (("timeout", timeout), ("period", period)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"lockstep {what} must be finite and > 0 s, got {v}")
        self.timeout_ns = int(round(timeout * 1e9))
        self.period_ns = int(round(period * 1e9))
        self.reset()

    def reset(self) -> None:
        """Nothing published yet; the loop counts as answering."""
        self.waiting: int | None = None  #: sample whose command the plant waits for
        self.since_ns = 0  #: when that sample went out
        self.answering = True  #: False after a timeout, until a command answers the newest sample
        self.timeouts = 0  #: samples advanced without their command (valve safe)

    def published(self, k: int, now_ns: int) -> None:
        """Sample ``k`` went out at ``now_ns``: wait for its command."""
        self.waiting, self.since_ns = int(k), int(now_ns)

    def answered(self, k: int) -> bool:
        """The command answering sample ``k`` came; True if the next sample may go now.

        After a timeout any command (for an older sample: the loop is alive, working through
        its backlog) makes the loop count as answering again: the newest sample then gets the
        full ``timeout`` to be answered, and lockstep resumes when it is.
        """
        if self.waiting is not None and k == self.waiting:
            self.waiting, self.answering = None, True
            return True
        self.answering = True
        return False

    def overdue(self, now_ns: int) -> bool:
        """True if the command waited for has not come in time (nothing changes)."""
        if self.waiting is None:
            return False
        limit = self.timeout_ns if self.answering else self.period_ns
        return int(now_ns) - self.since_ns >= limit

    def expired(self, now_ns: int) -> bool:
        """True if the plant must advance now without the command it waits for (counted; the
        loop no longer counts as answering)."""
        if not self.overdue(now_ns):
            return False
        self.waiting, self.answering = None, False
        self.timeouts += 1
        return True
