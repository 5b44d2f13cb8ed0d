"""The serial driver against its twin over a real pty (pyserial on the slave): faults, recovery,
counters, and a closed loop (ESO + BSMC) tracking the case's reference."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from pneumatic_control.errors import UsageError
from pneumatic_control.plant import serial_frame as sf
from pneumatic_control.plant.contract import PlantIOError, PlantInterface, is_device_paced
from pneumatic_control.plant.serial_link import open_device
from pneumatic_control.plant.serial_twin import FAULTS, ScheduledFault, SerialTwin

from .serial_rig import config

DT = 0.005
#: Generous on a shared machine: only the timeout test uses the device file's 3 periods.
LOOSE = {"serial__timeout_periods": 100.0}


def _wait(cond, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return False


@pytest.fixture
def rig(request):
    """(twin, plant) on a fresh pty; ``request.param``: changes to the serial section."""
    cfg = config(**getattr(request, "param", LOOSE))
    twin = SerialTwin(cfg, case="1").start()
    plant = open_device(cfg, port=twin.slave_path)
    yield twin, plant
    plant.close()
    twin.stop()


def square(k: int) -> float:
    """+-6 V, 10 samples each: the piston moves back and forth without reaching an end."""
    return 6.0 if (k // 10) % 2 == 0 else -6.0


def _run(plant, n: int, u=square) -> list:
    return [plant.step(u(k), DT) for k in range(n)]


def test_the_driver_is_a_device_paced_plant(rig):
    twin, plant = rig
    assert isinstance(plant, PlantInterface) and is_device_paced(plant)
    m0 = plant.reset()
    assert m0.applied_voltage == 0.0 and math.isfinite(m0.supply_pressure)
    ms = _run(plant, 60, lambda k: 4.0)
    # the command reaches the valve: the twin holds it, the samples report it and the piston extends
    assert ms[-1].applied_voltage == pytest.approx(4.0, abs=1e-3)
    assert ms[-1].position > m0.position + 0.01
    assert ms[-1].pressure_1 == pytest.approx(twin.sample.pressure_1, abs=500.0)  # (the newest frame's)
    assert abs(ms[-1].position - twin.position) < 0.02
    assert plant.counters["samples"] == 61 and plant.bad_crc == 0


@pytest.mark.parametrize("fault, reason", [
    ("unplug", "device_gone"),
    ("crc", "crc"),
    ("freeze", "frozen_encoder"),
    ("wire_break_1", "out_of_range"),
    ("wire_break_2", "out_of_range"),
    ("wire_break_supply", "out_of_range"),
])
def test_each_fault_gives_its_reason(rig, fault, reason):
    twin, plant = rig
    plant.reset()
    _run(plant, 60)  # the same drive runs clean without the fault
    twin.inject(fault)
    with pytest.raises(PlantIOError) as info:
        _run(plant, 200)
    assert info.value.reason == reason, str(info.value)


@pytest.mark.realtime  # (its 3 periods are 15 ms: the twin's thread stalled that long under the suite's load)
@pytest.mark.parametrize("rig", [{}], indirect=True)  # the device file's 3 periods
def test_a_stalled_board_is_a_timeout_and_reset_recovers(rig):
    twin, plant = rig
    plant.reset()
    twin.inject("stall", 0.3)
    with pytest.raises(PlantIOError, match="no sample for 3 periods") as info:
        _run(plant, 400)
    assert info.value.reason == "timeout"
    assert _wait(lambda: not twin._active("stall"))
    plant.reset()
    assert len(_run(plant, 20)) == 20


def test_frozen_encoder_needs_an_open_valve(rig):
    twin, plant = rig
    plant.reset()
    twin.inject("freeze")
    _run(plant, 120, lambda k: 1.0)  # below frozen_encoder.min_voltage: a still piston is fine
    with pytest.raises(PlantIOError, match="unchanged for 50 samples") as info:
        _run(plant, 120)
    assert info.value.reason == "frozen_encoder"


def test_a_piston_at_its_end_stop_is_not_a_frozen_encoder(rig):
    twin, plant = rig
    plant.reset()
    ms = _run(plant, 200, lambda k: 8.0)  # full speed into the end stop, then held there
    assert ms[-1].position > 0.245 and ms[-1].position == ms[-60].position


def test_a_short_stall_is_counted_as_a_sequence_gap(rig):
    twin, plant = rig
    plant.reset()
    _run(plant, 10)
    twin.inject("stall", 0.1)
    _run(plant, 10)
    assert plant.counters["seq_gaps"] >= 1 and plant.counters["lost_samples"] >= 15


@pytest.mark.parametrize("rig", [dict(LOOSE, serial__crc_burst=5)], indirect=True)
def test_fewer_bad_frames_than_the_burst_are_counted_not_raised(rig):
    twin, plant = rig
    plant.reset()
    twin.inject("crc", 3 * DT)  # three frames
    _run(plant, 30)
    # (one gap where the three were dropped; a host preempted on a loaded machine misses more)
    assert plant.bad_crc == 3 and plant.counters["seq_gaps"] >= 1


def test_safe_centres_the_valve_and_a_closed_port_is_device_gone(rig):
    twin, plant = rig
    plant.reset()
    _run(plant, 5, lambda k: 5.0)
    assert _wait(lambda: twin._cmd is not None and twin._cmd.flags & sf.CMD_ENABLE)
    plant.safe()
    assert _wait(lambda: twin._cmd.flags & sf.CMD_SAFE and not twin._enabled)
    plant.close()
    with pytest.raises(PlantIOError) as info:
        plant.step(0.0, DT)
    assert info.value.reason == "device_gone"
    plant.safe()  # never raises


def test_the_twin_goes_safe_without_commands(rig):
    twin, plant = rig
    plant.reset()
    ms = _run(plant, 5, lambda k: 5.0)
    assert ms[-1].applied_voltage == pytest.approx(5.0, abs=1e-3)
    # the host stops answering: the board's watchdog centres the valve (waited for, not slept
    # for: a 50 ms sleep was too short for the twin's thread on a loaded CI machine), and one more
    # period passes, so the frame of the period it went safe in has been written
    assert _wait(lambda: twin.valve_code == 0)
    tick = twin._tick
    assert _wait(lambda: twin._tick > tick)
    m = plant.step(5.0, DT)  # (the newest sample was made before this command arrived)
    assert m.applied_voltage == 0.0 and plant.counters["board_timeouts"] >= 1


@pytest.mark.parametrize("u, dt, match", [(math.nan, DT, "finite"), (0.0, 0.0, "dt"), (0.0, math.inf, "dt")])
def test_step_refuses_bad_input(rig, u, dt, match):
    _, plant = rig
    with pytest.raises(ValueError, match=match):
        plant.step(u, dt)


@pytest.mark.parametrize("text, fault", [
    ("crc@2+0.05", ScheduledFault("crc", 2.0, 0.05)),
    ("unplug@3", ScheduledFault("unplug", 3.0, math.inf)),
])
def test_fault_schedule_parses(text, fault):
    assert ScheduledFault.parse(text) == fault


@pytest.mark.parametrize("text, match", [
    ("crc", "KIND@START"), ("melt@1", "KIND@START"), ("crc@x", "seconds"), ("crc@-1", ">= 0"),
    ("crc@1+0", "DURATION > 0"), ("crc@nan", ">= 0")])
def test_a_bad_fault_schedule_is_a_usage_error(text, match):
    with pytest.raises(UsageError, match=match):
        ScheduledFault.parse(text)


def test_a_scheduled_fault_fires_on_the_twin_clock():
    cfg = config(**LOOSE)
    with SerialTwin(cfg, schedule=(ScheduledFault("wire_break_2", 0.1),)) as twin:
        plant = open_device(cfg, port=twin.slave_path)
        plant.reset()
        with pytest.raises(PlantIOError, match="pressure_2"):
            _run(plant, 400)
        plant.close()
    assert set(FAULTS) >= {"unplug", "stall", "crc", "freeze"}


@pytest.mark.parametrize("kind, duration", [("melt", 1.0), ("crc", 0.0)])
def test_inject_refuses_bad_faults(rig, kind, duration):
    twin, _ = rig
    with pytest.raises(ValueError):
        twin.inject(kind, duration)


def test_eso_bsmc_track_the_case_reference_over_the_serial_link(rig):
    """Two seconds of case 1 in a plain Python loop: the board's clock paces it."""
    from pneumatic_control.core.controllers import ESO_BANDWIDTH_PRESETS, make_controller
    from pneumatic_control.core.eso import ESO
    from pneumatic_control.core.model import DesignModel
    from pneumatic_control.core.scenarios import get_scenario

    twin, plant = rig
    sc = get_scenario("1")
    model = DesignModel.from_plant(sc.plant)
    eso = ESO(model, bandwidth=ESO_BANDWIDTH_PRESETS[sc.controller_preset], dt=DT)
    ctrl = make_controller("bsmc", model=model, preset=sc.controller_preset)
    m = plant.reset()
    est = eso.reset(m)
    err = []
    for k in range(400):
        ref = sc.reference.sample(k * DT)
        err.append(ref.position - m.position)
        m = plant.step(ctrl.step(ref, m, est, DT).voltage, DT)
        est = eso.update(m, DT)
    rmse = float(np.sqrt(np.mean(np.square(err[100:]))))  # after the first 0.5 s
    lost = plant.counters["lost_samples"]
    print(f"case 1 over the serial twin: RMSE {rmse * 1e3:.2f} mm over 1.5 s, {lost} samples lost")
    assert rmse < 5e-3
    assert abs(m.position - sc.reference.sample(400 * DT).position) < 0.01


def test_the_twin_command_serves_its_pty_link(tmp_path, capsys):
    """``python -m pneumatic_control.plant.serial_twin`` (= ``pneumatic twin serial``): the driver
    opens the --pty link, and the link is gone when the twin stops."""
    import threading

    from pneumatic_control.plant.serial_twin import main
    from .serial_rig import DEVICE_FILE

    link = tmp_path / "tty_twin"
    rc = []
    t = threading.Thread(target=lambda: rc.append(main(["--device", str(DEVICE_FILE), "--pty", str(link),
                                                        "--duration", "2", "--case", "3"])))
    t.start()
    try:
        assert _wait(link.is_symlink)
        plant = open_device(config(**LOOSE), port=str(link))
        plant.reset()
        assert len(_run(plant, 10)) == 10
        plant.close()
    finally:
        t.join(timeout=10.0)
    assert rc == [0] and not link.exists() and not link.is_symlink()
    assert "serial twin: case 3, 200 Hz, slave /dev/pts/" in capsys.readouterr().out


@pytest.mark.parametrize("argv, match", [
    (["--fault", "crc@x"], "START and DURATION are seconds"),
    (["--duration", "-1"], "--duration must be >= 0 s"),
    (["--pty", "{dir}"], "exists and is not a symlink"),
])
def test_the_twin_command_refuses_bad_input(tmp_path, capsys, argv, match):
    from pneumatic_control.plant.serial_twin import main
    from .serial_rig import DEVICE_FILE

    argv = [a.format(dir=tmp_path) for a in argv]
    assert main(["--device", str(DEVICE_FILE), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1


def test_an_unplugged_twin_plugs_in_again_behind_its_link(tmp_path):
    link = tmp_path / "tty"
    cfg = config(**LOOSE)
    with SerialTwin(cfg, link=link) as twin:
        plant = open_device(cfg, port=str(link))
        plant.reset()
        twin.inject("unplug")
        with pytest.raises(PlantIOError) as info:
            _run(plant, 50)
        assert info.value.reason == "device_gone"
        plant.close()
        twin.replug()
        assert link.resolve() == Path(twin.slave_path)
        plant = open_device(cfg, port=str(link))
        plant.reset()
        assert len(_run(plant, 10)) == 10
        plant.safe()
        assert _wait(lambda: twin.safe_ticks and twin.safe_ticks[-1] > twin.fault_ticks["unplug"])
        plant.close()
    assert not link.is_symlink()
