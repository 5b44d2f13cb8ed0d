"""The binary frames between the host and a microcontroller I/O board (pure: no serial port).

The board samples the cylinder at 200 Hz on its own timer (it paces the loop, see
:mod:`pneumatic_control.plant.contract`): every period it sends one **sample frame** and the host
answers with one **command frame**. Both are little-endian, fixed length, start with two sync
bytes and end with a CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF, not reflected,
no final XOR; check value 0x29B1 for ``b"123456789"``) over every byte before it, sync included.

Sample frame, device -> host (:data:`SAMPLE_LEN` = 19 bytes)::

    offset  size  field
    0       2     sync 0xA5 0x5A
    2       2     seq          uint16, +1 per sample (wraps)
    4       4     encoder      int32, quadrature count
    8       2     adc_p1       uint16, ADC code of pressure 1 (cap side)
    10      2     adc_p2       uint16, ADC code of pressure 2 (rod side)
    12      2     adc_supply   uint16, ADC code of the supply pressure
    14      2     valve        int16, valve output code held over the period that ended here
    16      1     status       uint8, STATUS_* bits
    17      2     crc          uint16, CRC-16/CCITT-FALSE of bytes 0..16

Command frame, host -> device (:data:`COMMAND_LEN` = 9 bytes)::

    0       2     sync 0xA5 0xC3
    2       2     seq          uint16, the seq of the sample this command answers
    4       2     valve        int16, valve output code (+-VALVE_CODE_MAX = +- full scale)
    6       1     flags        uint8, CMD_* bits
    7       2     crc          uint16, CRC-16/CCITT-FALSE of bytes 0..6

A :class:`FrameDecoder` takes bytes as they come, finds the sync bytes, checks the CRC and
resynchronises after garbage or a corrupt frame (it moves on one byte past the failed sync and
searches again), counting good frames, bad CRCs, bad frames in a row and skipped bytes.
``firmware/pneumatic_io/pneumatic_io.ino`` implements the device side of the same layout
(``test/firmware/test_firmware_frame.py`` checks its constants against this module's).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Generic, NamedTuple, TypeVar

# --- constants (the firmware sketch has the same ones; a test compares them) -------------------
SAMPLE_SYNC = b"\xA5\x5A"  #: first two bytes of a sample frame
COMMAND_SYNC = b"\xA5\xC3"  #: first two bytes of a command frame
SAMPLE_FORMAT = "<2sHiHHHhB"  #: sample frame without its CRC (struct format)
COMMAND_FORMAT = "<2sHhB"  #: command frame without its CRC (struct format)
CRC_FORMAT = "<H"  #: the trailing CRC
SAMPLE_LEN = struct.calcsize(SAMPLE_FORMAT) + struct.calcsize(CRC_FORMAT)  #: 19 bytes
COMMAND_LEN = struct.calcsize(COMMAND_FORMAT) + struct.calcsize(CRC_FORMAT)  #: 9 bytes
#: Byte offsets of the sample frame's fields.
SAMPLE_OFFSETS = {"sync": 0, "seq": 2, "encoder": 4, "adc_p1": 8, "adc_p2": 10, "adc_supply": 12,
                  "valve": 14, "status": 16, "crc": 17}
#: Byte offsets of the command frame's fields.
COMMAND_OFFSETS = {"sync": 0, "seq": 2, "valve": 4, "flags": 6, "crc": 7}
CRC_POLY = 0x1021  #: CRC-16/CCITT-FALSE polynomial
CRC_INIT = 0xFFFF  #: CRC-16/CCITT-FALSE initial value
CRC_CHECK = 0x29B1  #: CRC of b"123456789" (the catalogue's check value)
VALVE_CODE_MAX = 32767  #: valve code of + full scale (-VALVE_CODE_MAX: - full scale)
SEQ_MODULO = 1 << 16  #: sequence numbers wrap here
RATE_HZ = 200.0  #: sample rate of the board, Hz
#: Status bits of a sample frame.
STATUS_ENABLED = 0x01  #: the valve output follows the host's commands
STATUS_SAFE = 0x02  #: the valve output is at its safe value (0 V)
STATUS_CMD_TIMEOUT = 0x04  #: no valid command for WATCHDOG_PERIODS periods: the board went safe
STATUS_ADC_FAULT = 0x08  #: the ADC did not convert in time
STATUS_OVERRUN = 0x10  #: the previous period's work overran the timer
#: Flag bits of a command frame.
CMD_ENABLE = 0x01  #: drive the valve with ``valve``
CMD_SAFE = 0x02  #: valve to its safe value now (0 V), whatever ``valve`` says
#: Periods without a valid command after which the board sets its valve safe (its own watchdog).
WATCHDOG_PERIODS = 4

_SAMPLE = struct.Struct(SAMPLE_FORMAT)
_COMMAND = struct.Struct(COMMAND_FORMAT)
_CRC = struct.Struct(CRC_FORMAT)


def crc16_ccitt_false(data: bytes, crc: int = CRC_INIT) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, MSB first, no final XOR) of ``data``."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ CRC_POLY) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


class SampleFrame(NamedTuple):
    """One device -> host frame (raw codes; :mod:`.serial_link` scales them to SI)."""

    seq: int  #: 0 .. 65535
    encoder: int  #: quadrature count, int32
    adc_p1: int  #: ADC code, uint16
    adc_p2: int  #: ADC code, uint16
    adc_supply: int  #: ADC code, uint16
    valve: int  #: valve code held over the period, int16
    status: int  #: STATUS_* bits


class CommandFrame(NamedTuple):
    """One host -> device frame."""

    seq: int  #: seq of the sample answered, 0 .. 65535
    valve: int  #: valve code, -VALVE_CODE_MAX .. VALVE_CODE_MAX
    flags: int  #: CMD_* bits


def encode_sample(f: SampleFrame) -> bytes:
    """The 19 bytes of a sample frame.

    Raises:
        ValueError: a field does not fit its type.
    """
    try:
        body = _SAMPLE.pack(SAMPLE_SYNC, f.seq, f.encoder, f.adc_p1, f.adc_p2, f.adc_supply,
                            f.valve, f.status)
    except struct.error as exc:
        raise ValueError(f"sample frame {f}: {exc}") from None
    return body + _CRC.pack(crc16_ccitt_false(body))


def encode_command(f: CommandFrame) -> bytes:
    """The 9 bytes of a command frame.

    Raises:
        ValueError: a field does not fit its type or the valve code exceeds +-VALVE_CODE_MAX.
    """
    if abs(f.valve) > VALVE_CODE_MAX:
        raise ValueError(f"valve code {f.valve} outside +-{VALVE_CODE_MAX}")
    try:
        body = _COMMAND.pack(COMMAND_SYNC, f.seq, f.valve, f.flags)
    except struct.error as exc:
        raise ValueError(f"command frame {f}: {exc}") from None
    return body + _CRC.pack(crc16_ccitt_false(body))


@dataclass(frozen=True)
class _Kind:
    sync: bytes
    length: int
    unpack: struct.Struct
    row: type


SAMPLE = _Kind(SAMPLE_SYNC, SAMPLE_LEN, _SAMPLE, SampleFrame)  #: what a host's decoder reads
COMMAND = _Kind(COMMAND_SYNC, COMMAND_LEN, _COMMAND, CommandFrame)  #: what a device's decoder reads

F = TypeVar("F", SampleFrame, CommandFrame)


class FrameDecoder(Generic[F]):
    """Frames of one kind (:data:`SAMPLE` or :data:`COMMAND`) out of a byte stream.

    Attributes:
        good: frames decoded.
        bad_crc: frames whose CRC did not match (the decoder resynchronised after each).
        bad_in_row: bad CRCs since the last good frame (a burst; 0 after a good frame).
        skipped: bytes thrown away while searching for the sync bytes (garbage, bad frames).
    """

    def __init__(self, kind: _Kind) -> None:
        self.kind = kind
        self._buf = bytearray()
        self.good = 0
        self.bad_crc = 0
        self.bad_in_row = 0
        self.skipped = 0

    def reset(self) -> None:
        """Forget buffered bytes (the counters stay)."""
        self._buf.clear()

    def feed(self, data: bytes) -> list[F]:
        """Append ``data``; every complete, valid frame found, oldest first."""
        self._buf += data
        out: list[F] = []
        k = self.kind
        while True:
            i = self._buf.find(k.sync)
            if i < 0:  # keep a last byte that may be the first sync byte
                keep = 1 if self._buf[-1:] == k.sync[:1] else 0
                self.skipped += len(self._buf) - keep
                del self._buf[:len(self._buf) - keep]
                return out
            if i:
                self.skipped += i
                del self._buf[:i]
            if len(self._buf) < k.length:
                return out
            frame = bytes(self._buf[:k.length])
            (crc,) = _CRC.unpack_from(frame, k.length - 2)
            if crc != crc16_ccitt_false(frame[:-2]):
                self.bad_crc += 1
                self.bad_in_row += 1
                self.skipped += 1
                del self._buf[:1]  # resynchronise: search again from the next byte
                continue
            del self._buf[:k.length]
            self.good += 1
            self.bad_in_row = 0
            out.append(k.row(*k.unpack.unpack_from(frame)[1:]))


def seq_gap(previous: int, current: int) -> int:
    """Samples lost between sequence numbers ``previous`` and ``current`` (0: consecutive)."""
    return (current - previous - 1) % SEQ_MODULO
