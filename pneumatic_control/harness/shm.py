"""The shared-memory segments of killed node processes (Fast DDS, ``/dev/shm``).

On the localhost discovery range the tools use, rmw_fastrtps gives every participant Fast DDS's
shared-memory transport: a segment ``/dev/shm/fastrtps_<16 hex>`` (about 0.5 MB) and its lock
file ``..._el``, locked (``flock``) by the process for as long as it lives. A process that exits
removes both; a killed one (SIGKILL: the fault benches, the kill tests, a stop that had to
escalate) leaves them behind for good, under a name no later process reuses. Fast DDS's own
``fastdds shm clean`` removes every such zombie on the machine; :func:`remove_zombie_segments`
removes the ones that appeared since a snapshot, so a run or a test session leaves ``/dev/shm`` as
it found it. A segment counts as a zombie only if its lock file is unlocked and older than
``min_age_s`` (a starting process creates the file and then locks it); a live process's segment is
never touched.
"""
from __future__ import annotations

import fcntl
import os
import re
import time
from pathlib import Path

SHM_DIR = Path("/dev/shm")
#: A participant's segment (its lock file is the name + ``_el``).
SEGMENT = re.compile(r"^fastrtps_[0-9a-z]{16}$")
#: s a lock file must exist before an unlocked one counts as a dead process's.
MIN_AGE_S = 5.0


def segment_names(shm_dir: Path = SHM_DIR) -> set[str]:
    """Names of the Fast DDS segments in ``shm_dir`` (empty if it does not exist)."""
    try:
        return {n for n in os.listdir(shm_dir) if SEGMENT.match(n)}
    except OSError:
        return set()


def _locked(lock: Path) -> bool:
    """Whether a live process holds ``lock`` (True also when it cannot be checked)."""
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)


def remove_zombie_segments(since: set[str], *, shm_dir: Path = SHM_DIR, min_age_s: float = MIN_AGE_S,
                           now: float | None = None) -> list[str]:
    """Remove the segments (and lock files) of dead processes that were not in ``since``.

    Args:
        since: segment names present before (:func:`segment_names`); those are left alone.
        shm_dir: the shared-memory directory.
        min_age_s: s since the lock file's creation before an unlocked one counts as dead.
        now: the wall clock (s) to compare the lock files' age with (default: now).

    Returns:
        The removed segment names (a file that vanished meanwhile, or that cannot be removed, is
        skipped).
    """
    now = time.time() if now is None else now
    removed = []
    for name in sorted(segment_names(shm_dir) - set(since)):
        seg, lock = shm_dir / name, shm_dir / f"{name}_el"
        try:
            young = now - lock.stat().st_mtime < min_age_s
        except OSError:  # no lock file: not a segment this module knows how to judge
            continue
        if young or _locked(lock):
            continue
        try:
            seg.unlink(missing_ok=True)
            lock.unlink(missing_ok=True)
        except OSError:
            continue
        removed.append(name)
    return removed
