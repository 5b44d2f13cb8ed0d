"""The serial frames: CRC, round trips, resynchronisation on garbage and corrupt frames."""
from __future__ import annotations

import pytest

from pneumatic_control.plant import serial_frame as sf


def _sample(seq: int = 7, **kw) -> sf.SampleFrame:
    base = dict(seq=seq, encoder=-1234, adc_p1=1000, adc_p2=2000, adc_supply=3000, valve=-500,
                status=sf.STATUS_ENABLED)
    base.update(kw)
    return sf.SampleFrame(**base)


@pytest.mark.parametrize("data, crc", [
    (b"123456789", 0x29B1),  # the catalogue's check value of CRC-16/CCITT-FALSE
    (b"", 0xFFFF),
    (b"A", 0xB915),
    (b"\x00", 0xE1F0),
])
def test_crc16_ccitt_false(data, crc):
    assert sf.crc16_ccitt_false(data) == crc


def test_frame_lengths_and_offsets_match_the_struct_formats():
    assert (sf.SAMPLE_LEN, sf.COMMAND_LEN) == (19, 9)
    assert sf.SAMPLE_OFFSETS["crc"] == sf.SAMPLE_LEN - 2 and sf.COMMAND_OFFSETS["crc"] == sf.COMMAND_LEN - 2
    raw = sf.encode_sample(_sample(seq=0x0102, encoder=0x03040506))
    assert raw[:2] == sf.SAMPLE_SYNC
    assert raw[sf.SAMPLE_OFFSETS["seq"]:][:2] == b"\x02\x01"  # little-endian
    assert raw[sf.SAMPLE_OFFSETS["encoder"]:][:4] == b"\x06\x05\x04\x03"


@pytest.mark.parametrize("frame", [
    _sample(),
    _sample(seq=65535, encoder=2**31 - 1, adc_p1=65535, adc_p2=0, adc_supply=65535, valve=32767, status=0xFF),
    _sample(seq=0, encoder=-2**31, valve=-32767, status=0),
])
def test_sample_round_trip(frame):
    dec = sf.FrameDecoder(sf.SAMPLE)
    assert dec.feed(sf.encode_sample(frame)) == [frame]
    assert (dec.good, dec.bad_crc, dec.skipped) == (1, 0, 0)


@pytest.mark.parametrize("frame", [
    sf.CommandFrame(0, 0, sf.CMD_SAFE),
    sf.CommandFrame(65535, sf.VALVE_CODE_MAX, sf.CMD_ENABLE),
    sf.CommandFrame(12, -sf.VALVE_CODE_MAX, sf.CMD_ENABLE | sf.CMD_SAFE),
])
def test_command_round_trip(frame):
    assert sf.FrameDecoder(sf.COMMAND).feed(sf.encode_command(frame)) == [frame]


@pytest.mark.parametrize("build, match", [
    (lambda: sf.encode_command(sf.CommandFrame(0, sf.VALVE_CODE_MAX + 1, 0)), "outside"),
    (lambda: sf.encode_command(sf.CommandFrame(-1, 0, 0)), "command frame"),
    (lambda: sf.encode_sample(_sample(status=256)), "sample frame"),
    (lambda: sf.encode_sample(_sample(encoder=2**31)), "sample frame"),
])
def test_fields_that_do_not_fit_are_refused(build, match):
    with pytest.raises(ValueError, match=match):
        build()


A = sf.encode_sample(_sample(seq=1))
B = sf.encode_sample(_sample(seq=2))
BAD = A[:-1] + bytes([A[-1] ^ 0x01])  # CRC off by one bit


@pytest.mark.parametrize("stream, seqs, bad_crc, skipped", [
    pytest.param(b"\x00\x13garbage" + A, [1], 0, 9, id="leading-garbage"),
    pytest.param(b"\xa5\xa5\x5a" + A, [1], 1, 3, id="garbage-holding-a-sync"),
    pytest.param(b"\xa5\x5a" + b"\x00" * 3 + A, [1], 1, 5, id="sync-then-not-a-frame"),
    pytest.param(BAD + B, [2], 1, sf.SAMPLE_LEN, id="corrupt-crc"),
    pytest.param(A[:10] + B, [2], 1, 10, id="frame-cut-short"),
    pytest.param(A + b"\xff" * 40 + B, [1, 2], 0, 40, id="garbage-between"),
    pytest.param(BAD + BAD + BAD + A, [1], 3, 3 * sf.SAMPLE_LEN, id="burst"),
])
def test_decoder_resynchronises(stream, seqs, bad_crc, skipped):
    dec = sf.FrameDecoder(sf.SAMPLE)
    assert [f.seq for f in dec.feed(stream)] == seqs
    assert (dec.bad_crc, dec.skipped, dec.good) == (bad_crc, skipped, len(seqs))


@pytest.mark.parametrize("chunk", [1, 2, 7, 19, 50])
def test_decoder_takes_any_chunking(chunk):
    stream = (b"junk" + A + BAD + B) * 3
    dec = sf.FrameDecoder(sf.SAMPLE)
    got = [f.seq for i in range(0, len(stream), chunk) for f in dec.feed(stream[i:i + chunk])]
    assert got == [1, 2] * 3
    assert dec.bad_crc == 3


def test_bad_in_row_counts_a_burst_and_a_good_frame_ends_it():
    dec = sf.FrameDecoder(sf.SAMPLE)
    dec.feed(BAD * 4)
    assert dec.bad_in_row == 4
    dec.feed(A)
    assert dec.bad_in_row == 0 and dec.bad_crc == 4


def test_a_command_is_not_a_sample():
    dec = sf.FrameDecoder(sf.SAMPLE)
    assert dec.feed(sf.encode_command(sf.CommandFrame(1, 2, 3))) == []
    assert dec.good == 0


@pytest.mark.parametrize("prev, cur, gap", [(1, 2, 0), (1, 5, 3), (65535, 0, 0), (65534, 1, 2), (5, 5, 65535)])
def test_seq_gap(prev, cur, gap):
    assert sf.seq_gap(prev, cur) == gap
