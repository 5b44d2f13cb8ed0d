"""harness/shm.py: only a dead process's segment that appeared since the snapshot is removed."""
from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

import pytest

from pneumatic_control.harness import shm

NAME = "fastrtps_0123456789abcdef"


def _segment(d: Path, name: str = NAME, *, age_s: float = 60.0, lock: bool = True) -> Path:
    (d / name).write_bytes(b"\0" * 64)
    if lock:
        (d / f"{name}_el").touch()
        t = time.time() - age_s
        os.utime(d / f"{name}_el", (t, t))
    return d / name


def test_a_dead_processes_segment_and_its_lock_are_removed(tmp_path):
    seg = _segment(tmp_path)
    assert shm.segment_names(tmp_path) == {NAME}
    assert shm.remove_zombie_segments(set(), shm_dir=tmp_path) == [NAME]
    assert not seg.exists() and not (tmp_path / f"{NAME}_el").exists()


def test_a_live_processes_segment_is_kept(tmp_path):
    seg = _segment(tmp_path)
    with open(tmp_path / f"{NAME}_el", "rb") as held:  # (another open file: flock conflicts)
        fcntl.flock(held, fcntl.LOCK_EX)
        assert shm.remove_zombie_segments(set(), shm_dir=tmp_path) == []
    assert seg.exists()


@pytest.mark.parametrize("case", ["present before", "lock younger than min_age", "no lock file", "other name"])
def test_what_is_not_a_new_zombie_is_left_alone(tmp_path, case):
    name = {"other name": "fastrtps_port7400"}.get(case, NAME)
    seg = _segment(tmp_path, name, age_s=1.0 if case == "lock younger than min_age" else 60.0,
                   lock=case != "no lock file")
    since = {NAME} if case == "present before" else set()
    assert shm.remove_zombie_segments(since, shm_dir=tmp_path) == []
    assert seg.exists()


def test_a_missing_directory_is_nothing_to_do(tmp_path):
    assert shm.segment_names(tmp_path / "none") == set()
    assert shm.remove_zombie_segments(set(), shm_dir=tmp_path / "none") == []
