"""The recorder as a real subprocess against a real 200 Hz publisher (rclpy + Fast DDS)."""
from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest
import yaml

from pneumatic_control.bag import format as fmt
from pneumatic_control.bag.reader import open_bag, scan_mcap
from pneumatic_control.bag.recover import recover_bag
from pneumatic_control.errors import BagError
from pneumatic_msgs_py import topics as tp

from bagtest_helpers import read_with_mcap, read_with_rosbags

pytestmark = pytest.mark.ros

NS = "/rt"


def _bag_topic(name: str) -> str:
    return f"{NS}/{name}"


def test_round_trip_every_message_decodes_with_two_readers(recorded_bag):
    bag_dir, published = recorded_bag
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["version"] == 9
    mcap_file = bag_dir / meta["relative_file_paths"][0]

    by_rosbags = read_with_rosbags(bag_dir)
    by_mcap = read_with_mcap(mcap_file)
    for name, n in published.counts.items():
        topic = _bag_topic(name)
        assert len(by_rosbags[topic]) == len(by_mcap[topic])
        log_times = [t for t, _ in by_rosbags[topic]]
        assert log_times == sorted(log_times)
        window = [m for m in by_mcap[topic] if m[2].position[0] >= 0.0]
        assert len(window) == n, topic  # no message lost at 200 Hz
        assert sum(m.position[0] >= 0.0 for _, m in by_rosbags[topic]) == n, topic
        pub_times = [p for _, p, _ in window]
        assert pub_times == published.stamps[name]  # publish time = header stamp, in order
        for (_, _, msg), stamp in zip(window, published.stamps[name]):
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp
        first = by_rosbags[topic][0][1]
        if tp.TOPICS_BY_NAME[name].row is not None:
            assert tuple(first.name) == tp.TOPICS_BY_NAME[name].fields
    entries = {e["topic_metadata"]["name"]: e["message_count"] for e in meta["topics_with_message_count"]}
    assert entries == {t: len(m) for t, m in by_rosbags.items()}
    assert meta["custom_data"]["pneumatic_control.case"] == "1"


def test_bag_is_rosbag2_mcap_with_chunk_crcs_and_type_hashes(recorded_bag):
    bag_dir, _ = recorded_bag
    bag = open_bag(bag_dir)
    scan = bag.scan
    assert scan.complete and not scan.damaged and scan.profile == "ros2"
    assert scan.chunks >= 1 and scan.chunks_without_crc == 0
    import sys  # the JointState type hash ROS itself ships (wheels install share/ into the venv)
    hashes = json.loads((Path(sys.prefix) / "share" / "sensor_msgs" / "msg"
                         / "JointState.json").read_text())["type_hashes"]
    ros_hash = next(h["hash_string"] for h in hashes if h["type_name"] == "sensor_msgs/msg/JointState")
    for ch in scan.channels.values():
        assert ch.metadata["topic_type_hash"] == ros_hash
        qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
        assert qos[0]["reliability"] == "reliable"
    assert {s.encoding for s in scan.schemas.values()} == {"ros2msg"}
    assert bag.run_info["namespace"] == NS and bag.run_info["controller"] == "bsmc"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_closes_bag_completely(tmp_path, start_recorder, contract_publisher, count_window,
                                      sig):
    out = tmp_path / "sig"
    rec = start_recorder(out)
    pub = contract_publisher(NS, topics=["measurement", "valve_command"])
    pub.wait_matched()
    report = pub.publish(100)
    assert report.acked
    rec.signal(sig)
    rc, err = rec.finish()
    assert rc == 0, err
    assert rec.stdout[-1].startswith("recorded ") and " on 2 topics" in rec.stdout[-1]
    bag = open_bag(out)  # raises unless summary, index, footer and metadata.yaml are all there
    assert bag.scan.complete
    assert count_window(out) == {"measurement": 100, "valve_command": 100, "plant/truth": 0,
                                 "plant/timing": 0, "estimate": 0, "reference": 0,
                                 "controller/diagnostics": 0}


def test_a_writer_that_matches_the_recorder_late_still_gets_every_sample_in(
        tmp_path, start_recorder, contract_publisher, count_window):
    """The race of a graph start: the recorder exists, the writer publishes before it has matched
    the recorder's reader (DDS matches each side on its own discovery message). A volatile writer
    never resends those; the contract's transient-local writer does."""
    out = tmp_path / "late"
    rec = start_recorder(out, "--topics", "measurement", "valve_command", "--expect-messages", "40")
    pub = contract_publisher(NS, topics=["measurement", "valve_command"])
    unmatched = [n for n, (_, p) in pub.pubs.items() if p.get_subscription_count() == 0]
    report = pub.publish(40, warmup=0)  # at once: 0.2 s, from before any match
    assert unmatched == ["measurement", "valve_command"]  # the first samples went out unmatched
    assert rec.wait_line("received ") == "received 40 messages on every topic"
    rec.signal(signal.SIGINT)
    rc, err = rec.finish()
    assert rc == 0, err
    assert report.acked and rec.stdout[-1].endswith("lost 0"), rec.stdout[-1]
    assert count_window(out) == {"measurement": 40, "valve_command": 40}


def test_history_from_before_the_recorder_started_is_skipped_and_counted(
        tmp_path, start_recorder, contract_publisher):
    pub = contract_publisher(NS, topics=["measurement"])
    early = pub.publish(10, warmup=0)  # kept in the writer's transient-local history
    out = tmp_path / "joined"
    rec = start_recorder(out, "--topics", "measurement", "--expect-messages", "10")
    assert rec.wait_line("matched ") == "matched 1 topics"
    pub.wait_matched()
    late = pub.publish(10, warmup=0)
    rec.wait_line("received ")
    rec.signal(signal.SIGINT)
    rc, err = rec.finish()
    assert rc == 0, err
    assert rec.stdout[-1].endswith("10 messages from before the recording skipped"), rec.stdout[-1]
    stamps = open_bag(out).samples("measurement", NS).stamp_ns.tolist()
    assert stamps == late.stamps["measurement"] and not set(stamps) & set(early.stamps["measurement"])


def _wait_for_messages_on_disk(mcap_file: Path, n: int, timeout: float = 20.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = len(scan_mcap(mcap_file).messages)
        if got >= n:
            return got
        time.sleep(0.05)
    return len(scan_mcap(mcap_file).messages)


def test_sigkill_keeps_finished_chunks_and_recover_rebuilds(tmp_path, start_recorder,
                                                            contract_publisher, count_window):
    out = tmp_path / "killed"
    rec = start_recorder(out, "--chunk-interval", "0.2", "--meta", "case=1")
    pub = contract_publisher(NS)
    pub.wait_matched()
    report = pub.publish(200)
    assert report.acked
    total = sum(report.counts.values()) + 7 * 40  # + warm-up ticks
    mcap_file = out / fmt.mcap_file_name(out)
    total = _wait_for_messages_on_disk(mcap_file, total)
    rec.signal(signal.SIGKILL)
    rec.finish()
    assert not (out / "metadata.yaml").exists()
    with pytest.raises(BagError, match=rf"without a footer.*readable: {total} messages on 7 topics"
                                       r".*pneumatic recover"):
        open_bag(out)
    rep = recover_bag(out)
    assert rep.messages == total and rep.output == tmp_path / "killed.recovered"
    bag = open_bag(rep.output)
    assert bag.scan.complete and bag.run_info["case"] == "1"
    assert count_window(rep.output) == report.counts  # the whole window survived the SIGKILL
    assert len(read_with_mcap(bag.mcap_path)[_bag_topic("measurement")]) == total // 7
    assert mcap_file.stat().st_size > 0 and (out / mcap_file.name).exists()  # original untouched


def test_sigkill_mid_recording_loses_at_most_the_open_chunk(tmp_path, start_recorder,
                                                             contract_publisher):
    out = tmp_path / "mid"
    rec = start_recorder(out, "--chunk-interval", "0.2")
    pub = contract_publisher(NS, topics=["measurement"])
    pub.wait_matched()
    pub.publish(200, warmup=0)  # 1 s
    rec.signal(signal.SIGKILL)  # while the last chunk may still be open
    rec.finish()
    scan = scan_mcap(out / fmt.mcap_file_name(out))
    assert scan.problem and "truncated" in scan.problem
    assert 100 <= len(scan.messages) <= 200  # at most the open chunk (~0.2 s) is lost
    rep = recover_bag(out, in_place=True)
    assert rep.messages == len(scan.messages)
    assert open_bag(out).counts[_bag_topic("measurement")] == rep.messages
    assert (out / (fmt.mcap_file_name(out) + ".damaged")).exists()


def test_topic_filter_records_only_named_topics(tmp_path, start_recorder, contract_publisher):
    out = tmp_path / "filtered"
    rec = start_recorder(out, "--topics", "measurement", "reference")
    pub = contract_publisher(NS, topics=["measurement", "reference"])
    pub.wait_matched()
    assert pub.publish(50).acked
    rec.signal(signal.SIGINT)
    assert rec.finish()[0] == 0
    bag = open_bag(out)
    assert sorted(bag.topics) == [_bag_topic("measurement"), _bag_topic("reference")]


@pytest.mark.parametrize("args, match, status", [
    (["--topics", "nope"], r"unknown topic 'nope'", 2),
    (["--duration", "-1"], r"--duration must be > 0 s", 2),
    (["--meta", "novalue"], r"--meta expects KEY=VALUE", 2),
    (["--chunk-interval", "0"], r"--chunk-interval must be in", 2),
])
def test_recorder_usage_errors(tmp_path, tool, args, match, status):
    import re
    pr = tool("pneumatic_control.bag.recorder", tmp_path / "x", *args)
    rc, err = pr.finish()
    assert rc == status
    assert len(err.strip().splitlines()) == 1 and re.search(match, err), err
    assert not (tmp_path / "x").exists()


def test_recorder_never_overwrites_without_force(recorded_bag, tool):
    bag_dir, _ = recorded_bag
    before = {p.name: p.read_bytes() for p in bag_dir.iterdir()}
    pr = tool("pneumatic_control.bag.recorder", bag_dir)
    rc, err = pr.finish()
    assert rc == 2 and "exists; not overwriting it (pass --force" in err
    assert {p.name: p.read_bytes() for p in bag_dir.iterdir()} == before


def test_pneumatic_record_cli_with_duration(tmp_path, tool, contract_publisher, count_window):
    out = tmp_path / "cli"
    pr = tool("pneumatic_control.cli", "record", out, "--namespace", NS, "--duration", "6",
              "--topics", "measurement", "--meta", "case=1")
    assert pr.wait_line("recording ") == f"recording {out}"
    pub = contract_publisher(NS, topics=["measurement"])
    assert pr.wait_line("matched ") == "matched 1 topics"
    pub.wait_matched()
    assert pub.publish(100, warmup=0).acked
    rc, err = pr.finish()  # stops by itself after --duration
    assert rc == 0, err
    assert count_window(out) == {"measurement": 100}
    assert open_bag(out).run_info["case"] == "1"
