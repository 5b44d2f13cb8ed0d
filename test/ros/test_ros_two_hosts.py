"""The graph split over two "hosts": two network namespaces joined by a veth pair.

Host A (namespace ``pnc<pid>a``, 10.201.0.1/30) runs the plant and the recorder; host B
(``pnc<pid>b``, 10.201.0.2/30) the observer, the reference and the controller. Each namespace has
only its loopback and its end of the veth pair, so nothing can leave through a real interface.
Discovery: the default multicast (``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``) over the link, what
docs/ROS.md recommends for two machines on a dedicated link, and UDP only (two hosts share no
memory). With ``LOCALHOST`` plus ``ROS_STATIC_PEERS`` one participant of one host stayed
undiscovered by the other in 11 of 35 runs (docs/ROS.md "Across machines"). The test creates its
namespaces and always deletes them (which also deletes the veth pair). Root only.

Tracking as on one host: in lockstep the recorded bag equals the offline loop sample for sample;
in real time the loop tracks as on one host (the one-host bounds of test_ros_graph.py). The veth
counters show the samples crossed the link (not a shared-memory shortcut between namespaces).
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pneumatic_control.bag.analyze import analyze_bag
from pneumatic_control.bag.reader import open_bag
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate
from pneumatic_control.harness.processes import ros_args, stop_processes
from rostest_helpers import child_env

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ADDRESS = {"a": "10.201.0.1", "b": "10.201.0.2"}
PLACEMENT = {"plant_node": "a", "recorder": "a", "eso_node": "b", "reference_node": "b", "controller_node": "b"}
MODULES = {"plant_node": "pneumatic_sim.nodes.plant_node", "eso_node": "pneumatic_control.nodes.eso_node",
           "reference_node": "pneumatic_control.nodes.reference_node",
           "controller_node": "pneumatic_control.nodes.controller_node"}
DURATION, SEED = 5.0, 5


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "needs root (creates network namespaces and a veth pair)"
    if shutil.which("ip") is None:
        return "needs iproute2 (ip)"
    return None


def _ip(*args: str, ns: str | None = None) -> str:
    cmd = (["ip", "netns", "exec", ns, "ip"] if ns else ["ip"]) + list(args)
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, f"{' '.join(cmd)}: {r.stderr.strip()}"
    return r.stdout


@pytest.fixture
def hosts():
    """Two namespaces joined by a veth pair: {"a": name, "b": name}; deleted afterwards."""
    reason = _why_not()
    if reason:
        pytest.skip(reason)
    tag = f"pnc{os.getpid() % 100000}"
    ns = {"a": f"{tag}a", "b": f"{tag}b"}
    dev = {"a": f"{tag}va", "b": f"{tag}vb"}
    made = []
    try:
        for side in "ab":
            _ip("netns", "add", ns[side])
            made.append(ns[side])
        _ip("link", "add", dev["a"], "type", "veth", "peer", "name", dev["b"], "netns", ns["b"], ns=ns["a"])
        for side in "ab":
            _ip("addr", "add", f"{ADDRESS[side]}/30", "dev", dev[side], ns=ns[side])
            _ip("link", "set", dev[side], "up", ns=ns[side])
            _ip("link", "set", "lo", "up", ns=ns[side])
            _ip("route", "add", "224.0.0.0/4", "dev", dev[side], ns=ns[side])  # DDS discovery multicast
        yield {**ns, "dev_a": dev["a"], "dev_b": dev["b"]}
    finally:
        for name in made:
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=30)


def _env(side: str, domain_id: int) -> dict[str, str]:
    env = child_env(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"  # multicast over the link: no real interface here
    env.pop("ROS_STATIC_PEERS", None)
    # two hosts share no memory: UDP only (Fast DDS's shared-memory transport would join the two
    # namespaces through /dev/shm)
    env["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    return env


def _commands(lockstep: bool, bag: Path) -> dict[str, list[str]]:
    common = {"case": "1"}
    # in lockstep each node's first sample waits for its two readers (the node that takes it and
    # the recorder), as run_graph has it: a volatile reader matched after sample 0 never gets it
    sim = {"use_sim_time": True, "first_sample_subscribers": 2} if lockstep else {}
    params = {
        "plant_node": {**common, "seed": SEED, "duration": DURATION, "wait_for_subscribers": 4,
                       "clock": "lockstep" if lockstep else "realtime", "start_delay": 0.5},
        "eso_node": {**common, **sim}, "reference_node": {**common, **sim},
        "controller_node": {**common, **sim, "controller": "bsmc", "exact_reference": lockstep},
    }
    cmds = {name: [sys.executable, "-m", MODULES[name]] + ros_args("/", p, None) for name, p in params.items()}
    cmds["recorder"] = [sys.executable, "-m", "pneumatic_control.bag.recorder", str(bag),
                        "--meta", "case=1", "--meta", "controller=bsmc", "--meta", f"seed={SEED}",
                        "--expect-messages", str(int(DURATION * 200))]
    return cmds


def _counter(hosts: dict, side: str, what: str) -> int:
    r = subprocess.run(["ip", "netns", "exec", hosts[side], "cat",
                        f"/sys/class/net/{hosts['dev_' + side]}/statistics/{what}"],
                       capture_output=True, text=True, timeout=30)
    return int(r.stdout)


def _run(hosts: dict, domain_id: int, tmp_path: Path, lockstep: bool) -> Path:
    bag, logs = tmp_path / "bag", {}
    procs: dict[str, subprocess.Popen] = {}
    try:
        for name, cmd in _commands(lockstep, bag).items():
            side = PLACEMENT[name]
            logs[name] = tmp_path / f"{name}.log"
            with open(logs[name], "wb") as f:
                procs[name] = subprocess.Popen(["ip", "netns", "exec", hosts[side], *cmd], env=_env(side, domain_id),
                                               stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + 120.0
        while b"finished:" not in logs["plant_node"].read_bytes():
            assert time.monotonic() < deadline, {n: p.read_text()[-1500:] for n, p in logs.items()}
            dead = {n: logs[n].read_text()[-1500:] for n, p in procs.items() if p.poll() is not None}
            assert not dead, dead
            time.sleep(0.1)
        # the bag has the run (its "matched" is the reader's side; a writer on the other host may
        # match the recorder late and then sends its transient-local history): then stop; a
        # short bag after 30 s is for the assertions below to report
        settle = time.monotonic() + 30.0
        while b"messages on every topic" not in logs["recorder"].read_bytes() and time.monotonic() < settle:
            time.sleep(0.1)
        nodes = {n: p for n, p in procs.items() if n != "recorder"}
        stop_processes(nodes, 5.0)
        stop_processes({"recorder": procs["recorder"]}, 15.0)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
                p.wait()
    for name, log in logs.items():
        assert "Traceback" not in log.read_text(), log.read_text()[-3000:]
    print(logs["plant_node"].read_text().strip().splitlines()[-1])  # latency over the link
    return bag


@pytest.mark.parametrize("lockstep", [pytest.param(True, marks=pytest.mark.load_tolerant), False],
                         ids=["lockstep", "realtime"])
def test_graph_split_over_two_hosts_tracks_as_on_one(hosts, domain_id, tmp_path, lockstep):
    for side in "ab":  # each host: its loopback and its end of the link, nothing else
        links = sorted(line.split(":")[1].strip().split("@")[0] for line in _ip("-o", "link", "show", ns=hosts[side]).splitlines())
        assert links == sorted(["lo", hosts["dev_" + side]]), links
    sent0 = {side: _counter(hosts, side, "tx_bytes") for side in "ab"}
    bag = open_bag(_run(hosts, domain_id, tmp_path, lockstep))
    n = int(DURATION * 200)
    sent = {side: _counter(hosts, side, "tx_bytes") - sent0[side] for side in "ab"}
    # a measurement (A -> B) and a command (B -> A) are > 100 bytes each: every sample crossed
    assert sent["a"] > 100 * n and sent["b"] > 100 * n, sent
    print(f"bytes over the link: A -> B {sent['a']}, B -> A {sent['b']} ({n} samples)")
    off = simulate(get_scenario("1"), "bsmc", seed=SEED, duration=DURATION)
    meas, cmd = bag.samples("measurement"), bag.samples("valve_command")
    assert len(meas) == n and len(cmd) == n
    res = analyze_bag(bag)
    if lockstep:  # exactly the offline loop, across the link
        np.testing.assert_allclose(meas.column("position"), off["position"], rtol=0, atol=1e-6)
        np.testing.assert_allclose(cmd.column("voltage"), off["voltage"], rtol=0, atol=1e-6)
        assert abs(res.metrics["rmse_m"] - off.metrics["rmse_m"]) <= 1e-9
    else:  # the one-host bounds of test_ros_graph.py (timing figures: bench_loop.py)
        assert res.metrics["rmse_m"] <= 2.5 * off.metrics["rmse_m"]
        assert res.metrics["max_error_m"] < 0.01
