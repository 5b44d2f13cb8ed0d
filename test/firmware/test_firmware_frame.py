"""The reference firmware's frame constants equal serial_frame.py's, and its CRC is the host's.

The sketch is not built here: its ``#define`` and ``constexpr`` lines are parsed, compared with
:mod:`pneumatic_control.plant.serial_frame`, and the CRC-16 check value is computed from the
parsed polynomial and initial value. With a C++ compiler on the machine the sketch's own CRC
function is also compiled and run on the catalogue's check string and on a host-made frame.
"""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from pneumatic_control.plant import serial_frame as sf

SKETCH = Path(__file__).resolve().parents[2] / "firmware" / "pneumatic_io" / "pneumatic_io.ino"
_CONST = re.compile(r"^\s*(?:#define\s+(\w+)\s+(0x[0-9A-Fa-f]+|\d+)\b"
                    r"|constexpr\s+\w+\s+(\w+)\s*=\s*(0x[0-9A-Fa-f]+|\d+)\s*;)", re.M)


def sketch_constants(text: str) -> dict[str, int]:
    """Every integer ``#define NAME VALUE`` and ``constexpr T NAME = VALUE;`` of ``text``."""
    out = {}
    for m in _CONST.finditer(text):
        name, value = (m.group(1), m.group(2)) if m.group(1) else (m.group(3), m.group(4))
        out[name] = int(value, 0)
    return out


TEXT = SKETCH.read_text()
C = sketch_constants(TEXT)


def crc16(data: bytes, poly: int, init: int) -> int:
    """A CRC-16, MSB first, no reflection, no final XOR, from its parameters."""
    crc = init
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def test_the_parser_reads_both_forms():
    got = sketch_constants("#define A 0x1F\nconstexpr uint8_t B = 19;  // x\n// constexpr int C = 3;\n")
    assert got == {"A": 0x1F, "B": 19}


@pytest.mark.parametrize("name, value", [
    ("SAMPLE_SYNC_0", sf.SAMPLE_SYNC[0]), ("SAMPLE_SYNC_1", sf.SAMPLE_SYNC[1]),
    ("COMMAND_SYNC_0", sf.COMMAND_SYNC[0]), ("COMMAND_SYNC_1", sf.COMMAND_SYNC[1]),
    ("SAMPLE_LEN", sf.SAMPLE_LEN), ("COMMAND_LEN", sf.COMMAND_LEN),
    ("CRC_POLY", sf.CRC_POLY), ("CRC_INIT", sf.CRC_INIT), ("CRC_CHECK", sf.CRC_CHECK),
    ("VALVE_CODE_MAX", sf.VALVE_CODE_MAX), ("WATCHDOG_PERIODS", sf.WATCHDOG_PERIODS),
    ("RATE_HZ", int(sf.RATE_HZ)),
    *[(f"SAMPLE_OFF_{k.upper()}", v) for k, v in sf.SAMPLE_OFFSETS.items() if k != "sync"],
    *[(f"COMMAND_OFF_{k.upper()}", v) for k, v in sf.COMMAND_OFFSETS.items() if k != "sync"],
    *[(n, getattr(sf, n)) for n in dir(sf) if n.startswith(("STATUS_", "CMD_"))],
])
def test_sketch_constant_equals_the_host_one(name, value):
    assert name in C, f"{SKETCH.name} has no {name}"
    assert C[name] == value, f"{name}: sketch {C[name]:#x}, serial_frame.py {value:#x}"


def test_every_bit_of_the_sketch_is_known_to_the_host():
    bits = {n for n in C if n.startswith(("STATUS_", "CMD_"))}
    assert bits == {n for n in dir(sf) if n.startswith(("STATUS_", "CMD_"))}


def test_the_sketch_crc_parameters_give_the_check_value():
    assert crc16(b"123456789", C["CRC_POLY"], C["CRC_INIT"]) == C["CRC_CHECK"] == 0x29B1


@pytest.mark.parametrize("name", [n for n in C if n.startswith(("SAMPLE_OFF_", "COMMAND_OFF_"))])
def test_each_offset_is_used_by_the_sketch(name):
    assert len(re.findall(rf"\b{name}\b", TEXT)) >= 2, f"{name} is defined but never used"


def test_the_sketch_crc_function_uses_the_constants():
    body = re.search(r"uint16_t crc16_ccitt_false\([^)]*\)\s*\{(.*?)\n\}", TEXT, re.S)
    assert body is not None
    assert "CRC_INIT" in body.group(1) and "CRC_POLY" in body.group(1)


def test_the_sketch_crc_function_compiled(tmp_path):
    """The sketch's own CRC function, compiled with the host's C++ compiler, on the check string
    and on a sample frame the host encoded."""
    cxx = shutil.which("g++") or shutil.which("clang++")
    if cxx is None:
        pytest.skip("no C++ compiler on this machine")
    fn = re.search(r"uint16_t crc16_ccitt_false\(.*?\n\}\n", TEXT, re.S).group(0)
    consts = "\n".join(line for line in TEXT.splitlines() if line.startswith("constexpr uint16_t CRC_"))
    frame = sf.encode_sample(sf.SampleFrame(513, -70000, 1, 65535, 300, -32767, sf.STATUS_ENABLED))
    src = tmp_path / "crc.cpp"
    src.write_text("#include <cstdint>\n#include <cstddef>\n#include <cstdio>\n" + consts + "\n" + fn + (
        "int main() {\n"
        "  const uint8_t check[] = {'1','2','3','4','5','6','7','8','9'};\n"
        f"  const uint8_t frame[] = {{{', '.join(str(b) for b in frame)}}};\n"
        "  std::printf(\"%u %u\\n\", crc16_ccitt_false(check, 9), crc16_ccitt_false(frame, "
        f"{sf.SAMPLE_OFFSETS['crc']}));\n"
        "  return 0;\n}\n"))
    exe = tmp_path / "crc"
    subprocess.run([cxx, "-std=c++17", "-O1", "-o", str(exe), str(src)], check=True, capture_output=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split()
    assert [int(v) for v in out] == [sf.CRC_CHECK, int.from_bytes(frame[-2:], "little")]
