"""Fault specifications and the fault injector (pure)."""
from __future__ import annotations

import math

import pytest

from pneumatic_msgs_py.samples import Measurement
from pneumatic_sim.nodes.faults import APPLIED_HISTORY, Fault, FaultError, FaultInjector, parse_fault, parse_faults

M = Measurement(0.01, 3e5, 2e5, 1.0)


@pytest.mark.parametrize("text, want", [
    ("supply_pressure@5:3e6", Fault("supply_pressure", 5.0, 3e6)),
    ("load@2.5:200", Fault("load", 2.5, 200.0)),
    ("encoder_dropout@1:50", Fault("encoder_dropout", 1.0, 50.0)),
    ("encoder_freeze@1:0", Fault("encoder_freeze", 1.0, 0.0)),
    ("pressure_bias@1:2e4", Fault("pressure_bias", 1.0, 2e4)),
    ("pressure_bias@1:2e4:2", Fault("pressure_bias", 1.0, 2e4, "2")),
    ("pressure_fail@3", Fault("pressure_fail", 3.0)),
    ("pressure_fail@3:1", Fault("pressure_fail", 3.0, chamber="1")),
    ("command_delay@0:20", Fault("command_delay", 0.0, 20.0)),
    ("plant_stall@4:300", Fault("plant_stall", 4.0, 300.0)),
    ("clock_jump@4:-2", Fault("clock_jump", 4.0, -2.0)),
    ("clear@9", Fault("clear", 9.0)),
    ("flow_gain@5:0.7", Fault("flow_gain", 5.0, 0.7)),
])
def test_parse(text, want):
    got = parse_fault(text)
    assert got.kind == want.kind and got.at == want.at and got.chamber == want.chamber
    assert (math.isnan(got.value) and math.isnan(want.value)) or got.value == want.value
    assert parse_fault(str(got)) == got or math.isnan(got.value)


@pytest.mark.parametrize("text, match", [
    ("load", "expected KIND@TIME"), ("leak@1:2", "unknown kind 'leak'"), ("load@x:2", "TIME 'x' is not a number"),
    ("load@-1:2", r"TIME must be in \[0, 1e6\]"), ("load@1", r"expected load@TIME:N"),
    ("load@1:2:3", "expected load@TIME:N"), ("load@1:nan", "must be finite"),
    ("supply_pressure@1:5", r"PA must be in \[120000, 2e\+07\]"), ("pressure_fail@1:3", "expected pressure_fail"),
    ("clear@1:2", "expected clear@TIME"),
    ("flow_gain@1", "expected flow_gain@TIME:FACTOR"), ("flow_gain@1:0", r"FACTOR must be in \[0.05, 10\]"),
])
def test_bad_specs_say_why(text, match):
    with pytest.raises(FaultError, match=match):
        parse_fault(text)


def test_parse_list():
    assert [f.kind for f in parse_faults(" load@1:2; clear@3 ,encoder_freeze@2:10 ")] == ["load", "clear", "encoder_freeze"]
    assert parse_faults("") == []


def injector(*specs: str) -> FaultInjector:
    f = FaultInjector(supply_pressure=4e6, load_force=50.0, rate_hz=200.0)
    f.schedule(parse_faults(";".join(specs)))
    return f


def test_steps_apply_at_their_sample_and_clear_restores():
    f = injector("supply_pressure@0.1:3e6", "load@0.1:200", "clear@0.2")
    assert f.due(19) == [] and f.plant_changes == {}
    assert [x.kind for x in f.due(20)] == ["supply_pressure", "load"]
    assert f.plant_changes == {"supply_pressure": 3e6, "load_force": 250.0} and f.active
    f.due(40)
    assert f.plant_changes == {} and not f.active


def test_dropout_freeze_and_pressure_sensors():
    f = injector("encoder_dropout@0:10", "encoder_freeze@0.1:10", "pressure_bias@0:1e4:1", "pressure_fail@0:2")
    f.due(0)
    assert [k for k in range(5) if not f.publishes(k)] == [0, 1]  # 10 ms = 2 samples
    s = f.sense(0, M)
    assert s.pressure_1 == 3.1e5 and math.isnan(s.pressure_2) and s.position == M.position
    f.due(20)
    assert f.sense(20, M).position == 0.01 and f.sense(21, M._replace(position=0.5)).position == 0.01
    assert f.sense(22, M._replace(position=0.5)).position == 0.5  # 2 samples frozen, then live


def test_schedule_replaces_only_the_pending_faults():
    f = injector("load@0:100", "load@1:300")
    f.due(0)
    f.schedule(parse_faults("command_delay@0.5:20"))
    assert f.plant_changes == {"load_force": 150.0}  # applied stays applied
    assert f.due(100)[0].kind == "command_delay" and f.command_delay_ns == 20_000_000 and f.due(200) == []


@pytest.mark.parametrize("n", [1, APPLIED_HISTORY, APPLIED_HISTORY + 1, 300])
def test_applied_faults_keep_a_count_and_the_last_few(n):
    f = injector(*(f"load@{0.01 * i:g}:{i}" for i in range(n)))
    for k in range(2 * n + 1):
        f.due(k)
    assert f.applied_count == n and not f.pending
    assert [(k, x.value) for k, x in f.applied] == [(2 * i, float(i)) for i in range(n)][-APPLIED_HISTORY:]


def test_flow_gain_step_scales_both_flow_gains_from_its_sample_and_clear_restores():
    """A clogging filter: ``flow_gain@5:0.7`` makes the plant's conductance and paper gain 0.7x
    nominal from sample 1000 (5 s at 200 Hz) on; ``clear`` ends it."""
    f = FaultInjector(supply_pressure=4e6, load_force=50.0, rate_hz=200.0, sonic_conductance=2e-8,
                      paper_flow_gain=2.6e-7)
    f.schedule(parse_faults("flow_gain@5:0.7 clear@8"))
    f.due(999)
    assert f.plant_changes == {} and not f.active
    f.due(1000)
    assert f.plant_changes == {"sonic_conductance": pytest.approx(1.4e-8, rel=1e-12),
                               "paper_flow_gain": pytest.approx(1.82e-7, rel=1e-12)}
    assert f.active
    f.due(1600)
    assert f.plant_changes == {}


def test_flow_gain_fault_needs_the_nominal_flow_gains():
    with pytest.raises(FaultError, match="nominal flow gains"):
        injector("flow_gain@1:0.7")
