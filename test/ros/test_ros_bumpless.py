"""Bumpless restart (issue 7 point 5, the joint test of the controller and the plant): for the
BSMC and the PID, the controller is stopped for 1 s (SIGSTOP / SIGCONT) or killed and started
again mid-run; at resume the valve command steps by at most 2 V (the plant's resume slew limit
and the controller's resume), no end stop is hit, and the tracking error is back under 1 mm within
1 s of resume."""
from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.harness import run_graph
from pneumatic_msgs_py import topics as tp
from rostest_helpers import child_env

pytestmark = [pytest.mark.ros, pytest.mark.slow]

P = 5_000_000
OUTAGE_AT, OUTAGE_S, DURATION = 2.0, 1.0, 5.0


def _plant_has_slew_limit() -> bool:
    from pneumatic_sim.nodes import plant_node

    return "resume_slew_rate" in Path(plant_node.__file__).read_text()


pytestmark.append(pytest.mark.skipif(not _plant_has_slew_limit(),
                                     reason="needs the plant's resume slew limit (resume_slew_rate)"))


def _controller_pid() -> int | None:
    me = str(os.getpid())
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = (d / "stat").read_text().rsplit(")", 1)[1].split()[1]
                cmd = (d / "cmdline").read_bytes()
            except OSError:
                continue
            if ppid == me and b"pneumatic_control.nodes.controller_node" in cmd:
                return int(d.name)
    return None


def _outage(kind: str, watch, started: list) -> None:
    """Wait for the run's 2nd second of measurements, then stop or kill the controller."""
    while len(watch) < OUTAGE_AT * 200:
        time.sleep(0.01)
    pid = _controller_pid()
    assert pid is not None
    started.append(watch[-1])
    if kind == "stop":
        os.kill(pid, signal.SIGSTOP)
        time.sleep(OUTAGE_S)  # (the outage being made, not a wait for a result)
        os.kill(pid, signal.SIGCONT)
    else:  # kill, then the same command line and environment again (as a supervisor would)
        cmd = (Path(f"/proc/{pid}/cmdline").read_bytes().rstrip(b"\0").split(b"\0"))
        env = dict(kv.split(b"=", 1) for kv in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0") if b"=" in kv)
        os.kill(pid, signal.SIGKILL)
        started.append(subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))


@pytest.mark.parametrize("controller", ["bsmc", "pid"])
@pytest.mark.parametrize("kind", ["stop", "kill"])
def test_resume_after_an_outage_is_bumpless(ros_context, domain_id, controller, kind, tmp_path):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    node = Node("outage_watch", context=ros_context)
    stamps: list[int] = []
    node.create_subscription(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name,
                             lambda m: stamps.append(tp.stamp_to_ns(m.header.stamp)), tp.listener_qos(depth=1000))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    out: dict = {}
    started: list = []
    run = threading.Thread(target=lambda: out.update(res=run_graph(
        "1", controller, duration=DURATION, seed=1, env=child_env(domain_id), log_dir=tmp_path,
        grace=5.0)))
    run.start()
    hit = threading.Thread(target=_outage, args=(kind, stamps, started), daemon=True)
    hit.start()
    try:
        while run.is_alive():
            ex.spin_once(timeout_sec=0.05)
    finally:
        run.join()
        ex.shutdown()
        node.destroy_node()
        for p in started[1:]:
            p.send_signal(signal.SIGINT)
            p.wait(timeout=30)
    res = out["res"]
    meas = sorted(res.samples["measurement"])
    t = np.array([s for s, _ in meas])
    applied = np.array([m.applied_voltage for _, m in meas])
    pos = np.array([m.position for _, m in meas])
    a = res.arrays
    sc = get_scenario("1")
    # no end stop: the piston stays inside the stroke with a margin of 5 mm
    assert np.max(np.abs(pos)) < sc.plant.stroke / 2 - 0.005
    # the first command after the outage: the held voltage steps by at most 2 V per sample
    outage_start = started[0]
    after = (t > outage_start) & (t < outage_start + int((OUTAGE_S + 3.0) * 1e9))
    steps = np.abs(np.diff(applied[after]))
    assert steps.max() <= 2.0 + 1e-9, steps.max()
    # back under 1 mm within 1 s of resume (the first sample answered after the outage)
    cmds = np.array(sorted(s for s, _ in res.samples["valve_command"]))
    resume = cmds[cmds > outage_start + int(0.5 * OUTAGE_S * 1e9)][0]
    late = (a["stamp_ns"] >= resume + int(1e9)) & (a["stamp_ns"] <= resume + int(1.5e9))
    assert late.sum() > 50
    err = np.abs(a["position"][late] - a["reference"][late])
    assert err.max() < 0.001, err.max()
