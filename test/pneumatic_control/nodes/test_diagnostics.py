"""Diagnostics (pure part): status levels, task failures, the inputs task's levels."""
from __future__ import annotations

import math

import pytest

from pneumatic_control.nodes import diagnostics as d
from pneumatic_control.nodes.guard import DropLog, StampGate


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_status_merge_keeps_the_worst_level():
    st = d.Status("x")
    assert (st.level, st.message) == (d.ERROR, "No message was set")
    st.summary(d.OK, "fine")
    st.merge(d.WARN, "a")
    st.merge(d.OK, "b")
    st.merge(d.WARN, "c")
    assert (st.level, st.message) == (d.WARN, "a; c")
    st.add("rate (Hz)", 199.81234567)
    st.add("tripped", True)
    assert st.values == [("rate (Hz)", "199.812"), ("tripped", "true")]


def test_status_refuses_an_unknown_level():
    with pytest.raises(ValueError, match="level must be one of"):
        d.Status().summary(7, "x")


def test_a_failing_task_reports_error_instead_of_raising():
    st = d.run_task("control", lambda s: 1 / 0, "hw")
    assert st.level == d.ERROR and st.message.startswith("task failed: ZeroDivisionError")
    assert d.run_task("idle", lambda s: None, "hw").message == "No message was set"


@pytest.mark.parametrize("kwargs, match", [({"rate_hz": 0.0}, "rate must be finite"),
                                           ({"rate_hz": math.nan}, "rate must be finite")])
def test_input_monitor_refuses_bad_rates(kwargs, match):
    with pytest.raises(ValueError, match=match):
        d.InputMonitor("m", **kwargs)


def _run(task, clock, ticks: dict, seconds: float = 1.0):
    """Advance ``seconds`` at 200 Hz, ticking each monitor in ``ticks`` (monitor -> bool)."""
    for _ in range(int(seconds * 200)):
        clock.t += 0.005
        for m, on in ticks.items():
            if on:
                m.tick()
    st = d.Status("inputs")
    task(st)
    return st


def test_inputs_task_levels_over_a_run():
    clock = Clock()
    meas = d.InputMonitor("measurement", rate_hz=200.0, clock=clock)
    est = d.InputMonitor("estimate", rate_hz=200.0, clock=clock)
    drops = DropLog(clock=clock)
    gate = StampGate(5_000_000)
    task = d.InputsTask([meas, est], drops, {"measurement": gate})
    st = _run(task, clock, {}, 1.0)
    assert (st.level, st.message) == (d.OK, "waiting for the first measurement")
    st = _run(task, clock, {meas: True, est: True})
    assert st.level == d.OK and float(st.get("measurement rate (Hz)")) == pytest.approx(200.0, rel=0.01)
    st = _run(task, clock, {meas: True, est: False})  # the observer stopped
    assert st.level == d.ERROR and "no estimate for" in st.message and "while measurement comes" in st.message
    st = _run(task, clock, {meas: True, est: True})
    assert st.level == d.OK
    drops.drop("estimate", "future")
    est.on_deadline()
    st = _run(task, clock, {meas: True, est: True})
    assert st.level == d.WARN and "dropped inputs" in st.message
    assert st.get("estimate deadline missed") == "1"
    assert st.get("dropped (future)") == "1"
    st = _run(task, clock, {meas: True, est: True})
    assert st.level == d.OK  # (counters that did not rise again)
    st = _run(task, clock, {meas: False, est: False})  # the plant stopped
    assert st.level == d.ERROR and st.message.startswith("no measurement for")


def test_inputs_task_warns_on_a_wrong_rate():
    clock = Clock()
    meas = d.InputMonitor("measurement", rate_hz=200.0, clock=clock)
    task = d.InputsTask([meas])
    _run(task, clock, {meas: True})
    for _ in range(100):  # 100 Hz for a second
        clock.t += 0.01
        meas.tick()
    st = d.Status()
    task(st)
    assert st.level == d.WARN and "measurement at 100 Hz (expected 200 Hz)" in st.message


def test_inputs_task_needs_an_input():
    with pytest.raises(ValueError, match="at least one input"):
        d.InputsTask([])


def test_inputs_task_skips_the_rate_on_simulated_time():
    clock = Clock()
    meas = d.InputMonitor("measurement", rate_hz=200.0, clock=clock)
    task = d.InputsTask([meas], real_time=lambda: False)
    _run(task, clock, {meas: True})
    for _ in range(20):  # a lockstep graph at 20 Hz of wall time
        clock.t += 0.05
        meas.tick()
    st = d.Status()
    task(st)
    assert st.level == d.OK, st.message
