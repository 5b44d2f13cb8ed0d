"""The contract's JointState samples as serialized CDR bytes, without building message objects.

The 200 Hz path spends most of its time converting ``sensor_msgs/msg/JointState`` objects to and
from CDR (rclpy builds a Python message, converts it to C, serializes it; and back). Every topic
of the contract has a fixed layout -- empty ``frame_id``, fixed labels, ``position`` only -- so
its bytes are a constant prefix, the stamp, the values and a constant tail. :func:`encode` packs
exactly those bytes (zero padding), which publishers send with ``publish(bytes)``;
:func:`decode` reads a serialized message taken with ``raw=True``: when the bytes are laid out as
:func:`encode` lays them out it unpacks the stamp and values directly, and anything else (another
publisher's padding, a frame_id, other labels, a truncated message) goes through rclpy's
deserialisation and :func:`pneumatic_msgs_py.topics.decode`, with the same result and the same
errors (:class:`~pneumatic_msgs_py.topics.ContractError`, or ``ValueError`` for bytes that are
not a JointState). On the wire nothing changes: the bytes deserialize to the message
``topics.encode`` builds (``test/pneumatic_msgs_py/test_cdr.py``).

Layout (XCDR1, little endian; alignment relative to the byte after the 4-byte encapsulation):
``int32 sec, uint32 nanosec, string frame_id, sequence<string> name, sequence<double> position,
sequence<double> velocity, sequence<double> effort``; a string is ``uint32 length incl. NUL``,
the bytes and the NUL.
"""
from __future__ import annotations

import struct
from functools import lru_cache
from typing import TYPE_CHECKING, Any, Sequence

if TYPE_CHECKING:  # (no rclpy at import: the pure input guards use :func:`unpack`)
    from pneumatic_msgs_py.topics import Topic

#: CDR little-endian encapsulation (representation identifier 0x0001, options 0).
ENCAPSULATION = b"\x00\x01\x00\x00"
_STAMP = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_NS = 1_000_000_000


class _Layout:
    """The constant parts of one topic's message with ``labels``."""

    def __init__(self, labels: tuple[str, ...]) -> None:
        body = bytearray(b"\0" * 8)  # stamp, packed per message
        body += _U32.pack(1) + b"\0"  # frame_id: ""
        self._pad(body, 4)
        body += _U32.pack(len(labels))
        for label in labels:
            self._pad(body, 4)
            raw = label.encode("utf-8") + b"\0"
            body += _U32.pack(len(raw)) + raw
        self._pad(body, 4)
        body += _U32.pack(len(labels))  # position: count, then the doubles (8-aligned)
        self._pad(body, 8)
        self.head = bytes(body[8:])  #: between the stamp and the first value
        self.values = struct.Struct(f"<{len(labels)}d")
        self.offset = len(ENCAPSULATION) + 8 + len(self.head)  #: of the first value, in the message
        after = len(body) + self.values.size
        tail = bytearray(b"\0" * (-after % 4))
        tail += _U32.pack(0) + _U32.pack(0)  # velocity, effort: empty
        self.tail = bytes(tail)
        self.size = self.offset + self.values.size + len(self.tail)

    @staticmethod
    def _pad(buf: bytearray, align: int) -> None:
        buf += b"\0" * (-len(buf) % align)


@lru_cache(maxsize=64)
def _layout(labels: tuple[str, ...]) -> _Layout:
    return _Layout(labels)


def encode(topic: Topic, values: Sequence[float], stamp_ns: int,
           fields: Sequence[str] | None = None) -> bytes:
    """The serialized message :func:`pneumatic_msgs_py.topics.encode` would build (same arguments).

    Raises:
        ContractError: as many values as labels are needed.
    """
    labels = topic.fields if fields is None else tuple(fields)
    if len(values) != len(labels):
        from pneumatic_msgs_py.topics import ContractError
        raise ContractError(f"{topic.name}: {len(values)} values for {len(labels)} fields")
    lay = _layout(labels)
    sec, nsec = divmod(int(stamp_ns), _NS)
    return b"".join((ENCAPSULATION, _STAMP.pack(sec, nsec), lay.head, lay.values.pack(*values), lay.tail))


def unpack(labels: Sequence[str], data: bytes) -> tuple[int, int, tuple[float, ...]] | None:
    """``(sec, nanosec, values)`` if ``data`` is laid out as :func:`encode` lays out a message with
    ``labels``; None otherwise (then :func:`deserialize` it)."""
    lay = _layout(tuple(labels))
    if (len(data) >= lay.size and data[:4] == ENCAPSULATION and data[12:lay.offset] == lay.head
            and data[lay.offset + lay.values.size:lay.size] == lay.tail):
        sec, nsec = _STAMP.unpack_from(data, 4)
        return sec, nsec, lay.values.unpack_from(data, lay.offset)
    return None


def deserialize(topic: Topic, data: bytes) -> Any:
    """The message object of serialized ``data`` (rclpy's deserialisation).

    Raises:
        ValueError: the bytes are not a serialized message of the topic's type.
    """
    from rclpy.serialization import deserialize_message

    try:
        return deserialize_message(bytes(data), topic.msg_type)
    except Exception as exc:  # rclpy raises its own error types for undecodable bytes
        raise ValueError(f"{topic.name}: not a serialized {topic.type_name}: {exc}") from None


def decode(topic: Topic, data: bytes, fields: Sequence[str] | None = None) -> tuple[int, Any]:
    """``(stamp_ns, row)`` of a serialized message of ``topic``, as :func:`topics.decode` gives.

    ``fields``: the labels to expect on the fast path (topics whose labels vary, such as
    ``controller/diagnostics``; any labels are still accepted through the slow path).

    Raises:
        ContractError: the labels or lengths differ from the contract.
        ValueError: the bytes are not a serialized JointState.
    """
    labels = topic.fields if fields is None else tuple(fields)
    got = unpack(labels, data) if labels else None
    if got is None:
        from pneumatic_msgs_py.topics import decode as decode_message
        return decode_message(topic, deserialize(topic, data))
    sec, nsec, values = got
    return sec * _NS + nsec, (topic.row(*values) if topic.row is not None else dict(zip(labels, values)))
