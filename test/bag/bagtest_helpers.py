"""Helpers of the bag tests: paths and two independent bag readers (rosbags; mcap + mcap_ros2)."""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
BAGS = REPO / "bags"


def read_with_rosbags(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """Every message via rosbags (its own MCAP reader and CDR decoder): topic -> (log time, msg)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    out: dict[str, list[tuple[int, object]]] = {}
    with Reader(bag) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, store.deserialize_cdr(raw, conn.msgtype)))
    return out


def read_with_mcap(mcap_file: Path) -> dict[str, list[tuple[int, int, object]]]:
    """Every message via mcap + mcap_ros2's decoder: topic -> (log time, publish time, msg)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list[tuple[int, int, object]]] = {}
    with open(mcap_file, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            out.setdefault(channel.topic, []).append((message.log_time, message.publish_time, decoded))
    return out
