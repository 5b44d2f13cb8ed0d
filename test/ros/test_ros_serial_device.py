"""plant_node with ``backend: device`` on the serial twin (real pyserial on a pty, the twin's own
200 Hz clock): each I/O fault sends the valve to its safe state within 2 of the plant's samples of
being seen (a fault that takes several samples to be seen -- a CRC burst, a frozen count -- that
many more), latches ERROR on /diagnostics with its reason, refuses commands, and ``~/reset``
recovers without a restart.

The plant's samples are counted at the twin as the command frames it got (one per sample), not
as the twin's periods: a loaded machine that holds the plant's process up is then no failure."""
from __future__ import annotations

import time
from pathlib import Path

import pytest
import yaml

from plant_rig import PlantRig
from pneumatic_control.plant.devices import bundled_device
from pneumatic_control.plant.serial_link import read_device_file
from pneumatic_control.plant.serial_twin import SerialTwin
from pneumatic_msgs_py import topics as tp
from twin_graph import assert_tracks_or_held, run_on_twin

pytestmark = pytest.mark.ros

ERROR, OK = 2, 0
SQUARE = 6.0  #: V: above the device file's frozen_voltage_v (5 V)
EXAMPLE = yaml.safe_load(bundled_device("serial_twin.yaml").read_text())
FROZEN = EXAMPLE["encoder"]["frozen_samples"]
BURST = EXAMPLE["serial"]["crc_burst"]
#: The driver's sample deadline here, 0.5 s (the example's 3 periods gave spurious timeouts with a
#: load average of 10 on this 2-core VM, and 40 periods with one of 5.5 in the frozen-encoder
#: case, the longest: the twin's thread, in this process beside the test's executor, was held up
#: for 200 ms and more).
TIMEOUT_PERIODS = 100


def device_file(tmp_path: Path, link: Path) -> Path:
    data = yaml.safe_load(bundled_device("serial_twin.yaml").read_text())
    data["serial"].update(port=str(link), timeout_periods=float(TIMEOUT_PERIODS))
    path = tmp_path / "serial.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class Square:
    """+-SQUARE V every 10 samples with a pull towards mid-stroke (the piston moves all the time,
    away from its end stops)."""

    def __init__(self) -> None:
        self.rig: PlantRig | None = None
        self.hold: float | None = None  #: V to answer with instead, while set

    def __call__(self, k: int) -> float:
        if self.hold is not None:
            return self.hold
        y = self.rig.meas[k].position if self.rig is not None and k in self.rig.meas else 0.0
        return max(-8.0, min(8.0, (SQUARE if (k // 10) % 2 else -SQUARE) - 30.0 * y))


#: the valve code above the frozen-encoder rule's voltage (the samples that rule counts)
FROZEN_CODE = EXAMPLE["encoder"]["frozen_voltage_v"] * EXAMPLE["valve"]["counts_per_volt"]


@pytest.mark.parametrize("kind, reason, seen_after", [
    ("wire_break_1", "out_of_range", 1),
    ("wire_break_supply", "out_of_range", 1),
    ("crc", "crc", BURST),
    ("freeze", "frozen_encoder", FROZEN),  # (counted over the samples with the valve open)
    ("stall", "timeout", 1),  # (the host waits without sending: one command at most)
    ("unplug", "device_gone", None),  # (the pty is gone: no safe frame can reach the twin)
])
def test_an_io_fault_is_safe_latched_and_reset(ros_context, node_env, tmp_path, kind, reason, seen_after):
    link = tmp_path / "tty_twin"
    with SerialTwin(read_device_file(bundled_device("serial_twin.yaml")), case="1", link=link) as twin:
        params = {"backend": "device", "device_file": str(device_file(tmp_path, link)), "io_timeout": 1.0,
                  "command_timeout": 1.0}
        answer = Square()
        with PlantRig(ros_context, node_env, params, answer=answer) as rig:
            answer.rig = rig
            rig.wait_for(lambda: len(rig.meas) > 100 and abs(twin.valve_code) > 0, what="the loop running")
            assert not rig.truth  # (no truth on a bench)
            # The fault stays until it is seen: an overloaded host holds the valve at 0 V, and a
            # frozen count is only a fault with the valve open.
            if kind == "freeze":  # (the valve open all the time: the square's half towards mid-stroke
                answer.hold = SQUARE  # is below frozen_voltage_v once the count is frozen off-centre)
            twin.inject(kind)
            rig.wait_for(lambda: (d := rig.diag("device")) is not None and d[0] == ERROR, 90, "ERROR on /diagnostics")
            level, message, values = rig.diag("device")
            assert message.startswith(f"I/O fault ({reason})") and values["fault reason"] == reason, message
            if seen_after is not None:  # the plant's samples from the fault's first frame to its safe frame
                first = twin.fault_ticks[kind] + 1
                safe = [t for t in twin.safe_ticks if t >= first]
                assert safe, (first, list(twin.safe_ticks)[-5:])
                if kind == "freeze":  # (from the start of the board's last run of open-valve samples:
                    closed = [t for t, code in twin.valve_changes  # a late host lets the board's own
                              if t <= safe[0] and abs(code) <= FROZEN_CODE]  # command watchdog close it)
                    first = max(first, max(closed, default=first) + 1)
                samples = sum(1 for t, _ in twin.commands_at if first <= t <= safe[0])
                assert samples <= seen_after + 2, (samples, first, safe[0], list(twin.valve_changes)[-6:])
                assert twin.valve_code == 0
            newest = max(rig.meas)  # commands are refused while latched
            rig.pub.publish(tp.encode(tp.VALVE_COMMAND, (SQUARE, SQUARE), rig.stamp_of(newest)))
            if kind == "unplug":
                twin.replug()
            else:
                twin.clear()  # (the fault is over: the device can be reopened)
                held = time.monotonic() + 0.3
                while time.monotonic() < held:
                    assert twin.valve_code == 0 and max(rig.meas) == newest
                    time.sleep(0.01)
            deadline = time.monotonic() + 20
            while not (resp := rig.trigger("reset")).success:
                assert time.monotonic() < deadline, resp.message
                time.sleep(0.2)
            assert "reopened" in resp.message, resp.message
            answer.hold = None
            rig.wait_for(lambda: max(rig.meas) > newest + 50 and abs(twin.valve_code) > 0, 60, "the loop again")
            rig.wait_for(lambda: rig.diag("device")[0] == OK, 30, "device OK again")
            out = rig.stop()
        print(f"twin: {twin.sent} sent, {twin.overruns} overruns, {twin.write_drops} write drops")
    assert "device I/O fault at sample" in out and "Traceback" not in out, out


@pytest.mark.exclusive  # (a real-time tracking figure: alone on the machine, a rerun allowed)
def test_the_graph_tracks_case_1_through_the_serial_twin(domain_id, tmp_path):
    """The composed graph on the serial twin (the board paces the samples; each command written as
    it comes) against the same loop offline on the simulated plant, case 1: within 2x its RMSE, 3x on a
    busy machine (the board's one period of delay alone costs about 1.2x; holding each command to
    the next tick and waiting in each tick for the board's frame cost 3.3x in the bench), unless
    the machine overloaded the loop."""
    link = tmp_path / "pty"
    path = device_file(tmp_path, link)
    dev, offline = run_on_twin(domain_id, tmp_path, ["serial", "--device", str(path), "--pty", str(link)],
                                  "serial twin: case 1", path, 0.25)
    assert_tracks_or_held(dev, offline, lambda s: 2.0 * s)
