"""The valve driver (pure): held command, watchdog on samples and on the wall clock, e-stop latch,
resume slew limit; and the watchdog thread against a real clock."""
from __future__ import annotations

import math
import time

import pytest

from pneumatic_sim.nodes.valve import SAFE_VOLTAGE, SETTLE_SAMPLES, TRIP_HISTORY, ValveDriver, Watchdog

TS = 0.005
MS = 1_000_000


class FakeClock:
    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        return self.ns


def driver(**kw) -> tuple[ValveDriver, FakeClock, list]:
    clock, events = FakeClock(), []
    args = dict(period=TS, u_max=10.0, timeout=0.1, clock=clock, on_event=events.append)
    args.update(kw)
    return ValveDriver(**args), clock, events


def test_newest_finite_command_wins():
    v, _, _ = driver()
    assert v.interval(0) == SAFE_VOLTAGE and v.state == "idle"  # before any command
    assert v.command(3, 2.0, published_ns=0) is None
    assert v.command(2, 9.0, published_ns=0) == "old"
    assert v.command(4, math.nan, published_ns=0) == "non_finite"
    assert v.command(4, 1e6, published_ns=0) == "out_of_range"  # refused, not clamped to 10 V
    assert v.command(4, -10.0, published_ns=0) is None  # the edge is valid
    assert v.interval(4) == -10.0
    assert {r: n for r, n in v.refused.items() if n} == {"non_finite": 1, "out_of_range": 1, "old": 1}


@pytest.mark.parametrize("timeout, last, first_safe", [(TS, 10, 12), (5 * TS, 10, 16), (20 * TS, 0, 21)])
def test_sample_watchdog_trips_after_timeout_and_a_fresh_command_releases(timeout, last, first_safe):
    v, clock, events = driver(timeout=timeout)
    v.command(last, 4.0, published_ns=0)
    volts = [v.interval(j) for j in range(last, first_safe + 5)]
    assert volts == [4.0] * (first_safe - last) + [0.0] * 5
    assert [e.kind for e in events] == ["trip"] and v.trips_by == {"wall clock": 0, "samples": 1}
    assert events[0].interval == first_safe and f"from sample {first_safe}," in events[0].detail
    assert (v.trips, v.safe_samples, v.state) == (1, 5, "tripped")
    assert v.command(first_safe + 5, -1.5, published_ns=0) is None
    assert v.interval(first_safe + 5) == -1.5  # (no slew limit by default)
    assert [e.kind for e in events] == ["trip", "release"] and v.releases == 1


def test_wall_clock_watchdog_trips_at_its_deadline_and_records_the_lateness():
    v, clock, events = driver()
    v.command(7, 3.0, published_ns=50 * MS)
    assert v.deadline_ns == 150 * MS
    clock.ns = 150 * MS - 1
    assert not v.expire() and v.state == "on"
    clock.ns = 153 * MS
    assert v.expire() and v.state == "tripped" and v.safe_at_ns == 153 * MS
    assert list(v.trip_late_ns) == [3 * MS] == [v.trip_late_max_ns] and events[0].late_ns == 3 * MS and "3.0 ms after" in events[0].detail
    assert not v.expire()  # one episode, one event
    assert v.interval(8) == 0.0  # the plant integrates the safe output from now on


def test_release_is_one_event_whatever_the_backlog():
    """After an outage the controller answers its backlog: commands whose deadline has passed are
    refused, and only one good for at least half the timeout releases the watchdog, once."""
    v, clock, events = driver()
    v.command(0, 1.0, published_ns=0)
    clock.ns = 300 * MS
    v.expire()
    newest = 60  # sample k was published at 5 k ms
    for k in range(1, newest + 1):
        v.command(k, 1.0, published_ns=5 * k * MS, newest=newest)
    # k <= 40: published 100 ms (the timeout) or more ago; 41..49: more than half of it
    assert v.refused["expired"] == 40 and v.refused["too_old_to_resume"] == 9
    assert [e.kind for e in events] == ["trip", "release"] and events[1].sample == 50 and v.index == newest


def test_emergency_stop_latches_until_reset_then_resumes_slew_limited():
    v, clock, events = driver(slew_rate=200.0)  # 1 V per 5 ms sample
    v.command(0, 5.0, published_ns=0)
    assert v.interval(0) == 5.0  # nominal: no slew limit
    assert "latched until ~/reset" in v.emergency_stop()
    assert v.interval(1) == 0.0 and v.command(2, 5.0, published_ns=0) == "latched"
    assert v.interval(2) == 0.0 and not v.expire(10**12)  # no watchdog while latched
    ok, text = v.reset()
    assert ok and "until a fresh command" in text and v.interval(3) == 0.0
    assert v.reset() == (False, "nothing latched (valve tripped)")
    v.command(4, 5.0, published_ns=0)
    out = [v.interval(j) for j in range(4, 12)]
    assert out == pytest.approx([1.0, 2.0, 3.0, 4.0, 5.0, 5.0, 5.0, 5.0])
    assert max(b - a for a, b in zip([0.0] + out, out)) <= 2.0  # the step at resume
    assert v.slewing and v.slewed_samples == 4
    v.command(12, -5.0, published_ns=0)  # the controller's recovery jumps: still limited
    assert [v.interval(j) for j in range(12, 15)] == pytest.approx([4.0, 3.0, 2.0])
    for j in range(15, 15 + SETTLE_SAMPLES + 10):
        v.command(j, -5.0, published_ns=0)
        v.interval(j)
    assert not v.slewing  # settled: the limit is off again
    v.command(100, 5.0, published_ns=0)
    assert v.interval(100) == 5.0  # (a 10 V step: nominal, unlimited)
    assert [e.kind for e in events] == ["estop", "reset", "release"]


def test_latch_faults_makes_a_trip_latch():
    v, clock, _ = driver(latch_faults=True)
    v.command(0, 2.0, published_ns=0)
    clock.ns = 101 * MS
    v.expire()
    assert v.state == "latched" and v.command(30, 2.0, published_ns=clock.ns) == "latched"
    assert v.reset()[0] and v.command(31, 2.0, published_ns=clock.ns) is None and v.state == "on"


def test_a_gap_in_the_commands_is_a_resume():
    v, _, _ = driver(slew_rate=200.0, gap_samples=4)
    v.command(0, 0.0, published_ns=0)
    v.interval(0)
    v.command(4, 3.0, published_ns=0)  # 4 samples later: not a gap
    assert v.interval(4) == 3.0
    v.command(9, -3.0, published_ns=0)  # 5 samples later: a gap, slew from 3 V
    assert [v.interval(j) for j in range(9, 12)] == pytest.approx([2.0, 1.0, 0.0]) and v.gaps == 1
    assert v.interval(12) == -1.0


def test_finish_puts_the_valve_safe_for_good():
    v, clock, _ = driver()
    v.command(0, 2.0, published_ns=0)
    v.finish()
    assert v.interval(1) == 0.0 and v.command(2, 1.0, published_ns=0) == "finished"
    clock.ns = 10**12
    assert not v.expire() and v.trips == 0 and v.safe_samples == 0


@pytest.mark.parametrize("kwargs, match", [
    ({"period": 0.0}, "period must be finite and > 0"), ({"u_max": math.nan}, "u_max"),
    ({"timeout": -1.0}, "timeout"), ({"slew_rate": -1.0}, "slew_rate"), ({"gap_samples": 0}, "gap_samples")])
def test_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        driver(**kwargs)


def test_watchdog_thread_trips_on_its_own_deadline():
    """Nothing calls the driver after the command (the sample loop has stopped): the thread puts
    the valve safe within 3 periods of the deadline (on a quiet machine: well under 1 ms)."""
    v = ValveDriver(period=TS, u_max=10.0, timeout=0.05)
    wd = Watchdog(v)
    wd.start()
    try:
        published = time.monotonic_ns()
        v.command(0, 2.0, published_ns=published)
        deadline = time.monotonic() + 5.0
        while v.state == "on" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert v.state == "tripped" and v.trips_by["wall clock"] == 1
        assert v.trip_late_ns[0] <= 3 * TS * 1e9, v.trip_late_ns
        assert v.safe_at_ns - (published + 50 * MS) == v.trip_late_ns[0]
    finally:
        wd.stop()
    assert not wd.thread.is_alive()



def test_watchdog_priority_is_checked():
    with pytest.raises(ValueError, match="0..99"):
        Watchdog(ValveDriver(period=TS, u_max=10.0, timeout=0.1), priority=100)


def test_trip_on_the_callers_timeout():
    v, clock, events = driver(timeout=None)  # lockstep: the world waits with the loop
    assert not v.trip("lockstep timeout")  # nothing to trip before a command
    v.command(0, 2.0, published_ns=0)
    clock.ns = 10**12
    assert not v.expire() and v.state == "on"  # no wall-clock deadline
    assert v.trip("lockstep timeout") and v.interval(1) == 0.0
    assert v.trips_by["lockstep timeout"] == 1 and "(lockstep timeout)" in events[0].detail


class FakeExternal:
    def __init__(self) -> None:
        self.deadline, self.at = 0, None

    def arm(self, deadline_ns):
        self.deadline, self.at = deadline_ns, None

    def disarm(self):
        self.arm(0)

    def tripped_at(self):
        return self.at if self.deadline else None


def test_the_external_watchdogs_trip_is_when_the_valve_went_safe():
    ext = FakeExternal()
    v, clock, events = driver(external=ext)
    v.command(5, 3.0, published_ns=0)
    assert ext.deadline == 100 * MS
    ext.at = 100 * MS + 200_000  # it saw the deadline pass 0.2 ms late; the plant notices later
    clock.ns = 400 * MS
    assert v.interval(6) == 0.0  # the next interval is safe, whatever the plant's threads did
    assert v.trips_by["watchdog process"] == 1 and list(v.trip_late_ns) == [200_000] and v.safe_at_ns == 100_200_000
    assert events[0].interval == 6 and "0.2 ms after the deadline (watchdog process)" in events[0].detail
    assert ext.deadline == 0 and not v.expire()  # disarmed, one episode


def test_watchdog_process_trips_on_time_while_this_process_holds_the_interpreter():
    """The plant's interpreter is busy (a thread holding the GIL, as on an overloaded machine):
    the watchdog process still sees the deadline pass within 3 periods."""
    from pneumatic_sim.nodes.valve_watchdog import WatchdogProcess

    wd = WatchdogProcess()
    try:
        deadline = time.monotonic() + 5.0
        while not wd.alive and time.monotonic() < deadline:  # (the process starts)
            time.sleep(0.01)
        assert wd.alive
        target = time.monotonic_ns() + 50 * MS
        wd.arm(target)
        end = time.monotonic() + 0.3
        while time.monotonic() < end:  # busy in Python: no sleep, the interpreter lock held
            pass
        at = wd.tripped_at()
        assert at is not None and 0 <= at - target <= 3 * TS * 1e9, (at - target) / 1e6
        wd.arm(time.monotonic_ns() + 10**10)
        assert wd.tripped_at() is None  # a new deadline: not tripped
    finally:
        wd.close()
    assert wd.proc.returncode == 0


def test_without_a_timeout_a_release_needs_one_of_the_newest_samples():
    v, clock, events = driver(timeout=None)
    v.command(0, 1.0, published_ns=0)
    v.trip("lockstep timeout")
    assert v.command(5, 1.0, published_ns=0, newest=8) == "too_old_to_resume"
    assert v.command(6, 1.0, published_ns=0, newest=8) is None and v.state == "on"


@pytest.mark.parametrize("trips", [1, TRIP_HISTORY, TRIP_HISTORY + 1, 500])
def test_trip_history_is_bounded_and_its_max_is_of_every_trip(trips):
    """The lateness of the last TRIP_HISTORY trips is kept, the count and the max of all of them."""
    v, clock, events = driver()
    late = [(7 * i) % 23 * MS for i in range(trips)]
    late[trips // 2] = 40 * MS  # the largest, long before the end of a 500-trip run
    for i, d in enumerate(late):
        published = clock.ns
        assert v.command(i, 1.0, published_ns=published) is None
        clock.ns = published + 100 * MS + d
        assert v.expire()
        clock.ns += MS
    assert v.trips == trips and list(v.trip_late_ns) == late[-TRIP_HISTORY:]
    assert v.trip_late_max_ns == 40 * MS and [e.kind for e in events].count("trip") == trips
