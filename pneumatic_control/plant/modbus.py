"""Modbus TCP I/O driver: a bench's analog inputs, encoder counter and valve output as a plant.

:class:`ModbusPlant` implements :class:`~pneumatic_control.plant.contract.PlantInterface` over a
synchronous pymodbus TCP client (caller-paced: the plant node's sample clock calls
:meth:`ModbusPlant.step` once per period). Each ``step(u, dt)`` is two transactions:

1. write the valve command ``u`` (V, plus the valve's null offset, saturated to +-u_max) to the
   valve's holding register (function code 6, signed 16-bit counts);
2. read the input registers from the lowest to the highest address of the map in one request
   (function code 4): the two chamber pressures and the supply (analog inputs, raw counts), and
   the encoder's 32-bit counter over two registers (low word first).

It returns the sample read (``applied_voltage``: the command written at the previous call, the
voltage the valve held over the interval that ended at this sample).

Register map (the ``modbus:`` section of the device file, 0-based addresses)::

    input_registers:   pressure_1, pressure_2, [supply_pressure]   analog inputs, raw counts (u16)
                       encoder                                     counter low word; encoder + 1: high word
    holding_registers: valve                                       analog output, signed counts (s16)

Faults, each a :class:`~pneumatic_control.plant.contract.PlantIOError` (the caller sends the
valve safe and latches):

- ``device_gone``: the connection is refused, reset or closed;
- ``timeout``: no reply within ``timeout_s`` (the plant node also counts a step longer than its
  period, ``io_timeout``, as one);
- ``protocol``: a Modbus exception reply (illegal address, device busy) or a malformed one;
- ``frozen_encoder``: the counter did not change over ``encoder.frozen_samples`` samples with
  ``|u|`` above ``encoder.frozen_voltage_v`` (since its last change), away from the end stops
  (``encoder.stroke_m``);
- ``out_of_range``: a pressure outside its ``range_pa``, a 4-20 mA input below its wire-break
  threshold (``wire_break_ma``), or a position outside ``encoder.range_m``.

The counter wraps at 2^32: each sample adds the signed difference modulo 2^32 to the previous
count, and the first sample is read as the count nearest ``encoder.zero_count``.
"""
from __future__ import annotations

import logging
import math
import socket
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Mapping

from pneumatic_control.errors import UsageError
from pneumatic_control.plant.contract import PlantIOError
from pneumatic_control.plant.devices import DeviceConfig, integer, number
from pneumatic_msgs_py.samples import Measurement

#: Modbus TCP's registered port.
DEFAULT_PORT = 502
#: Steps whose I/O time is kept (:attr:`ModbusPlant.io_times`).
IO_HISTORY = 100_000
INPUTS = ("pressure_1", "pressure_2", "supply_pressure", "encoder")


@dataclass(frozen=True)
class ModbusSection:
    """The ``modbus:`` section of a device file."""

    host: str
    port: int
    device_id: int
    timeout_s: float  #: longest wait for one reply, s
    connect_timeout_s: float  #: longest wait to connect, s
    inputs: Mapping[str, int]  #: input register of each input (encoder: its low word)
    valve_register: int  #: holding register of the valve output


def parse_section(section: Mapping[str, Any]) -> ModbusSection:
    """Validate the ``modbus:`` section (UsageError naming the key)."""
    w = "modbus."
    known = ("host", "port", "device_id", "timeout_s", "connect_timeout_s", "input_registers", "holding_registers")
    for k in section:
        if k not in known:
            raise UsageError(f"{w}{k}: unknown key (known: {', '.join(known)})")
    host = section.get("host")
    if not isinstance(host, str) or not host:
        raise UsageError(f"{w}host: expected a host name or address, got {host!r}")
    ir = section.get("input_registers")
    hr = section.get("holding_registers")
    if not isinstance(ir, Mapping):
        raise UsageError(f"{w}input_registers: missing (a mapping of input -> address)")
    if not isinstance(hr, Mapping):
        raise UsageError(f"{w}holding_registers: missing (a mapping with valve: address)")
    for k in ir:
        if k not in INPUTS:
            raise UsageError(f"{w}input_registers.{k}: unknown input (known: {', '.join(INPUTS)})")
    inputs = {k: integer(ir, k, f"{w}input_registers.", lo=0, hi=65534) for k in INPUTS
              if k in ir or k != "supply_pressure"}
    used = [a for k, a in inputs.items() if k != "encoder"] + [inputs["encoder"], inputs["encoder"] + 1]
    if len(set(used)) != len(used):
        raise UsageError(f"{w}input_registers: two inputs share a register (the encoder takes two)")
    if max(used) - min(used) >= 125:
        raise UsageError(f"{w}input_registers: spread over more than 125 registers (one read request)")
    timeout = number(section, "timeout_s", w, default=0.004, lo=1e-4, hi=10.0)
    return ModbusSection(host=host, port=integer(section, "port", w, default=DEFAULT_PORT, lo=0, hi=65535),
                         device_id=integer(section, "device_id", w, default=1, lo=0, hi=255),
                         timeout_s=timeout,
                         connect_timeout_s=number(section, "connect_timeout_s", w, default=1.0, lo=1e-3, hi=60.0),
                         inputs=inputs, valve_register=integer(hr, "valve", f"{w}holding_registers.", lo=0, hi=65535))


def open_device(cfg: DeviceConfig) -> "ModbusPlant":
    """Open a Modbus TCP device (the registry's entry point, :func:`~pneumatic_control.plant.devices.open_device`)."""
    plant = ModbusPlant(cfg)
    plant.connect()
    return plant


def u16(value: int) -> int:
    """A signed count as an unsigned 16-bit register."""
    return int(value) & 0xFFFF


def s16(register: int) -> int:
    """An unsigned 16-bit register as a signed count."""
    return register - 0x10000 if register & 0x8000 else register


def wrap_delta(new: int, old: int) -> int:
    """The signed change of a 32-bit counter from ``old`` to ``new`` (both 0..2^32-1)."""
    return ((new - old + 2**31) % 2**32) - 2**31


class ModbusPlant:
    """A Modbus TCP bench as a :class:`~pneumatic_control.plant.contract.PlantInterface`.

    Args:
        cfg: a device file with ``driver: modbus`` (:func:`~pneumatic_control.plant.devices.load_device`).

    Raises:
        UsageError: the ``modbus:`` section is wrong.
    """

    device_paced = False  #: the caller's clock paces the loop

    def __init__(self, cfg: DeviceConfig) -> None:
        self.cfg = cfg
        self.section = parse_section(cfg.section)
        s = self.section
        if "supply_pressure" in s.inputs and "supply_pressure" not in cfg.pressures:
            raise UsageError("supply_pressure: the modbus map reads it, but the device file has no scaling for it")
        self.first = min(s.inputs.values())
        self.count = max(s.inputs["encoder"] + 1, *s.inputs.values()) - self.first + 1
        self.client: Any = None
        self.applied = 0.0  #: V the valve held over the interval that ended at the newest sample
        self.written = 0.0  #: V written last
        self.raw: dict[str, int] = {}  #: the newest raw registers (pressures: counts; encoder: u32)
        self.position_count: int | None = None  #: unwrapped counter
        self.frozen = 0  #: samples of an unchanged counter with the valve open
        self.io_times: deque[float] = deque(maxlen=IO_HISTORY)  #: s per step (write + read)
        self.steps = 0
        #: a reply may still be in flight (after a timeout or a malformed frame): reconnect first
        self.stale = False

    # --- connection ------------------------------------------------------------------------

    def connect(self) -> None:
        """Connect (PlantIOError ``device_gone`` if the device does not answer)."""
        from pymodbus.client import ModbusTcpClient

        logging.getLogger("pymodbus").setLevel(logging.CRITICAL)  # (our own errors say it in one line)
        s = self.section
        self.close_socket()
        self.client = ModbusTcpClient(s.host, port=s.port, timeout=s.connect_timeout_s, retries=0)
        if not self.client.connect():
            self.client = None
            raise PlantIOError("device_gone", f"no Modbus TCP device at {s.host}:{s.port}")
        self.stale = False
        self.client.comm_params.timeout_connect = s.timeout_s  # (the sync client reads with it too)
        sock = getattr(self.client, "socket", None)
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def close_socket(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except Exception:  # noqa: BLE001 - closing a broken socket
                pass
            self.client = None

    # --- the contract ------------------------------------------------------------------------

    def reset(self) -> Measurement:
        """Centre the valve (0 V) and return the first sample; the counter's history starts over."""
        if self.client is None:
            self.connect()
        self.position_count, self.frozen = None, 0
        self._write(0.0)
        self.applied = 0.0
        return self._read()

    def step(self, u: float, dt: float) -> Measurement:
        """Write ``u`` V, read the sample; PlantIOError on any fault (see the module docstring)."""
        if not (math.isfinite(u) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"need a finite u and dt > 0, got u={u!r}, dt={dt!r}")
        t0 = time.perf_counter()
        self.applied = self.written
        self._write(u)
        meas = self._read()
        self.io_times.append(time.perf_counter() - t0)
        self.steps += 1
        return meas

    def write(self, u: float) -> None:
        """Write ``u`` V to the valve now (the split form of :meth:`step`: the command goes out when
        the loop has it, the sample is read at the next sample instant by :meth:`read`)."""
        if not math.isfinite(u):
            raise ValueError(f"valve voltage must be finite, got {u!r}")
        self._write(u)

    def read(self) -> Measurement:
        """Read the sample now; its ``applied_voltage`` is the voltage written last (held since)."""
        t0 = time.perf_counter()
        self.applied = self.written
        meas = self._read()
        self.io_times.append(time.perf_counter() - t0)
        self.steps += 1
        return meas

    def safe(self) -> None:
        """Write the valve's safe command (0 V plus the null offset); never raises. After a timeout
        or a protocol fault the connection is opened again first (a late reply must not be taken
        for this one's)."""
        try:
            if self.client is None or self.stale:
                self.connect()
            self._write(0.0)
        except Exception:  # noqa: BLE001
            try:
                self.connect()
                self._write(0.0)
            except Exception:  # noqa: BLE001 - the device cannot be written: nothing more to do
                pass

    def close(self) -> None:
        """Valve safe, connection closed."""
        if self.client is not None:
            self.safe()
        self.close_socket()

    # --- transactions --------------------------------------------------------------------------

    def _call(self, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        from pymodbus.exceptions import ConnectionException, ModbusIOException

        if self.client is None:
            raise PlantIOError("device_gone", f"{what}: not connected")
        try:
            reply = fn(*args, device_id=self.section.device_id, **kwargs)
        except ConnectionException as exc:
            self.close_socket()
            raise PlantIOError("device_gone", f"{what}: connection lost ({exc})") from exc
        except ModbusIOException as exc:
            if self.client is None or self.client.socket is None:
                raise PlantIOError("device_gone", f"{what}: connection closed") from exc
            self.stale = True
            raise PlantIOError("timeout", f"{what}: no reply within {self.section.timeout_s * 1e3:g} ms") from exc
        except OSError as exc:
            self.close_socket()
            raise PlantIOError("device_gone", f"{what}: {exc.strerror or exc}") from exc
        except Exception as exc:  # noqa: BLE001 - a malformed frame the stack could not decode
            self.stale = True
            raise PlantIOError("protocol", f"{what}: {type(exc).__name__}: {exc}") from exc
        if reply is None or reply.isError():
            self.stale = reply is None
            code = getattr(reply, "exception_code", None)
            raise PlantIOError("protocol", f"{what}: exception reply (code {code})")
        return reply

    def _write(self, u: float) -> None:
        raw = self.cfg.valve.to_raw(u)
        self._call("valve write", self.client.write_register, self.section.valve_register, u16(raw))
        self.written = max(-self.cfg.valve.u_max_v, min(self.cfg.valve.u_max_v, float(u)))

    def _read(self) -> Measurement:
        reply = self._call("input read", self.client.read_input_registers, self.first, count=self.count)
        regs = list(reply.registers)
        if len(regs) != self.count:
            self.stale = True
            raise PlantIOError("protocol", f"input read: {len(regs)} registers, asked for {self.count}")
        at = {k: regs[a - self.first] for k, a in self.section.inputs.items()}
        e = self.section.inputs["encoder"]
        counter = regs[e - self.first] | (regs[e + 1 - self.first] << 16)
        self.raw = {k: v for k, v in at.items() if k != "encoder"} | {"encoder": counter}
        return self.decode(counter, at)

    def decode(self, counter: int, analog: Mapping[str, int]) -> Measurement:
        """The measurement from raw values (counter 0..2^32-1, analog counts); checks every range."""
        enc = self.cfg.encoder
        if self.position_count is None:
            self.position_count = enc.zero_count + wrap_delta(counter, enc.zero_count & 0xFFFFFFFF)
            self._last_counter, self.frozen = counter, 0
        else:
            delta = wrap_delta(counter, self._last_counter)
            self._last_counter = counter
            self.position_count += delta
            open_valve = abs(self.applied) > enc.frozen_voltage_v
            if delta != 0:
                self.frozen = 0
            elif open_valve and not enc.at_end_stop(enc.to_m(self.position_count)):
                self.frozen += 1  # (samples with the valve closed since the last change do not count)
            if self.frozen >= enc.frozen_samples:
                raise PlantIOError("frozen_encoder", f"encoder count {counter} unchanged over {self.frozen} "
                                                     f"samples with the valve open (now {self.applied:.2f} V)")
        y = enc.to_m(self.position_count)
        if not enc.range_m[0] <= y <= enc.range_m[1]:
            raise PlantIOError("out_of_range", f"position {y:.4f} m is outside [{enc.range_m[0]:g}, "
                                               f"{enc.range_m[1]:g}] m")
        p = {}
        for name, ch in self.cfg.pressures.items():
            if name not in analog:
                continue
            p[name], why = ch.check(analog[name])
            if why is not None:
                raise PlantIOError("out_of_range", why)
        return Measurement(y, p["pressure_1"], p["pressure_2"], self.applied, p.get("supply_pressure", math.nan))
