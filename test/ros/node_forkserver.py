"""A warm parent that forks ready-to-run node processes (for tests that start nodes many times).

Starting a node process costs about 1.5-3 s of CPU here (the interpreter starts twice through the
ROS wheels' bootstrapper, then numpy, numba and rclpy load); the clean-stop test starts each node
50 times. This parent imports the node modules once and, for each line ``start NAME ARGS...`` on
stdin, forks a child in a new process group (one group per ``start`` line: the nodes of one line
share it, as under ``ros2 launch``) that runs the node's real ``main`` with its output in a log
file. It answers ``pids PID=LOG...`` and, for ``wait``, ``exit PID STATUS`` per child once it ended
(STATUS: exit code, or -N when killed by signal N). Nothing rclpy is initialised in the parent
(no DDS threads exist when it forks).

Usage: python node_forkserver.py LOGDIR   (lines on stdin, answers on stdout)
"""
from __future__ import annotations

import os
import sys
import traceback

MAINS = {
    "plant_node": "pneumatic_sim.nodes.plant_node",
    "eso_node": "pneumatic_control.nodes.eso_node",
    "reference_node": "pneumatic_control.nodes.reference_node",
    "controller_node": "pneumatic_control.nodes.controller_node",
}


def _child(module, name: str, args: list[str], log: str, group: int) -> None:
    os.setpgid(0, group)
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    code = 1
    try:
        code = module.main([name, *args])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:
        traceback.print_exc()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def main() -> None:
    import importlib

    logdir = sys.argv[1]
    modules = {n: importlib.import_module(m) for n, m in MAINS.items()}
    print("ready", flush=True)
    children: list[int] = []
    seq = 0
    for line in sys.stdin:
        words = line.split()
        if not words:
            continue
        if words[0] == "wait":
            for pid in children:
                _, status = os.waitpid(pid, 0)
                code = os.waitstatus_to_exitcode(status)
                print(f"exit {pid} {code}", flush=True)
            children = []
            continue
        # start NAME [ARGS...] ; NAME [ARGS...] ; ...  (one process group for the whole line)
        group, pids = 0, []
        for spec in " ".join(words[1:]).split(";"):
            name, *args = spec.split()
            seq += 1
            log = os.path.join(logdir, f"{seq:04d}_{name}.log")
            pid = os.fork()
            if pid == 0:
                _child(modules[name], name, args, log, group)
            os.setpgid(pid, group or pid)  # (also in the child: whichever runs first)
            group = group or pid
            pids.append(f"{pid}={log}")
            children.append(pid)
        print("pids " + " ".join(map(str, pids)), flush=True)


if __name__ == "__main__":
    main()
