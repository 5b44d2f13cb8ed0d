"""Write a rosbag2 bag directory (MCAP storage) from serialized messages.

:class:`BagWriter` takes already serialized CDR messages and never decodes them. With
``threaded=True`` (the recorder) :meth:`BagWriter.write` only appends to a queue; a writer thread
adds the messages to the MCAP file, compresses chunks (zstd), writes a chunk at least every
``chunk_interval`` seconds and flushes it to the OS, so a killed recorder loses at most the last
interval. :meth:`BagWriter.close` drains the queue, writes the summary (schemas, channels,
statistics, chunk and metadata indexes, CRCs) and then ``metadata.yaml``.
"""
from __future__ import annotations

import os
import queue
import threading
import time
from pathlib import Path
from types import TracebackType
from typing import Any, Mapping, Sequence

from mcap.writer import CompressionType, Writer as McapWriter

from pneumatic_control.bag import format as fmt
from pneumatic_control.errors import BagError

_STOP = object()


class BagWriter:
    """A new rosbag2 MCAP bag directory; use as a context manager.

    Args:
        path: bag directory to create.
        topics: the topics to register (one channel each, in this order).
        force: replace an existing bag directory (see :func:`format.prepare_output_dir`).
        run_info: run description (strings), stored as an MCAP metadata record at the start of
            the file and in ``metadata.yaml`` ``custom_data``.
        chunk_interval: s; the open chunk is written out at least this often.
        chunk_size: bytes; a chunk is written out when its uncompressed size exceeds this.
        compression: ``'zstd'``, ``'lz4'`` or ``'none'``.
        threaded: queue :meth:`write` calls to a writer thread (True) or write inline (False).
        mcap_name: storage file name (default ``<dir name>_0.mcap``, as rosbag2 names it).

    Raises:
        UsageError: ``path`` exists and ``force`` is False (nothing is touched).
    """

    def __init__(self, path: str | Path, topics: Sequence[fmt.TopicSpec], *, force: bool = False,
                 run_info: Mapping[str, str] | None = None, chunk_interval: float = 0.5,
                 chunk_size: int = 512 * 1024, compression: str = "zstd",
                 threaded: bool = True, mcap_name: str | None = None) -> None:
        if chunk_interval <= 0:
            raise ValueError(f"chunk_interval must be > 0 s, got {chunk_interval}")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}.get(compression)
        if comp is None:
            raise ValueError(f"compression must be zstd, lz4 or none, got {compression!r}")
        names = [t.name for t in topics]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate topics in {names}")
        self.path = fmt.prepare_output_dir(Path(path), force=force)
        self.topics = tuple(topics)
        self.run_info = {str(k): str(v) for k, v in (run_info or {}).items()}
        self.chunk_interval = float(chunk_interval)
        self.path.mkdir()
        self.mcap_path = self.path / (mcap_name or fmt.mcap_file_name(self.path))
        self._file = open(self.mcap_path, "xb")  # noqa: SIM115 -- closed in close()/abort()
        self._mcap = McapWriter(self._file, chunk_size=chunk_size, compression=comp,
                                enable_crcs=True)
        self._mcap.start(profile=fmt.PROFILE, library="pneumatic_control")
        if self.run_info:
            self._mcap.add_metadata(fmt.RUN_INFO_NAME, dict(self.run_info))
        self._channel_ids: list[int] = []
        schema_ids: dict[str, int] = {}
        for spec in self.topics:
            text, digest = spec.resolved()
            key = f"{spec.type_name}\0{text}"
            if key not in schema_ids:
                schema_ids[key] = self._mcap.register_schema(
                    spec.type_name, fmt.SCHEMA_ENCODING, text.encode("utf-8"))
            cid = self._mcap.register_channel(
                spec.name, fmt.MESSAGE_ENCODING, schema_ids[key],
                {"offered_qos_profiles": fmt.qos_yaml(spec.qos), "topic_type_hash": digest})
            self._channel_ids.append(cid)
        self._mcap.flush()
        self._file.flush()
        self.counts = [0] * len(self.topics)
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self._closed = False
        self._error: BaseException | None = None
        self._last_flush = time.monotonic()
        self._queue: queue.SimpleQueue[Any] | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._queue = queue.SimpleQueue()
            self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
            self._thread.start()

    # -- writing ---------------------------------------------------------------------------
    def write(self, index: int, log_time: int, publish_time: int, data: bytes) -> None:
        """Add one serialized message (cheap with ``threaded=True``: one queue append).

        Args:
            index: position of its topic in ``topics``.
            log_time: receive time, ns since the epoch.
            publish_time: header stamp, ns.
            data: CDR bytes as received.
        """
        if self._queue is not None:
            self._queue.put((index, log_time, publish_time, data))
        else:
            self._add(index, log_time, publish_time, data)
            self._maybe_flush()

    def _add(self, index: int, log_time: int, publish_time: int, data: bytes) -> None:
        self._mcap.add_message(self._channel_ids[index], log_time, data, publish_time,
                               sequence=self.counts[index])
        self.counts[index] += 1
        if self.start_ns is None or log_time < self.start_ns:
            self.start_ns = log_time
        if self.end_ns is None or log_time > self.end_ns:
            self.end_ns = log_time

    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self.chunk_interval:
            self._mcap.flush()  # finishes the open chunk (with CRC and message index)
            self._last_flush = now

    def _run(self) -> None:
        assert self._queue is not None
        get = self._queue.get
        try:
            while True:
                timeout = max(0.0, self.chunk_interval - (time.monotonic() - self._last_flush))
                try:
                    item = get(timeout=timeout)
                except queue.Empty:
                    item = None
                if item is _STOP:
                    return
                if item is not None:
                    self._add(*item)
                self._maybe_flush()
        except BaseException as exc:  # surfaced by close()
            self._error = exc

    @property
    def message_count(self) -> int:
        """Messages written so far (queued ones not included)."""
        return sum(self.counts)

    # -- closing ---------------------------------------------------------------------------
    def close(self) -> Path:
        """Drain the queue, finish the MCAP file (summary, indexes, CRCs), write metadata.yaml.

        Returns:
            The bag directory.

        Raises:
            BagError: the writer thread failed (the file stays as written so far: recoverable).
        """
        if self._closed:
            return self.path
        self._closed = True
        if self._thread is not None and self._queue is not None:
            self._queue.put(_STOP)
            self._thread.join()
        if self._error is not None:
            self._file.close()
            raise BagError(f"{self.mcap_path}: writing failed: {self._error}") from self._error
        doc = fmt.build_metadata(
            relative_file=self.mcap_path.name, topics=zip(self.topics, self.counts),
            start_ns=self.start_ns or 0, end_ns=self.end_ns or 0,
            custom_data=fmt.run_info_to_custom_data(self.run_info) or None)
        info = doc["rosbag2_bagfile_information"]
        self._mcap.add_metadata(fmt.ROSBAG2_METADATA_NAME,
                                {"serialized_metadata": fmt.dump_metadata(info).strip()})
        self._mcap.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        fmt.write_metadata_file(self.path, doc)
        return self.path

    def abort(self) -> None:
        """Stop without writing the summary or metadata.yaml (what was flushed stays readable)."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None and self._queue is not None:
            self._queue.put(_STOP)
            self._thread.join()
        self._file.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None or issubclass(exc_type, KeyboardInterrupt):
            self.close()
        else:
            self.abort()
