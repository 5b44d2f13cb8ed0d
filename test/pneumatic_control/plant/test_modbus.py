"""The Modbus TCP driver against its hardware twin (a real pymodbus server and client over
loopback): scaling, the 32-bit counter's wrap-around, each I/O fault -> its reason, safe()."""
from __future__ import annotations

import time
from typing import Iterator

import pytest
import yaml

from pneumatic_control.errors import UsageError
from pneumatic_control.plant.contract import PlantIOError, PlantInterface
from pneumatic_control.plant.devices import DeviceConfig, bundled_device, parse_device
from pneumatic_control.plant.modbus import ModbusPlant, open_device, parse_section, s16, u16, wrap_delta
from pneumatic_control.plant.modbus_twin import ModbusTwin, parse_twin_fault

TS = 0.005
#: Wraps the twin's counter 2 mm below mid-stroke.
WRAP_ZERO = -2**31 + 2000


def device(port: int = 5020, **changes: dict) -> DeviceConfig:
    data = yaml.safe_load(bundled_device("modbus_twin.yaml").read_text())
    data["modbus"].update(port=port, timeout_s=0.05)  # (port 0: the twin picks one)
    for section, values in changes.items():
        data[section].update(values)
    return parse_device(data)


@pytest.fixture
def twin() -> Iterator[ModbusTwin]:
    with ModbusTwin(device(0, encoder={"zero_count": WRAP_ZERO}), port=0) as tw:
        yield tw


def connect(tw: ModbusTwin, **changes: dict) -> ModbusPlant:
    return open_device(device(tw.port, **{"encoder": {"zero_count": WRAP_ZERO}, **changes}))


def run(plant: ModbusPlant, volts: float, n: int) -> list:
    out = []
    for _ in range(n):
        out.append(plant.step(volts, TS))
        time.sleep(TS)
    return out


@pytest.mark.parametrize("new, old, delta", [
    (5, 3, 2), (3, 5, -2), (0, 2**32 - 1, 1), (2**32 - 1, 0, -1), (10, 2**32 - 10, 20), (2**31, 0, -2**31),
])
def test_wrap_delta(new: int, old: int, delta: int) -> None:
    assert wrap_delta(new, old) == delta


def test_register_conversions() -> None:
    assert [u16(v) for v in (0, 1, -1, -32000)] == [0, 1, 0xFFFF, 33536]
    assert [s16(u16(v)) for v in (0, 1, -1, -32000, 32000)] == [0, 1, -1, -32000, 32000]


def test_decode_unwraps_the_counter_across_2_32() -> None:
    plant = ModbusPlant(device(encoder={"zero_count": WRAP_ZERO}))
    analog = {"pressure_1": 24000, "pressure_2": 24000, "supply_pressure": 30000}
    counts = [WRAP_ZERO + c for c in (0, -1000, -2000, -2001, -3000, -2500, 0)]  # through -2^31
    ys = [plant.decode(c & 0xFFFFFFFF, analog).position for c in counts]
    assert ys == pytest.approx([0.0, -0.001, -0.002, -0.002001, -0.003, -0.0025, 0.0])
    first = ModbusPlant(device(encoder={"zero_count": WRAP_ZERO}))  # the first sample past the wrap
    assert first.decode((WRAP_ZERO - 5000) & 0xFFFFFFFF, analog).position == pytest.approx(-0.005)


@pytest.mark.parametrize("section, match", [
    ({"host": ""}, r"modbus\.host: expected a host name"),
    ({"port": 70000}, r"modbus\.port: 70000 is outside"),
    ({"input_registers": {"pressure_1": 0, "pressure_2": 1, "encoder": 1}}, r"two inputs share a register"),
    ({"input_registers": {"pressure_1": 0, "pressure_2": 1, "encoder": 300}}, r"more than 125 registers"),
    ({"input_registers": {"pressure_1": 0, "encoder": 3}}, r"input_registers\.pressure_2: missing"),
    ({"holding_registers": {}}, r"holding_registers\.valve: missing"),
    ({"baud": 9600}, r"modbus\.baud: unknown key"),
])
def test_the_section_is_validated(section: dict, match: str) -> None:
    raw = dict(device().section, **section)
    with pytest.raises(UsageError, match=match):
        parse_section(raw)


def test_samples_scale_to_si_and_follow_the_twin(twin: ModbusTwin) -> None:
    plant = connect(twin)
    assert isinstance(plant, PlantInterface) and not plant.device_paced
    m0 = plant.reset()
    assert m0.applied_voltage == 0.0 and m0.position == pytest.approx(twin.meas.position, abs=2e-6)
    assert m0.supply_pressure == pytest.approx(twin.plant.params.supply_pressure, abs=200.0)  # (187.5 Pa per count)
    samples = run(plant, -3.0, 60)  # retract: the counter wraps 2 mm below mid-stroke
    assert twin.voltage == pytest.approx(-3.0, abs=1 / 3200)
    assert samples[-1].applied_voltage == pytest.approx(-3.0)
    ys = [m.position for m in samples]
    assert ys[-1] < -0.01, ys  # (past the wrap, continuous: no jump of 4294 m)
    assert max(abs(b - a) for a, b in zip(ys, ys[1:])) < 0.05  # (a wrap mistaken: 4294 m)
    time.sleep(3 * TS)
    assert plant.step(-3.0, TS).position == pytest.approx(twin.meas.position, abs=0.002)
    for m in samples:
        assert 5e4 < m.pressure_1 < 5e6 and 5e4 < m.pressure_2 < 5e6
    plant.close()
    assert twin.voltage == 0.0


@pytest.mark.parametrize("kind, duration, volts, reason, detail", [
    ("wire_break", 10.0, 2.5, "out_of_range", r"pressure_1: 2\.00 mA is below 3\.6 mA \(wire break\)"),
    ("freeze", 10.0, 2.5, "frozen_encoder", r"unchanged over 20 samples with the valve open \(now 2\.50 V\)"),
    ("stall", 0.5, 2.5, "timeout", r"input read: no reply within 50 ms"),
    ("drop", 10.0, 2.5, "device_gone", r"connection lost|not connected|connection closed|Connection reset"),
])
def test_each_fault_has_its_reason(twin: ModbusTwin, kind: str, duration: float, volts: float, reason: str,
                                   detail: str) -> None:
    plant = connect(twin)
    plant.reset()
    run(plant, volts, 5)
    twin.inject(kind, duration)
    with pytest.raises(PlantIOError, match=detail) as err:
        run(plant, volts, 200)
    assert err.value.reason == reason
    before = plant.client
    plant.safe()
    # after a timeout a late reply may be in flight: the safe write goes over a new connection
    assert (plant.client is not before) == (kind == "stall") or kind == "drop", (kind, before, plant.client)
    if kind != "drop":  # (dropped: the twin's fieldbus watchdog already put its output at 0 V)
        assert twin.voltage == 0.0 and twin.zero_writes


def test_a_position_out_of_range(twin: ModbusTwin) -> None:
    plant = connect(twin, encoder={"zero_count": WRAP_ZERO, "range_m": [-0.001, 0.001]})
    plant.reset()
    with pytest.raises(PlantIOError, match=r"position -0\.00\d+ m is outside \[-0\.001, 0\.001\] m") as err:
        run(plant, -3.0, 200)
    assert err.value.reason == "out_of_range"


def test_an_exception_reply_is_a_protocol_fault(twin: ModbusTwin) -> None:
    plant = open_device(device(twin.port, encoder={"zero_count": WRAP_ZERO}).with_section(
        dict(device(twin.port).section, holding_registers={"valve": 40})))
    with pytest.raises(PlantIOError, match=r"valve write: exception reply \(code \d+\)") as err:
        plant.reset()
    assert err.value.reason == "protocol"


def test_no_device_is_device_gone() -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(PlantIOError, match=rf"no Modbus TCP device at 127\.0\.0\.1:{port}") as err:
        open_device(device(port))
    assert err.value.reason == "device_gone"


@pytest.mark.parametrize("text, match", [
    ("melt@1", r"KIND one of drop, stall, freeze, wire_break"), ("drop", r"expected KIND@TIME"),
    ("drop@-1", r"TIME must be >= 0 s"), ("stall@1:0", r"DURATION > 0 s"),
])
def test_twin_fault_specs(text: str, match: str) -> None:
    with pytest.raises(UsageError, match=match):
        parse_twin_fault(text)
    assert parse_twin_fault("stall@2").duration == 0.05 and parse_twin_fault("drop@1:0.5").duration == 0.5
