"""Reading bags, and the one-line errors for every kind of bad input (no ROS graph needed)."""
from __future__ import annotations

import shutil
import struct

import pytest
import yaml

from pneumatic_control.bag import format as fmt
from pneumatic_control.bag.reader import open_bag, scan_mcap
from pneumatic_control.bag.writer import BagWriter
from pneumatic_control.errors import BagError, UsageError
from pneumatic_msgs_py import topics as tp


@pytest.mark.parametrize("stamp_ns", [0, 1, 999_999_999, 1_000_000_000, 1_797_052_673_312_836_041])
def test_stamp_parsed_from_cdr_bytes_matches_header(stamp_ns):
    from rclpy.serialization import serialize_message
    data = serialize_message(tp.encode(tp.MEASUREMENT, (0.1, 2e5, 3e5, 1.0, 4.1e6), stamp_ns))
    assert data[:2] == b"\x00\x01"  # CDR little endian encapsulation
    assert fmt.stamp_from_cdr(data, -1) == stamp_ns
    be = data[:1] + b"\x00" + data[2:4] + struct.pack(">iI", *divmod(stamp_ns, 10**9)) + data[12:]
    assert fmt.stamp_from_cdr(be, -1) == stamp_ns
    assert fmt.stamp_from_cdr(data[:8], -7) == -7


def test_synthetic_bag_reads_back(synthetic_bag):
    bag = open_bag(synthetic_bag(ticks=50))
    assert len(bag.messages) == 50 * len(tp.TOPICS)
    meas = bag.samples("measurement")
    assert meas.fields == tp.MEASUREMENT.fields
    assert meas.column("position").tolist() == list(map(float, range(50)))
    assert (meas.stamp_ns == meas.log_ns).all()
    diag = bag.samples("controller/diagnostics")
    assert diag.fields == tuple(f for f, _ in tp.DIAGNOSTIC_FIELDS["bsmc"])
    assert bag.run_info == {"case": "1"}
    assert bag.scan.chunks > 3 and bag.scan.chunks_without_crc == 0
    assert bag.duration == pytest.approx(49 * 0.005)


def test_namespaces_are_separated(synthetic_bag, tmp_path):
    a = synthetic_bag("a", namespace="/cyl_a", ticks=5)
    assert open_bag(a).namespaces() == ["/cyl_a"]
    assert open_bag(a).contract_topics()["measurement"] == "/cyl_a/measurement"
    with pytest.raises(BagError, match=r"no project topics in namespace /cyl_b"):
        open_bag(a).samples("measurement", namespace="/cyl_b")


def _cut(path, keep):
    data = path.read_bytes()
    path.write_bytes(data[:keep(len(data))])


@pytest.mark.parametrize("keep, match", [
    (lambda n: n - 1, r"footer at byte \d+ is not followed by the closing magic|truncated"),
    (lambda n: n // 2, r"truncated|without a footer"),
    (lambda n: 300, r"truncated|without a footer"),
    (lambda n: 8, r"file ends at byte 8 without a footer"),
    (lambda n: 0, r"empty file"),
], ids=["last-byte", "half", "first-records", "magic-only", "empty"])
def test_truncated_file_says_what_is_readable(synthetic_bag, keep, match):
    bag_dir = synthetic_bag(ticks=200)
    f = bag_dir / fmt.mcap_file_name(bag_dir)
    _cut(f, keep)
    with pytest.raises(BagError, match=match) as info:
        open_bag(bag_dir)
    msg = str(info.value)
    assert "\n" not in msg and str(f) in msg
    assert "readable" in msg or "nothing is readable" in msg


def test_corrupt_chunk_fails_its_crc(synthetic_bag):
    bag_dir = synthetic_bag(ticks=200)
    f = bag_dir / fmt.mcap_file_name(bag_dir)
    good = scan_mcap(f)
    data = bytearray(f.read_bytes())
    # flip one byte inside the payload of the second chunk record
    offsets = _chunk_offsets(bytes(data))
    pos = offsets[1] + 9 + 60
    data[pos] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(BagError, match=r"chunk at byte \d+ (fails its CRC|cannot be decompressed)"
                                       r".*readable: \d+ messages"):
        open_bag(bag_dir)
    bad = scan_mcap(f)
    assert len(bad.bad_chunks) == 1 and bad.chunks == good.chunks - 1


def test_crc_catches_a_flip_zstd_does_not_notice(tmp_path):
    """Uncompressed chunks: only the CRC can tell the payload changed."""
    from rclpy.serialization import serialize_message
    spec = fmt.TopicSpec(name="/rt/measurement", type_name=tp.MEASUREMENT.type_name)
    with BagWriter(tmp_path / "raw", [spec], threaded=False, compression="none") as w:
        for k in range(20):
            w.write(0, k + 1, k + 1, serialize_message(tp.encode(tp.MEASUREMENT, (k, 1, 2, 3, 4.1e6), k)))
    f = tmp_path / "raw" / "raw_0.mcap"
    data = bytearray(f.read_bytes())
    off = _chunk_offsets(bytes(data))[0]
    data[off + 9 + 200] ^= 0x01
    f.write_bytes(bytes(data))
    with pytest.raises(BagError, match=r"fails its CRC \(expected 0x[0-9a-f]{8}, got 0x[0-9a-f]{8}\)"):
        open_bag(tmp_path / "raw")


def _chunk_offsets(data: bytes) -> list[int]:
    out, off = [], 8
    while off + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, off)
        if op == 0x06:
            out.append(off)
        if op == 0x0F:  # data end
            break
        off += 9 + length
    return out


def test_not_an_mcap_file(tmp_path):
    d = tmp_path / "fake"
    d.mkdir()
    (d / "fake_0.mcap").write_bytes(b"this is not mcap at all" * 10)
    with pytest.raises(BagError, match=r"not an MCAP file \(no MCAP magic at byte 0\); nothing is readable"):
        open_bag(d)


@pytest.mark.parametrize("files, match", [
    ({}, r"not a rosbag2 bag \(no metadata.yaml and no .mcap file; holds nothing\)"),
    ({"notes.txt": "hi"}, r"not a rosbag2 bag \(no metadata.yaml and no .mcap file; holds notes.txt\)"),
    ({"metadata.yaml": "- [unclosed"}, r"unreadable metadata.yaml"),
    ({"metadata.yaml": "hello: world\n"}, r"not rosbag2 metadata \(no rosbag2_bagfile_information\)"),
    ({"metadata.yaml": "rosbag2_bagfile_information: {storage_identifier: sqlite3, "
                       "relative_file_paths: [x.db3]}\n"}, r"storage 'sqlite3' is not supported"),
    ({"metadata.yaml": "rosbag2_bagfile_information: {storage_identifier: mcap, "
                       "relative_file_paths: [gone.mcap]}\n"}, r"lists gone.mcap, which does not exist"),
], ids=["empty-dir", "other-files", "bad-yaml", "not-rosbag2", "sqlite", "missing-file"])
def test_directory_that_is_not_a_bag(tmp_path, files, match):
    d = tmp_path / "d"
    d.mkdir()
    for name, text in files.items():
        (d / name).write_text(text)
    with pytest.raises(BagError, match=match) as info:
        open_bag(d)
    assert "\n" not in str(info.value)


def test_missing_path_and_wrong_file(tmp_path):
    with pytest.raises(BagError, match=r"no such file or directory"):
        open_bag(tmp_path / "nope")
    (tmp_path / "x.txt").write_text("x")
    with pytest.raises(BagError, match=r"not a bag \(expected a bag directory or an .mcap file\)"):
        open_bag(tmp_path / "x.txt")


def test_mcap_file_path_is_accepted(synthetic_bag):
    bag_dir = synthetic_bag(ticks=3)
    assert len(open_bag(bag_dir / fmt.mcap_file_name(bag_dir)).messages) == 3 * len(tp.TOPICS)


def test_metadata_missing_but_file_complete(synthetic_bag):
    bag_dir = synthetic_bag(ticks=10)
    (bag_dir / "metadata.yaml").unlink()
    with pytest.raises(BagError, match=r"metadata.yaml is missing .*complete with 70 messages.*"
                                       r"pneumatic recover"):
        open_bag(bag_dir)


def test_metadata_that_disagrees_with_the_file(synthetic_bag):
    bag_dir = synthetic_bag(ticks=10)
    meta = bag_dir / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    doc["rosbag2_bagfile_information"]["topics_with_message_count"][0]["message_count"] = 11
    meta.write_text(yaml.safe_dump(doc))
    with pytest.raises(BagError, match=r"metadata.yaml lists 11 messages on /rt/measurement, "
                                       r"the MCAP file holds 10"):
        open_bag(bag_dir)


def test_bag_without_project_topics(tmp_path):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    spec = fmt.TopicSpec(name="/chatter", type_name="std_msgs/msg/String")
    with BagWriter(tmp_path / "chat", [spec], threaded=False) as w:
        w.write(0, 1, 1, serialize_message(String(data="hello")))
    with pytest.raises(BagError, match=r"no pneumatic_control topics in this bag \(found: "
                                       r"/chatter \[std_msgs/msg/String\]\)"):
        open_bag(tmp_path / "chat")
    assert len(open_bag(tmp_path / "chat", require_project_topics=False).messages) == 1


def test_contract_name_with_wrong_type_is_not_a_project_topic(tmp_path):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    spec = fmt.TopicSpec(name="/measurement", type_name="std_msgs/msg/String")
    with BagWriter(tmp_path / "wrong", [spec], threaded=False) as w:
        w.write(0, 1, 1, serialize_message(String(data="x")))
    with pytest.raises(BagError, match=r"no pneumatic_control topics"):
        open_bag(tmp_path / "wrong")


def test_writer_never_overwrites_without_force(synthetic_bag, tmp_path):
    bag_dir = synthetic_bag(ticks=5)
    before = {p.name: p.read_bytes() for p in bag_dir.iterdir()}
    spec = fmt.TopicSpec(name="/rt/measurement", type_name=tp.MEASUREMENT.type_name)
    with pytest.raises(UsageError, match=r"exists; not overwriting it \(pass --force"):
        BagWriter(bag_dir, [spec])
    assert {p.name: p.read_bytes() for p in bag_dir.iterdir()} == before
    (bag_dir / "my_notes.txt").write_text("keep me")
    with pytest.raises(UsageError, match=r"holds files that are not part of a bag \(my_notes.txt\)"):
        BagWriter(bag_dir, [spec], force=True)
    assert (bag_dir / "my_notes.txt").read_text() == "keep me"
    (bag_dir / "my_notes.txt").unlink()
    with BagWriter(bag_dir, [spec], force=True, threaded=False):
        pass
    assert open_bag(bag_dir, require_project_topics=False).messages == []
    f = tmp_path / "plainfile"
    f.write_text("x")
    with pytest.raises(UsageError, match=r"exists and is not a bag directory"):
        BagWriter(f, [spec], force=True)
    with pytest.raises(UsageError, match=r"parent directory does not exist"):
        BagWriter(tmp_path / "no" / "such", [spec])


def test_copy_of_a_bag_directory_is_still_readable(synthetic_bag, tmp_path):
    """metadata.yaml names the file relative to the directory, so a renamed copy reads."""
    bag_dir = synthetic_bag(ticks=5)
    copy = tmp_path / "renamed"
    shutil.copytree(bag_dir, copy)
    assert len(open_bag(copy).messages) == 35


# --- pinned after mutation testing (bench/mutate.py) ----------------------------------------------
def test_two_namespaces_need_a_choice(synthetic_bag, tmp_path):
    """A bag with the topics of two graphs: naming none of them is an error that lists both."""
    from pneumatic_control.bag import format as fmt
    from pneumatic_control.bag.writer import BagWriter

    specs = [fmt.TopicSpec(name=f"{ns}/measurement", type_name=tp.MEASUREMENT.type_name,
                           qos=(fmt.qos_dict(depth=10),)) for ns in ("/cyl_a", "/cyl_b")]
    with BagWriter(tmp_path / "two", specs, threaded=False):
        pass
    bag = open_bag(tmp_path / "two")
    assert bag.namespaces() == ["/cyl_a", "/cyl_b"]
    with pytest.raises(BagError, match=r"several namespaces \(/cyl_a, /cyl_b\); choose one"):
        bag.contract_topics()
    assert bag.contract_topics("/cyl_b") == {"measurement": "/cyl_b/measurement"}
    assert bag.start_ns == 0 and bag.end_ns == 0 and bag.duration == 0.0  # empty


def test_unknown_field_is_named(synthetic_bag):
    s = open_bag(synthetic_bag(ticks=3)).samples("measurement")
    with pytest.raises(BagError, match=r"measurement: no field 'speed' \(fields: position"):
        s.column("speed")


@pytest.mark.parametrize("files", [[], ["a.mcap", "b.mcap"]])
def test_metadata_must_list_one_storage_file(synthetic_bag, files):
    bag_dir = synthetic_bag(ticks=3)
    meta = bag_dir / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    doc["rosbag2_bagfile_information"]["relative_file_paths"] = files
    meta.write_text(yaml.safe_dump(doc))
    with pytest.raises(BagError, match=rf"{len(files)} storage files listed in metadata.yaml"):
        open_bag(bag_dir)


def test_truncated_record_says_how_many_bytes_are_left(synthetic_bag):
    bag_dir = synthetic_bag(ticks=50)
    f = next(bag_dir.glob("*.mcap"))
    data = f.read_bytes()
    f.write_bytes(data[:len(data) // 2])
    problem = scan_mcap(f).problem
    m = __import__("re").search(r"record at byte (\d+) needs (\d+) bytes, the file ends (\d+) bytes later", problem)
    assert m, problem
    offset, need, left = map(int, m.groups())
    assert left == len(data) // 2 - offset - 9 and need > left
