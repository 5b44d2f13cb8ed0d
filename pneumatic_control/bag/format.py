"""What a pneumatic_control bag is on disk: a rosbag2 bag directory with MCAP storage.

Layout (what ``ros2 bag record -s mcap`` writes, Jazzy, metadata version 9)::

    <bag>/
      metadata.yaml          # rosbag2_bagfile_information, written when the bag is closed
      <bag>_0.mcap           # profile "ros2", cdr messages, ros2msg schemas, zstd chunks with CRCs

Channels carry ``offered_qos_profiles`` (YAML) and ``topic_type_hash`` (RIHS01) as rosbag2 does.
Per message, ``log_time`` is the recorder's receive time (system clock, ns since the Unix epoch)
and ``publish_time`` is the message's ``header.stamp`` (ns). The run's description (case,
controller, parameters) is an MCAP metadata record named :data:`RUN_INFO_NAME`, written at the
start of the file so it survives a crash, and repeated in ``metadata.yaml`` ``custom_data`` under
keys prefixed :data:`CUSTOM_DATA_PREFIX`.

This module is pure (no rclpy): names, schemas, QoS dictionaries and the metadata document.
"""
from __future__ import annotations

import functools
import os
import shutil
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import yaml

from pneumatic_control.errors import BagError, UsageError

#: MCAP header profile and message/schema encodings of rosbag2 bags.
PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
#: rosbag2 metadata version written (Jazzy).
METADATA_VERSION = 9
METADATA_FILE = "metadata.yaml"
#: MCAP metadata record holding the run description.
RUN_INFO_NAME = "pneumatic_control.run"
#: Prefix of the run description's keys in ``metadata.yaml`` ``custom_data``.
CUSTOM_DATA_PREFIX = "pneumatic_control."
#: The rosbag2 MCAP plugin's metadata record (a copy of metadata.yaml's document).
ROSBAG2_METADATA_NAME = "rosbag2"

#: Files a bag directory may hold; ``--force`` deletes a directory only if it holds nothing else.
_BAG_FILE_SUFFIXES = (".mcap", ".yaml", ".damaged", ".tmp", ".recovering")

#: ``header.stamp`` of a std_msgs/Header-first message: int32 sec, uint32 nanosec right after
#: the 4-byte CDR encapsulation header (byte 1: 0x01 little endian, 0x00 big endian).
STAMP_LE = struct.Struct("<iI")
STAMP_BE = struct.Struct(">iI")


def stamp_from_cdr(data: bytes | memoryview, default: int) -> int:
    """``header.stamp`` in ns of a serialized message whose first field is a std_msgs/Header.

    Args:
        data: CDR bytes including the 4-byte encapsulation header.
        default: returned when ``data`` is too short to hold a stamp (ns).
    """
    if len(data) < 12:
        return default
    sec, nsec = (STAMP_LE if data[1] & 1 else STAMP_BE).unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


@functools.lru_cache(maxsize=None)
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> tuple[str, str]:
    """``(ros2msg text, RIHS01 hash)`` of a standard message type, e.g. ``sensor_msgs/msg/JointState``.

    The text is the concatenated ``.msg`` definition rosbag2 stores as the MCAP schema (the type
    itself, then each dependency after an ``====`` separator and ``MSG: pkg/Type``).

    Raises:
        BagError: the type is not a standard Jazzy interface.
    """
    store = _typestore()
    try:
        text, _ = store.generate_msgdef(type_name, ros_version=2)
        digest = store.hash_rihs01(type_name)
    except Exception as exc:  # rosbags raises its own TypesysError/KeyError
        raise BagError(f"unknown message type {type_name!r}: {exc}") from None
    return text, digest


def qos_dict(*, depth: int, reliable: bool = True, transient_local: bool = False,
             deadline_s: float = 0.0, lease_s: float = 0.0) -> dict[str, Any]:
    """One QoS profile as rosbag2 v9 metadata writes it (keep last ``depth``; deadline and
    liveliness lease in s, 0 = none). ``ros2 bag play`` offers these profiles: a bag of the 200 Hz
    topics must carry the contract's deadline, or nodes that request one get nothing from it."""
    zero = {"sec": 0, "nsec": 0}

    def dur(s: float) -> dict[str, int]:
        sec, nsec = divmod(int(round(s * 1e9)), 1_000_000_000)
        return {"sec": sec, "nsec": nsec}

    return {
        "history": "keep_last",
        "depth": int(depth),
        "reliability": "reliable" if reliable else "best_effort",
        "durability": "transient_local" if transient_local else "volatile",
        "deadline": dur(deadline_s),
        "lifespan": dict(zero),
        "liveliness": "automatic",
        "liveliness_lease_duration": dur(lease_s),
        "avoid_ros_namespace_conventions": False,
    }


def contract_qos_dict() -> dict[str, Any]:
    """The profile every publisher of a 200 Hz contract topic offers
    (:func:`pneumatic_msgs_py.topics.publisher_qos`: reliable, transient local, keep last
    ``PUBLISHER_DEPTH``, the contract's deadline and liveliness lease), as bag metadata."""
    from pneumatic_msgs_py import topics as tp

    return qos_dict(depth=tp.PUBLISHER_DEPTH, transient_local=True, deadline_s=tp.DEADLINE_S,
                    lease_s=tp.LIVELINESS_LEASE_S)


def qos_yaml(profiles: Sequence[Mapping[str, Any]]) -> str:
    """The ``offered_qos_profiles`` string of an MCAP channel (YAML list)."""
    return yaml.safe_dump([dict(p) for p in profiles], default_flow_style=False, sort_keys=False).strip()


@dataclass(frozen=True)
class TopicSpec:
    """One recorded topic: absolute name, type, offered QoS profiles."""

    name: str  #: absolute topic name, e.g. ``/cyl_a/measurement``
    type_name: str  #: e.g. ``sensor_msgs/msg/JointState``
    qos: tuple[Mapping[str, Any], ...] = ()
    schema_text: str | None = None  #: ros2msg text; from the type when None
    type_hash: str | None = None  #: RIHS01; from the type when None

    def resolved(self) -> tuple[str, str]:
        """``(schema text, type hash)``, filled in from the type where not given."""
        if self.schema_text is not None and self.type_hash is not None:
            return self.schema_text, self.type_hash
        text, digest = message_definition(self.type_name)
        return (self.schema_text or text), (self.type_hash or digest)


def mcap_file_name(bag_dir: Path) -> str:
    """Storage file name inside a bag directory (rosbag2 names the first split ``<bag>_0.mcap``)."""
    return f"{bag_dir.name}_0.mcap"


def build_metadata(*, relative_file: str, topics: Iterable[tuple[TopicSpec, int]], start_ns: int,
                   end_ns: int, custom_data: Mapping[str, str] | None) -> dict[str, Any]:
    """The ``metadata.yaml`` document of a closed bag.

    Args:
        relative_file: MCAP file name inside the bag directory.
        topics: ``(topic, message count)`` pairs.
        start_ns: first log time, ns since the epoch.
        end_ns: last log time, ns since the epoch.
        custom_data: string key/value pairs (``custom_data``), or None.
    """
    entries = []
    total = 0
    for spec, count in topics:
        _, digest = spec.resolved()
        total += int(count)
        entries.append({
            "topic_metadata": {
                "name": spec.name,
                "type": spec.type_name,
                "serialization_format": MESSAGE_ENCODING,
                "offered_qos_profiles": [dict(q) for q in spec.qos],
                "type_description_hash": digest,
            },
            "message_count": int(count),
        })
    if total == 0:
        start_ns = end_ns = 0
    duration = max(0, int(end_ns) - int(start_ns))
    return {"rosbag2_bagfile_information": {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [relative_file],
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": int(start_ns)},
        "message_count": total,
        "topics_with_message_count": entries,
        "compression_format": "",
        "compression_mode": "",
        "files": [{
            "path": relative_file,
            "starting_time": {"nanoseconds_since_epoch": int(start_ns)},
            "duration": {"nanoseconds": duration},
            "message_count": total,
        }],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": "jazzy",
    }}


def dump_metadata(doc: Mapping[str, Any]) -> str:
    """YAML text of a metadata document."""
    return yaml.safe_dump(dict(doc), default_flow_style=False, sort_keys=False)


def write_metadata_file(bag_dir: Path, doc: Mapping[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temp file + rename); returns its path."""
    path = bag_dir / METADATA_FILE
    tmp = bag_dir / (METADATA_FILE + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(dump_metadata(doc))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def run_info_to_custom_data(run_info: Mapping[str, str]) -> dict[str, str]:
    """Run description -> ``custom_data`` keys (prefixed)."""
    return {CUSTOM_DATA_PREFIX + k: str(v) for k, v in run_info.items()}


def custom_data_to_run_info(custom: Mapping[str, Any] | None) -> dict[str, str]:
    """``custom_data`` -> run description (keys with the prefix, prefix removed)."""
    if not custom:
        return {}
    n = len(CUSTOM_DATA_PREFIX)
    return {k[n:]: str(v) for k, v in custom.items() if str(k).startswith(CUSTOM_DATA_PREFIX)}


def prepare_output_dir(path: Path, *, force: bool) -> Path:
    """Make sure ``path`` can become a new bag directory; returns it (absolute, not yet created).

    Args:
        path: the bag directory to create.
        force: replace an existing bag directory (only one that holds nothing but bag files).

    Raises:
        UsageError: ``path`` exists and ``force`` is False, or it is not a bag directory, or its
            parent does not exist.
    """
    path = Path(path).absolute()
    if not path.parent.is_dir():
        raise UsageError(f"{path.parent}: parent directory does not exist")
    if path.exists() or path.is_symlink():
        if not force:
            raise UsageError(f"{path} exists; not overwriting it (pass --force to replace it)")
        if not path.is_dir() or path.is_symlink():
            raise UsageError(f"{path} exists and is not a bag directory; not replacing it")
        others = [p.name for p in path.iterdir()
                  if not p.is_file() or not p.name.endswith(_BAG_FILE_SUFFIXES)]
        if others:
            raise UsageError(f"{path} holds files that are not part of a bag ({', '.join(sorted(others)[:3])}); "
                             "not replacing it")
        shutil.rmtree(path)
    return path


def split_topic(bag_topic: str, contract_names: Iterable[str]) -> tuple[str, str] | None:
    """``(namespace, contract name)`` of an absolute bag topic, or None if it is not a contract topic.

    ``/cyl_a/plant/truth`` -> ``('/cyl_a', 'plant/truth')``; ``/measurement`` -> ``('/', 'measurement')``.
    """
    for name in sorted(contract_names, key=len, reverse=True):
        if bag_topic == "/" + name:
            return "/", name
        if bag_topic.endswith("/" + name):
            ns = bag_topic[: -len(name) - 1]
            if ns.startswith("/"):
                return ns, name
    return None


def join_topic(namespace: str, name: str) -> str:
    """Absolute topic name of contract topic ``name`` in ``namespace`` (``/`` or ``/ns``)."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{name}"
