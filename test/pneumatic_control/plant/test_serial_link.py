"""The serial driver's configuration and scaling (pure; the pty runs are test_serial_twin.py)."""
from __future__ import annotations

import math

import pytest

from pneumatic_control.errors import UsageError
from pneumatic_control.plant import serial_frame as sf
from pneumatic_control.plant.contract import PlantIOError
from pneumatic_control.plant.serial_link import (
    PressureChannel, open_device, parse_config, read_device_file)

from .serial_rig import DEVICE_FILE, config, device


def test_the_example_device_file_is_valid():
    cfg = read_device_file(DEVICE_FILE)
    assert cfg.rate_hz == 200.0 and cfg.period == 0.005
    assert cfg.scaling.supply is not None and cfg.scaling.pressure_1.signal == "current"


@pytest.mark.parametrize("changes, match", [
    ({"port": ""}, r"serial\.port: must be a device path"),
    ({"baud": "fast"}, r"serial\.baud: must be an integer"),
    ({"timeout_periods": 1.0}, r"serial\.timeout_periods: must be > 1"),
    ({"crc_burst": 0}, r"serial\.crc_burst: must be an integer within"),
    ({"adc__bits": 20}, r"serial\.adc\.bits: must be an integer within \[8, 16\]"),
    ({"adc__reference_v": "3.3V"}, r"serial\.adc\.reference_v: must be a finite number"),
    ({"pressure_1__high_pa": "6.0e6"}, r"serial\.pressure_1\.high_pa: .*write 6\.0e\+6"),
    ({"pressure_2__signal": "ratiometric"}, r"serial\.pressure_2\.signal: must be one of current, voltage"),
    ({"pressure_2__high_pa": -1.0}, r"serial\.pressure_2\.high_pa: must be > 0"),
    ({"supply__high_v": 0.1}, r"serial\.supply\.high_v: must be > low_v"),
    ({"supply__shunt": 1.0}, r"serial\.supply\.shunt: unknown key"),
    ({"encoder__direction": 2}, r"serial\.encoder\.direction: must be 1 or -1"),
    ({"encoder__metres_per_count": 0.0}, r"serial\.encoder\.metres_per_count: must be > 0"),
    ({"encoder": ...}, r"serial\.encoder: must be a mapping"),
    ({"valve__full_scale_v": ...}, r"serial\.valve\.full_scale_v: missing"),
    ({"valve__null_offset_v": 11.0}, r"serial\.valve\.null_offset_v: must be within"),
    ({"limits__voltage_v": 12.0}, r"serial\.limits\.voltage_v: must be within"),
    ({"frozen_encoder__samples": 1}, r"serial\.frozen_encoder\.samples: must be an integer"),
    ({"speed": 1}, r"serial\.speed: unknown key"),
])
def test_a_bad_serial_section_is_one_line_naming_the_key(changes, match):
    with pytest.raises(UsageError, match=match) as info:
        parse_config(device(**changes))
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("cfg, match", [
    ({"driver": "modbus", "serial": {}}, "driver: must be serial"),
    ({"driver": "serial"}, "serial: must be a mapping"),
    ([1, 2], "device file: must be a mapping"),
])
def test_a_bad_device_file_is_refused(cfg, match):
    with pytest.raises(UsageError, match=match):
        parse_config(cfg)


@pytest.mark.parametrize("text, match", [
    ("serial: [\n", "not valid YAML"),
    ("", "serial: must be a mapping"),
])
def test_read_device_file_names_the_file(tmp_path, text, match):
    p = tmp_path / "dev.yaml"
    p.write_text(text)
    with pytest.raises(UsageError, match=f"{p}: {match}"):
        read_device_file(p)
    with pytest.raises(UsageError, match="cannot read"):
        read_device_file(tmp_path / "missing.yaml")


def test_a_port_that_is_not_there_is_device_gone(tmp_path):
    with pytest.raises(PlantIOError, match="cannot open") as info:
        open_device(device(port=str(tmp_path / "ttyNONE")))
    assert info.value.reason == "device_gone"


CURRENT = PressureChannel("p", "current", 0.0, 6.0e6, shunt_ohm=150.0)
VOLTAGE = PressureChannel("p", "voltage", 0.0, 1.0e7, low_v=0.3, high_v=3.0, margin_v=0.2)


@pytest.mark.parametrize("ch, volts, pa", [
    (CURRENT, 4.0e-3 * 150.0, 0.0),
    (CURRENT, 20.0e-3 * 150.0, 6.0e6),
    (CURRENT, 12.0e-3 * 150.0, 3.0e6),
    (VOLTAGE, 0.3, 0.0),
    (VOLTAGE, 3.0, 1.0e7),
    (VOLTAGE, 0.2, -1.0e7 * 0.1 / 2.7),  # within the margin: scaled, not refused
    (PressureChannel("p", "current", 0.0, 6.0e6, offset_pa=-500.0), 20.0e-3 * 150.0, 6.0e6 - 500.0),
])
def test_pressure_scaling_and_its_inverse(ch, volts, pa):
    assert ch.to_pa(volts) == pytest.approx(pa, abs=1e-6)
    assert ch.to_volts(pa) == pytest.approx(volts, abs=1e-12)


@pytest.mark.parametrize("ch, volts, match", [
    (CURRENT, 0.0, r"0\.00 mA < 3\.6 mA \(wire break\)"),
    (CURRENT, 3.5e-3 * 150.0, "wire break"),
    (CURRENT, 21.5e-3 * 150.0, "> 21 mA"),
    (VOLTAGE, 0.05, "outside"),
    (VOLTAGE, 3.3, "outside"),
])
def test_sensor_out_of_range(ch, volts, match):
    with pytest.raises(PlantIOError, match=match) as info:
        ch.to_pa(volts)
    assert info.value.reason == "out_of_range"


@pytest.mark.parametrize("direction, zero, position, count", [
    (1, 0, 0.0254, 200), (-1, 0, 0.0254, -200), (1, 1000, -0.00254, 980), (-1, -5, 0.0, -5)])
def test_encoder_scaling(direction, zero, position, count):
    sc = config(encoder__direction=direction, encoder__zero_count=zero).scaling
    assert sc.count(position) == count
    assert sc.position(count) == pytest.approx(position, abs=1e-12)


@pytest.mark.parametrize("offset, u, code", [
    (0.0, 10.0, sf.VALVE_CODE_MAX), (0.0, -10.0, -sf.VALVE_CODE_MAX), (0.0, 0.0, 0),
    (0.5, 0.0, round(0.05 * sf.VALVE_CODE_MAX)), (0.5, 10.0, sf.VALVE_CODE_MAX), (0.0, 20.0, sf.VALVE_CODE_MAX)])
def test_valve_scaling(offset, u, code):
    sc = config(valve__null_offset_v=offset).scaling
    assert sc.valve_code(u) == code
    if abs(u + offset) <= 10.0:
        assert sc.valve_volts(code) == pytest.approx(u, abs=1e-3)


def test_adc_codes_clip_to_the_adc_range():
    sc = config(adc__bits=12).scaling
    assert (sc.adc_code(-1.0), sc.adc_code(99.0), sc.adc_max) == (0, 4095, 4095)
    assert sc.adc_volts(4095) == pytest.approx(3.3)
    assert math.isclose(sc.adc_volts(sc.adc_code(1.0)), 1.0, abs_tol=3.3 / 4095)
