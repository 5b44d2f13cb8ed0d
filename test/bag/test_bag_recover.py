"""Recovering bags cut or damaged at arbitrary points (pure: no ROS graph)."""
from __future__ import annotations

import struct

import pytest

from pneumatic_control.bag import format as fmt
from pneumatic_control.bag.reader import open_bag, scan_mcap
from pneumatic_control.bag.recover import recover_bag
from pneumatic_control.cli import main as cli_main
from pneumatic_control.errors import BagError, UsageError
from pneumatic_msgs_py import topics as tp


def _chunk_ends(data: bytes) -> list[int]:
    """Byte offset right after each chunk record (and its message indexes)."""
    ends, off = [], 8
    while off + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, off)
        if op == 0x0F:
            break
        off += 9 + length
        if op == 0x06:
            ends.append(off)
    return ends


@pytest.mark.parametrize("fraction", [0.13, 0.5, 0.77, 0.999])
def test_cut_anywhere_recovers_exactly_the_complete_chunks(synthetic_bag, fraction):
    bag_dir = synthetic_bag(ticks=300)
    f = bag_dir / fmt.mcap_file_name(bag_dir)
    full = open_bag(bag_dir)
    data = f.read_bytes()
    cut = int(len(data) * fraction)
    f.write_bytes(data[:cut])
    (bag_dir / "metadata.yaml").unlink()  # as after a SIGKILL
    complete = [e for e in _chunk_ends(data) if e <= cut]
    expected = len(scan_mcap_bytes(data[:complete[-1]], f)) if complete else 0
    rep = recover_bag(bag_dir)
    assert rep.messages == expected > 0
    rebuilt = open_bag(rep.output)
    assert rebuilt.scan.complete and len(rebuilt.messages) == expected
    # the recovered messages are the first `expected` ones of the original, bytes and times equal
    assert [(m.topic, m.log_time, m.publish_time, m.data) for m in rebuilt.messages] == \
           [(m.topic, m.log_time, m.publish_time, m.data) for m in full.messages[:expected]]
    assert rebuilt.run_info["case"] == "1" and "recovered_from" in rebuilt.run_info
    assert f.read_bytes() == data[:cut]  # the damaged file is untouched


def scan_mcap_bytes(data: bytes, like) -> list:
    p = like.with_name("probe.mcap.tmp")
    p.write_bytes(data)
    try:
        return scan_mcap(p).messages
    finally:
        p.unlink()


def test_corrupt_middle_chunk_is_left_out(synthetic_bag):
    bag_dir = synthetic_bag(ticks=300)
    f = bag_dir / fmt.mcap_file_name(bag_dir)
    total = len(open_bag(bag_dir).messages)
    data = bytearray(f.read_bytes())
    ends = _chunk_ends(bytes(data))
    third = ends[1]
    while data[third] != 0x06:  # skip the second chunk's message index records
        third += 9 + struct.unpack_from("<Q", data, third + 1)[0]
    data[third + 9 + 80] ^= 0x55  # inside the third chunk's compressed records
    f.write_bytes(bytes(data))
    rep = recover_bag(bag_dir)
    assert len(rep.skipped_chunks) == 1 and rep.problem is None
    assert 0 < rep.messages < total
    assert "left out 1 corrupt chunk" in rep.summary()
    assert open_bag(rep.output).scan.complete


def test_recover_in_place_keeps_the_damaged_file(synthetic_bag):
    bag_dir = synthetic_bag(ticks=100)
    f = bag_dir / fmt.mcap_file_name(bag_dir)
    data = f.read_bytes()
    f.write_bytes(data[: len(data) * 2 // 3])
    rep = recover_bag(bag_dir, in_place=True)
    assert rep.output == bag_dir
    assert (bag_dir / (f.name + ".damaged")).read_bytes() == data[: len(data) * 2 // 3]
    assert (bag_dir / "metadata.yaml.damaged").exists()
    bag = open_bag(bag_dir)
    assert len(bag.messages) == rep.messages and bag.mcap_path == f
    with pytest.raises(BagError, match=r"the bag is complete .*nothing to recover"):
        recover_bag(bag_dir)


@pytest.mark.parametrize("case, match, exc", [
    ("complete", r"the bag is complete \(\d+ messages.*nothing to recover", BagError),
    ("nothing", r"nothing to recover", BagError),
    ("both", r"--output and --in-place exclude each other", UsageError),
    ("exists", r"exists; not overwriting it", UsageError),
])
def test_recover_refusals(synthetic_bag, tmp_path, case, match, exc):
    bag_dir = synthetic_bag(ticks=50)
    f = bag_dir / fmt.mcap_file_name(bag_dir)
    kw = {}
    if case == "nothing":
        f.write_bytes(f.read_bytes()[:100])
    elif case == "both":
        kw = {"output": tmp_path / "o", "in_place": True}
    elif case == "exists":
        f.write_bytes(f.read_bytes()[:-30])
        (tmp_path / "syn.recovered").mkdir()
        (tmp_path / "syn.recovered" / "mine.txt").write_text("x")
    with pytest.raises(exc, match=match):
        recover_bag(bag_dir, **kw)
    if case == "exists":
        assert (tmp_path / "syn.recovered" / "mine.txt").read_text() == "x"


def test_cli_recover_and_errors(synthetic_bag, tmp_path, capsys):
    bag_dir = synthetic_bag(ticks=100)
    f = bag_dir / fmt.mcap_file_name(bag_dir)
    f.write_bytes(f.read_bytes()[:-500])
    assert cli_main(["bag-info", str(bag_dir)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "readable:" in err and "pneumatic recover" in err
    out_dir = tmp_path / "fixed"
    assert cli_main(["recover", str(bag_dir), "-o", str(out_dir)]) == 0
    assert capsys.readouterr().out.startswith("recovered ")
    assert cli_main(["recover", str(bag_dir), "-o", str(out_dir)]) == 2  # exists
    assert "not overwriting" in capsys.readouterr().err
    assert cli_main(["recover", str(bag_dir), "-o", str(out_dir), "--force"]) == 0
    assert len(open_bag(out_dir).messages) > 0
    assert cli_main(["bag-info", str(out_dir)]) == 0
    assert "/rt/measurement" in capsys.readouterr().out
    assert tp.MEASUREMENT.name == "measurement"
