"""The serial driver's device-file checks and encoder wrap (pure; the pty runs are
test_serial_twin.py; the channels' own scaling is devices.py's, test_devices.py)."""
from __future__ import annotations

import pytest

from pneumatic_control.errors import UsageError
from pneumatic_control.plant import devices
from pneumatic_control.plant.contract import PlantIOError
from pneumatic_control.plant.serial_link import check_device, open_device, read_device_file, wrap32

from .serial_rig import DEVICE_FILE, config, device


def test_the_example_device_file_is_valid_and_the_registry_opens_the_serial_link():
    cfg = read_device_file(DEVICE_FILE)
    sec = check_device(cfg)
    assert (sec.rate_hz, sec.period, sec.timeout_periods, sec.crc_burst) == (200.0, 0.005, 3.0, 5)
    assert set(cfg.pressures) == {"pressure_1", "pressure_2", "supply_pressure"}
    assert devices.DRIVERS["serial"] == "pneumatic_control.plant.serial_link"


@pytest.mark.parametrize("changes, match", [
    ({"serial__port": ""}, r"serial\.port: expected a device path"),
    ({"serial__port": ...}, r"serial\.port: expected a device path"),
    ({"serial__baud": "fast"}, r"serial\.baud: expected an integer"),
    ({"serial__baud": 300}, r"serial\.baud: 300 is outside"),
    ({"serial__timeout_periods": 1.0}, r"serial\.timeout_periods: 1 must be above 1"),
    ({"serial__timeout_periods": 0.5}, r"serial\.timeout_periods: 0\.5 is outside"),
    ({"serial__crc_burst": 0}, r"serial\.crc_burst: 0 is outside"),
    ({"serial__rate_hz": float("nan")}, r"serial\.rate_hz: expected a finite number"),
    ({"serial__speed": 1}, r"serial\.speed: unknown key"),
    ({"valve__counts_per_volt": 4000.0}, r"valve\.counts_per_volt: 4000 counts/V makes codes up to 40000"),
    ({"pressure_2": ...}, r"pressure_2: expected a mapping"),
])
def test_a_bad_serial_device_file_is_one_line_naming_the_key(changes, match):
    with pytest.raises(UsageError, match=match) as info:
        config(**changes)
    assert "\n" not in str(info.value)


def test_read_device_file_names_the_file(tmp_path):
    p = tmp_path / "dev.yaml"
    p.write_text(DEVICE_FILE.read_text().replace("crc_burst: 5", "crc_burst: -5"))
    with pytest.raises(UsageError, match=rf"device file {p}: serial\.crc_burst"):
        read_device_file(p)
    with pytest.raises(UsageError, match="No such file"):
        read_device_file(tmp_path / "missing.yaml")


def test_another_driver_is_refused():
    cfg = devices.parse_device(device()).with_section({"port": "/dev/null"})
    with pytest.raises(UsageError, match="driver: 'modbus', the serial link needs driver: serial"):
        check_device(type(cfg)(**{**cfg.__dict__, "driver": "modbus"}))


def test_a_port_that_is_not_there_is_device_gone(tmp_path):
    with pytest.raises(PlantIOError, match="cannot open") as info:
        open_device(device(serial__port=str(tmp_path / "ttyNONE")))
    assert info.value.reason == "device_gone"


@pytest.mark.parametrize("count, wrapped", [
    (0, 0), (2**31 - 1, 2**31 - 1), (2**31, -2**31), (-2**31, -2**31), (-2**31 - 1, 2**31 - 1), (2**32 + 5, 5)])
def test_wrap32(count, wrapped):
    assert wrap32(count) == wrapped
