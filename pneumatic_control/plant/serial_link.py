"""A microcontroller I/O board on a serial port as a device-paced plant (pyserial).

:func:`open_device` takes a device file (:func:`pneumatic_control.plant.devices.load_device`:
``driver: serial``, the shared channel scaling ``valve``, ``pressure_1``, ``pressure_2``,
``supply_pressure``, ``encoder``, and this driver's ``serial:`` section; see
``config/devices/serial_twin.yaml`` and ``docs/hardware/serial.md``) and returns a
:class:`SerialPlant`, a :class:`~pneumatic_control.plant.contract.PlantInterface` with
``device_paced = True``: the board's 200 Hz timer paces the loop. :meth:`SerialPlant.step` sends
the command answering the last sample (:mod:`.serial_frame`) and blocks until the board's next
sample frame, whose raw codes the device file's channels scale to SI (ADC codes are the
channels' raw counts, the int16 valve code the valve's, the int32 count the encoder's).

Faults raise :class:`~pneumatic_control.plant.contract.PlantIOError`:

=================  ===========================================================================
``device_gone``    the port cannot be opened, read or written (unplugged, closed)
``timeout``        no valid sample within ``timeout_periods`` sample periods (must be > 1), or
                   a command frame that took as long to write
``crc``            ``crc_burst`` frames in a row failed their CRC
``frozen_encoder`` the count stayed the same for ``encoder.frozen_samples`` samples while the
                   valve held more than ``encoder.frozen_voltage_v``, away from the end stops
``out_of_range``   a channel's check failed (a 4-20 mA input below ``wire_break_ma``: a wire
                   break; a pressure outside ``range_pa``), the position is outside
                   ``encoder.range_m``, or the board reports an ADC fault
=================  ===========================================================================

Sequence gaps (samples the host never saw) and samples the board made after its own command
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
from pneumatic_control.plant.devices import DeviceConfig, integer, load_device, number, parse_device
from pneumatic_msgs_py.samples import Measurement

#: Keys of the ``serial:`` section.
SECTION_KEYS = ("port", "baud", "rate_hz", "timeout_periods", "crc_burst")


@dataclass(frozen=True)
class SerialSection:
    """The validated ``serial:`` section of a device file."""

    port: str  #: serial device (``/dev/ttyACM0``, a ``/dev/serial/by-id/...`` link, a pty link)
    baud: int  #: bit/s
    rate_hz: float  #: the board's sample rate, Hz
    timeout_periods: float  #: no valid sample for this many periods: timeout (> 1)
    crc_burst: int  #: this many bad frames in a row: crc

    @property
    def period(self) -> float:
        """Sample period of the board, s."""
        return 1.0 / self.rate_hz


def parse_section(section: Mapping[str, Any]) -> SerialSection:
    """Validate the ``serial:`` section.

    Raises:
        UsageError: one line naming the key (``serial.timeout_periods: ...``).
    """
    w = "serial."
    for k in section:
        if k not in SECTION_KEYS:
            raise UsageError(f"{w}{k}: unknown key (known: {', '.join(SECTION_KEYS)})")
    port = section.get("port")
    if not isinstance(port, str) or not port:
        raise UsageError(f"{w}port: expected a device path such as /dev/ttyACM0, got {port!r}")
    timeout = number(section, "timeout_periods", w, default=3.0, lo=1.0, hi=1000.0)
    if timeout <= 1.0:
        raise UsageError(f"{w}timeout_periods: {timeout:g} must be above 1 (a sample is due every period)")
    return SerialSection(port=port, baud=integer(section, "baud", w, default=921600, lo=1200, hi=12_000_000),
                         rate_hz=number(section, "rate_hz", w, default=sf.RATE_HZ, lo=1.0, hi=10_000.0),
                         timeout_periods=timeout,
                         crc_burst=integer(section, "crc_burst", w, default=5, lo=1, hi=10_000))


def check_device(cfg: DeviceConfig) -> SerialSection:
    """The ``serial:`` section of ``cfg``, and the channels checked against the frame's field sizes.

    Raises:
        UsageError: the section is wrong, or the valve's code range exceeds the frame's int16.
    """
    if cfg.driver != "serial":
        raise UsageError(f"driver: {cfg.driver!r}, the serial link needs driver: serial")
    sec = parse_section(cfg.section)
    v = cfg.valve
    top = abs(v.counts_per_volt) * (v.u_max_v + abs(v.null_offset_v))
    if top > sf.VALVE_CODE_MAX:
        raise UsageError(f"valve.counts_per_volt: {v.counts_per_volt:g} counts/V makes codes up to {top:.0f}, "
                         f"beyond the frame's +-{sf.VALVE_CODE_MAX}")
    for name in ("pressure_1", "pressure_2"):
        if name not in cfg.pressures:
            raise UsageError(f"{name}: missing (the serial frame carries it)")
    return sec


def read_device_file(path: str | Path) -> DeviceConfig:
    """:func:`~pneumatic_control.plant.devices.load_device` plus the serial checks.

    Raises:
        UsageError: the file is missing, not YAML, or a key is wrong (naming the file and key).
    """
    cfg = load_device(path)
    try:
        check_device(cfg)
    except UsageError as exc:
        raise UsageError(f"device file {path}: {exc}") from None
    return cfg


def open_device(cfg: DeviceConfig | Mapping[str, Any], *, port: str | None = None) -> "SerialPlant":
    """Open the board a device file describes (the entry point of
    :func:`pneumatic_control.plant.devices.open_device`).

    Args:
        cfg: a loaded device file, or its mapping.
        port: overrides ``serial.port`` (a twin's pty).

    Raises:
        UsageError: the device file is wrong.
        PlantIOError: ``device_gone``: the port cannot be opened.
    """
    dev = cfg if isinstance(cfg, DeviceConfig) else parse_device(cfg)
    return SerialPlant(dev, port=port)


def wrap32(count: int) -> int:
    """An integer count as the int32 the frame carries (two's complement wrap)."""
    return ((int(count) + 2**31) % 2**32) - 2**31


class SerialPlant:
    """The board as a device-paced plant (see the module docstring).

    Args:
        cfg: a device file with ``driver: serial``.
        port: overrides ``serial.port``.

    Attributes:
        counters: samples, seq_gaps, lost_samples, board_timeouts.
    """

    device_paced = True

    def __init__(self, cfg: DeviceConfig, *, port: str | None = None) -> None:
        import serial

        self.cfg = cfg
        self.section = check_device(cfg)
        self.port = port or self.section.port
        self._serial_error = serial.SerialException
        self._write_timeout = serial.SerialTimeoutException
        # (pyserial raises a write timeout when the write took longer than write_timeout even if it
        # completed: a preempted host; the sample's own deadline is the sensible bound)
        wait = self.section.timeout_periods * self.section.period
        try:
            self._ser = serial.Serial(self.port, self.section.baud, timeout=wait, write_timeout=wait)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise PlantIOError("device_gone", f"cannot open {self.port}: {exc}") from None
        self._dec: sf.FrameDecoder[sf.SampleFrame] = sf.FrameDecoder(sf.SAMPLE)
        self._seq: int | None = None
        self._count: int | None = None  #: unwrapped encoder count
        self._raw_count = 0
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
        self._count = None
        self._frozen = 0
        self._send(0, sf.CMD_SAFE)
        return self._next_sample()

    def step(self, u: float, dt: float) -> Measurement:
        """Command ``u`` V (saturated to ``valve.u_max_v``) and block until the next sample.

        ``dt`` is the nominal period (the board's clock paces the loop).

        Raises:
            ValueError: ``u`` not finite or ``dt <= 0``.
            PlantIOError: see the module docstring.
        """
        if not math.isfinite(u):
            raise ValueError(f"valve voltage must be finite, got {u}")
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be finite and > 0, got {dt}")
        self._send(self.cfg.valve.to_raw(u), sf.CMD_ENABLE)
        return self._next_sample()

    def write(self, u: float) -> None:
        """Send the command ``u`` V now (saturated to ``valve.u_max_v``): the board applies it at its
        next sample instant (the split form of :meth:`step`, with :meth:`read`).

        Raises:
            ValueError: ``u`` not finite. PlantIOError: see the module docstring.
        """
        if not math.isfinite(u):
            raise ValueError(f"valve voltage must be finite, got {u}")
        self._send(self.cfg.valve.to_raw(u), sf.CMD_ENABLE)

    def read(self) -> Measurement:
        """Block until the board's next sample frame (the newest, if several are waiting).

        Raises:
            PlantIOError: see the module docstring.
        """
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
        code = min(max(code, -sf.VALVE_CODE_MAX), sf.VALVE_CODE_MAX)
        frame = sf.encode_command(sf.CommandFrame(self._seq or 0, code, flags))
        try:
            self._ser.write(frame)
        except self._write_timeout:
            raise PlantIOError("timeout", f"{self.port}: a command frame took more than "
                               f"{self._ser.write_timeout * 1e3:g} ms to write") from None
        except (self._serial_error, OSError) as exc:
            raise PlantIOError("device_gone", f"{self.port}: write failed: {exc}") from None

    def _next_sample(self) -> Measurement:
        sec = self.section
        deadline = time.monotonic() + sec.timeout_periods * sec.period
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise PlantIOError("timeout", f"{self.port}: no sample for {sec.timeout_periods:g} "
                                   f"periods ({sec.timeout_periods * sec.period * 1e3:g} ms)")
            try:
                self._ser.timeout = left
                data = self._ser.read(max(1, self._ser.in_waiting))
            except (self._serial_error, OSError) as exc:
                raise PlantIOError("device_gone", f"{self.port}: read failed: {exc}") from None
            frames = self._dec.feed(data)
            if self._dec.bad_in_row >= sec.crc_burst:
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
        u = self.cfg.valve.from_raw(f.valve)
        y = self._position(f.encoder, u)
        p = {}
        for name, raw in (("pressure_1", f.adc_p1), ("pressure_2", f.adc_p2), ("supply_pressure", f.adc_supply)):
            ch = self.cfg.pressures.get(name)
            if ch is not None:
                p[name], why = ch.check(raw)
                if why is not None:
                    raise PlantIOError("out_of_range", why)
        return Measurement(position=y, pressure_1=p["pressure_1"], pressure_2=p["pressure_2"], applied_voltage=u,
                           supply_pressure=p.get("supply_pressure", math.nan))

    def _position(self, raw: int, u: float) -> float:
        """Position (m) of the frame's int32 count, unwrapped; the frozen-encoder and range checks."""
        enc = self.cfg.encoder
        if self._count is None:
            self._count = enc.zero_count + wrap32(raw - enc.zero_count)
            moved = True
        else:
            delta = wrap32(raw - self._raw_count)
            self._count += delta
            moved = delta != 0
        self._raw_count = raw
        y = enc.to_m(self._count)
        if moved or abs(u) <= enc.frozen_voltage_v or enc.at_end_stop(y):
            self._frozen = 0
        else:
            self._frozen += 1
            if self._frozen >= enc.frozen_samples:
                raise PlantIOError("frozen_encoder", f"encoder count {raw} unchanged for {self._frozen} "
                                   f"samples with the valve at {u:+.2f} V")
        if not enc.range_m[0] <= y <= enc.range_m[1]:
            raise PlantIOError("out_of_range", f"position {y:.4f} m is outside [{enc.range_m[0]:g}, "
                               f"{enc.range_m[1]:g}] m (encoder count {raw})")
        return y
