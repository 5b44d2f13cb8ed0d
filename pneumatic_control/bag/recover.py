"""Rebuild a complete bag from a recording that was killed or damaged.

A recorder killed with SIGKILL (or a power cut) leaves an MCAP file without summary, indexes or
footer, and no ``metadata.yaml``. :func:`recover_bag` reads every chunk that was finished (CRC
checked, see :func:`~pneumatic_control.bag.reader.scan_mcap`), skips chunks that fail their CRC,
and writes a new, complete bag with the same topics, QoS, type hashes, run description, log and
publish times. The damaged file is never modified: by default the result goes to a new directory
``<bag>.recovered``; with ``in_place=True`` the damaged file is renamed ``<file>.damaged`` and the
rebuilt bag takes its place.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from pneumatic_control.bag import format as fmt
from pneumatic_control.bag.reader import ScanResult, _find_mcap, bag_from_scan, scan_mcap
from pneumatic_control.bag.writer import BagWriter
from pneumatic_control.errors import BagError, UsageError


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover_bag` did."""

    source: Path  #: the damaged MCAP file
    output: Path  #: the rebuilt bag directory
    messages: int  #: messages written
    topics: int  #: topics with at least one message
    chunks: int  #: complete chunks read
    skipped_chunks: tuple[str, ...]  #: chunks left out (CRC or decompression failure)
    problem: str | None  #: the damage found at the end of the file, if any
    duration: float  #: s, first to last log time

    def summary(self) -> str:
        """One line for the CLI."""
        extra = f"; left out {len(self.skipped_chunks)} corrupt chunk(s)" if self.skipped_chunks else ""
        cut = f"; damage found: {self.problem}" if self.problem else ""
        return (f"recovered {self.messages} messages on {self.topics} topics ({self.duration:.2f} s, "
                f"{self.chunks} chunks) into {self.output}{extra}{cut}")


def recover_bag(path: str | Path, *, output: str | Path | None = None, in_place: bool = False,
                force: bool = False) -> RecoveryReport:
    """Rebuild a complete bag (summary, indexes, metadata.yaml) from what a damaged one holds.

    Args:
        path: the damaged bag directory (or its ``.mcap`` file).
        output: directory for the rebuilt bag; default ``<bag>.recovered`` next to it.
        in_place: rebuild inside the bag directory; the damaged file is kept as ``*.damaged``.
        force: replace an existing ``output`` bag directory.

    Raises:
        UsageError: ``output`` exists without ``force``; ``output`` and ``in_place`` together.
        BagError: nothing is readable, or the bag is not damaged (nothing to recover).
    """
    if output is not None and in_place:
        raise UsageError("--output and --in-place exclude each other")
    bag_dir, mcap_path = _find_mcap(Path(path))
    scan = scan_mcap(mcap_path)
    if not scan.channels or not scan.messages:
        raise BagError(f"{mcap_path}: {scan.problem or 'no messages'}; no complete chunk with "
                       "messages is readable, nothing to recover")
    meta_ok = (bag_dir / fmt.METADATA_FILE).is_file()
    if not scan.damaged and meta_ok:
        raise BagError(f"{bag_dir}: the bag is complete ({scan.readable()}); nothing to recover")
    if in_place:
        return _recover_in_place(bag_dir, mcap_path, scan)
    out = Path(output) if output is not None else bag_dir.with_name(bag_dir.name + ".recovered")
    return _rebuild(scan, bag_dir, mcap_path, out, force=force)


def _rebuild(scan: ScanResult, bag_dir: Path, mcap_path: Path, out: Path, *, force: bool,
             mcap_name: str | None = None) -> RecoveryReport:
    bag = bag_from_scan(bag_dir, mcap_path, scan, None)
    specs = list(bag.topics.values())
    index = {s.name: i for i, s in enumerate(specs)}
    run_info = dict(bag.run_info)
    run_info.setdefault("recovered_from", str(mcap_path))
    with BagWriter(out, specs, force=force, run_info=run_info, threaded=False,
                   chunk_interval=3600.0, mcap_name=mcap_name) as w:
        for m in bag.messages:
            w.write(index[m.topic], m.log_time, m.publish_time, m.data)
    return RecoveryReport(
        source=mcap_path, output=w.path, messages=w.message_count,
        topics=sum(1 for c in w.counts if c), chunks=scan.chunks,
        skipped_chunks=tuple(scan.bad_chunks), problem=scan.problem,
        duration=((w.end_ns or 0) - (w.start_ns or 0)) / 1e9)


def _recover_in_place(bag_dir: Path, mcap_path: Path, scan: ScanResult) -> RecoveryReport:
    """Rebuild into ``<bag>.recovering``, keep the damaged files as ``*.damaged``, move in."""
    keep = [p for p in (mcap_path, bag_dir / fmt.METADATA_FILE) if p.exists()]
    for p in keep:
        d = p.with_name(p.name + ".damaged")
        if d.exists():
            raise UsageError(f"{d} exists (an earlier recovery?); not overwriting it")
    tmp = bag_dir.with_name(bag_dir.name + ".recovering")
    if tmp.exists():
        raise UsageError(f"{tmp} exists (an interrupted recovery?); remove it first")
    report = _rebuild(scan, bag_dir, mcap_path, tmp, force=False, mcap_name=mcap_path.name)
    for p in keep:
        os.replace(p, p.with_name(p.name + ".damaged"))
    os.replace(tmp / mcap_path.name, mcap_path)
    os.replace(tmp / fmt.METADATA_FILE, bag_dir / fmt.METADATA_FILE)
    shutil.rmtree(tmp)
    return RecoveryReport(source=mcap_path.with_name(mcap_path.name + ".damaged"), output=bag_dir,
                          messages=report.messages, topics=report.topics, chunks=report.chunks,
                          skipped_chunks=report.skipped_chunks, problem=report.problem,
                          duration=report.duration)
