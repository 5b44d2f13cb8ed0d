"""plant_node's diagnostics tasks (pure): levels and key/values from the valve driver, the loop,
the commander gate and the fault injector."""
from __future__ import annotations

from types import SimpleNamespace

from pneumatic_control.nodes.diagnostics import ERROR, OK, WARN, Status
from pneumatic_sim.nodes.commander import CommanderGate
from pneumatic_sim.nodes.faults import FaultInjector, parse_faults
from pneumatic_sim.nodes.plant_health import LoopStatus, commander_status, faults_status, valve_status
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
