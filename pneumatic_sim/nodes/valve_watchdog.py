"""The valve's independent watchdog: a process of its own, as a valve driver's hardware watchdog is
a circuit of its own.

Why a process: a thread of plant_node needs the interpreter lock to run. On an overloaded machine
a thread holding that lock can be kept off the CPU for hundreds of milliseconds (seen here with
a load of 16 on 2 cores: a watchdog *thread* at SCHED_FIFO went safe 571 ms after its deadline
while the sample loop slept), and no priority of the watchdog thread helps. This process has an
interpreter of its own, runs at SCHED_FIFO if permitted, and shares 64 bytes with the plant
(an anonymous ``memfd`` mapping: no file, nothing left behind):

======  ====================================================================================
word    meaning
======  ====================================================================================
0       ``deadline``: monotonic ns the held command expires (0: disarmed) -- written by the plant
1       ``seq``: incremented by the plant after each write of ``deadline``
2       ``tripped_seq``: the ``seq`` whose deadline this process saw pass
3       ``tripped_at``: monotonic ns it saw it (the time the valve went safe)
4       ``stop``: 1 = exit
5       ``heartbeat``: monotonic ns of this process's latest check
======  ====================================================================================

The plant writes ``deadline`` then ``seq``; this process reads ``seq``, ``deadline``, ``seq`` and
uses the pair only if both reads of ``seq`` agree, then writes ``tripped_at`` then
``tripped_seq``. The plant's :class:`~pneumatic_sim.nodes.valve.ValveDriver` takes a trip of the
current ``seq`` as the valve having gone safe at ``tripped_at`` (before it applies anything
else), so the physics and the record follow this process whatever the plant's threads do.

The process exits when ``stop`` is set or its parent is gone (``PR_SET_PDEATHSIG`` and a parent
check), and checks at least every :data:`POLL_NS`. It runs in a session of its own with SIGINT
ignored: a Ctrl-C of ``ros2 run`` (SIGINT to the foreground group) is for the plant, which then
stops it.
"""
from __future__ import annotations

import mmap
import os
import subprocess
import sys
import time

DEADLINE, SEQ, TRIPPED_SEQ, TRIPPED_AT, STOP, HEARTBEAT = range(6)
SIZE = 64
#: Longest sleep between two checks, ns (a newly armed deadline is seen within it).
POLL_NS = 2_000_000


class WatchdogProcess:
    """Start the watchdog process; the plant side of the shared words.

    Args:
        priority: SCHED_FIFO priority of the process (0: the normal scheduler).

    Raises:
        OSError: no memfd or the process cannot start (the caller keeps its in-process watchdog).
    """

    def __init__(self, *, priority: int = 0) -> None:
        fd = os.memfd_create("valve-watchdog", 0)
        try:
            os.ftruncate(fd, SIZE)
            self._mm = mmap.mmap(fd, SIZE)
            self.q = memoryview(self._mm).cast("q")
            self.proc = subprocess.Popen(  # a session of its own: Ctrl-C of the plant's group is the plant's
                [sys.executable, "-m", __name__, str(fd), str(int(priority)), str(os.getpid())],
                pass_fds=(fd,), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                preexec_fn=_child_setup, start_new_session=True)
        finally:
            os.close(fd)

    def arm(self, deadline_ns: int) -> None:
        """The held command expires at ``deadline_ns`` (monotonic)."""
        self.q[DEADLINE] = int(deadline_ns)
        self.q[SEQ] = self.q[SEQ] + 1

    def disarm(self) -> None:
        self.arm(0)

    def tripped_at(self) -> int | None:
        """Monotonic ns this process saw the current deadline pass, or None."""
        seq = self.q[SEQ]
        if self.q[DEADLINE] > 0 and self.q[TRIPPED_SEQ] == seq:
            at = self.q[TRIPPED_AT]
            return at if self.q[SEQ] == seq else None
        return None

    @property
    def alive(self) -> bool:
        """The process runs and checked within the last 0.5 s."""
        return self.proc.poll() is None and time.monotonic_ns() - self.q[HEARTBEAT] < 500_000_000

    def close(self, timeout: float = 2.0) -> None:
        self.q[STOP] = 1
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _child_setup() -> None:  # in the child, before exec: SIGKILL when the plant goes (no
    import ctypes  # orphan); SIGINT ignored from the start (Python keeps an inherited SIG_IGN)
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except OSError:
        pass


def watch(q: memoryview, parent: int) -> None:
    """The loop of the watchdog process (see the module docstring)."""
    while q[STOP] == 0 and os.getppid() == parent:
        s1 = q[SEQ]
        deadline = q[DEADLINE]
        if q[SEQ] != s1:
            continue  # the plant is writing: read again
        now = time.monotonic_ns()
        q[HEARTBEAT] = now
        if deadline > 0 and now >= deadline and q[TRIPPED_SEQ] != s1:
            q[TRIPPED_AT] = now
            q[TRIPPED_SEQ] = s1
        wait = deadline - now if deadline > now else POLL_NS
        time.sleep(min(wait, POLL_NS) / 1e9)


def main(argv: list[str]) -> int:
    fd, priority, parent = int(argv[1]), int(argv[2]), int(argv[3])
    mm = mmap.mmap(fd, SIZE)
    os.close(fd)
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError:
            pass  # (normal scheduling; the plant logs its own thread's priority)
    watch(memoryview(mm).cast("q"), parent)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
