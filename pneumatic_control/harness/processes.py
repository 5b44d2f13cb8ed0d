"""Starting and stopping the graph's processes (as ``ros2 run`` / ``ros2 launch`` would)."""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any, Mapping


def pdeathsig() -> None:  # in the child: SIGINT if the harness dies (no orphaned 200 Hz loops)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGINT))  # PR_SET_PDEATHSIG
    except OSError:
        pass


def ros_args(namespace: str, params: Mapping[str, Any], params_file: str | None) -> list[str]:
    args = ["--ros-args"]
    if namespace != "/":
        args += ["-r", f"__ns:={namespace}"]
    if params_file:
        args += ["--params-file", str(params_file)]
    for k, v in params.items():
        text = ("true" if v else "false") if isinstance(v, bool) else (
            repr(float(v)) if isinstance(v, float) else str(v))
        args += ["-p", f"{k}:={text}"]
    return args


def stop_processes(procs: Mapping[str, subprocess.Popen], grace: float) -> dict[str, tuple[int | None, float, str]]:
    """SIGINT every process, then SIGTERM / SIGKILL the ones still running after ``grace`` s."""
    t0 = time.monotonic()
    out: dict[str, tuple[int | None, float, str]] = {}
    for name, p in procs.items():
        if p.poll() is not None:
            out[name] = (p.returncode, 0.0, "exited")
        else:
            p.send_signal(signal.SIGINT)
    for sig, wait in (("SIGINT", grace), ("SIGTERM", 2.0), ("SIGKILL", 5.0)):
        deadline = time.monotonic() + wait
        for name, p in procs.items():
            if name in out:
                continue
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
                out[name] = (p.returncode, time.monotonic() - t0, sig)
            except subprocess.TimeoutExpired:
                pass
        alive = [p for n, p in procs.items() if n not in out]
        if not alive:
            break
        for p in alive:
            if sig == "SIGINT":
                p.terminate()
            elif sig == "SIGTERM":
                p.kill()
    for name, p in procs.items():  # unkillable: report it
        out.setdefault(name, (p.poll(), time.monotonic() - t0, "SIGKILL"))
    return out


def last_line(path: Path) -> str:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "(no log)"
    return lines[-1] if lines else "(empty log)"


def cpu_seconds(pids: Mapping[str, int]) -> dict[str, float]:
    """CPU time (user + system, s) of each process and its descendants, from ``/proc`` (Linux;
    empty where it cannot be read)."""
    tick = os.sysconf("SC_CLK_TCK")
    stat: dict[int, tuple[int, float]] = {}  # pid -> (parent, cpu s)
    try:
        entries = [d for d in os.listdir("/proc") if d.isdigit()]
    except OSError:
        return {}
    for d in entries:
        try:
            with open(f"/proc/{d}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        stat[int(d)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick)
    out = {}
    for name, pid in pids.items():
        if pid not in stat:
            continue
        tree, todo = {pid}, [pid]
        while todo:
            parent = todo.pop()
            kids = [c for c, (pp, _) in stat.items() if pp == parent and c not in tree]
            tree.update(kids)
            todo += kids
        out[name] = sum(stat[q][1] for q in tree)
    return out
