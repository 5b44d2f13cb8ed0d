"""A killed node's Fast DDS shared-memory segment is found dead and removed; a live node's is kept
(harness/shm.py, on real reference_node processes; run_graph and the test session call it)."""
from __future__ import annotations

import re
import signal
import subprocess
import time
from pathlib import Path

from pneumatic_control.harness import shm
from pneumatic_control.harness.processes import stop_processes
from rostest_helpers import child_env, node_cmd

NODE = node_cmd("pneumatic_control.nodes.reference_node", "-p", "case:=1")


def _segment_of(pid: int) -> str | None:
    """The process's own segment: of those it maps (its peers' too), the one whose lock file it
    holds (an ``flock`` in /proc/locks: ``N: FLOCK ADVISORY WRITE PID MAJ:MIN:INODE ...``)."""
    held = {line.split()[5].rsplit(":", 1)[1] for line in Path("/proc/locks").read_text().splitlines()
            if line.split()[1:2] == ["FLOCK"] and line.split()[4] == str(pid)}
    for name in sorted(set(re.findall(r"/dev/shm/(fastrtps_[0-9a-z]{16})\n", Path(f"/proc/{pid}/maps").read_text()))):
        try:
            if str((shm.SHM_DIR / f"{name}_el").stat().st_ino) in held:
                return name
        except OSError:
            continue
    return None


def test_a_killed_nodes_segment_is_removed_and_a_live_ones_kept(domain_id):
    env = child_env(domain_id)
    killed, live = (subprocess.Popen(NODE, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                    for _ in range(2))
    try:
        deadline = time.monotonic() + 60.0
        while _segment_of(killed.pid) is None or _segment_of(live.pid) is None:
            assert killed.poll() is None and live.poll() is None, "a node exited during start-up"
            assert time.monotonic() < deadline, "no shared-memory segment within 60 s"
            time.sleep(0.05)
        dead_seg, live_seg = _segment_of(killed.pid), _segment_of(live.pid)
        killed.send_signal(signal.SIGKILL)
        killed.wait(timeout=20)
        assert (shm.SHM_DIR / dead_seg).exists()  # (what a SIGKILL leaves behind)
        # (only these two are judged, at any age: parallel tests' processes may be starting)
        removed = shm.remove_zombie_segments(shm.segment_names() - {dead_seg, live_seg}, min_age_s=0.0)
        assert removed == [dead_seg]
        assert not (shm.SHM_DIR / dead_seg).exists() and not (shm.SHM_DIR / f"{dead_seg}_el").exists()
        assert (shm.SHM_DIR / live_seg).exists()
    finally:
        stop_processes({"killed": killed, "live": live}, grace=20.0)
