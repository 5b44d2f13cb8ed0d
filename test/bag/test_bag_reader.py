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


@pytest.mark.parametrize("listed", [11, 9])
def test_metadata_that_disagrees_with_the_file(synthetic_bag, listed):
    bag_dir = synthetic_bag(ticks=10)
    meta = bag_dir / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    doc["rosbag2_bagfile_information"]["topics_with_message_count"][0]["message_count"] = listed
    meta.write_text(yaml.safe_dump(doc))
    with pytest.raises(BagError, match=rf"metadata.yaml lists {listed} messages on /rt/measurement, "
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


# --- reader survivors of the mutation run (bench/mutate.py --only bag_reader) -------------------
def test_times_and_the_readable_summary(synthetic_bag):
    """400 samples at 200 Hz: first and last log time, 1.995 s; the summary says so."""
    bag = open_bag(synthetic_bag(ticks=400))
    t0 = 1_700_000_000_000_000_000
    assert (bag.start_ns, bag.end_ns) == (t0, t0 + 399 * 5_000_000) and bag.duration == 1.995
    assert f"{(bag.end_ns - bag.start_ns) / 1e9:.2f} s of recording" in bag.scan.readable()
    assert bag.scan.complete and bag.scan.problem is None and bag.scan.chunks >= 1
    assert bag.scan.chunks_without_crc == 0


def test_readable_summary_of_a_cut_file_names_its_seconds(synthetic_bag):
    bag_dir = synthetic_bag(ticks=2000)  # 10 s
    f = bag_dir / fmt.mcap_file_name(bag_dir)
    _cut(f, lambda n: n // 2)
    scan = scan_mcap(f)
    t = [m.log_time for m in scan.messages]
    assert scan.readable().endswith(f"({(max(t) - min(t)) / 1e9:.2f} s of recording)")
    assert 1.0 < (max(t) - min(t)) / 1e9 < 9.0 and not scan.complete


def test_scan_of_an_empty_file_and_of_the_magic_only(tmp_path):
    f = tmp_path / "e.mcap"
    f.write_bytes(b"")
    s = scan_mcap(f)
    assert (s.chunks, s.good_until, s.complete) == (0, 0, False)
    f.write_bytes(b"\x89MCAP0\r\n")
    s = scan_mcap(f)
    assert (s.chunks, s.good_until, s.complete) == (0, 8, False)
    assert s.problem == "file ends at byte 8 without a footer (truncated)"


def test_scan_without_messages_keeps_channels(synthetic_bag):
    bag_dir = synthetic_bag(ticks=5)
    s = scan_mcap(bag_dir / fmt.mcap_file_name(bag_dir), with_messages=False)
    assert s.messages == [] and len(s.channels) == len(tp.TOPICS) and s.complete


def _string_mcap(path, n: int, size: int, **writer_options):
    """An MCAP file written by the ``mcap`` library itself: ``n`` messages of ``size`` bytes."""
    from mcap.writer import Writer
    with open(path, "wb") as fh:
        w = Writer(fh, **writer_options)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        for k in range(n):
            w.add_message(cid, k + 1, b"\0\1\0\0" + bytes(size), k + 1)
        w.finish()
    return path


def test_chunks_without_crc_are_counted(tmp_path):
    f = _string_mcap(tmp_path / "nocrc.mcap", 20, 40, chunk_size=256, enable_crcs=False)
    s = scan_mcap(f)
    assert s.complete and s.chunks >= 2 and s.chunks_without_crc == s.chunks and len(s.messages) == 20


def test_a_record_with_an_unknown_private_opcode_is_skipped_a_reserved_one_is_corrupt(synthetic_bag):
    """Opcodes >= 0x80 are user extensions (skipped), unknown ones below 0x80 are corruption."""
    bag_dir = synthetic_bag(ticks=5)
    f = bag_dir / fmt.mcap_file_name(bag_dir)
    data = f.read_bytes()
    for op, ok in ((0x80, True), (0x81, True), (0x7F, False), (0x00, False)):
        rec = struct.pack("<BQ", op, 3) + b"abc"
        f.write_bytes(data[:8] + rec + data[8:])
        s = scan_mcap(f)
        if ok:
            assert s.complete and s.problem is None and len(s.messages) == 5 * len(tp.TOPICS)
        else:
            assert s.problem == f"corrupt record at byte 8 (invalid opcode 0x{op:02x})"


def test_record_that_ends_exactly_at_the_end_of_the_file(tmp_path):
    """A record whose body fills the file exactly is read (the file then lacks its footer)."""
    f = tmp_path / "t.mcap"
    f.write_bytes(b"\x89MCAP0\r\n" + struct.pack("<BQ", 0x80, 4) + b"abcd")
    s = scan_mcap(f)
    assert s.good_until == 8 + 9 + 4 and s.problem == f"file ends at byte {8 + 13} without a footer (truncated)"
    f.write_bytes(b"\x89MCAP0\r\n" + struct.pack("<BQ", 0x80, 5) + b"abcd")
    assert scan_mcap(f).problem == "truncated: record at byte 8 needs 5 bytes, the file ends 4 bytes later"


def test_footer_without_the_closing_magic_names_the_footers_byte(synthetic_bag):
    bag_dir = synthetic_bag(ticks=5)
    f = bag_dir / fmt.mcap_file_name(bag_dir)
    data = f.read_bytes()
    f.write_bytes(data[:-8] + b"XXXXXXXX")
    s = scan_mcap(f)
    footer_at = len(data) - 8 - (9 + 20)  # footer record: 9 bytes of header, 20 of body
    assert s.problem == f"footer at byte {footer_at} is not followed by the closing magic"
    assert not s.complete


def test_two_mcap_files_and_no_metadata(synthetic_bag):
    bag_dir = synthetic_bag(ticks=3)
    (bag_dir / "metadata.yaml").unlink()
    shutil.copy(bag_dir / fmt.mcap_file_name(bag_dir), bag_dir / "other.mcap")
    with pytest.raises(BagError, match=r"no metadata.yaml and 2 .mcap files; cannot tell which is the bag"):
        open_bag(bag_dir)


def test_not_a_bag_lists_four_entries(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    for name in "abcdef":
        (d / f"{name}.txt").write_text("x")
    with pytest.raises(BagError, match=r"holds a.txt, b.txt, c.txt, d.txt\)$"):
        open_bag(d)


def test_open_bag_options_are_keyword_only(synthetic_bag):
    with pytest.raises(TypeError):
        open_bag(synthetic_bag(ticks=2), False)  # type: ignore[misc]


def test_metadata_listing_a_topic_the_file_lacks(synthetic_bag):
    """A topic listed with 0 messages and absent from the file agrees; listed with 1 it does not."""
    bag_dir = synthetic_bag(ticks=3)
    meta = bag_dir / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    entry = {"topic_metadata": {"name": "/rt/ghost", "type": "std_msgs/msg/String"}, "message_count": 0}
    doc["rosbag2_bagfile_information"]["topics_with_message_count"].append(entry)
    meta.write_text(yaml.safe_dump(doc))
    open_bag(bag_dir)
    entry["message_count"] = 1
    meta.write_text(yaml.safe_dump(doc))
    with pytest.raises(BagError, match=r"lists 1 messages on /rt/ghost, the MCAP file holds 0"):
        open_bag(bag_dir)
    entry["message_count"] = "many"
    meta.write_text(yaml.safe_dump(doc))
    with pytest.raises(BagError, match=r"malformed topics_with_message_count entry"):
        open_bag(bag_dir)


MAGIC = b"\x89MCAP0\r\n"


def test_cut_inside_a_record_header(tmp_path):
    f = tmp_path / "h.mcap"
    f.write_bytes(MAGIC + b"\x01\x02\x03\x04\x05")
    s = scan_mcap(f)
    assert s.problem == "truncated inside a record header at byte 8" and s.good_until == 8


def test_a_record_that_does_not_parse_stops_the_scan(synthetic_bag):
    """A schema record (opcode 0x03) with a 3-byte body: corrupt, and nothing after it is read."""
    bag_dir = synthetic_bag(ticks=5)
    f = bag_dir / fmt.mcap_file_name(bag_dir)
    data = f.read_bytes()
    f.write_bytes(data[:8] + struct.pack("<BQ", 0x03, 3) + b"abc" + data[8:])
    s = scan_mcap(f)
    assert s.problem.startswith("corrupt record at byte 8 (opcode 0x03): ")
    assert not s.complete and s.messages == [] and s.good_until == 8


def test_unchunked_file_messages_are_read(tmp_path):
    s = scan_mcap(_string_mcap(tmp_path / "flat.mcap", 6, 8, use_chunking=False))
    assert s.complete and s.chunks == 0 and [m.log_time for m in s.messages] == [1, 2, 3, 4, 5, 6]


@pytest.mark.parametrize("start", [b"\xffMCAP0\r\n", b"\x00MCAP0\r\n"])
def test_magic_must_be_exact_at_both_ends(synthetic_bag, start):
    bag_dir = synthetic_bag(ticks=5)
    f = bag_dir / fmt.mcap_file_name(bag_dir)
    data = f.read_bytes()
    f.write_bytes(data[:-8] + start)
    assert not scan_mcap(f).complete
    f.write_bytes(start + data[8:])
    assert scan_mcap(f).problem == "not an MCAP file (no MCAP magic at byte 0)"


def test_other_suffixes_and_storages_refused(tmp_path, synthetic_bag):
    (tmp_path / "x.db3").write_text("x")
    with pytest.raises(BagError, match=r"not a bag \(expected a bag directory or an .mcap file\)"):
        open_bag(tmp_path / "x.db3")
    d = tmp_path / "b"
    d.mkdir()
    (d / "metadata.yaml").write_text("rosbag2_bagfile_information: {storage_identifier: bag, "
                                     "relative_file_paths: [x.bag]}\n")
    with pytest.raises(BagError, match=r"storage 'bag' is not supported"):
        open_bag(d)


def test_bag_carries_metadata_qos_and_its_last_log_time(synthetic_bag, tmp_path):
    bag = open_bag(synthetic_bag(ticks=3))
    assert bag.info["storage_identifier"] == "mcap" and bag.info["message_count"] == 3 * len(tp.TOPICS)
    assert bag.topics["/rt/measurement"].qos[0]["depth"] == 10
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    spec = fmt.TopicSpec(name="/chatter", type_name="std_msgs/msg/String")
    with BagWriter(tmp_path / "c", [spec], threaded=False) as w:
        for t in (5, 7, 9):
            w.write(0, t, t, serialize_message(String(data="x")))
    b = open_bag(tmp_path / "c", require_project_topics=False)
    assert (b.start_ns, b.end_ns) == (5, 9)


def test_a_topic_not_in_the_bag_names_what_was_recorded(synthetic_bag):
    bag = open_bag(synthetic_bag(ticks=3, topics=["measurement", "valve_command"]))
    with pytest.raises(BagError, match=r"topic reference is not in the bag \(recorded: measurement, valve_command\)"):
        bag.samples("reference")
