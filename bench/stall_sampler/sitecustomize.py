"""A stall sampler for the node processes of a graph (diagnostics only; not part of the package).

Put this folder first on ``PYTHONPATH`` and set ``PNEUMATIC_STALL_DIR``; every process started as
``python -m pneumatic_control.nodes.NAME`` or ``python -m pneumatic_sim.nodes.NAME`` then runs a
thread that wakes every 2 ms. When it wakes more than ``PNEUMATIC_STALL_MS`` (default 40) ms late
(the process was not scheduled, or another thread held the GIL that long), it appends one line to
``$PNEUMATIC_STALL_DIR/NAME.PID.txt``: wall time (s), how late it woke (ms), and the main thread's
stack at that moment (innermost three frames, then the package's frames), innermost first.
The harness passes the environment on to the nodes, so::

    PNEUMATIC_STALL_DIR=/tmp/stalls PYTHONPATH=bench/stall_sampler \\
        scripts/isolated .venv/bin/python bench/bench_bumpless.py --kind kill --runs 12
    .venv/bin/python bench/stall_report.py /tmp/stalls
"""
import os
import sys
import threading
import time


def _node_name() -> str | None:
    try:
        argv = open("/proc/self/cmdline", "rb").read().split(b"\0")
    except OSError:
        return None
    for a in argv:
        for prefix in (b"pneumatic_control.nodes.", b"pneumatic_sim.nodes."):
            if a.startswith(prefix):
                return a[len(prefix):].decode(errors="replace")
    return None


def _sample(path: str, threshold_s: float) -> None:
    main = threading.main_thread().ident
    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    with open(path, "w", buffering=1) as out:
        out.write(f"start {time.time():.4f}\n")
        last = time.monotonic()
        while True:
            time.sleep(0.002)
            now = time.monotonic()
            late, last = now - last, now
            if late < threshold_s:
                continue
            frame, stack, depth = sys._current_frames().get(main), [], 0
            while frame is not None and len(stack) < 12:
                name = frame.f_code.co_filename
                if depth < 3 or name.startswith(here):
                    stack.append(f"{os.path.basename(name)}:{frame.f_lineno}:{frame.f_code.co_name}")
                depth += 1
                frame = frame.f_back
            out.write(f"{time.time():.4f} {late * 1e3:.1f} {' < '.join(stack)}\n")


_dir, _name = os.environ.get("PNEUMATIC_STALL_DIR"), _node_name()
if _dir and _name:
    try:
        _threshold = float(os.environ.get("PNEUMATIC_STALL_MS", "40")) / 1e3
    except ValueError:
        _threshold = 0.040
    os.makedirs(_dir, exist_ok=True)
    threading.Thread(target=_sample, args=(os.path.join(_dir, f"{_name}.{os.getpid()}.txt"), _threshold),
                     daemon=True, name="stall-sampler").start()
