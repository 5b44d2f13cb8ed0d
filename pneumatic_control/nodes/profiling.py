"""Where a node process's 200 Hz loop spends its time: an opt-in profiler (``PNEUMATIC_PROFILE``).

With the environment variable ``PNEUMATIC_PROFILE=DIR`` a node process (``run_node``) wraps the
functions of the 200 Hz path in timers and, when it stops, writes ``DIR/<prog>-<pid>.json``:
seconds per node and kind of work, and the thread CPU time of the loop and of the executor.
Unset (the default) nothing is wrapped and nothing costs anything. ``bench/bench_profile.py``
runs the graph with it and prints the table in us per sample.

Kinds (self time: a kind's time excludes the kinds it calls):

* ``wait``: the loop's wait set (CPU time of the ``rcl_wait`` calls, ``time.thread_time_ns``);
* ``take``: taking messages from DDS; ``decode`` / ``encode``: the CDR bytes of the samples;
* ``guard``: the input guards; ``publish``: rclpy's ``Publisher.publish``;
* ``compute``: the plant's integration, the observer, the control law, the reference;
* ``callback``: the rest of the nodes' 200 Hz callbacks (matching, the valve driver, tracking,
  the in-process hand-over);
* ``loop``: what is left of the loop thread's CPU time (the loop's own Python, the bus queue).

Sections other than ``wait`` are timed with ``time.perf_counter_ns`` (0.1 us a call here; the
thread CPU clock costs 0.75 us): on a quiet machine a running callback's wall time is its CPU
time. The node a section belongs to is the one whose callback is running.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Callable

#: Environment variable: a directory to write each node process's profile into.
PROFILE_ENV = "PNEUMATIC_PROFILE"
KINDS = ("wait", "take", "decode", "encode", "guard", "publish", "compute", "callback", "loop")


class Profiler:
    """Self time per (node, kind), from nested :meth:`wrap`-ped calls of one thread."""

    def __init__(self) -> None:
        self.seconds: dict[str, dict[str, float]] = {}
        self.node = "process"  #: the node whose callback runs now
        self._stack: list[list[int]] = []  # per open section: [start ns, ns spent in children]
        self.wait_cpu_ns = 0
        self.thread_cpu_start_ns = time.thread_time_ns()
        self.executor_cpu_s: float | None = None  #: the executor thread's CPU time (set at its end)
        self.patched: list[tuple[Any, str, Any]] = []  #: (owner, name, original) of :func:`install`

    def restore(self) -> None:
        """Put back what :func:`install` wrapped."""
        while self.patched:
            owner, name, original = self.patched.pop()
            setattr(owner, name, original)

    def start(self) -> None:
        """The loop starts (in its thread): its CPU time counts from here, and the sections timed
        before (the nodes' construction: kernels compiled, warm-up calls) are forgotten."""
        self.thread_cpu_start_ns = time.thread_time_ns()
        self.seconds.clear()
        self.wait_cpu_ns = 0

    def _add(self, kind: str, ns: int) -> None:
        row = self.seconds.setdefault(self.node, {})
        row[kind] = row.get(kind, 0.0) + ns / 1e9

    def wrap(self, kind: str, fn: Callable[..., Any], *, node: str | None = None) -> Callable[..., Any]:
        """``fn`` timed as ``kind`` (``node``: the callback of that node: sections inside count for it)."""
        clock = time.perf_counter_ns

        def timed(*args: Any, **kwargs: Any) -> Any:
            prev = self.node
            if node is not None:
                self.node = node
            frame = [clock(), 0]
            self._stack.append(frame)
            try:
                return fn(*args, **kwargs)
            finally:
                self._stack.pop()
                spent = clock() - frame[0]
                self._add(kind, spent - frame[1])
                if self._stack:
                    self._stack[-1][1] += spent
                self.node = prev

        timed.__wrapped__ = fn  # type: ignore[attr-defined]
        return timed

    def waited(self, cpu_ns: int) -> None:
        self.wait_cpu_ns += cpu_ns

    def report(self, *, executor_cpu_s: float | None = None) -> dict[str, Any]:
        """The profile: per node and kind (s), and the loop thread's CPU time (s)."""
        total = (time.thread_time_ns() - self.thread_cpu_start_ns) / 1e9
        sections = sum(v for row in self.seconds.values() for v in row.values())
        out = {"nodes": self.seconds, "loop_thread_cpu_s": total, "wait_cpu_s": self.wait_cpu_ns / 1e9,
               "unattributed_loop_s": max(0.0, total - sections - self.wait_cpu_ns / 1e9)}
        if executor_cpu_s is not None:
            out["executor_thread_cpu_s"] = executor_cpu_s
        return out


def _patch(owner: Any, name: str, kind: str, prof: Profiler) -> None:
    original = owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name)
    prof.patched.append((owner, name, original))
    setattr(owner, name, prof.wrap(kind, getattr(owner, name)))


def install() -> Profiler | None:
    """If ``PNEUMATIC_PROFILE`` is set: wrap the 200 Hz path's functions (call before the nodes are
    built) and return the profiler; else None."""
    if not os.environ.get(PROFILE_ENV):
        return None
    from rclpy.publisher import Publisher

    from pneumatic_control.core import controllers, eso, trajectories
    from pneumatic_control.nodes import guard
    from pneumatic_msgs_py import cdr
    from pneumatic_sim import plant
    from pneumatic_sim.nodes import commander

    prof = Profiler()
    _patch(Publisher, "publish", "publish", prof)
    _patch(cdr, "encode", "encode", prof)
    _patch(cdr, "decode", "decode", prof)
    _patch(cdr, "unpack", "decode", prof)
    _patch(guard.GuardedInput, "take", "guard", prof)
    _patch(commander.SourceTaker, "take", "take", prof)
    for cls, name in ((eso.ESO, "update"), (eso.ESO, "reset"), (controllers.BSMC, "step"),
                      (controllers.PID, "step"), (plant.Plant, "step"), (plant.Plant, "reset"),
                      (trajectories.Trajectory, "sample")):
        _patch(cls, name, "compute", prof)
    return prof


def write(prof: Profiler, prog: str, *, executor_cpu_s: float | None = None) -> Path | None:
    """Write the profile to ``$PNEUMATIC_PROFILE/<prog>-<pid>.json`` (None if that fails)."""
    path = Path(os.environ[PROFILE_ENV]) / f"{prog}-{os.getpid()}.json"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(prof.report(executor_cpu_s=executor_cpu_s), indent=1))
    except OSError:
        return None
    return path
