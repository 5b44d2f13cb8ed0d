"""Clean stop (issue 7 point 9): SIGINT to the node, SIGINT to the whole process group (what Ctrl-C
of ``ros2 run`` / ``ros2 launch`` sends) and SIGTERM stop every node with exit status 0 and no
traceback while it publishes at 200 Hz.

The four nodes run as one graph (the plant free-running, so every node is in its 200 Hz path)
and are stopped together, the way rotating over the three and the stop instant moving over the
sample period: ``REPEATS`` times with processes forked from the warm parent of the test session
(:mod:`pneumatic_control.harness.forkserver`: the real ``main`` of each node, without paying the
interpreter start 200 times), and once per way with processes started as ``ros2 run`` starts
them."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from pneumatic_control.harness import forkserver
from rostest_helpers import node_cmd

pytestmark = [pytest.mark.ros, pytest.mark.slow]

#: stops of the whole graph (PNEUMATIC_STOP_REPEATS: more, to hunt a rare hang)
REPEATS = int(os.environ.get("PNEUMATIC_STOP_REPEATS", "12"))
NODES = {
    "plant_node": ("pneumatic_sim.nodes.plant_node", "-p", "duration:=0.0"),
    "eso_node": ("pneumatic_control.nodes.eso_node",),
    "reference_node": ("pneumatic_control.nodes.reference_node",),
    "controller_node": ("pneumatic_control.nodes.controller_node",),
}
WAYS = ("SIGINT", "SIGINT to the group", "SIGTERM")
#: s a node may take to exit after the signal before the test kills it and fails (a hung stop
#: fails the test instead of hanging the suite: seen once, a node spinning 8 min in
#: rmw_destroy_node with a Fast DDS profile since withdrawn, docs/ROS.md; run_node bounds its
#: own teardown to 10 s now)
STOP_TIMEOUT_S = 30.0
BAD = ("Traceback", "RCLError", "Segmentation")
#: what a stopped node's log shows when its ROS teardown overran its bound (run_node's warning,
#: or faulthandler's header when the hung call held the interpreter); the process then exits
#: with status 0: reported by the test, with the stacks, not a failure
TEARDOWN_HUNG = ("warning: the ROS teardown did not finish", "Timeout (0:00:11)!")


def _native_stacks(pid: int) -> str:
    """The threads' native stacks of a hung process (gdb, when installed): where the stop hangs."""
    gdb = shutil.which("gdb")
    if gdb is None:
        return "(gdb not installed: no stacks)"
    try:
        out = subprocess.run([gdb, "-p", str(pid), "-batch", "-nx", "-ex", "thread apply all bt 25"],
                             capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"(gdb failed: {exc})"
    return "\n".join(line for line in out.splitlines() if line.startswith(("Thread", "#")))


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


def _fork_graph(env, logdir: Path, i: int) -> dict[int, tuple[object, Path]]:
    """The four nodes forked from the warm parent, in one process group (as under ``ros2 launch``)."""
    out, group = {}, 0
    for name, (module, *args) in NODES.items():
        log = logdir / f"{i:02d}_{name}.log"
        with open(log, "wb") as f:
            p = forkserver.popen(node_cmd(module, *args), env=env, stdout=f, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, process_group=group)
        group = group or p.pid
        out[p.pid] = (p, log)
    return out


def test_every_node_stops_cleanly_many_times(ros_context, node_env, tmp_path):
    failures, hung = [], []
    for i in range(REPEATS):
        way = WAYS[i % len(WAYS)]
        graph = _fork_graph(node_env, tmp_path, i)
        pids = list(graph)
        n = _wait_publishing(ros_context, lambda: all(p.poll() is None for p, _ in graph.values()))
        time.sleep(0.0013 * (i % 4))  # (a different phase of the 5 ms period each time)
        _signal(way, pids, pids[0])
        for pid, (p, log) in graph.items():
            try:
                code = p.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                stacks = _native_stacks(pid)
                (tmp_path / f"{i:02d}_{log.stem}.stacks.txt").write_text(stacks)
                p.kill()
                code = (f"still running {STOP_TIMEOUT_S:g} s after the signal: killed ({p.wait(10)}); "
                        f"its stacks: {stacks[:3000]}")
            text = log.read_text(errors="replace")
            if n < 40 or code != 0 or any(b in text for b in BAD):
                failures.append((i, way, log.name, n, code, text[-1500:]))
            elif any(m in text for m in TEARDOWN_HUNG):  # (stopped, exit 0, within the bound)
                at = min(text.index(m) for m in TEARDOWN_HUNG if m in text)
                hung.append((i, way, log.name, text[at:][:3000]))
    for h in hung:
        print("a bounded teardown (the middleware's clean-up hung):", h)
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
