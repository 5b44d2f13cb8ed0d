"""Read pneumatic_control bags, and say exactly what is wrong with a damaged one.

:func:`scan_mcap` walks an MCAP file record by record (no index needed), checks every chunk's CRC
and stops at the first cut, so it reads everything a truncated or partly corrupt file still
holds. :func:`open_bag` checks a bag directory (``metadata.yaml`` + MCAP file) and raises a
one-line :class:`~pneumatic_control.errors.BagError` that says what is wrong and what is readable:
a truncated or corrupt file, a directory that is not a bag, a bag without the project's topics.
"""
from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np
import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, breakup_chunk

from pneumatic_control.bag import format as fmt
from pneumatic_control.errors import BagError

MCAP_MAGIC = b"\x89MCAP0\r\n"
_REC = struct.Struct("<BQ")
_KNOWN_OPCODES = {int(op) for op in Opcode}


@dataclass
class ScanResult:
    """What a record-by-record pass over an MCAP file found."""

    path: Path
    size: int  #: file size, bytes
    profile: str = ""
    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)  #: file order, readable chunks only
    chunks: int = 0  #: chunks read with a valid CRC
    chunks_without_crc: int = 0  #: chunks whose CRC field is 0 (not checked)
    bad_chunks: list[str] = field(default_factory=list)  #: one line per skipped chunk
    complete: bool = False  #: data end, footer and closing magic present
    problem: str | None = None  #: the cut or corruption that stopped the scan
    good_until: int = 0  #: byte offset up to which records were read

    @property
    def damaged(self) -> bool:
        """True if something was cut off or skipped."""
        return bool(self.problem or self.bad_chunks or not self.complete)

    def readable(self) -> str:
        """One-phrase summary of what is readable, e.g. ``'1400 messages on 7 topics (0.0-1.0 s)'``."""
        n = len(self.messages)
        if n == 0:
            return "no complete message"
        t = [m.log_time for m in self.messages]
        topics = {m.channel_id for m in self.messages}
        return (f"{n} messages on {len(topics)} topics in {self.chunks} complete chunks "
                f"({(max(t) - min(t)) / 1e9:.2f} s of recording)")


def scan_mcap(path: str | Path, *, with_messages: bool = True) -> ScanResult:
    """Read an MCAP file record by record, checking chunk CRCs, stopping at the first cut.

    Never raises for damaged content: the result's ``problem``/``bad_chunks`` say what is wrong.

    Args:
        path: the ``.mcap`` file.
        with_messages: keep the messages (False: only count chunks, faster).

    Raises:
        BagError: the file cannot be opened.
    """
    p = Path(path)
    try:
        fh = open(p, "rb")  # noqa: SIM115 -- closed below
    except OSError as exc:
        raise BagError(f"{p}: cannot open: {exc.strerror}") from None
    with fh:
        size = p.stat().st_size
        res = ScanResult(path=p, size=size)
        magic = fh.read(8)
        if magic != MCAP_MAGIC:
            res.problem = ("empty file" if not magic else "not an MCAP file (no MCAP magic at byte 0)")
            return res
        offset = 8
        res.good_until = offset
        in_summary = False
        while True:
            head = fh.read(9)
            if not head:
                res.problem = f"file ends at byte {offset} without a footer (truncated)"
                break
            if len(head) < 9:
                res.problem = f"truncated inside a record header at byte {offset}"
                break
            op, length = _REC.unpack(head)
            if op == 0 or (op not in _KNOWN_OPCODES and op < 0x80):
                res.problem = f"corrupt record at byte {offset} (invalid opcode 0x{op:02x})"
                break
            if length > size - offset - 9:
                res.problem = (f"truncated: record at byte {offset} needs {length} bytes, "
                               f"the file ends {size - offset - 9} bytes later")
                break
            body = fh.read(length)
            try:
                stop = _take_record(res, op, body, offset, with_messages, in_summary)
            except (struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
                res.problem = f"corrupt record at byte {offset} (opcode 0x{op:02x}): {exc}"
                break
            if op == Opcode.DATA_END:
                in_summary = True
            offset += 9 + length
            res.good_until = offset
            if stop:
                tail = fh.read(8)
                if tail == MCAP_MAGIC:
                    res.complete = True
                else:
                    res.problem = f"footer at byte {offset - 9 - length} is not followed by the closing magic"
                break
    return res


def _take_record(res: ScanResult, op: int, body: bytes, offset: int, with_messages: bool,
                 in_summary: bool) -> bool:
    stream = ReadDataStream(io.BytesIO(body))
    if op == Opcode.HEADER:
        h = Header.read(stream)
        res.profile, res.library = h.profile, h.library
    elif op == Opcode.SCHEMA:
        s = Schema.read(stream)
        res.schemas.setdefault(s.id, s)
    elif op == Opcode.CHANNEL:
        c = Channel.read(stream)
        res.channels.setdefault(c.id, c)
    elif op == Opcode.METADATA:
        m = Metadata.read(stream)
        res.metadata[m.name] = dict(m.metadata)
    elif op == Opcode.MESSAGE and not in_summary:
        if with_messages:
            res.messages.append(Message.read(stream, len(body)))
    elif op == Opcode.CHUNK:
        chunk = Chunk.read(stream)
        try:
            records = breakup_chunk(chunk, validate_crc=True)
        except CRCValidationError as exc:
            res.bad_chunks.append(f"chunk at byte {offset} fails its CRC "
                                  f"(expected {exc.expected:#010x}, got {exc.actual:#010x})")
            return False
        except Exception as exc:  # decompression error: corrupt payload
            res.bad_chunks.append(f"chunk at byte {offset} cannot be decompressed ({exc})")
            return False
        res.chunks += 1
        if chunk.uncompressed_crc == 0:
            res.chunks_without_crc += 1
        for rec in records:
            if isinstance(rec, Schema):
                res.schemas.setdefault(rec.id, rec)
            elif isinstance(rec, Channel):
                res.channels.setdefault(rec.id, rec)
            elif isinstance(rec, Message) and with_messages:
                res.messages.append(rec)
    elif op == Opcode.FOOTER:
        Footer.read(stream)
        return True
    return False


# -- bags ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RawMessage:
    """One serialized message of a bag."""

    topic: str  #: absolute topic name
    log_time: int  #: receive time, ns since the epoch
    publish_time: int  #: header stamp, ns
    data: bytes  #: CDR bytes


@dataclass(frozen=True)
class TopicSamples:
    """One contract topic of a bag as arrays (decoded through the topic contract)."""

    name: str  #: contract name, e.g. ``measurement``
    fields: tuple[str, ...]  #: labels of the columns of ``values``
    stamp_ns: np.ndarray  #: header stamps, int64 ns
    log_ns: np.ndarray  #: receive times, int64 ns
    values: np.ndarray  #: float64, shape (n, len(fields)), SI units

    def column(self, label: str) -> np.ndarray:
        """One field as an array (SI units)."""
        try:
            return self.values[:, self.fields.index(label)]
        except ValueError:
            raise BagError(f"{self.name}: no field {label!r} (fields: {', '.join(self.fields)})") from None

    def __len__(self) -> int:
        return len(self.stamp_ns)


@dataclass
class Bag:
    """A bag read into memory (messages in log-time order)."""

    path: Path  #: bag directory
    mcap_path: Path
    info: dict[str, Any]  #: ``rosbag2_bagfile_information`` of metadata.yaml
    topics: dict[str, fmt.TopicSpec]  #: absolute name -> topic
    counts: dict[str, int]  #: absolute name -> messages in the file
    run_info: dict[str, str]  #: the run description (case, controller, parameters), may be empty
    messages: list[RawMessage]
    scan: ScanResult

    @property
    def start_ns(self) -> int:
        """First log time, ns (0 for an empty bag)."""
        return self.messages[0].log_time if self.messages else 0

    @property
    def end_ns(self) -> int:
        """Last log time, ns."""
        return self.messages[-1].log_time if self.messages else 0

    @property
    def duration(self) -> float:
        """Recording span (first to last log time), s."""
        return (self.end_ns - self.start_ns) / 1e9

    def namespaces(self) -> list[str]:
        """Namespaces holding contract topics (``/`` for none)."""
        from pneumatic_msgs_py.topics import TOPICS_BY_NAME
        out = []
        for name in self.topics:
            sp = self._contract(name)
            if sp and sp[0] not in out:
                out.append(sp[0])
        return out

    def _contract(self, bag_topic: str) -> tuple[str, str] | None:
        """``(namespace, contract name)`` if ``bag_topic`` is a contract topic of the right type."""
        from pneumatic_msgs_py.topics import TOPICS_BY_NAME
        sp = fmt.split_topic(bag_topic, TOPICS_BY_NAME)
        if sp is None or self.topics[bag_topic].type_name != TOPICS_BY_NAME[sp[1]].type_name:
            return None
        return sp

    def contract_topics(self, namespace: str | None = None) -> dict[str, str]:
        """Contract name -> absolute bag topic, for one namespace.

        Raises:
            BagError: several namespaces and none chosen, or ``namespace`` not in the bag.
        """
        spaces = self.namespaces()
        if namespace is None:
            if len(spaces) > 1:
                raise BagError(f"{self.path}: topics of several namespaces ({', '.join(spaces)}); "
                               "choose one with --namespace")
            namespace = spaces[0] if spaces else "/"
        ns = "/" + namespace.strip("/") if namespace.strip("/") else "/"
        out = {}
        for name in self.topics:
            sp = self._contract(name)
            if sp and sp[0] == ns:
                out[sp[1]] = name
        if not out:
            raise BagError(f"{self.path}: no project topics in namespace {ns} "
                           f"(namespaces with project topics: {', '.join(spaces) or 'none'})")
        return out

    def iter_messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Messages in log-time order, optionally only of the given absolute topics."""
        wanted = None if topics is None else set(topics)
        for m in self.messages:
            if wanted is None or m.topic in wanted:
                yield m

    def samples(self, name: str, namespace: str | None = None) -> TopicSamples:
        """One contract topic decoded into arrays (through ``topics.decode``).

        Args:
            name: contract name, e.g. ``measurement``.
            namespace: which namespace (needed only when the bag holds several).

        Raises:
            BagError: the topic is not in the bag, or a message breaks the contract.
        """
        from rclpy.serialization import deserialize_message
        from pneumatic_msgs_py import topics as tp

        topic = tp.TOPICS_BY_NAME.get(name)
        if topic is None:
            raise BagError(f"{name!r} is not a project topic")
        mapping = self.contract_topics(namespace)
        if name not in mapping:
            raise BagError(f"{self.path}: topic {name} is not in the bag "
                           f"(recorded: {', '.join(sorted(mapping)) or 'none'})")
        bag_topic = mapping[name]
        stamps, logs, rows = [], [], []
        labels: tuple[str, ...] | None = None if topic.row is None else topic.fields
        for i, m in enumerate(self.iter_messages([bag_topic])):
            try:
                msg = deserialize_message(m.data, topic.msg_type)
                stamp, row = tp.decode(topic, msg)
            except tp.ContractError as exc:
                raise BagError(f"{self.path}: {bag_topic} message {i}: {exc}") from None
            except Exception as exc:
                raise BagError(f"{self.path}: {bag_topic} message {i} does not decode as "
                               f"{topic.type_name}: {exc}") from None
            if topic.row is None:
                keys = tuple(row)
                if labels is None:
                    labels = keys
                elif keys != labels:
                    raise BagError(f"{self.path}: {bag_topic} message {i}: labels {list(keys)} "
                                   f"differ from the first message's {list(labels)}")
                values: Sequence[float] = list(row.values())
            else:
                values = row
            stamps.append(stamp)
            logs.append(m.log_time)
            rows.append(values)
        ncol = len(labels or ())
        return TopicSamples(
            name=name, fields=tuple(labels or ()),
            stamp_ns=np.asarray(stamps, dtype=np.int64), log_ns=np.asarray(logs, dtype=np.int64),
            values=np.asarray(rows, dtype=np.float64).reshape(len(rows), ncol))


def _find_mcap(path: Path) -> tuple[Path, Path]:
    """``(bag dir, mcap file)`` of a user path (a bag directory or an .mcap file in one)."""
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_file():
        if path.suffix != ".mcap":
            raise BagError(f"{path}: not a bag (expected a bag directory or an .mcap file)")
        return path.parent, path
    mcaps = sorted(path.glob("*.mcap"))
    meta = path / fmt.METADATA_FILE
    if meta.is_file():
        info = _load_metadata(meta)
        files = info.get("relative_file_paths") or []
        if info.get("storage_identifier") != "mcap":
            raise BagError(f"{path}: storage {info.get('storage_identifier')!r} is not supported "
                           "(only mcap bags)")
        if len(files) != 1:
            raise BagError(f"{path}: {len(files)} storage files listed in metadata.yaml; "
                           "only single-file bags are supported")
        f = path / str(files[0])
        if not f.is_file():
            raise BagError(f"{path}: metadata.yaml lists {files[0]}, which does not exist")
        return path, f
    if not mcaps:
        entries = sorted(p.name for p in path.iterdir())[:4]
        raise BagError(f"{path}: not a rosbag2 bag (no metadata.yaml and no .mcap file; "
                       f"holds {', '.join(entries) or 'nothing'})")
    if len(mcaps) > 1:
        raise BagError(f"{path}: no metadata.yaml and {len(mcaps)} .mcap files; "
                       "cannot tell which is the bag")
    return path, mcaps[0]


def _load_metadata(meta: Path) -> dict[str, Any]:
    try:
        with open(meta, encoding="utf-8") as fh:
            doc = yaml.safe_load(fh)
    except (OSError, yaml.YAMLError) as exc:
        line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BagError(f"{meta}: unreadable metadata.yaml ({line})") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{meta}: not rosbag2 metadata (no rosbag2_bagfile_information)")
    return info


def _channel_qos(channel: Channel) -> tuple[Mapping[str, Any], ...]:
    text = channel.metadata.get("offered_qos_profiles", "")
    try:
        q = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return ()
    return tuple(x for x in (q or []) if isinstance(x, dict))


def bag_from_scan(path: Path, mcap_path: Path, scan: ScanResult,
                  info: dict[str, Any] | None) -> Bag:
    """Assemble a :class:`Bag` from a scan (no checks)."""
    topics: dict[str, fmt.TopicSpec] = {}
    by_id: dict[int, str] = {}
    for cid, ch in sorted(scan.channels.items()):
        schema = scan.schemas.get(ch.schema_id)
        type_name = schema.name if schema else ""
        topics[ch.topic] = fmt.TopicSpec(
            name=ch.topic, type_name=type_name, qos=_channel_qos(ch),
            schema_text=schema.data.decode("utf-8", "replace") if schema else "",
            type_hash=ch.metadata.get("topic_type_hash", ""))
        by_id[cid] = ch.topic
    msgs = [RawMessage(by_id.get(m.channel_id, f"<channel {m.channel_id}>"), m.log_time,
                       m.publish_time, bytes(m.data)) for m in scan.messages]
    msgs.sort(key=lambda m: m.log_time)  # stable: equal log times keep file order
    counts: dict[str, int] = {t: 0 for t in topics}
    for m in msgs:
        counts[m.topic] = counts.get(m.topic, 0) + 1
    run_info = dict(scan.metadata.get(fmt.RUN_INFO_NAME, {}))
    if info:
        run_info.update(fmt.custom_data_to_run_info(info.get("custom_data")))
    return Bag(path=path, mcap_path=mcap_path, info=info or {}, topics=topics, counts=counts,
               run_info=run_info, messages=msgs, scan=scan)


def open_bag(path: str | Path, *, require_project_topics: bool = True) -> Bag:
    """Open and check a bag; read all its messages.

    Args:
        path: a bag directory (``metadata.yaml`` + one ``.mcap``), or an ``.mcap`` file.
        require_project_topics: fail unless the bag holds at least one contract topic.

    Raises:
        BagError: one line saying what is wrong and what is readable -- missing path, not a bag,
            truncated or corrupt MCAP, metadata.yaml that disagrees with the file, no project topics.
    """
    p = Path(path)
    bag_dir, mcap_path = _find_mcap(p)
    meta = bag_dir / fmt.METADATA_FILE
    info = _load_metadata(meta) if meta.is_file() else None
    scan = scan_mcap(mcap_path)
    if scan.problem and not scan.messages and not scan.channels:
        raise BagError(f"{mcap_path}: {scan.problem}; nothing is readable")
    if scan.damaged:
        what = scan.problem or "; ".join(scan.bad_chunks) or "incomplete"
        if scan.bad_chunks and scan.problem:
            what = f"{scan.problem}; {len(scan.bad_chunks)} chunk(s) fail their CRC"
        raise BagError(f"{mcap_path}: {what}; readable: {scan.readable()}; "
                       f"run `pneumatic recover {bag_dir}` to rebuild a complete bag")
    if scan.profile != fmt.PROFILE:
        raise BagError(f"{mcap_path}: MCAP profile {scan.profile!r}, not a ROS 2 bag (expected 'ros2')")
    if info is None:
        raise BagError(f"{bag_dir}: metadata.yaml is missing (the recording was not closed); "
                       f"the MCAP file is complete with {scan.readable()}; "
                       f"run `pneumatic recover {bag_dir}` to write it")
    bag = bag_from_scan(bag_dir, mcap_path, scan, info)
    listed = {}
    for entry in info.get("topics_with_message_count") or []:
        try:
            listed[entry["topic_metadata"]["name"]] = int(entry["message_count"])
        except (KeyError, TypeError, ValueError):
            raise BagError(f"{meta}: malformed topics_with_message_count entry {entry!r}") from None
    for name, n in listed.items():
        if bag.counts.get(name, 0) != n:
            raise BagError(f"{bag_dir}: metadata.yaml lists {n} messages on {name}, the MCAP file "
                           f"holds {bag.counts.get(name, 0)}; readable: {scan.readable()}")
    if require_project_topics and not bag.namespaces():
        found = ", ".join(f"{t} [{s.type_name}]" for t, s in list(bag.topics.items())[:4])
        raise BagError(f"{bag_dir}: no pneumatic_control topics in this bag "
                       f"(found: {found or 'no topics'}); expected e.g. /measurement, /valve_command")
    return bag
