"""BagWriter (pneumatic_control/bag/writer.py), read back by the independent ``mcap`` reader and
a YAML parser: every record, option and failure mode (mutation testing found most unpinned)."""
from __future__ import annotations

import time
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from pneumatic_control.bag import format as fmt
from pneumatic_control.bag.reader import open_bag, scan_mcap
from pneumatic_control.bag.writer import BagWriter
from pneumatic_control.errors import BagError
from pneumatic_msgs_py import topics as tp

MEAS = fmt.TopicSpec(name="/rt/measurement", type_name=tp.MEASUREMENT.type_name,
                     qos=(fmt.qos_dict(depth=10),))
STATE = fmt.TopicSpec(name="/rt/estimate", type_name=tp.ESTIMATE.type_name,
                      qos=(fmt.qos_dict(depth=7, reliable=False),))
CHAT = fmt.TopicSpec(name="/chatter", type_name="std_msgs/msg/String")


def _cdr(topic, k: int, stamp: int) -> bytes:
    from rclpy.serialization import serialize_message
    return serialize_message(tp.encode(topic, [k + 0.25 * j for j in range(len(topic.fields))], stamp))


#: (topic index, log time ns, publish time ns): log times deliberately out of order
ROWS = [(0, 1_000, 900), (1, 1_005, 1_001), (0, 995, 990), (1, 3_000, 2_999), (0, 2_000, 1_999)]


def _write(w: BagWriter) -> list[bytes]:
    data = []
    for k, (i, log, pub) in enumerate(ROWS):
        data.append(_cdr((tp.MEASUREMENT, tp.ESTIMATE)[i], k, pub))
        w.write(i, log, pub, data[-1])
    return data


def _records(mcap: Path) -> list[tuple[str, int, int, int, bytes]]:
    with open(mcap, "rb") as f:
        return [(c.topic, m.sequence, m.log_time, m.publish_time, m.data)
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def _metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


@pytest.mark.parametrize("threaded", [True, False])
def test_messages_read_back_exactly(tmp_path, threaded):
    with BagWriter(tmp_path / "b", [MEAS, STATE], threaded=threaded) as w:
        data = _write(w)
    got = _records(tmp_path / "b" / "b_0.mcap")
    want = [((MEAS, STATE)[i].name, seq, log, pub, d)
            for (i, log, pub), d, seq in zip(ROWS, data, (0, 0, 1, 1, 2))]
    assert got == want
    assert w.counts == [3, 2] and w.message_count == 5
    assert (w.start_ns, w.end_ns) == (995, 3_000)


def test_metadata_yaml_counts_times_and_topics(tmp_path):
    with BagWriter(tmp_path / "b", [MEAS, STATE], run_info={"case": "2", "seed": 3}) as w:
        _write(w)
    info = _metadata(tmp_path / "b")
    assert info["message_count"] == 5 and info["relative_file_paths"] == ["b_0.mcap"]
    assert info["starting_time"]["nanoseconds_since_epoch"] == 995
    assert info["duration"]["nanoseconds"] == 3_000 - 995  # first and last log time, not written
    assert [(e["topic_metadata"]["name"], e["message_count"]) for e in info["topics_with_message_count"]] \
        == [("/rt/measurement", 3), ("/rt/estimate", 2)]
    assert info["topics_with_message_count"][1]["topic_metadata"]["offered_qos_profiles"][0]["depth"] == 7
    assert info["custom_data"] == {"pneumatic_control.case": "2", "pneumatic_control.seed": "3"}


def test_mcap_header_schemas_channels_and_run_info(tmp_path):
    """One schema per message type (two topics of one type share it), channel metadata as
    rosbag2 writes it, the run description as the first metadata record."""
    meas2 = fmt.TopicSpec(name="/other/measurement", type_name=tp.MEASUREMENT.type_name)
    with BagWriter(tmp_path / "b", [MEAS, meas2, CHAT], run_info={"case": "1"}, threaded=False) as w:
        w.write(1, 10, 10, _cdr(tp.MEASUREMENT, 0, 10))
    with open(tmp_path / "b" / "b_0.mcap", "rb") as f:
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
        meta = list(reader.iter_metadata())
    assert (header.profile, header.library) == ("ros2", "pneumatic_control")
    assert sorted(s.name for s in summary.schemas.values()) == sorted(
        [tp.MEASUREMENT.type_name, "std_msgs/msg/String"])
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    chans = sorted(summary.channels.values(), key=lambda c: c.id)
    assert [c.topic for c in chans] == ["/rt/measurement", "/other/measurement", "/chatter"]
    assert chans[0].schema_id == chans[1].schema_id != chans[2].schema_id
    assert {c.message_encoding for c in chans} == {"cdr"}
    assert chans[0].metadata["topic_type_hash"] == MEAS.resolved()[1]
    assert yaml.safe_load(chans[0].metadata["offered_qos_profiles"])[0]["depth"] == 10
    assert meta[0].name == fmt.RUN_INFO_NAME and meta[0].metadata == {"case": "1"}
    assert meta[-1].name == fmt.ROSBAG2_METADATA_NAME
    assert yaml.safe_load(meta[-1].metadata["serialized_metadata"])["message_count"] == 1
    assert summary.statistics.message_count == 1


def test_no_run_info_no_record(tmp_path):
    with BagWriter(tmp_path / "b", [MEAS], threaded=False) as w:
        w.write(0, 1, 1, _cdr(tp.MEASUREMENT, 0, 1))
    with open(tmp_path / "b" / "b_0.mcap", "rb") as f:
        names = [m.name for m in make_reader(f).iter_metadata()]
    assert names == [fmt.ROSBAG2_METADATA_NAME]
    assert _metadata(tmp_path / "b")["custom_data"] is None


@pytest.mark.parametrize("logs, start, duration", [((0, 0), 0, 0), ((0, 5), 0, 5)])
def test_log_time_zero(tmp_path, logs, start, duration):
    """Log time 0 ns is a time like any other (simulated time starts there)."""
    with BagWriter(tmp_path / "b", [MEAS], threaded=False) as w:
        for k, log in enumerate(logs):
            w.write(0, log, log, _cdr(tp.MEASUREMENT, k, log))
    info = _metadata(tmp_path / "b")
    assert info["starting_time"]["nanoseconds_since_epoch"] == start
    assert info["duration"]["nanoseconds"] == duration


def test_documented_defaults():
    """chunk_interval 0.5 s, chunk_size 512 KiB, zstd, threaded (docs/BAGS.md)."""
    import inspect
    params = inspect.signature(BagWriter).parameters
    assert {k: params[k].default for k in ("chunk_interval", "chunk_size", "compression", "threaded")} \
        == {"chunk_interval": 0.5, "chunk_size": 512 * 1024, "compression": "zstd", "threaded": True}


def test_close_waits_for_every_queued_message(tmp_path):
    with BagWriter(tmp_path / "b", [MEAS]) as w:
        data = _cdr(tp.MEASUREMENT, 0, 1)
        for k in range(20_000):
            w.write(0, k + 1, k + 1, data)
    assert w.message_count == 20_000
    assert _metadata(tmp_path / "b")["message_count"] == 20_000
    assert len(_records(tmp_path / "b" / "b_0.mcap")) == 20_000


def test_a_program_that_forgets_close_still_exits(tmp_path):
    """The writer thread is a daemon: a tool that dies without close() does not hang at exit."""
    import subprocess
    import sys
    code = ("import sys; from pneumatic_control.bag import format as fmt; "
            "from pneumatic_control.bag.writer import BagWriter; "
            "w = BagWriter(sys.argv[1], [fmt.TopicSpec(name='/m', type_name='std_msgs/msg/String')]); "
            "w.write(0, 1, 1, b'x')")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "b")], timeout=30,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_empty_bag(tmp_path):
    with BagWriter(tmp_path / "b", [MEAS]) as w:
        pass
    info = _metadata(tmp_path / "b")
    assert info["message_count"] == 0 and info["starting_time"]["nanoseconds_since_epoch"] == 0
    assert (w.start_ns, w.end_ns) == (None, None)
    assert _records(tmp_path / "b" / "b_0.mcap") == []


@pytest.mark.parametrize("compression, name", [("zstd", "zstd"), ("lz4", "lz4"), ("none", "")])
def test_chunk_compression(tmp_path, compression, name):
    with BagWriter(tmp_path / "b", [MEAS], compression=compression, threaded=False) as w:
        for k in range(50):
            w.write(0, k + 1, k + 1, _cdr(tp.MEASUREMENT, k, k + 1))
    with open(tmp_path / "b" / "b_0.mcap", "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert chunks and {c.compression for c in chunks} == {name}
    assert len(_records(tmp_path / "b" / "b_0.mcap")) == 50


def test_chunk_size_splits_chunks(tmp_path):
    with BagWriter(tmp_path / "b", [MEAS], chunk_size=1024, threaded=False) as w:
        for k in range(100):
            w.write(0, k + 1, k + 1, _cdr(tp.MEASUREMENT, k, k + 1))
    assert scan_mcap(tmp_path / "b" / "b_0.mcap").chunks >= 5


def test_mcap_name(tmp_path):
    with BagWriter(tmp_path / "b", [MEAS], mcap_name="x.mcap", threaded=False):
        pass
    assert (tmp_path / "b" / "x.mcap").is_file()
    assert _metadata(tmp_path / "b")["relative_file_paths"] == ["x.mcap"]


def _flushed_chunks(mcap: Path) -> int:
    return scan_mcap(mcap, with_messages=False).chunks


@pytest.mark.parametrize("threaded", [True, False])
def test_chunk_written_out_within_the_interval(tmp_path, threaded):
    """A killed recorder loses at most the last ``chunk_interval``: the open chunk reaches the file
    without close() (threaded: by the writer thread even with no new message; inline: at the
    next write after the interval)."""
    w = BagWriter(tmp_path / "b", [MEAS], chunk_interval=0.05, threaded=threaded)
    mcap = w.mcap_path
    w.write(0, 1, 1, _cdr(tp.MEASUREMENT, 0, 1))
    deadline = time.monotonic() + 10.0
    while _flushed_chunks(mcap) == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
        if not threaded:
            w.write(0, 2, 2, _cdr(tp.MEASUREMENT, 1, 2))
    assert _flushed_chunks(mcap) >= 1
    w.abort()
    assert not (tmp_path / "b" / "metadata.yaml").exists()
    assert len(scan_mcap(mcap).messages) >= 1


def test_no_chunk_before_the_interval(tmp_path):
    w = BagWriter(tmp_path / "b", [MEAS], chunk_interval=60.0, threaded=False)
    for k in range(20):
        w.write(0, k + 1, k + 1, _cdr(tp.MEASUREMENT, k, k + 1))
    assert _flushed_chunks(w.mcap_path) == 0
    w.close()
    assert _flushed_chunks(w.mcap_path) == 1


def test_close_twice_and_abort_after_close(tmp_path):
    w = BagWriter(tmp_path / "b", [MEAS])
    w.write(0, 1, 1, _cdr(tp.MEASUREMENT, 0, 1))
    assert w.close() == tmp_path / "b" == w.close()
    w.abort()
    assert len(open_bag(tmp_path / "b", require_project_topics=False).messages) == 1


def test_abort_twice_then_close_is_a_no_op(tmp_path):
    w = BagWriter(tmp_path / "b", [MEAS])
    w.abort()
    w.abort()
    assert w.close() == tmp_path / "b"
    assert not (tmp_path / "b" / "metadata.yaml").exists()


@pytest.mark.parametrize("exc, closed", [(RuntimeError, False), (KeyboardInterrupt, True)])
def test_context_manager_closes_on_ctrl_c_aborts_on_error(tmp_path, exc, closed):
    with pytest.raises(exc):
        with BagWriter(tmp_path / "b", [MEAS], chunk_interval=60.0) as w:
            w.write(0, 1, 1, _cdr(tp.MEASUREMENT, 0, 1))
            raise exc()
    assert (tmp_path / "b" / "metadata.yaml").exists() is closed
    scan = scan_mcap(tmp_path / "b" / "b_0.mcap")
    assert scan.complete is closed and len(scan.messages) == (1 if closed else 0)


def test_writer_thread_failure_is_raised_by_close(tmp_path):
    w = BagWriter(tmp_path / "b", [MEAS])
    w.write(0, 1, 1, _cdr(tp.MEASUREMENT, 0, 1))
    w.write(5, 2, 2, b"\0")  # no topic 5: the thread fails
    with pytest.raises(BagError, match=r"b_0\.mcap: writing failed: list index out of range"):
        w.close()
    assert not (tmp_path / "b" / "metadata.yaml").exists()


@pytest.mark.parametrize("kw, match", [
    ({"chunk_interval": 0.0}, r"chunk_interval must be > 0 s, got 0\.0"),
    ({"chunk_interval": -1.0}, r"chunk_interval must be > 0 s"),
    ({"compression": "gzip"}, r"compression must be zstd, lz4 or none, got 'gzip'"),
    ({"topics": [MEAS, MEAS]}, r"duplicate topics in \['/rt/measurement', '/rt/measurement'\]"),
])
def test_refusals_touch_nothing(tmp_path, kw, match):
    topics = kw.pop("topics", [MEAS])
    with pytest.raises(ValueError, match=match):
        BagWriter(tmp_path / "b", topics, **kw)
    assert not (tmp_path / "b").exists()


def test_keyword_only_options(tmp_path):
    with pytest.raises(TypeError):
        BagWriter(tmp_path / "b", [MEAS], True)  # type: ignore[misc]


def test_abort_stops_the_writer_thread(tmp_path):
    w = BagWriter(tmp_path / "b", [MEAS])
    w.write(0, 1, 1, _cdr(tp.MEASUREMENT, 0, 1))
    w.abort()
    assert not w._thread.is_alive()


def test_idle_writer_thread_sleeps_and_flushes_on_time(tmp_path):
    """Idle, the writer thread waits on its queue (it does not spin) and writes the open chunk out
    when the interval has passed: within 0.7 s for an interval of 0.05 s (a generous bound; a
    thread that waited 1 s at least would miss it). CPU time of that thread alone."""
    data = _cdr(tp.MEASUREMENT, 0, 1)
    w = BagWriter(tmp_path / "b", [MEAS], chunk_interval=0.05)
    w.write(0, 1, 1, data)  # at once: the chunk is written out by the idle thread, not at this write
    clock = time.pthread_getcpuclockid(w._thread.ident)
    cpu0, t0 = time.clock_gettime(clock), time.monotonic()
    while _flushed_chunks(w.mcap_path) == 0 and time.monotonic() - t0 < 10.0:
        time.sleep(0.005)
    flushed_after = time.monotonic() - t0
    time.sleep(0.5)
    cpu = time.clock_gettime(clock) - cpu0
    w.close()
    assert flushed_after < 0.7, flushed_after
    assert cpu < 0.2, f"writer thread used {cpu:.3f} s of CPU in {time.monotonic() - t0:.2f} s idle"
