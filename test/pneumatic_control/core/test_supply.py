"""The measured supply pressure in the design model (core.supply): what is taken, what is dropped,
and that the kernels see it without a rebuild."""
from __future__ import annotations

import math

import pytest

from pneumatic_control.core import supply as sp
from pneumatic_control.core.eso import ESO
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_msgs_py.samples import Measurement

PLANT = get_scenario("1").plant
NOMINAL = PLANT.supply_pressure  # 4 MPa gauge, absolute Pa
LOW = 3.0e6 + 101_325.0


@pytest.mark.parametrize("value, reason", [
    (math.nan, sp.MISSING), (math.inf, sp.MISSING), (-math.inf, sp.MISSING),
    (0.0, sp.IMPLAUSIBLE), (1.9e5, sp.IMPLAUSIBLE), (1.0001e7, sp.IMPLAUSIBLE), (-4e6, sp.IMPLAUSIBLE),
    (2.0e5, None), (1.0e7, None), (LOW, None),
])
def test_supply_reason(value, reason):
    assert sp.supply_reason(value) == reason


@pytest.mark.parametrize("value, reason", [
    (math.nan, sp.MISSING), (math.inf, sp.MISSING), (5e4, sp.IMPLAUSIBLE), (5e7, sp.IMPLAUSIBLE)])
def test_an_unusable_supply_is_dropped_and_the_model_keeps_its_last_good_value(value, reason):
    model = DesignModel(PLANT)
    s = sp.MeasuredSupply(model)
    assert s.update(LOW) is None and s.value == LOW
    assert s.update(value) == reason
    assert s.value == LOW and s.dropped == 1 and s.changes == 1


def test_the_supply_goes_into_the_kernels_array_in_place():
    """No rebuild at 200 Hz: the same packed vector, one entry written; R3 is then the model's
    with that supply."""
    model = DesignModel(PLANT)
    array = model.array
    s = sp.MeasuredSupply(model)
    assert s.update(LOW) is None
    assert model.array is array and model.params.supply_pressure == NOMINAL  # (params: the design value)
    assert model.r_terms(0.01, 1.2e6, 1.0e6) == DesignModel(PLANT.replace(supply_pressure=LOW)).r_terms(
        0.01, 1.2e6, 1.0e6)
    s.reset()
    assert s.value == NOMINAL


def test_changes_within_the_deadband_leave_the_model_alone():
    s = sp.MeasuredSupply(DesignModel(PLANT))
    for v in (NOMINAL + 9e3, NOMINAL - 9e3, NOMINAL + 10e3):
        assert s.update(v) is None and s.value == NOMINAL
    assert s.update(NOMINAL + 10.5e3) is None and s.value == NOMINAL + 10.5e3 and s.changes == 1


def test_turned_off_it_does_nothing():
    s = sp.MeasuredSupply(DesignModel(PLANT), enabled=False)
    assert s.update(LOW) is None and s.update(math.nan) is None
    assert s.value == NOMINAL and s.dropped == 0


@pytest.mark.parametrize("deadband", [-1.0, math.nan, math.inf])
def test_a_bad_deadband_is_refused(deadband):
    with pytest.raises(ValueError, match="supply deadband must be finite and >= 0 Pa"):
        sp.MeasuredSupply(DesignModel(PLANT), deadband=deadband)


@pytest.mark.parametrize("measured, want", [
    (LOW, LOW), (NOMINAL + 5e3, NOMINAL), (math.nan, NOMINAL), (1.5e7, NOMINAL)])
def test_the_offline_mirror_adopts_what_the_node_would(measured, want):
    model = DesignModel(PLANT)
    assert sp.with_measured_supply(model, measured).params.supply_pressure == want
    node = sp.MeasuredSupply(DesignModel(PLANT))
    node.update(measured)
    assert node.value == want


def test_the_observer_accepts_a_measurement_without_a_supply():
    eso = ESO(DesignModel(PLANT), bandwidth=40.0, dt=0.005)
    a = eso.reset(Measurement(0.01, 1.2e6, 1.0e6, 0.0, math.nan))
    b = eso.update(Measurement(0.0102, 1.2e6, 1.0e6, 1.0), 0.005)  # (the default: not measured)
    assert math.isfinite(a.position) and math.isfinite(b.velocity)
    with pytest.raises(ValueError, match="measurement must be finite"):
        eso.update(Measurement(math.nan, 1.2e6, 1.0e6, 1.0, NOMINAL), 0.005)
