"""A microcontroller I/O board on a serial port as a device-paced plant (pyserial).

:func:`open_device` takes a device file's mapping (a top-level ``driver: serial`` and a
``serial:`` section, see ``config/devices/serial_twin.yaml`` and ``docs/hardware/serial.md``) and
returns a :class:`SerialPlant`, a :class:`~pneumatic_control.plant.contract.PlantInterface` with
``device_paced = True``: the board's 200 Hz timer paces the loop. :meth:`SerialPlant.step` sends
the command answering the last sample (:mod:`.serial_frame`) and blocks until the board's next
sample frame, which it scales to SI (:class:`Scaling`: ADC codes to Pa for 0-10 V-type or 4-20 mA
sensors, encoder counts to m, valve volts to the DAC code and back).

Faults raise :class:`~pneumatic_control.plant.contract.PlantIOError`:

=================  ===========================================================================
``device_gone``    the port cannot be opened, read or written (unplugged, closed)
``timeout``        no valid sample within ``timeout_periods`` sample periods (must be > 1)
``crc``            ``crc_burst`` frames in a row failed their CRC
``frozen_encoder`` the count stayed the same for ``frozen_encoder.samples`` samples while the
                   valve held at least ``frozen_encoder.min_voltage`` V
``out_of_range``   a 4-20 mA sensor below 3.6 mA (wire break) or above 21 mA, a voltage sensor
                   outside its range by more than ``margin_v``, the board's ADC fault flag, or
                   the position beyond ``limits.position_m``
=================  ===========================================================================

Sequence gaps (samples the host never saw) and frames the board sent after its own command
watchdog fired are counted (:attr:`SerialPlant.counters`), not raised.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from pneumatic_control.errors import UsageError
from pneumatic_control.plant import serial_frame as sf
from pneumatic_control.plant.contract import PlantIOError
from pneumatic_msgs_py.samples import Measurement

#: NAMUR NE 43: a 4-20 mA loop below this current is a wire break (or a dead sensor), A.
WIRE_BREAK_A = 3.6e-3
#: NAMUR NE 43: above this current the sensor reports a failure (or the loop is shorted), A.
OVER_RANGE_A = 21.0e-3
SIGNALS = ("current", "voltage")  #: kinds of pressure sensor output


# --- validation of the ``serial:`` section (one-line errors naming the key) ------------------
def _section(cfg: Mapping[str, Any], key: str, where: str, *, required: bool = True) -> Mapping[str, Any] | None:
    v = cfg.get(key)
    if v is None and not required:
        return None
    if not isinstance(v, Mapping):
        raise UsageError(f"{where}{key}: must be a mapping, got {v!r}")
    return v


def _number(cfg: Mapping[str, Any], key: str, where: str, default: float | None = None, *,
            low: float | None = None, high: float | None = None, above: float | None = None) -> float:
    v = cfg.get(key, default)
    name = f"{where}{key}"
    if v is None:
        raise UsageError(f"{name}: missing")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        hint = " (YAML reads 6.0e6 as text: write 6.0e+6)" if isinstance(v, str) and "e" in v.lower() else ""
        raise UsageError(f"{name}: must be a finite number, got {v!r}{hint}")
    if above is not None and not v > above:
        raise UsageError(f"{name}: must be > {above:g}, got {v:g}")
    if (low is not None and v < low) or (high is not None and v > high):
        raise UsageError(f"{name}: must be within [{low:g}, {high:g}], got {v:g}")
    return float(v)


def _integer(cfg: Mapping[str, Any], key: str, where: str, default: int, *, low: int, high: int) -> int:
    v = cfg.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
        raise UsageError(f"{where}{key}: must be an integer within [{low}, {high}], got {v!r}")
    return v


def _unknown(cfg: Mapping[str, Any], known: tuple[str, ...], where: str) -> None:
    extra = sorted(str(k) for k in cfg if k not in known)
    if extra:
        raise UsageError(f"{where}{extra[0]}: unknown key (known: {', '.join(known)})")


@dataclass(frozen=True)
class PressureChannel:
    """One pressure sensor on an ADC channel: signal -> Pa, linear between two points.

    ``current``: 4 mA at ``low_pa``, 20 mA at ``high_pa``, read as the voltage across a
    ``shunt_ohm`` resistor. ``voltage``: ``low_v`` at ``low_pa``, ``high_v`` at ``high_pa``.
    ``offset_pa`` is added after scaling (a zero calibration). Pressures are absolute, Pa.
    """

    name: str
    signal: str
    low_pa: float
    high_pa: float
    offset_pa: float = 0.0
    shunt_ohm: float = 150.0
    low_v: float = 0.0
    high_v: float = 10.0
    margin_v: float = 0.2

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], where: str, name: str) -> "PressureChannel":
        w = f"{where}{name}."
        _unknown(cfg, ("signal", "low_pa", "high_pa", "offset_pa", "shunt_ohm", "low_v", "high_v",
                       "margin_v"), w)
        signal = cfg.get("signal")
        if signal not in SIGNALS:
            raise UsageError(f"{w}signal: must be one of {', '.join(SIGNALS)}, got {signal!r}")
        low = _number(cfg, "low_pa", w)
        high = _number(cfg, "high_pa", w, above=low)
        ch = cls(name=name, signal=signal, low_pa=low, high_pa=high,
                 offset_pa=_number(cfg, "offset_pa", w, 0.0),
                 shunt_ohm=_number(cfg, "shunt_ohm", w, 150.0, above=0.0),
                 low_v=_number(cfg, "low_v", w, 0.0), margin_v=_number(cfg, "margin_v", w, 0.2, low=0.0, high=10.0),
                 high_v=_number(cfg, "high_v", w, 10.0))
        if signal == "voltage" and not ch.high_v > ch.low_v:
            raise UsageError(f"{w}high_v: must be > low_v ({ch.low_v:g}), got {ch.high_v:g}")
        return ch

    def _span(self) -> tuple[float, float]:
        """(signal at low_pa, signal at high_pa): A for current, V for voltage."""
        return (4.0e-3, 20.0e-3) if self.signal == "current" else (self.low_v, self.high_v)

    def to_pa(self, volts: float) -> float:
        """The pressure (Pa) for ``volts`` at the ADC input.

        Raises:
            PlantIOError: ``out_of_range`` (wire break, over range).
        """
        s = volts / self.shunt_ohm if self.signal == "current" else volts
        if self.signal == "current":
            if s < WIRE_BREAK_A:
                raise PlantIOError("out_of_range", f"{self.name}: {s * 1e3:.2f} mA < {WIRE_BREAK_A * 1e3:g} mA "
                                   "(wire break)")
            if s > OVER_RANGE_A:
                raise PlantIOError("out_of_range", f"{self.name}: {s * 1e3:.2f} mA > {OVER_RANGE_A * 1e3:g} mA")
        elif not self.low_v - self.margin_v <= s <= self.high_v + self.margin_v:
            raise PlantIOError("out_of_range", f"{self.name}: {s:.3f} V outside [{self.low_v:g}, "
                               f"{self.high_v:g}] V by more than {self.margin_v:g} V")
        lo, hi = self._span()
        return self.low_pa + (s - lo) * (self.high_pa - self.low_pa) / (hi - lo) + self.offset_pa

    def to_volts(self, pa: float) -> float:
        """The inverse of :meth:`to_pa` (the twin's sensor): V at the ADC input for ``pa``."""
        lo, hi = self._span()
        s = lo + (pa - self.offset_pa - self.low_pa) * (hi - lo) / (self.high_pa - self.low_pa)
        return s * self.shunt_ohm if self.signal == "current" else s


@dataclass(frozen=True)
class Scaling:
    """Codes on the wire <-> SI units.

    Attributes:
        adc_bits: ADC resolution; code ``2**bits - 1`` is ``adc_reference_v``.
        adc_reference_v: ADC full-scale voltage, V.
        metres_per_count: encoder resolution, m per count.
        direction: +1 or -1: the sign of a count increase in position (m, + = extension).
        zero_count: the count at position 0 (mid-stroke).
        valve_full_scale_v: valve output voltage at code +-VALVE_CODE_MAX, V.
        valve_null_offset_v: added to every command (the amplifier's zero), V.
    """

    adc_bits: int
    adc_reference_v: float
    metres_per_count: float
    direction: int
    zero_count: int
    valve_full_scale_v: float
    valve_null_offset_v: float
    pressure_1: PressureChannel
    pressure_2: PressureChannel
    supply: PressureChannel | None

    @property
    def adc_max(self) -> int:
        return (1 << self.adc_bits) - 1

    def adc_volts(self, code: int) -> float:
        """V at the ADC input for ``code``."""
        return code * self.adc_reference_v / self.adc_max

    def adc_code(self, volts: float) -> int:
        """The ADC code for ``volts`` (clipped to the ADC's range)."""
        return min(max(round(volts / self.adc_reference_v * self.adc_max), 0), self.adc_max)

    def position(self, count: int) -> float:
        """Position, m, of encoder ``count``."""
        return self.direction * (count - self.zero_count) * self.metres_per_count

    def count(self, position: float) -> int:
        """Encoder count at ``position`` (m)."""
        return round(position / self.metres_per_count) * self.direction + self.zero_count

    def valve_code(self, u: float) -> int:
        """DAC code for valve voltage ``u`` (V; the null offset added, clipped to full scale)."""
        code = round((u + self.valve_null_offset_v) / self.valve_full_scale_v * sf.VALVE_CODE_MAX)
        return min(max(code, -sf.VALVE_CODE_MAX), sf.VALVE_CODE_MAX)

    def valve_volts(self, code: int) -> float:
        """Valve voltage (V, the null offset removed) of DAC ``code``."""
        return code * self.valve_full_scale_v / sf.VALVE_CODE_MAX - self.valve_null_offset_v


@dataclass(frozen=True)
class SerialConfig:
    """The validated ``serial:`` section of a device file (see the module docstring)."""

    port: str
    baud: int
    rate_hz: float
    timeout_periods: float
    crc_burst: int
    frozen_samples: int
    frozen_min_voltage: float
    voltage_limit: float
    position_limit: float
    scaling: Scaling

    @property
    def period(self) -> float:
        """Sample period of the board, s."""
        return 1.0 / self.rate_hz


SECTION_KEYS = ("port", "baud", "rate_hz", "timeout_periods", "crc_burst", "frozen_encoder", "adc",
                "encoder", "pressure_1", "pressure_2", "supply", "valve", "limits")


def parse_config(cfg: Mapping[str, Any]) -> SerialConfig:
    """Validate a device file's mapping (``driver: serial`` and its ``serial:`` section).

    Raises:
        UsageError: one line naming the offending key (``serial.adc.bits: ...``).
    """
    if not isinstance(cfg, Mapping):
        raise UsageError(f"device file: must be a mapping, got {type(cfg).__name__}")
    if cfg.get("driver", "serial") != "serial":
        raise UsageError(f"driver: must be serial for the serial link, got {cfg.get('driver')!r}")
    s = _section(cfg, "serial", "")
    w = "serial."
    _unknown(s, SECTION_KEYS, w)
    port = s.get("port")
    if not isinstance(port, str) or not port:
        raise UsageError(f"{w}port: must be a device path such as /dev/ttyACM0, got {port!r}")
    fr = _section(s, "frozen_encoder", w, required=False) or {}
    _unknown(fr, ("samples", "min_voltage"), f"{w}frozen_encoder.")
    adc = _section(s, "adc", w)
    _unknown(adc, ("bits", "reference_v"), f"{w}adc.")
    enc = _section(s, "encoder", w)
    _unknown(enc, ("metres_per_count", "direction", "zero_count"), f"{w}encoder.")
    valve = _section(s, "valve", w)
    _unknown(valve, ("full_scale_v", "null_offset_v"), f"{w}valve.")
    lim = _section(s, "limits", w)
    _unknown(lim, ("voltage_v", "position_m"), f"{w}limits.")
    direction = enc.get("direction", 1)
    if direction not in (1, -1) or isinstance(direction, bool):
        raise UsageError(f"{w}encoder.direction: must be 1 or -1, got {direction!r}")
    supply = _section(s, "supply", w, required=False)
    full_scale = _number(valve, "full_scale_v", f"{w}valve.", above=0.0)
    scaling = Scaling(
        adc_bits=_integer(adc, "bits", f"{w}adc.", 16, low=8, high=16),
        adc_reference_v=_number(adc, "reference_v", f"{w}adc.", above=0.0),
        metres_per_count=_number(enc, "metres_per_count", f"{w}encoder.", above=0.0),
        direction=int(direction),
        zero_count=_integer(enc, "zero_count", f"{w}encoder.", 0, low=-(1 << 31), high=(1 << 31) - 1),
        valve_full_scale_v=full_scale,
        valve_null_offset_v=_number(valve, "null_offset_v", f"{w}valve.", 0.0, low=-full_scale, high=full_scale),
        pressure_1=PressureChannel.from_config(_section(s, "pressure_1", w), w, "pressure_1"),
        pressure_2=PressureChannel.from_config(_section(s, "pressure_2", w), w, "pressure_2"),
        supply=None if supply is None else PressureChannel.from_config(supply, w, "supply"))
    return SerialConfig(
        port=port,
        baud=_integer(s, "baud", w, 921600, low=1200, high=12_000_000),
        rate_hz=_number(s, "rate_hz", w, sf.RATE_HZ, low=1.0, high=10_000.0),
        timeout_periods=_number(s, "timeout_periods", w, 3.0, above=1.0, low=1.0, high=1000.0),
        crc_burst=_integer(s, "crc_burst", w, 5, low=1, high=10_000),
        frozen_samples=_integer(fr, "samples", f"{w}frozen_encoder.", 50, low=2, high=1_000_000),
        frozen_min_voltage=_number(fr, "min_voltage", f"{w}frozen_encoder.", 5.0, above=0.0),
        voltage_limit=_number(lim, "voltage_v", f"{w}limits.", above=0.0, low=0.0, high=full_scale),
        position_limit=_number(lim, "position_m", f"{w}limits.", above=0.0),
        scaling=scaling)


def read_device_file(path: str | Path) -> SerialConfig:
    """Read and validate a serial device file (YAML).

    Raises:
        UsageError: the file cannot be read, is not YAML, or its ``serial:`` section is invalid.
    """
    import yaml

    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise UsageError(f"{path}: cannot read the device file: {exc.strerror or exc}") from None
    try:
        cfg = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise UsageError(f"{path}: not valid YAML: {str(exc).splitlines()[0]}") from None
    try:
        return parse_config(cfg if cfg is not None else {})
    except UsageError as exc:
        raise UsageError(f"{path}: {exc}") from None


def open_device(cfg: Mapping[str, Any] | SerialConfig, *, port: str | None = None) -> "SerialPlant":
    """Open the board described by a device file's mapping (``driver: serial``).

    Args:
        cfg: the device file's mapping, or an already validated :class:`SerialConfig`.
        port: overrides ``serial.port`` (a twin's pty).

    Raises:
        UsageError: the ``serial:`` section is invalid.
        PlantIOError: ``device_gone``: the port cannot be opened.
    """
    conf = cfg if isinstance(cfg, SerialConfig) else parse_config(cfg)
    return SerialPlant(conf, port=port)


class SerialPlant:
    """The board as a device-paced plant (see the module docstring).

    Args:
        cfg: validated configuration.
        port: overrides ``cfg.port``.

    Attributes:
        counters: samples, seq_gaps, lost_samples, bad_crc, skipped_bytes, board_timeouts.
    """

    device_paced = True

    def __init__(self, cfg: SerialConfig, *, port: str | None = None) -> None:
        import serial

        self.cfg = cfg
        self.port = port or cfg.port
        self._serial_error = serial.SerialException
        try:
            self._ser = serial.Serial(self.port, cfg.baud, timeout=cfg.period, write_timeout=cfg.period)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise PlantIOError("device_gone", f"cannot open {self.port}: {exc}") from None
        self._dec: sf.FrameDecoder[sf.SampleFrame] = sf.FrameDecoder(sf.SAMPLE)
        self._seq: int | None = None
        self._last_count: int | None = None
        self._frozen = 0
        self.counters = {"samples": 0, "seq_gaps": 0, "lost_samples": 0, "board_timeouts": 0}

    # --- the contract ---------------------------------------------------------------------
    def reset(self) -> Measurement:
        """Valve safe, stale input discarded; the board's next sample (t = 0)."""
        try:
            self._ser.reset_input_buffer()
        except (self._serial_error, OSError) as exc:
            raise PlantIOError("device_gone", f"{self.port}: {exc}") from None
        self._dec.reset()
        self._dec.bad_in_row = 0
        self._seq = None
        self._last_count = None
        self._frozen = 0
        self._send(0, sf.CMD_SAFE)
        return self._next_sample()

    def step(self, u: float, dt: float) -> Measurement:
        """Command ``u`` V (clipped to ``limits.voltage_v``) and block until the next sample.

        ``dt`` is the nominal period (the board's clock paces the loop).

        Raises:
            ValueError: ``u`` not finite or ``dt <= 0``.
            PlantIOError: see the module docstring.
        """
        if not math.isfinite(u):
            raise ValueError(f"valve voltage must be finite, got {u}")
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be finite and > 0, got {dt}")
        lim = self.cfg.voltage_limit
        self._send(self.cfg.scaling.valve_code(min(max(u, -lim), lim)), sf.CMD_ENABLE)
        return self._next_sample()

    def safe(self) -> None:
        """Write a safe frame (valve 0 V) if the port is still writable; never raises."""
        try:
            if self._ser.is_open:
                self._ser.write(sf.encode_command(sf.CommandFrame(self._seq or 0, 0, sf.CMD_SAFE)))
                self._ser.flush()
        except Exception:  # noqa: BLE001 - the safe path must not raise
            pass

    def close(self) -> None:
        """Valve safe, port closed."""
        self.safe()
        try:
            self._ser.close()
        except Exception:  # noqa: BLE001 - closing a port that is gone
            pass

    @property
    def bad_crc(self) -> int:
        """Frames that failed their CRC since the port was opened."""
        return self._dec.bad_crc

    @property
    def skipped_bytes(self) -> int:
        """Bytes thrown away while resynchronising."""
        return self._dec.skipped

    # --- internals ------------------------------------------------------------------------
    def _send(self, code: int, flags: int) -> None:
        frame = sf.encode_command(sf.CommandFrame(self._seq or 0, code, flags))
        try:
            self._ser.write(frame)
        except (self._serial_error, OSError) as exc:
            raise PlantIOError("device_gone", f"{self.port}: write failed: {exc}") from None

    def _next_sample(self) -> Measurement:
        deadline = time.monotonic() + self.cfg.timeout_periods * self.cfg.period
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise PlantIOError("timeout", f"{self.port}: no sample for {self.cfg.timeout_periods:g} "
                                   f"periods ({self.cfg.timeout_periods * self.cfg.period * 1e3:g} ms)")
            try:
                self._ser.timeout = left
                data = self._ser.read(max(1, self._ser.in_waiting))
            except (self._serial_error, OSError) as exc:
                raise PlantIOError("device_gone", f"{self.port}: read failed: {exc}") from None
            frames = self._dec.feed(data)
            if self._dec.bad_in_row >= self.cfg.crc_burst:
                raise PlantIOError("crc", f"{self.port}: {self._dec.bad_in_row} frames in a row failed "
                                   "their CRC-16/CCITT-FALSE")
            if frames:
                return self._measure(frames[-1])

    def _measure(self, f: sf.SampleFrame) -> Measurement:
        c = self.counters
        if self._seq is not None:
            gap = sf.seq_gap(self._seq, f.seq)  # the older frames of a batch count as lost
            if gap:
                c["seq_gaps"] += 1
                c["lost_samples"] += gap
        self._seq = f.seq
        c["samples"] += 1
        if f.status & sf.STATUS_CMD_TIMEOUT:
            c["board_timeouts"] += 1
        if f.status & sf.STATUS_ADC_FAULT:
            raise PlantIOError("out_of_range", f"{self.port}: the board reports an ADC fault (sample {f.seq})")
        sc = self.cfg.scaling
        p1 = sc.pressure_1.to_pa(sc.adc_volts(f.adc_p1))
        p2 = sc.pressure_2.to_pa(sc.adc_volts(f.adc_p2))
        ps = math.nan if sc.supply is None else sc.supply.to_pa(sc.adc_volts(f.adc_supply))
        y = sc.position(f.encoder)
        if abs(y) > self.cfg.position_limit:
            raise PlantIOError("out_of_range", f"position {y:.4f} m beyond +-{self.cfg.position_limit:g} m "
                               f"(encoder count {f.encoder})")
        u = sc.valve_volts(f.valve)
        self._check_frozen(f.encoder, u)
        return Measurement(position=y, pressure_1=p1, pressure_2=p2, applied_voltage=u, supply_pressure=ps)

    def _check_frozen(self, count: int, u: float) -> None:
        if count == self._last_count and abs(u) >= self.cfg.frozen_min_voltage:
            self._frozen += 1
            if self._frozen >= self.cfg.frozen_samples:
                raise PlantIOError("frozen_encoder", f"encoder count {count} unchanged for {self._frozen} "
                                   f"samples with the valve at {u:+.2f} V")
        else:
            self._frozen = 0
        self._last_count = count
