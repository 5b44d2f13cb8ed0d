"""plant_node's diagnostics tasks (pure): levels and key/values from the valve driver, the loop,
the commander gate and the fault injector."""
from __future__ import annotations

from types import SimpleNamespace

import pytest

from pneumatic_control.nodes.diagnostics import ERROR, OK, WARN, Status
from pneumatic_sim.nodes.commander import CommanderGate
from pneumatic_sim.nodes.faults import FaultInjector, parse_faults
from pneumatic_sim.nodes.plant_health import LoopStatus, Overload, commander_status, faults_status, valve_status
from pneumatic_sim.nodes.sampling import CommandTracker
from pneumatic_sim.nodes.valve import ValveDriver


def status(fn, *args, **kw) -> Status:
    st = Status("t", "hw")
    fn(st, *args, **kw)
    return st


def test_valve_levels_follow_the_driver():
    now = [0]
    v = ValveDriver(period=0.005, u_max=10.0, timeout=0.1, clock=lambda: now[0])
    assert status(valve_status, v).level == OK
    v.command(3, 2.5, published_ns=0)
    st = status(valve_status, v)
    assert (st.level, st.message, st.get("held command (V)"), st.get("state")) == (OK, "commanded", "2.5", "on")
    now[0] = 102_000_000
    v.expire()
    st = status(valve_status, v)
    assert st.level == WARN and st.get("watchdog trips") == "1" and st.get("safe after the deadline, max (ms)") == "2"
    v.command(30, 1.0, published_ns=now[0])
    v.emergency_stop()
    st = status(valve_status, v)
    assert st.level == ERROR and "emergency stop" in st.message and st.get("emergency stops") == "1"


def test_loop_warns_when_late_or_lost_commands_go_up():
    t = [0.0]
    node = SimpleNamespace(k=0, tracker=CommandTracker(), catch_up_published=0, sim_clock=None, grid=object())
    loop = LoopStatus(node, clock=lambda: t[0])
    for k in range(3):
        node.tracker.tick(k)
        node.tracker.published(k, k * 5_000_000, lateness=0.0, period=0.005)
    node.k, t[0] = 200, 1.0
    node.tracker.received(2, 2 * 5_000_000 + 1_000_000)  # 0 and 1 lost
    st = status(loop)
    assert st.level == WARN and "commands late and lost" in st.message and st.get("sample rate (Hz)") == "200"
    t[0] = 2.0
    assert status(loop).level == OK  # nothing new since


def test_commander_reports_publishers_refusals_and_duplicates():
    g = CommanderGate()
    a, b = b"\x01" * 16, b"\x02" * 16
    g.offer(a, "/controller_node")
    st = status(commander_status, g, {a: "/controller_node"}, [], attributed=True)
    assert st.level == OK and st.message == "/controller_node commands the valve"
    g.offer(b, "/rogue")
    st = status(commander_status, g, {a: "/controller_node", b: "/rogue"}, ["/controller_node"], attributed=True)
    assert st.level == ERROR and "refused from 1 other source" in st.message and "two or more nodes" in st.message
    assert st.get("publishers of valve_command") == "2"


def test_faults_task():
    f = FaultInjector(supply_pressure=4e6, load_force=40.0, rate_hz=200.0)
    f.schedule(parse_faults("load@0.1:200;clear@0.2"))
    st = status(faults_status, f)
    assert st.level == OK and st.get("faults pending") == "load@0.1:200, clear@0.2"
    f.due(20)
    st = status(faults_status, f)
    assert st.level == WARN and st.get("plant load_force") == "240" and st.get("applied at sample 20") == "load@0.1:200"


@pytest.mark.parametrize("late_per_period, changes, active_after", [
    ([0, 0, 0, 0], [None] * 4, False),                       # on time
    ([100, 0, 100, 0, 100], [None] * 5, False),              # never two periods in a row
    ([40, 40], [None, "enter"], True),                       # 20 % twice: overloaded
    ([39, 200], [None, None], False),                        # 19.5 % then all: not two in a row yet
    ([200, 200, 4, 5], [None, "enter", None, None], True),   # 2.5 % is not enough to leave
    ([200, 200, 4, 4], [None, "enter", None, "leave"], False),
    ([200, 200, 0, 200, 0, 0], [None, "enter", None, None, None, "leave"], False),
])
def test_overload_enters_and_leaves_after_two_periods_in_a_row(late_per_period, changes, active_after):
    ov = Overload(loadavg=lambda: 7.5, cpus=2)
    got = [ov.update(200, late) for late in late_per_period]
    assert got == changes and ov.active is active_after
    assert ov.episodes == changes.count("enter")


@pytest.mark.parametrize("load, cause", [
    (7.5, "the host's CPU is overloaded: load average 7.5 on 2 cores"),
    (0.4, "the loop's processes do not get the CPU in time (load average 0.4 on 2 cores"),
])
def test_overload_names_its_cause(load, cause):
    ov = Overload(loadavg=lambda: load, cpus=2)
    ov.update(200, 180), ov.update(200, 200)
    assert ov.active and ov.text.startswith("overloaded: 95 % of the valve commands of the last 2 s")
    assert cause in ov.text and "watchdog" in ov.text


def test_overload_ignores_periods_without_samples_and_counts_its_periods():
    ov = Overload(loadavg=lambda: 3.0, cpus=2, periods=1)
    assert ov.update(0, 0) is None and ov.update(-5, 3) is None and not ov.active
    assert ov.update(10, 50) == "enter"  # (more late than published: a backlog settled; capped at 100 %)
    assert "100 %" in ov.text and ov.update(200, 0) == "leave" and ov.periods_overloaded == 1 and ov.text == ""


@pytest.mark.parametrize("kw", [dict(enter_fraction=0.01, leave_fraction=0.02), dict(periods=0),
                                dict(enter_fraction=1.5), dict(leave_fraction=-0.1)])
def test_overload_refuses_bad_settings(kw):
    with pytest.raises(ValueError, match="leave_fraction < enter_fraction"):
        Overload(**kw)


def test_loop_task_reports_overload_as_an_error_and_logs_its_start_and_end():
    t, lines = [0.0], []
    logger = SimpleNamespace(error=lambda m: lines.append(("error", m)), info=lambda m: lines.append(("info", m)))
    node = SimpleNamespace(k=0, tracker=CommandTracker(), catch_up_published=0, sim_clock=None, grid=object(),
                           overload=Overload(loadavg=lambda: 9.0, cpus=2), get_logger=lambda: logger)
    loop = LoopStatus(node, clock=lambda: t[0])
    levels = []
    for second, late in enumerate([150, 150, 150, 0, 0, 0], start=1):
        node.k += 200
        node.tracker.late += late
        t[0] = float(second)
        levels.append(status(loop).level)
    assert levels == [WARN, ERROR, ERROR, ERROR, OK, OK]
    assert [w for w, _ in lines] == ["error", "info"] and "load average 9.0 on 2 cores" in lines[0][1]
    node.sim_clock, node.tracker.late = SimpleNamespace(timeouts=0), node.tracker.late + 200  # lockstep: not judged
    node.k, t[0] = node.k + 200, 7.0
    assert status(loop).get("overloaded") is None
