"""One commander for the valve: which publisher's ``valve_command`` the plant applies.

Anyone on the ROS domain can publish ``valve_command``. The plant applies the commands of ONE
source, the *commander*: the first publisher that commands (and is on the allow-list, if one is
given). Commands of any other publisher are refused and counted, and each refused source is
reported once, and stay refused until the plant's ``~/reset``. A restarted controller (a new
publisher of the same node name that appears after the commander went silent, i.e. after the
valve's watchdog tripped) succeeds it; when the commander leaves the ROS graph, the next source not
refused before takes the seat. A second node of the same name that was there while the commander
commanded is refused like any other (duplicate node names are reported).

A message's source is its publisher's GID. rclpy 7.1.6 does not pass it on (``take_message`` and
the subscription callback give ``source_timestamp``, ``received_timestamp`` and the two sequence
numbers only), so :class:`SourceTaker` takes the message itself with ``rcl_take_serialized_message``
(``rmw_message_info_t.publisher_gid``, the same 16 bytes as ``endpoint_gid`` in
``Node.get_publishers_info_by_topic``) and deserializes it with ``rclpy.serialization``.

:class:`CommanderGate` is pure (no rclpy): the node feeds it the graph and each message's source.
"""
from __future__ import annotations

import ctypes
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

#: Bytes of a publisher GID (RMW_GID_STORAGE_SIZE in Jazzy).
GID_SIZE = 16
#: Name of a source the graph does not know yet.
UNKNOWN = "?"


def gid_text(gid: bytes | None) -> str:
    """A GID as ``ros2 topic info -v`` prints it (``01.0f.7f...``), or ``?``."""
    return ".".join(f"{b:02x}" for b in gid) if gid else "?"


#: Sources (publisher GIDs) a :class:`CommanderGate` remembers before it forgets those that left
#: the graph (each restart of a controller is a new GID).
MAX_SOURCES = 64


@dataclass
class Source:
    """One publisher of ``valve_command``."""

    gid: bytes | None
    name: str  #: fully qualified node name (UNKNOWN if the graph does not say yet)
    first_seen_ns: int  #: monotonic ns the plant first saw it (graph or command)
    refused: int = 0  #: its commands refused
    reported: bool = False  #: refused as a second commander (said once; stays refused until reset)
    listed: bool = False  #: the graph has listed it as a publisher


@dataclass
class CommanderGate:
    """Decides, per message, whether its source may command the valve.

    Policy: the first (allowed) source to command holds the seat. Another source is refused,
    reported once, and stays refused (until :meth:`forgive`, the plant's ``~/reset``), unless it
    is the commander's *successor*: the commander went silent (:meth:`commander_silent`), and the
    source has the commander's node name and appeared only after that (a restart). When the
    commander leaves the graph the seat is free for the next source not refused before.

    Memory is bounded: beyond :data:`MAX_SOURCES` sources, the oldest that the graph listed and
    no longer lists (a publisher that left: its GID does not come back) are forgotten, counted in
    ``forgotten`` (their refused commands in ``refused_forgotten``).

    Args:
        allowed: fully qualified node names allowed to command (empty = any).
        clock: monotonic clock, ns.
    """

    allowed: tuple[str, ...] = ()
    clock: Callable[[], int] = time.monotonic_ns
    holder: Source | None = None  #: the commander
    sources: dict[bytes | None, Source] = field(default_factory=dict)
    silent_since_ns: int | None = None  #: the commander went silent (the valve's watchdog tripped)
    handovers: int = 0  #: times a successor took the seat
    forgotten: int = 0  #: sources forgotten after they left the graph (beyond MAX_SOURCES)
    refused_forgotten: int = 0  #: refused commands of the forgotten sources
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def _source(self, gid: bytes | None, name: str) -> Source:
        src = self.sources.get(gid)
        if src is None:
            src = self.sources[gid] = Source(gid, name, self.clock())
        elif src.name == UNKNOWN:
            src.name = name
        return src

    def offer(self, gid: bytes | None, name: str) -> tuple[bool, str | None]:
        """A command from ``gid`` (node ``name``, :data:`UNKNOWN` if the graph does not say yet)
        arrived. A source of unknown name never takes the seat from another, nor passes the
        allow-list; it is judged (and reported) once its name is known.

        Returns:
            (apply it, a line to log once: a successor, or the first refusal of a source).
        """
        with self._lock:
            src, h = self._source(gid, name), self.holder
            if h is not None and h.gid == gid:
                return True, None  # (still silent until the valve takes a command of it again)
            if src.reported or (src.name == UNKNOWN and (self.allowed or h is not None)):
                src.refused += 1
                return False, None
            if self.allowed and src.name not in self.allowed:
                return False, self._refuse(src, f"{src.name} is not in command_sources "
                                                f"({', '.join(self.allowed)})")
            if h is None:
                self.holder = src
                return True, None
            if (self.silent_since_ns is not None and src.name == h.name
                    and src.first_seen_ns >= self.silent_since_ns):
                self.handovers += 1
                self.holder = src  # (silent until the valve takes one of its commands)
                return True, (f"valve_command: {src.name} (gid {gid_text(gid)}) commands now: it "
                              f"appeared after {h.name} (gid {gid_text(h.gid)}) went silent (a restart)")
            return False, self._refuse(src, f"{h.name} (gid {gid_text(h.gid)}) commands the valve")

    def _refuse(self, src: Source, why: str) -> str:
        src.refused += 1
        src.reported = True
        return (f"refused valve_command from {src.name} (gid {gid_text(src.gid)}): {why}; "
                f"its commands are dropped (one commander) until ~/reset")

    def commander_silent(self) -> None:
        """The valve's watchdog tripped: a restart of the commander may take the seat."""
        with self._lock:
            if self.holder is not None and self.silent_since_ns is None:
                self.silent_since_ns = self.clock()

    def commander_applied(self) -> None:
        """The valve took a command of the commander: it is not silent (a stale backlog it sends
        after a stall, which the valve refuses, does not count)."""
        with self._lock:
            self.silent_since_ns = None

    def forgive(self) -> int:
        """Forget the refusals (an operator's reset); returns how many sources were refused."""
        with self._lock:
            n = sum(s.reported for s in self.sources.values())
            for s in self.sources.values():
                s.reported = False
            return n

    def graph(self, publishers: Mapping[bytes, str]) -> list[str]:
        """The publishers of ``valve_command`` now (GID -> node name). Frees the seat if the
        commander has left; returns lines to log (once per event)."""
        lines = []
        with self._lock:
            for gid, name in publishers.items():
                self._source(gid, name).listed = True
            h = self.holder
            if h is not None and h.gid is not None and h.gid not in publishers:
                lines.append(f"valve_command: commander {h.name} (gid {gid_text(h.gid)}) left the "
                             f"graph; the next source to command (not refused before) takes over")
                self.holder, self.silent_since_ns = None, None
            self._forget_gone(publishers)
        return lines

    def _forget_gone(self, publishers: Mapping[bytes, str]) -> None:
        excess = len(self.sources) - MAX_SOURCES
        if excess <= 0:
            return
        gone = sorted((s for g, s in self.sources.items() if s.listed and g not in publishers
                       and s is not self.holder), key=lambda s: s.first_seen_ns)
        for s in gone[:excess]:
            del self.sources[s.gid]
            self.forgotten += 1
            self.refused_forgotten += s.refused

    def name_of(self, gid: bytes | None) -> str | None:
        src = self.sources.get(gid)
        return None if src is None or src.name == UNKNOWN else src.name

    @property
    def refused(self) -> dict[str, int]:
        """Refused commands per source (``name gid``)."""
        with self._lock:
            return {f"{s.name} {gid_text(s.gid)}": s.refused for s in self.sources.values() if s.refused}


def duplicate_names(names: Iterable[tuple[str, str]]) -> list[str]:
    """Fully qualified node names that appear more than once in ``(name, namespace)`` pairs."""
    seen: dict[str, int] = {}
    for name, ns in names:
        fq = ns.rstrip("/") + "/" + name
        seen[fq] = seen.get(fq, 0) + 1
    return sorted(n for n, c in seen.items() if c > 1)


# --- taking a message with its publisher's GID ---------------------------------------------------

class _Allocator(ctypes.Structure):
    _fields_ = [("allocate", ctypes.c_void_p), ("deallocate", ctypes.c_void_p),
                ("reallocate", ctypes.c_void_p), ("zero_allocate", ctypes.c_void_p),
                ("state", ctypes.c_void_p)]


class _Uint8Array(ctypes.Structure):  # rcutils_uint8_array_t = rcl_serialized_message_t
    _fields_ = [("buffer", ctypes.POINTER(ctypes.c_uint8)), ("buffer_length", ctypes.c_size_t),
                ("buffer_capacity", ctypes.c_size_t), ("allocator", _Allocator)]


class _Gid(ctypes.Structure):  # rmw_gid_t
    _fields_ = [("implementation_identifier", ctypes.c_char_p), ("data", ctypes.c_uint8 * GID_SIZE)]


class _MessageInfo(ctypes.Structure):  # rmw_message_info_t (rmw/types.h, Jazzy)
    _fields_ = [("source_timestamp", ctypes.c_int64), ("received_timestamp", ctypes.c_int64),
                ("publication_sequence_number", ctypes.c_uint64),
                ("reception_sequence_number", ctypes.c_uint64),
                ("publisher_gid", _Gid), ("from_intra_process", ctypes.c_bool)]


RCL_RET_OK = 0
RCL_RET_SUBSCRIPTION_TAKE_FAILED = 401


class SourceTaker:
    """Take messages of one rclpy subscription together with their publisher's GID.

    Args:
        subscription: an rclpy ``Subscription`` (its ``handle.pointer`` is the ``rcl_subscription_t *``).

    Raises:
        OSError: librcl / librcutils cannot be loaded (the caller falls back to ``take_message``).
    """

    def __init__(self, subscription: Any) -> None:
        from rclpy.serialization import deserialize_message

        self.sub = subscription
        self._deserialize = deserialize_message
        rcl, rcutils = ctypes.CDLL("librcl.so"), ctypes.CDLL("librcutils.so")
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = [ctypes.POINTER(_Uint8Array), ctypes.c_size_t,
                                                     ctypes.POINTER(_Allocator)]
        rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_Uint8Array)]
        self._take = rcl.rcl_take_serialized_message
        self._take.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Uint8Array),
                               ctypes.POINTER(_MessageInfo), ctypes.c_void_p]
        self._fini = rcutils.rcutils_uint8_array_fini
        self._alloc = rcutils.rcutils_get_default_allocator()
        self._buf = _Uint8Array()
        if rcutils.rcutils_uint8_array_init(ctypes.byref(self._buf), 512, ctypes.byref(self._alloc)) != 0:
            raise OSError("rcutils_uint8_array_init failed")
        self._info = _MessageInfo()

    def take(self) -> tuple[Any, bytes] | None:
        """(message, publisher GID) of the next waiting message, or None if there is none; the
        message is its serialized bytes for a ``raw`` subscription (as ``take_message`` gives).

        Raises:
            RuntimeError: rcl failed (not merely "nothing to take").
        """
        with self.sub.handle:
            ret = self._take(self.sub.handle.pointer, ctypes.byref(self._buf), ctypes.byref(self._info), None)
        if ret == RCL_RET_SUBSCRIPTION_TAKE_FAILED:
            return None
        if ret != RCL_RET_OK:
            raise RuntimeError(f"rcl_take_serialized_message failed ({ret})")
        data = ctypes.string_at(self._buf.buffer, self._buf.buffer_length)
        msg = data if self.sub.raw else self._deserialize(data, self.sub.msg_type)
        return msg, bytes(self._info.publisher_gid.data)

    def close(self) -> None:
        if self._buf.buffer:
            self._fini(ctypes.byref(self._buf))
            self._buf = _Uint8Array()
