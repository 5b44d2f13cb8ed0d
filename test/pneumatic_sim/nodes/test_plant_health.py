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


def feed(ov, pattern):
    """Feed ``pattern``: a list of (count, late) runs; the changes it returned, with the sample index."""
    out, i = [], 0
    for count, late in pattern:
        for _ in range(count):
            change = ov.sample(late)
            if change:
                out.append((i, change))
            i += 1
    return out


@pytest.mark.parametrize("pattern, changes, active_after", [
    ([(1000, False)], [], False),                                  # on time
    ([(49, True), (51, False)] * 10, [], False),                   # 49 % of every 100: not enough
    ([(60, True)], [], False),                                     # a 0.3 s burst before 100 samples
    ([(40, False), (60, True)], [(99, "enter")], True),            # 50 % of 100
    ([(100, False), (50, True), (300, False)], [(149, "enter")], True),  # 300 on time: not yet
    ([(100, False), (50, True), (400, False)], [(149, "enter"), (549, "leave")], False),
    # 8 late of 400 are still allowed, 9 start the count again
    ([(50, True), (50, True), (8, True), (392, False)], [(99, "enter"), (499, "leave")], False),
    ([(100, True), (9, True), (391, False), (9, False)], [(99, "enter"), (508, "leave")], False),
])
def test_overload_enters_at_half_of_100_late_and_leaves_after_400_on_time(pattern, changes, active_after):
    ov = Overload(loadavg=lambda: 7.5, cpus=2, window=100, clear_window=400, leave_fraction=0.02)
    assert feed(ov, pattern) == changes and ov.active is active_after
    assert ov.episodes == sum(c == "enter" for _, c in changes)


@pytest.mark.parametrize("load, cause", [
    (7.5, "the host's CPU is overloaded: load average 7.5 on 2 cores"),
    (0.4, "the loop's processes do not get the CPU in time (load average 0.4 on 2 cores"),
])
def test_overload_names_its_cause(load, cause):
    ov = Overload(loadavg=lambda: load, cpus=2, window=100)
    feed(ov, [(5, False), (95, True)])
    assert ov.active and ov.text.startswith("overloaded: 95 % of the last 100 valve commands missed")
    assert cause in ov.text and "held at 0 V" in ov.text


def test_overload_counts_its_samples_and_episodes():
    ov = Overload(loadavg=lambda: 3.0, cpus=2, window=10, clear_window=20, leave_fraction=0.02)
    assert feed(ov, [(10, True), (20, False), (10, True), (20, False)]) == [
        (9, "enter"), (29, "leave"), (34, "enter"), (59, "leave")]  # (half of the last 10: at 34)
    assert ov.episodes == 2 and ov.samples_overloaded == 45 and ov.text == ""


@pytest.mark.parametrize("kw", [dict(enter_fraction=0.01, leave_fraction=0.02), dict(window=0),
                                dict(clear_window=0), dict(enter_fraction=1.5), dict(leave_fraction=-0.1)])
def test_overload_refuses_bad_settings(kw):
    with pytest.raises(ValueError, match="leave_fraction < enter_fraction"):
        Overload(**kw)


def test_loop_task_is_an_error_while_overloaded():
    t = [0.0]
    node = SimpleNamespace(k=0, tracker=CommandTracker(), catch_up_published=0, sim_clock=None, grid=object(),
                           overload=Overload(loadavg=lambda: 9.0, cpus=2, window=100, clear_window=400,
                                             leave_fraction=0.02))
    loop = LoopStatus(node, clock=lambda: t[0])
    assert status(loop).level == OK
    feed(node.overload, [(100, True)])
    st = status(loop)
    assert st.level == ERROR and "load average 9.0 on 2 cores" in st.message and st.get("overloaded") == "true"
    feed(node.overload, [(400, False)])
    st = status(loop)
    assert st.level == OK and st.get("overload episodes") == "1"


def test_overload_defaults_at_200_hz_a_second_half_late_enters_a_second_on_time_leaves():
    ov = Overload(loadavg=lambda: 1.0, cpus=2)
    assert feed(ov, [(99, True), (101, False)]) == []  # a 0.5 s stall less a sample: the watchdog's
    assert feed(ov, [(100, True)]) == [(99, "enter")] and "of the last 200 valve commands" in ov.text
    assert feed(ov, [(199, False)]) == [] and feed(ov, [(1, False)]) == [(0, "leave")]
    # a quarter late is still on time enough to leave (the loop's own share before the load)
    assert feed(ov, [(200, True)])[0][1] == "enter"
    assert [c for _, c in feed(ov, [(3, False), (1, True)] * 150)] == ["leave"]
    feed(ov, [(200, True)])
    assert feed(ov, [(1, False), (1, True)] * 150) == []  # half late: held
