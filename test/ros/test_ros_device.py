"""plant_node with ``backend: device`` on the Modbus TCP hardware twin (a real pymodbus server
over loopback): the graph tracks case 1 through the driver, and each I/O fault sends the valve to
0 V within 2 samples (the frozen encoder: once it is seen, ``frozen_samples`` in), latches ERROR
on /diagnostics with the reason, refuses commands, and ``~/reset`` recovers without a restart."""
from __future__ import annotations

import socket
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from plant_rig import PlantRig
from pneumatic_control.plant.devices import bundled_device, load_device
from pneumatic_control.plant.modbus_twin import ModbusTwin
from pneumatic_msgs_py import topics as tp
from twin_graph import assert_tracks_or_held, run_on_twin

pytestmark = pytest.mark.ros

ERROR = 2
#: A square wave around mid-stroke: the piston keeps moving, away from its end stops.
SQUARE = 2.5
FROZEN_SAMPLES = 20


#: Reply timeout of the driver and the plant node's io_timeout, s: far above the 5 ms period (a
#: bench's would be 4 ms and one period), as this shared test machine stalls processes for tens of
#: ms under load and the node must not take that for a device fault; the stall fault outlasts them.
REPLY_TIMEOUT, IO_TIMEOUT = 0.1, 0.25


def device_file(tmp_path: Path, port: int, *, timeout_s: float = REPLY_TIMEOUT) -> Path:
    data = yaml.safe_load(bundled_device("modbus_twin.yaml").read_text())
    data["modbus"].update(port=port, timeout_s=timeout_s)
    data["encoder"]["frozen_voltage_v"] = 0.5  # (the square wave keeps the valve open all the time)
    path = tmp_path / "device.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Square:
    """The scripted controller: +-SQUARE V every 10 samples, plus a pull towards mid-stroke (so
    the piston moves all the time and stays away from its end stops)."""

    def __init__(self) -> None:
        self.rig: PlantRig | None = None

    def __call__(self, k: int) -> float:
        y = self.rig.meas[k].position if self.rig is not None and k in self.rig.meas else 0.0
        return max(-4.0, min(4.0, (SQUARE if (k // 10) % 2 else -SQUARE) - 30.0 * y))


def reset_until_reopened(rig: PlantRig, timeout: float = 20.0) -> str:
    """~/reset until the node reopens the device (the twin may still be coming back)."""
    deadline = time.monotonic() + timeout
    while not (resp := rig.trigger("reset")).success:
        assert time.monotonic() < deadline, resp.message
        time.sleep(0.2)
    return resp.message


def start_loop(rig: PlantRig, twin: ModbusTwin) -> None:
    """Wait for the loop to run on the twin with the device OK. A fault latched before any
    injection (this shared machine stalled a process longer than the reply timeout) is reset
    and the wait starts over, at most twice; the node must come back each time."""
    for attempt in range(3):
        rig.wait_for(lambda: len(rig.meas) > 100 and abs(twin.voltage) > 1.0
                     or ((d := rig.diag("device")) is not None and d[0] == ERROR), what="the loop running")
        d = rig.diag("device")
        if d is None or d[0] != ERROR:
            return
        print(f"before the injection, attempt {attempt}: {d[1]}; reset: {reset_until_reopened(rig)}")
        start = max(rig.meas, default=-1)
        rig.wait_for(lambda: max(rig.meas, default=-1) > start + 100, what="the loop after a reset")
    raise AssertionError("the device kept faulting before any injection")


#: kind, its duration (s), the driver's reply timeout and the node's io_timeout (s), the reason,
#: the twin's reads from the fault to the safe write (None: the device cannot be written).
FAULTS = [
    ("wire_break", 1.0, REPLY_TIMEOUT, IO_TIMEOUT, "out_of_range", 2),  # 4-20 mA input at 2 mA
    ("stall", 0.5, REPLY_TIMEOUT, IO_TIMEOUT, "timeout", 2),  # no reply within the reply timeout
    # a read answered, but later than the node's io_timeout (the reply timeout above it)
    ("stall", 0.25, 0.5, 0.15, "timeout", 2),
    ("freeze", 1.0, REPLY_TIMEOUT, IO_TIMEOUT, "frozen_encoder", FROZEN_SAMPLES + 2),
    ("drop", 1.0, REPLY_TIMEOUT, IO_TIMEOUT, "device_gone", None),  # (the module's own watchdog: 0 V)
]


@pytest.mark.parametrize("kind, duration, reply_timeout, io_timeout, reason, within", FAULTS,
                         ids=["wire_break", "no_reply", "slow_reply", "frozen_encoder", "device_gone"])
def test_an_io_fault_is_safe_latched_and_reset(ros_context, node_env, tmp_path, kind, duration, reply_timeout,
                                                io_timeout, reason, within):
    cfg = load_device(bundled_device("modbus_twin.yaml"))
    with ModbusTwin(cfg.with_section(dict(cfg.section, port=0)), port=0) as twin:
        path = device_file(tmp_path, twin.port, timeout_s=reply_timeout)
        params = {"backend": "device", "device_file": str(path), "io_timeout": io_timeout, "command_timeout": 0.5}
        answer = Square()
        with PlantRig(ros_context, node_env, params, answer=answer) as rig:
            answer.rig = rig
            start_loop(rig, twin)
            assert not rig.truth  # (no truth on a bench)
            twin.inject(kind, duration)
            rig.wait_for(lambda: (d := rig.diag("device")) is not None and d[0] == ERROR, 30, "ERROR on /diagnostics")
            level, message, values = rig.diag("device")
            assert message.startswith(f"I/O fault ({reason})") and values["fault reason"] == reason, (
                message, f"fault at read {twin.fault_reads[kind]}, {twin.reads} reads")
            if (reply_timeout, io_timeout) == (0.5, 0.15):
                assert "longer than the" in message, message  # (the node's own timing, not the driver's)
            assert twin.voltage == 0.0
            if within is not None:  # the reads the twin served from the fault to the valve at 0 V
                at = twin.fault_reads[kind]
                zero = [r for r, _ in twin.zero_writes if r >= at]
                assert zero and zero[0] - at <= within, (at, twin.zero_writes)
            newest = max(rig.meas)  # commands are refused while latched
            rig.pub.publish(tp.encode(tp.VALVE_COMMAND, (SQUARE, SQUARE), rig.stamp_of(newest)))
            time.sleep(duration + 0.3)  # (the twin's fault over: the device can be reopened)
            assert twin.voltage == 0.0 and max(rig.meas) == newest
            message = reset_until_reopened(rig)
            assert "reopened" in message, message
            rig.wait_for(lambda: max(rig.meas) > newest + 50 and abs(twin.voltage) > 1.0, 30, "the loop again")
            rig.wait_for(lambda: rig.diag("device")[0] == 0, 30, "device OK again")
            out = rig.stop()
    assert "io_fault" in out and f"device I/O fault at sample" in out and "Traceback" not in out, out


def test_backend_device_refuses_a_missing_device_file(node_env):
    from rostest_helpers import node_cmd

    r = subprocess.run(node_cmd("pneumatic_sim.nodes.plant_node", "-p", "backend:=device"), env=node_env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "backend device needs device_file" in r.stderr + r.stdout, r.stderr


@pytest.mark.exclusive  # (a real-time tracking figure: alone on the machine, a rerun allowed)
def test_the_graph_tracks_case_1_through_the_twin(domain_id, tmp_path):
    """The composed graph on the twin against the same loop offline on the simulated plant, case 1: it
    tracks (within 3x, or 5 mm; 1.5x that on a busy machine) with no I/O fault and no truth
    published, unless the machine overloaded the loop.
    (The 1.25x goal is a figure of bench/bench_hardware.py, not a test: the host-paced Modbus
    loop samples when its tick runs, so the machine's jitter is in the samples; 1.1x on a quiet
    machine.)"""
    port = free_port()
    path = device_file(tmp_path, port)
    dev, offline = run_on_twin(domain_id, tmp_path, ["modbus", "--port", str(port), "--device", str(path)],
                                  "twin: case 1 on modbus tcp", path, IO_TIMEOUT)
    assert "plant/truth" not in dev.topics or dev.topics["plant/truth"].count == 0
    assert dev.timing["missing_samples"] == 0
    assert_tracks_or_held(dev, offline, lambda s: max(5e-3, 3 * s))
