"""Real-time scheduling of a node process: SCHED_FIFO, ``mlockall`` and CPU affinity, per thread.

:func:`~pneumatic_control.nodes.params.run_node` declares the parameters ``rt_priority`` and
``cpu_affinity`` on every node and, once the nodes are built and before they spin, calls
:func:`apply_realtime`. Linux applies ``sched_setscheduler`` and ``sched_setaffinity`` to ONE
thread, so it is applied to every thread of the process (``/proc/self/task``: the rclpy/DDS
threads already running, the valve watchdog thread); threads created later inherit the setting
from the thread that creates them.

A thread that already runs under SCHED_FIFO at a HIGHER priority than ``rt_priority`` (the plant's
valve watchdog thread, ``watchdog_rt_priority``) keeps it: it must preempt the loop it guards.

When the OS refuses (no CAP_SYS_NICE and RLIMIT_RTPRIO below the priority, a container, no
CAP_IPC_LOCK and RLIMIT_MEMLOCK too small for ``mlockall``, CPUs outside the process's cpuset),
:func:`apply_realtime` undoes the scheduling part (every thread back to SCHED_OTHER) and returns
ONE line saying what was refused and why; it never raises. No rclpy in here.
"""
from __future__ import annotations

import ctypes
import errno
import os
from dataclasses import dataclass, field

#: ``mlockall`` flags (<sys/mman.h>).
MCL_CURRENT, MCL_FUTURE = 1, 2


def present_cpus() -> frozenset[int]:
    """The CPUs of this machine (``/sys/devices/system/cpu/present``; else ``os.cpu_count()``)."""
    try:
        with open("/sys/devices/system/cpu/present", encoding="ascii") as f:
            return frozenset(parse_cpu_list(f.read().strip()))
    except (OSError, ValueError):
        return frozenset(range(os.cpu_count() or 1))


def parse_cpu_list(text: str) -> frozenset[int]:
    """The CPUs of a list like ``0``, ``0,1``, ``0-3``, ``0-1,3`` (the kernel's cpulist format).

    Raises:
        ValueError: not such a list (one line saying why).
    """
    cpus: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        if not lo.strip().isdigit() or (sep and not hi.strip().isdigit()):
            raise ValueError(f"{text!r} is not a CPU list like '0', '0,1' or '0-3'")
        a, b = int(lo), int(hi) if sep else int(lo)
        if b < a:
            raise ValueError(f"{text!r}: the range {part} is empty (write low-high)")
        cpus.update(range(a, b + 1))
    return frozenset(cpus)


def check_cpu_affinity(text: str) -> str | None:
    """Why ``text`` is not an acceptable ``cpu_affinity`` value ('' = all CPUs), or None."""
    if not text.strip():
        return None
    try:
        cpus = parse_cpu_list(text)
    except ValueError as exc:
        return f"cpu_affinity {exc}"
    absent = sorted(cpus - present_cpus())
    if absent:
        return (f"cpu_affinity {text!r}: CPU {format_cpus(absent)} not present "
                f"(this machine has {format_cpus(present_cpus())})")
    return None


def format_cpus(cpus: frozenset[int] | list[int] | set[int]) -> str:
    """``{0, 1, 3}`` -> ``'0-1,3'``."""
    runs: list[list[int]] = []
    for c in sorted(cpus):
        if runs and c == runs[-1][-1] + 1:
            runs[-1].append(c)
        else:
            runs.append([c])
    return ",".join(str(r[0]) if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in runs)


def thread_ids() -> list[int]:
    """The TIDs of this process's threads (``/proc/self/task``)."""
    return sorted(int(t) for t in os.listdir("/proc/self/task") if t.isdigit())


@dataclass
class RealtimeResult:
    """What :func:`apply_realtime` did.

    Attributes:
        fifo: the threads run under SCHED_FIFO at the priority asked.
        locked: ``mlockall`` succeeded.
        cpus: the CPU set the threads run on (None: not changed).
        kept: TID -> priority of the threads that kept a higher SCHED_FIFO priority of their own.
        refused: what the OS refused and why, one item each (empty when nothing was).
    """

    fifo: bool = False
    locked: bool = False
    cpus: frozenset[int] | None = None
    kept: dict[int, int] = field(default_factory=dict)
    refused: list[str] = field(default_factory=list)

    def warning(self) -> str | None:
        """The ONE warning line of the refusals, or None."""
        if not self.refused:
            return None
        tail = "" if self.fifo else "; running with the normal scheduler"
        return "real-time settings refused: " + "; ".join(self.refused) + tail


def _why(exc: OSError, what: str) -> str:
    if exc.errno == errno.EPERM:
        hint = {"sched": "no CAP_SYS_NICE and RLIMIT_RTPRIO below the priority (root or "
                         "CAP_SYS_NICE needed)",
                "mlock": "no CAP_IPC_LOCK and RLIMIT_MEMLOCK 0",
                "cpus": "not permitted"}[what]
        return f"{os.strerror(exc.errno)}: {hint}"
    if exc.errno == errno.ENOMEM and what == "mlock":
        return f"{os.strerror(exc.errno)}: the process is larger than RLIMIT_MEMLOCK (no CAP_IPC_LOCK)"
    if exc.errno == errno.EINVAL and what == "cpus":
        return f"{os.strerror(exc.errno)}: none of them is in this process's allowed CPU set (cpuset)"
    return os.strerror(exc.errno) if exc.errno else str(exc)


def _mlockall() -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def _fifo_priority(tid: int) -> int:
    """The SCHED_FIFO/SCHED_RR priority of thread ``tid`` (0 under another policy or gone)."""
    try:
        if os.sched_getscheduler(tid) in (os.SCHED_FIFO, os.SCHED_RR):
            return os.sched_getparam(tid).sched_priority
    except OSError:
        pass
    return 0


def apply_realtime(*, priority: int, cpus: frozenset[int] | None) -> RealtimeResult:
    """Put every thread of this process under SCHED_FIFO ``priority`` (1-99; 0: leave the
    scheduler alone) with ``mlockall(MCL_CURRENT | MCL_FUTURE)``, and on ``cpus`` (None: leave
    the affinity alone). Never raises: a refusal is in :attr:`RealtimeResult.refused`, and a
    refused SCHED_FIFO leaves every thread under SCHED_OTHER."""
    res = RealtimeResult()
    tids = thread_ids()
    if cpus:
        try:
            for tid in tids:
                try:
                    os.sched_setaffinity(tid, cpus)
                except ProcessLookupError:  # (the thread ended meanwhile)
                    continue
            got = frozenset(os.sched_getaffinity(0))
            res.cpus = got
            if got != cpus:
                res.refused.append(f"cpu_affinity {format_cpus(cpus)}: CPU {format_cpus(cpus - got)} "
                                   f"not in this process's allowed set, running on {format_cpus(got)}")
        except OSError as exc:
            res.refused.append(f"cpu_affinity {format_cpus(cpus)} ({_why(exc, 'cpus')})")
    if priority <= 0:
        return res
    try:
        _mlockall()
        res.locked = True
    except OSError as exc:
        res.refused.append(f"mlockall ({_why(exc, 'mlock')})")
    higher = {tid: p for tid in tids if (p := _fifo_priority(tid)) > priority}
    try:
        for tid in tids:
            if tid in higher:
                continue  # (the watchdog thread: above the loop it guards)
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            except ProcessLookupError:
                continue
        res.fifo, res.kept = True, higher
    except OSError as exc:
        res.refused.append(f"SCHED_FIFO priority {priority} ({_why(exc, 'sched')})")
        for tid in tids:  # (the threads done before the refusal: back to the normal scheduler)
            if tid not in higher:
                try:
                    os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                except OSError:
                    pass
    return res
