"""ControlStack (core/stack.py): sample by sample against the package's Plant it is simulate()'s
compiled loop to the bit; each half owns its model; the measured supply is applied; bad input
is refused."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pneumatic_control.core.controllers import ESO_BANDWIDTH_PRESETS, resolve_gains
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate
from pneumatic_control.core.stack import ControlStack, ObserverHalf
from pneumatic_msgs_py.samples import Command, Measurement, Reference
from pneumatic_sim.params import IDX
from pneumatic_sim.plant import Plant

_PS = IDX["supply_pressure"]
REF = Reference(0.0, 0.0, 0.0, 0.0)
MEAS = Measurement(0.0, 1.5e6, 1.5e6, 0.0, 3.5e6)


def drive(stack: ControlStack, sc, plant) -> dict[str, np.ndarray]:
    """Run ``stack`` against ``plant`` for the scenario: the columns simulate() also records."""
    n = sc.n_samples
    cols = {k: np.empty(n) for k in ("position", "voltage", "unsaturated_voltage", "est_velocity",
                                     "est_disturbance", "flow_gain")}
    meas = plant.reset()
    for k in range(n):
        cmd = stack.step(sc.reference.sample(k * sc.dt), meas, sc.dt)
        est = stack.estimate
        for name, v in (("position", meas.position), ("voltage", cmd.voltage),
                        ("unsaturated_voltage", cmd.unsaturated_voltage),
                        ("est_velocity", est.velocity if est else math.nan),
                        ("est_disturbance", est.disturbance if est else math.nan),
                        ("flow_gain", stack.flow_gain)):
            cols[name][k] = v
        meas = plant.step(cmd.voltage, sc.dt)
    return cols


@pytest.mark.parametrize("case, controller, adaptation, duration", [
    ("1", "bsmc", False, 20.0), ("1", "pid", False, 20.0), ("1", "bsmc", True, 20.0),
    ("2", "bsmc", False, 6.0), ("3", "bsmc", True, 6.0), ("sim", "bsmc", False, 6.0),
    ("ident", "pid", False, 6.0),
])
def test_stack_against_the_plant_is_simulate_to_the_bit(case, controller, adaptation, duration):
    """The Python stack driven one sample at a time reproduces the compiled loop exactly: the
    same kernels, in the same order, on equal models (every column compared with ==)."""
    sc = get_scenario(case).with_duration(duration)
    off = simulate(sc, controller, adaptation=adaptation)
    got = drive(ControlStack.from_scenario(sc, controller, adaptation=adaptation), sc, Plant(sc.plant))
    for name, values in got.items():
        if controller == "pid" and name.startswith("est_"):
            continue
        np.testing.assert_array_equal(values, off[name], err_msg=name)


def test_defaults_are_the_graphs():
    """From a scenario: its controller and preset, the preset's observer bandwidth (40 rad/s for
    ``200hz``, not Table 2's 100), the divergence guard on, adaptation on, measured supply on."""
    st = ControlStack.from_scenario(get_scenario("1"))
    assert st.name == "bsmc" and st.eso_bandwidth == ESO_BANDWIDTH_PRESETS["200hz"] == 40.0
    assert st.observer.eso.bandwidth == 40.0 and st.observer.divergence is not None
    assert st.gains == resolve_gains("bsmc", "200hz")
    assert st.controller.adaptation is not None and st.observer.adaptation is not None
    assert st.controller.supply.enabled and st.observer.supply.enabled
    assert ControlStack.from_scenario(get_scenario("ident")).observer is None  # the PID needs none


def test_each_half_owns_its_model_and_the_callers_is_never_written():
    model = DesignModel(get_scenario("1").plant)
    before = model.array.copy()
    st = ControlStack(model, dt=0.005, adaptation=True)
    obs, ctl = st.observer.model, st.controller.model
    assert len({id(model), id(obs), id(ctl)}) == 3
    assert not np.shares_memory(obs.array, ctl.array) and not np.shares_memory(obs.array, model.array)
    st.step(REF, MEAS, 0.005)
    assert obs.array[_PS] == ctl.array[_PS] == 3.5e6  # the measured supply, in both copies
    np.testing.assert_array_equal(model.array, before)
    assert model.params.supply_pressure == before[_PS]


@pytest.mark.parametrize("supply, want", [
    (3.5e6, 3.5e6),  # measured: taken
    (math.nan, None),  # not measured: the model keeps its own
    (50e6, None),  # implausible: dropped
])
def test_measured_supply_is_applied_by_the_stack(supply, want):
    model = DesignModel(get_scenario("1").plant)
    st = ControlStack(model, dt=0.005)
    st.step(REF, MEAS._replace(supply_pressure=supply), 0.005)
    want = model.params.supply_pressure if want is None else want
    assert st.observer.model.array[_PS] == st.controller.model.array[_PS] == want
    assert (st.controller.supply_reason is None) == (want == supply)
    st.reset()
    assert st.controller.model.array[_PS] == model.params.supply_pressure


def test_reset_gives_the_same_run_again():
    sc = get_scenario("1").with_duration(2.0)
    st = ControlStack.from_scenario(sc, adaptation=True)
    first = drive(st, sc, Plant(sc.plant))
    st.reset()
    second = drive(st, sc, Plant(sc.plant))
    for name in first:
        np.testing.assert_array_equal(first[name], second[name], err_msg=name)


def test_divergence_guard_resets_the_observer():
    st = ControlStack(DesignModel(get_scenario("1").plant), dt=0.005)
    st.step(REF, MEAS, 0.005)
    st.observer.eso._z[0] = 1.0  # an estimate that ran away
    st.step(REF, MEAS, 0.005)
    assert st.observer.divergence_resets == 1 and st.estimate.position == MEAS.position


def test_resume_restarts_the_observer_from_the_next_measurement():
    st = ControlStack(DesignModel(get_scenario("1").plant), dt=0.005)
    st.step(REF, MEAS, 0.005), st.step(REF, MEAS._replace(position=0.001, applied_voltage=1.0), 0.005)
    resets = st.observer.resets
    st.resume()
    st.step(REF, MEAS._replace(position=0.05), 0.005)
    assert st.observer.resets == resets + 1 and st.estimate.position == 0.05
    assert st.estimate.velocity == 0.0


@pytest.mark.parametrize("ref, meas, dt, match", [
    (REF, MEAS, 0.0, "dt must be finite and > 0"),
    (REF, MEAS, -0.005, "dt must be finite and > 0"),
    (REF, MEAS, math.nan, "dt must be finite and > 0"),
    (REF, MEAS, 0.006, "differs from the stack's sample time"),
    (Reference(math.nan, 0.0, 0.0, 0.0), MEAS, 0.005, "reference must be finite"),
    (REF, MEAS._replace(position=math.inf), 0.005, "measurement must be finite"),
    (REF, MEAS._replace(pressure_2=math.nan), 0.005, "measurement must be finite"),
    (REF, MEAS._replace(applied_voltage=math.nan), 0.005, "measurement must be finite"),
])
def test_bad_input_is_refused_and_changes_nothing(ref, meas, dt, match):
    st = ControlStack(DesignModel(get_scenario("1").plant), dt=0.005)
    st.step(REF, MEAS, 0.005)
    z = st.observer.eso._z.copy()
    with pytest.raises(ValueError, match=match):
        st.step(ref, meas, dt)
    np.testing.assert_array_equal(st.observer.eso._z, z)
    assert st.observer.updates == 0


@pytest.mark.parametrize("make, match", [
    (lambda: ControlStack(DesignModel(get_scenario("1").plant), dt=0.0), "dt must be finite"),
    (lambda: ObserverHalf.build(DesignModel(get_scenario("1").plant), dt=math.inf), "dt must be finite"),
    (lambda: ControlStack(DesignModel(get_scenario("1").plant), "lqr", dt=0.005), "unknown controller"),
    (lambda: ControlStack(DesignModel(get_scenario("1").plant), dt=0.005, eso_bandwidth=-1.0),
     "bandwidth must be finite"),
])
def test_bad_construction_is_refused(make, match):
    with pytest.raises(Exception, match=match):
        make()


def test_command_is_the_sample_type():
    cmd = ControlStack(DesignModel(get_scenario("1").plant), dt=0.005).step(REF, MEAS, 0.005)
    assert isinstance(cmd, Command) and math.isfinite(cmd.voltage)
