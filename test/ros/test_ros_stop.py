"""Clean stop (issue 7 point 9): SIGINT to the node, SIGINT to the whole process group (what Ctrl-C
of ``ros2 run`` / ``ros2 launch`` sends) and SIGTERM stop every node with exit status 0 and no
traceback while it publishes at 200 Hz.

The four nodes run as one graph (the plant free-running, so every node is in its 200 Hz path)
and are stopped together, the way rotating over the three and the stop instant moving over the
sample period: ``REPEATS`` times with processes forked from a warm parent (node_forkserver.py:
the real ``main`` of each node, without paying the interpreter start 200 times), and once per way
with processes started as ``ros2 run`` starts them."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rostest_helpers import node_cmd

pytestmark = [pytest.mark.ros, pytest.mark.slow]

REPEATS = 50
NODES = {
    "plant_node": ("pneumatic_sim.nodes.plant_node", "-p", "duration:=0.0"),
    "eso_node": ("pneumatic_control.nodes.eso_node",),
    "reference_node": ("pneumatic_control.nodes.reference_node",),
    "controller_node": ("pneumatic_control.nodes.controller_node",),
}
WAYS = ("SIGINT", "SIGINT to the group", "SIGTERM")
#: s a node may take to exit after the signal before the test kills it and fails (a hung stop
#: fails the test instead of hanging the suite: seen once, a node spinning 8 min in
#: rmw_destroy_node with a Fast DDS profile since withdrawn, docs/ROS.md)
STOP_TIMEOUT_S = 30.0
BAD = ("Traceback", "RCLError", "Segmentation")


def _wait_publishing(ctx, alive, timeout=60.0) -> int:
    """Until the controller has answered 40 samples: every node is then in its 200 Hz path."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from pneumatic_msgs_py import topics as tp

    node = Node("stop_watcher", context=ctx)
    got = []
    node.create_subscription(tp.VALVE_COMMAND.msg_type, tp.VALVE_COMMAND.name, lambda m: got.append(1),
                             tp.CONTROL_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        deadline = time.monotonic() + timeout
        while len(got) < 40 and time.monotonic() < deadline and alive():
            ex.spin_once(timeout_sec=0.05)
        return len(got)
    finally:
        ex.shutdown()
        node.destroy_node()


def _signal(way: str, pids: list[int], group: int) -> None:
    if way == "SIGINT to the group":
        os.killpg(group, signal.SIGINT)
    else:
        for pid in pids:
            os.kill(pid, getattr(signal, way))


def _running(pid: int) -> bool:
    """The process exists and has not exited (a zombie waiting for its parent has)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


class ForkServer:
    def __init__(self, env, logdir: Path) -> None:
        self.p = subprocess.Popen([sys.executable, str(Path(__file__).with_name("node_forkserver.py")),
                                   str(logdir)], env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  text=True)
        assert self.p.stdout.readline().strip() == "ready"

    def start(self) -> dict[int, str]:
        line = " ; ".join(" ".join([n, "--ros-args", *a]) for n, (_, *a) in NODES.items())
        self.p.stdin.write(f"start {line}\n")
        self.p.stdin.flush()
        words = self.p.stdout.readline().split()
        assert words[0] == "pids", words
        return dict((int(w.split("=", 1)[0]), w.split("=", 1)[1]) for w in words[1:])

    def wait(self, n: int) -> dict[int, int]:
        self.p.stdin.write("wait\n")
        self.p.stdin.flush()
        out = {}
        for _ in range(n):
            _, pid, code = self.p.stdout.readline().split()
            out[int(pid)] = int(code)
        return out

    def close(self) -> None:
        self.p.stdin.close()
        self.p.wait(timeout=10)


def test_every_node_stops_cleanly_many_times(ros_context, node_env, tmp_path):
    failures = []
    server = ForkServer(node_env, tmp_path)
    try:
        for i in range(REPEATS):
            way = WAYS[i % len(WAYS)]
            logs = server.start()
            pids = list(logs)
            n = _wait_publishing(ros_context, lambda: all(os.path.exists(f"/proc/{p}") for p in pids))
            time.sleep(0.0013 * (i % 4))  # (a different phase of the 5 ms period each time)
            _signal(way, pids, pids[0])
            deadline = time.monotonic() + STOP_TIMEOUT_S
            while any(_running(p) for p in pids) and time.monotonic() < deadline:
                time.sleep(0.05)
            for pid in [p for p in pids if _running(p)]:
                os.kill(pid, signal.SIGKILL)
                failures.append((i, way, Path(logs[pid]).name, n, f"still running {STOP_TIMEOUT_S:g} s "
                                 "after the signal: killed", Path(logs[pid]).read_text(errors="replace")[-1500:]))
            codes = server.wait(len(pids))
            for pid, log in logs.items():
                text = Path(log).read_text(errors="replace")
                if n < 40 or codes[pid] != 0 or any(b in text for b in BAD):
                    failures.append((i, way, Path(log).name, n, codes[pid], text[-1500:]))
    finally:
        server.close()
    assert not failures, failures[:3]


@pytest.mark.parametrize("way", WAYS)
def test_nodes_started_as_ros2_run_does_stop_cleanly(ros_context, node_env, way):
    procs, group = {}, 0
    for name, (module, *args) in NODES.items():
        p = subprocess.Popen(node_cmd(module, *args), env=node_env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, process_group=group)
        group = group or p.pid
        procs[name] = p
    try:
        n = _wait_publishing(ros_context, lambda: all(p.poll() is None for p in procs.values()))
        assert n >= 40, {name: p.poll() for name, p in procs.items()}
        _signal(way, [p.pid for p in procs.values()], group)
        for name, p in procs.items():
            out = p.communicate(timeout=20)[0]
            assert p.returncode == 0 and not any(b in out for b in BAD), (name, p.returncode, out[-1500:])
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()
