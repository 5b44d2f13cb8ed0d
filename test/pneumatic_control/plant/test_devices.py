"""Device files: validation (one line naming the key), scaling both ways, the in-place update."""
from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
import yaml

from pneumatic_control.errors import UsageError
from pneumatic_control.plant.devices import (
    AnalogChannel, EncoderChannel, ValveChannel, bundled_device, load_device, open_device, parse_device,
    update_device_file)

TWIN = bundled_device("modbus_twin.yaml")


def twin_data() -> dict:
    return yaml.safe_load(TWIN.read_text())


def test_the_shipped_twin_file_loads() -> None:
    cfg = load_device(TWIN)
    assert cfg.driver == "modbus" and set(cfg.pressures) == {"pressure_1", "pressure_2", "supply_pressure"}
    assert cfg.valve.u_max_v == 10.0 and cfg.encoder.stroke_m == (-0.25, 0.25)


@pytest.mark.parametrize("path, value, match", [
    (("driver",), "canbus", r"driver: 'canbus' is not one of modbus, serial"),
    (("valve", "counts_per_volt"), 0.0, r"valve\.counts_per_volt: 0\.0 is outside .* or zero"),
    (("valve", "u_max_v"), 12.0, r"valve\.u_max_v: 12\.0 is outside \[0\.1, 10\]"),
    (("pressure_1", "signal"), "pwm", r"pressure_1\.signal: 'pwm' is not one of current, voltage"),
    (("pressure_2", "span_pa"), [6e6, 0.0], r"pressure_2\.span_pa: low 6e\+06 must be below high 0"),
    (("pressure_2", "range_pa"), "wide", r"pressure_2\.range_pa: expected \[low, high\]"),
    (("encoder", "direction"), 2, r"encoder\.direction: 2 is not \+1 or -1"),
    (("encoder", "metres_per_count"), "fine", r"encoder\.metres_per_count: expected a finite number"),
    (("encoder", "spin"), 1, r"encoder\.spin: unknown key"),
    (("pressure_1", "wire_break_ma"), 5.0, r"pressure_1\.wire_break_ma: 5\.0 is outside"),
])
def test_a_bad_key_is_named(path: tuple[str, ...], value: object, match: str) -> None:
    data = twin_data()
    node = data
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    with pytest.raises(UsageError, match=match):
        parse_device(data)


@pytest.mark.parametrize("drop, match", [
    ("valve", r"valve: expected a mapping"), ("pressure_1", r"pressure_1: expected a mapping"),
    ("encoder", r"encoder: expected a mapping"), ("modbus", r"modbus: missing"), ("driver", r"driver: missing"),
])
def test_a_missing_section_is_named(drop: str, match: str) -> None:
    data = twin_data()
    del data[drop]
    with pytest.raises(UsageError, match=match):
        parse_device(data)


def test_files_that_cannot_be_read(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match=r"device file .*nope.yaml: No such file"):
        load_device(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("driver: [modbus\n")
    with pytest.raises(UsageError, match=r"device file .*bad.yaml: not YAML"):
        load_device(bad)


def test_the_serial_driver_missing_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    data = twin_data()
    data["driver"], data["serial"] = "serial", {"port": "/dev/null"}
    monkeypatch.setitem(sys.modules, "pneumatic_control.plant.serial_link", None)  # (not importable)
    with pytest.raises(UsageError, match=r"the serial driver \(pneumatic_control\.plant\.serial_link\)"):
        open_device(parse_device(data))


@pytest.mark.parametrize("signal, counts, pa", [
    ("current", 8000, 0.0), ("current", 40000, 6e6), ("current", 24000, 3e6),
    ("voltage", 0, 0.0), ("voltage", 20000, 6e6),
])
def test_analog_scaling_both_ways(signal: str, counts: int, pa: float) -> None:
    ch = AnalogChannel("p", signal, 2000.0, (0.0, 6e6), (-1.0, 7e6))
    assert ch.to_pa(counts) == pytest.approx(pa)
    assert ch.to_raw(pa) == counts
    shifted = AnalogChannel("p", signal, 2000.0, (0.0, 6e6), (-1.0, 7e6), offset_pa=1000.0)
    assert shifted.to_pa(counts) == pytest.approx(pa + 1000.0)


@pytest.mark.parametrize("counts, why", [
    (7000, r"p: 3\.50 mA is below 3\.6 mA \(wire break\)"),
    (7400, r"p: -112500 Pa \(3\.700 mA\) is outside \[50000, 5000000\] Pa"),
    (39000, r"p: 5812500 Pa .* is outside"),
    (24000, None),
])
def test_analog_range_and_wire_break(counts: int, why: str | None) -> None:
    ch = AnalogChannel("p", "current", 2000.0, (0.0, 6e6), (5e4, 5e6))
    pa, reason = ch.check(counts)
    if why is None:
        assert reason is None and pa == pytest.approx(3e6)
    else:
        assert reason is not None and re.search(why, reason), reason
        assert math.isnan(pa) == ("wire" in why)


def test_valve_and_encoder_scaling() -> None:
    v = ValveChannel(3200.0, null_offset_v=0.1)
    assert v.to_raw(0.0) == 320 and v.to_raw(11.0) == 32320 and v.to_raw(-11.0) == -31680
    assert v.from_raw(v.to_raw(2.5)) == pytest.approx(2.5)
    e = EncoderChannel(1e-6, direction=-1, zero_count=1000)
    assert e.to_m(e.to_count(0.123)) == pytest.approx(0.123) and e.to_count(0.0) == 1000
    stops = EncoderChannel(1e-6, stroke_m=(-0.25, 0.25))
    assert stops.at_end_stop(0.248) and stops.at_end_stop(-0.25) and not stops.at_end_stop(0.2)


def test_update_keeps_comments_and_keys(tmp_path: Path) -> None:
    path = tmp_path / "dev.yaml"
    path.write_text(TWIN.read_text())
    update_device_file(path, {("encoder", "zero_count"): 12345, ("valve", "null_offset_v"): -0.05,
                              ("pressure_2", "offset_pa"): 250.0})
    text = path.read_text()
    assert "  zero_count: 12345   # count at mid-stroke" in text
    assert text.count("#") == TWIN.read_text().count("#")  # every comment kept
    cfg = load_device(path)
    assert cfg.encoder.zero_count == 12345 and cfg.valve.null_offset_v == -0.05
    assert cfg.pressures["pressure_2"].offset_pa == 250.0 and cfg.pressures["pressure_1"].offset_pa == 0.0
    assert set(yaml.safe_load(text)) == set(twin_data())
    update_device_file(path, {("encoder", "end_margin_m"): 0.01})  # (present) and a new key:
    text = path.read_text().replace("  end_margin_m: 0.01", "")
    path.write_text(text)
    update_device_file(path, {("encoder", "end_margin_m"): 0.02})
    assert load_device(path).encoder.end_margin_m == 0.02
    with pytest.raises(UsageError, match=r"valve\.u_max_v: 20\.0 is outside"):
        update_device_file(path, {("valve", "u_max_v"): 20.0})  # (never written)
    assert load_device(path).valve.u_max_v == 10.0
