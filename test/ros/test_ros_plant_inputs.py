"""plant_node's ``valve_command`` input over real DDS: malformed, non-finite, out-of-range and
out-of-window commands are dropped and counted by reason (the real controller's commands keep
winning), one commander (a second publisher is refused, said once), the allow-list, and fault
injection through the ``faults`` parameter."""
from __future__ import annotations

import math
import re
import time

import pytest

from plant_rig import PlantRig
from pneumatic_msgs_py import topics as tp

pytestmark = pytest.mark.ros

VOLTS = 2.0


def dropped(out: str) -> dict[str, int]:
    """The plant's dropped inputs by reason, from its summary line (``DropLog.describe``)."""
    m = re.search(r"(\d+) inputs dropped(?: \(([^)]*)\))?", out)
    assert m, out
    counts = dict(item.rsplit(" ", 1) for item in m.group(2).split(", ")) if m.group(2) else {}
    return {reason: int(n) for reason, n in counts.items()}


def _js(names, values, stamp):
    msg = tp.encode(tp.VALVE_COMMAND, (0.0, 0.0), stamp)
    msg.name, msg.position = list(names), list(values)
    return msg


def attacks(rig: PlantRig, pub, k: int) -> None:
    """The issue's measured attacks and their relatives, each once, around sample ``k``."""
    s = rig.stamp_of
    pub.publish(tp.encode(tp.VALVE_COMMAND, (5.0, 5.0), s(k + 10**6)))  # 1e6 samples ahead
    pub.publish(tp.encode(tp.VALVE_COMMAND, (1e6, 1e6), s(k + 2)))  # 1e6 V, 2 samples ahead
    pub.publish(tp.encode(tp.VALVE_COMMAND, (1e6, 1e6), s(k)))  # 1e6 V for a real sample
    pub.publish(tp.encode(tp.VALVE_COMMAND, (5.0, 5.0), s(k) + 1))  # off the grid
    pub.publish(tp.encode(tp.VALVE_COMMAND, (5.0, 5.0), s(k - 300)))  # 1.5 s old
    pub.publish(tp.encode(tp.VALVE_COMMAND, (5.0, 5.0), s(k) - 3_600 * 10**9))  # 1 h before the start
    pub.publish(tp.encode(tp.VALVE_COMMAND, (math.nan, math.nan), s(k)))
    pub.publish(_js(["volts", "unsaturated_voltage"], [5.0, 5.0], s(k)))  # wrong labels
    pub.publish(_js(["voltage", "unsaturated_voltage"], [5.0], s(k)))  # count mismatch


#: Long enough that a stall of this test process (the scripted controller) on a loaded machine
#: does not trip the watchdog: these tests are about the inputs (window: 200 samples).
PATIENT = {"duration": "20.0", "command_timeout": "1.0"}


def steady(rig: PlantRig) -> set[float]:
    """The valve voltages from the first command on."""
    first = min(k for k, v in rig.applied.items() if v == VOLTS)
    return {v for k, v in rig.applied.items() if k >= first}


def test_bad_commands_from_the_commander_itself_are_dropped_by_reason(ros_context, node_env):
    """The attacks come through the commander's own publisher (the stamp gate and the range
    check, not the one-commander rule, stop them): the valve never leaves VOLTS."""
    with PlantRig(ros_context, node_env, PATIENT, lambda k: VOLTS) as rig:
        rig.wait_sample(400)  # (one attack is 300 samples old)
        attacks(rig, rig.pub, rig.newest)
        rig.wait_sample(rig.newest + 150)
        rig.wait_for(lambda: (rig.diag("inputs") or (0, "", {}))[2].get("dropped (labels)") == "1",
                     timeout=10, what="/diagnostics: inputs with the drops")
        level, _, values = rig.diag("inputs")
        assert values["dropped (off_grid)"] == "1" and values["dropped (past)"] == "2", values
    out = rig.output
    assert steady(rig) == {VOLTS}, out
    d = dropped(out)
    assert d.get("off_grid") == 1 and d.get("past") == 2, d  # (1 h before: on the grid, long past)
    assert d.get("labels") == 1 and d.get("length") == 1 and d.get("non_finite") == 1, d
    # 1e6 samples ahead: future; 1e6 V two samples ahead: future, or out of range if the plant
    # (ahead of this process on a loaded machine) had published it; 1e6 V now: out of range
    assert d.get("future", 0) >= 1 and d.get("future", 0) + d.get("out_of_range", 0) == 3, d
    for reason in ("future", "off_grid", "past", "labels", "length", "non_finite"):
        assert len(re.findall(rf"valve_command: message dropped \({reason}\)", out)) == 1, out  # rate-limited
    assert "Traceback" not in out and "watchdog tripped 0 times" in out, out


def test_second_commander_is_refused_and_said_once(ros_context, node_env):
    """A second node of the same name commands the same samples (sometimes first): refused, the
    first commander keeps the valve; one refusal line, one duplicate-name line."""
    rogue = {}

    def answer(k):
        if "pub" in rogue and k % 2:
            rogue["pub"].publish(tp.encode(tp.VALVE_COMMAND, (-VOLTS, -VOLTS), rig.stamp_of(k)))
        return VOLTS

    with PlantRig(ros_context, node_env, PATIENT, answer) as rig:
        rig.wait_sample(60)
        rogue["pub"] = rig.publisher("plant_test")  # same name as the test's node
        k0 = rig.newest
        rig.wait_sample(k0 + 300)
        for k in range(k0, k0 + 5):  # and the attacks, from the second publisher
            attacks(rig, rogue["pub"], rig.newest)
            time.sleep(0.01)
        rig.wait_sample(rig.newest + 50)
        rig.wait_for(lambda: (rig.diag("commander") or (0,))[0] == 2, timeout=10,
                     what="/diagnostics: commander ERROR")
        _, message, values = rig.diag("commander")
        assert "refused from 1 other source" in message and "two or more nodes named /plant_test" in message
        assert values["publishers of valve_command"] == "2" and values["commander"].startswith("/plant_test")
    out = rig.output
    assert steady(rig) == {VOLTS}, out
    assert out.count("refused valve_command from /plant_test") == 1, out
    assert "/plant_test (gid" in out and "one commander" in out, out
    assert out.count("two or more nodes are named /plant_test") == 1, out
    assert dropped(out).get("source", 0) >= 100, out


def test_allow_list_refuses_a_source_not_on_it(ros_context, node_env):
    params = {"duration": "1.5", "command_sources": "/cyl_a/controller_node"}
    with PlantRig(ros_context, node_env, params, lambda k: VOLTS) as rig:
        rig.wait_sample(150)
    out = rig.output
    assert {v for k, v in rig.applied.items()} == {0.0}, out
    assert "refused valve_command from /plant_test" in out and "not in command_sources" in out, out


FAULT_AT = 100  # sample of the fault (0.5 s)


def _check_dropout(rig):
    missing = [k for k in range(FAULT_AT - 5, FAULT_AT + 30) if k not in rig.meas]
    assert missing == list(range(FAULT_AT, FAULT_AT + 20)), missing  # 100 ms = 20 samples
    assert all(k in rig.truth for k in range(FAULT_AT, FAULT_AT + 20))


def _check_freeze(rig):
    frozen = {rig.meas[k].position for k in range(FAULT_AT, FAULT_AT + 20)}
    moving = {round(rig.truth[k].position, 6) for k in range(FAULT_AT, FAULT_AT + 20)}
    assert len(frozen) == 1 and len(moving) > 5, (frozen, moving)
    assert rig.meas[FAULT_AT + 25].position != rig.meas[FAULT_AT].position


def _check_bias(rig):
    for k in range(FAULT_AT, FAULT_AT + 20):
        assert rig.meas[k].pressure_1 - rig.truth[k].pressure_1 == pytest.approx(1e4)
        assert rig.meas[k].pressure_2 == pytest.approx(rig.truth[k].pressure_2)
    assert rig.meas[FAULT_AT - 1].pressure_1 == pytest.approx(rig.truth[FAULT_AT - 1].pressure_1)


def _check_fail(rig):
    assert all(math.isnan(rig.meas[k].pressure_2) for k in range(FAULT_AT, FAULT_AT + 20))
    assert not math.isnan(rig.meas[FAULT_AT - 1].pressure_2)


def _check_load(rig):
    before, after = rig.truth[FAULT_AT - 2].load_force, rig.truth[FAULT_AT + 2].load_force
    assert after - before == pytest.approx(200.0)


def _check_delay(rig):
    after = [rig.latency[k] for k in range(FAULT_AT + 5, FAULT_AT + 40) if k in rig.latency]
    after = [x for x in after if math.isfinite(x)]
    assert len(after) > 25 and min(after) >= 0.020, after  # applied 20 ms after it arrived, at least
    late = [rig.late[k] for k in range(FAULT_AT + 5, FAULT_AT + 40) if k in rig.late]
    assert sum(late) == len(late), late  # (more than a period: every one misses its tick)


@pytest.mark.parametrize("fault, check", [
    ("encoder_dropout@0.5:100", _check_dropout), ("encoder_freeze@0.5:100", _check_freeze),
    ("pressure_bias@0.5:1e4:1", _check_bias), ("pressure_fail@0.5:2", _check_fail),
    ("load@0.5:200", _check_load), ("command_delay@0.5:20", _check_delay)])
def test_fault_injection(ros_context, node_env, fault, check):
    params = {"duration": "1.2", "faults": fault, "pressure_noise_std": "0.0"}
    with PlantRig(ros_context, node_env, params, lambda k: 1.0 if (k // 20) % 2 else -1.0) as rig:
        rig.wait_sample(239)
        time.sleep(0.2)
    assert f"fault injected at sample {FAULT_AT}" in rig.output, rig.output
    check(rig)


def test_faults_set_at_runtime_and_a_bad_spec_refused(ros_context, node_env):
    with PlantRig(ros_context, node_env, {"duration": "20.0"}, lambda k: VOLTS) as rig:
        rig.wait_sample(50)
        res = rig.set_param("faults", "leak@1:2")
        assert not res.successful and "unknown kind 'leak'" in res.reason
        k = rig.newest
        assert rig.set_param("faults", "load@0:300").successful  # (0 s: already past: now)
        rig.wait_sample(rig.newest + 40)
    loads = [rig.truth[j].load_force for j in range(k, rig.newest) if j in rig.truth]
    assert loads[-1] - loads[0] == pytest.approx(300.0), loads
    assert "faults scheduled: load@0:300" in rig.output


def test_supply_pressure_step_changes_the_plant(ros_context):
    """In-process: the plant's supply pressure becomes the fault's at its sample, and back on clear."""
    from rclpy.parameter import Parameter

    from pneumatic_sim.nodes.plant_node import PlantNode

    node = PlantNode(context=ros_context, parameter_overrides=[
        Parameter("faults", value="supply_pressure@0.05:3e6;clear@0.1")])
    try:
        nominal = node.plant.params.supply_pressure
        seen, measured = [], []
        for k in range(25):  # (as _publish_sample: measurement k, then the faults due at k)
            meas = node.plant.reset() if k == 0 else node.plant.step(0.0, 0.005)
            measured.append(node.faults.sense(k, meas).supply_pressure)
            node._inject(k)
            seen.append(node.plant.params.supply_pressure)
        assert seen[:10] == [nominal] * 10 and seen[10:20] == [3e6] * 10 and seen[20:] == [nominal] * 5
        # the measurement reports the supply the plant integrated the interval ending at it with
        assert measured == [nominal] + seen[:-1]
    finally:
        node.destroy_node()
