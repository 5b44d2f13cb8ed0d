"""The ros2_control bridge with real rclpy messages over Fast DDS: joint states and pressures in,
``measurement`` out; ``valve_command`` in, a forward_command_controller's Float64MultiArray out;
the 0 V watchdog; parameters; the executable's start and stop."""
from __future__ import annotations

import math
import re
import signal
import subprocess
import threading
import time

import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import FluidPressure, JointState

from pneumatic_control.errors import UsageError
from pneumatic_control.nodes.ros2_control_bridge import Ros2ControlBridge
from pneumatic_msgs_py import topics as tp
from pneumatic_msgs_py.samples import Command
from rostest_helpers import REPO, node_cmd

pytestmark = pytest.mark.ros

MS = 1_000_000
T0 = 5_000 * MS


def _wait(cond, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


class Bench:
    """A stand-in for ros2_control's side: publishes joint states and pressures, records the
    forwarded commands and the measurements, and publishes valve commands as a controller would."""

    def __init__(self, ctx, **overrides) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.bridge = Ros2ControlBridge(context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])
        self.node = Node("bench", context=ctx)
        n = self.node
        self.js = n.create_publisher(JointState, "joint_states", 10)
        self.p = {ch: n.create_publisher(FluidPressure, ch, 10) for ch in ("pressure_1", "pressure_2", "supply_pressure")}
        self.cmd = n.create_publisher(tp.VALVE_COMMAND.msg_type, tp.VALVE_COMMAND.name, tp.PUBLISHER_QOS)
        self.measurements: list = []
        self.forwarded: list = []
        n.create_subscription(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name,
                              lambda m: self.measurements.append(tp.decode(tp.MEASUREMENT, m)), tp.listener_qos(depth=100))
        n.create_subscription(tp.FORWARD_COMMANDS.msg_type, tp.FORWARD_COMMANDS.name,
                              lambda m: self.forwarded.append(list(m.data)), 100)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.bridge)
        self.ex.add_node(n)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        assert _wait(lambda: self.js.get_subscription_count() and self.bridge.meas_pub.get_subscription_count()
                     and self.cmd.get_subscription_count() and self.bridge.cmd_pub.get_subscription_count()
                     and all(p.get_subscription_count() for ch, p in self.p.items() if ch != "supply_pressure"))

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.ex.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.ex.shutdown()
        self.bridge.destroy_node()
        self.node.destroy_node()

    def pressures(self, stamp_ns: int, p1: float = 2.0e6, p2: float = 1.5e6, ps: float | None = None) -> None:
        for ch, v in (("pressure_1", p1), ("pressure_2", p2), ("supply_pressure", ps)):
            if v is not None:
                self.p[ch].publish(FluidPressure(header=JointState().header.__class__(stamp=tp.ns_to_stamp(stamp_ns)),
                                                 fluid_pressure=float(v)))

    def joint(self, stamp_ns: int, position: float, names=("cylinder_joint",), extra=()) -> None:
        msg = JointState(name=list(names), position=[position, *extra])
        msg.header.stamp = tp.ns_to_stamp(stamp_ns)
        self.js.publish(msg)

    def sample(self, stamp_ns: int, position: float, **kw) -> None:
        """Pressures first, then the joint state (the bridge pairs a joint state with the newest ones)."""
        n = self.bridge.assembler.drops.total
        self.pressures(stamp_ns, **kw)
        got = lambda: all(self.bridge.assembler.pressures.get(ch, (0,))[0] == stamp_ns  # noqa: E731
                          for ch in self.bridge.assembler.channels) or self.bridge.assembler.drops.total > n
        assert _wait(got)
        self.joint(stamp_ns, position)


@pytest.fixture
def bench(ros_context, request):
    b = Bench(ros_context, **getattr(request, "param", {}))
    yield b
    b.close()


def test_joint_state_and_pressures_make_one_measurement(bench):
    bench.sample(T0, 0.0123)
    assert _wait(lambda: bench.measurements)
    stamp, m = bench.measurements[0]
    assert stamp == T0
    assert (m.position, m.pressure_1, m.pressure_2) == (0.0123, 2.0e6, 1.5e6)
    assert math.isnan(m.supply_pressure) and m.applied_voltage == 0.0


@pytest.mark.parametrize("bench", [{"supply_topic": "supply_pressure", "applied_voltage_joint": "valve"}],
                         indirect=True)
def test_supply_and_the_applied_voltage_joint(bench):
    bench.pressures(T0, ps=4.1e6)
    assert _wait(lambda: "supply_pressure" in bench.bridge.assembler.pressures)
    bench.joint(T0, 0.01, names=("cylinder_joint", "valve"), extra=(-3.25,))
    assert _wait(lambda: bench.measurements)
    _, m = bench.measurements[0]
    assert (m.supply_pressure, m.applied_voltage) == (4.1e6, -3.25)


def test_a_missing_or_stale_part_publishes_nothing(bench):
    bench.joint(T0, 0.0)  # no pressures yet
    assert _wait(lambda: bench.bridge.drops.counts.get("stale_pressure_1") == 1)
    bench.pressures(T0 - 100 * MS)
    time.sleep(0.2)
    bench.joint(T0 + 5 * MS, 0.0)  # pressures 105 ms old
    assert _wait(lambda: bench.bridge.drops.counts.get("stale_pressure_1") == 2)
    bench.sample(T0 + 10 * MS, math.nan)
    assert _wait(lambda: bench.bridge.drops.counts.get("non_finite") == 1)
    bench.sample(T0 + 15 * MS, 0.0)  # a good one after all that
    assert _wait(lambda: bench.measurements)
    assert [s for s, _ in bench.measurements] == [T0 + 15 * MS]


def test_commands_are_forwarded_clipped_and_bad_ones_dropped(bench):
    bench.sample(T0, 0.0)
    assert _wait(lambda: bench.measurements)
    n0 = len(bench.forwarded)
    bench.cmd.publish(tp.encode(tp.VALVE_COMMAND, Command(2.5, 2.5), T0))
    assert _wait(lambda: [2.5] in bench.forwarded[n0:])
    bench.cmd.publish(tp.encode(tp.VALVE_COMMAND, Command(12.0, 12.0), T0))
    assert _wait(lambda: [10.0] in bench.forwarded)
    bench.cmd.publish(tp.encode(tp.VALVE_COMMAND, Command(math.nan, 1.0), T0))
    bench.cmd.publish(tp.encode(tp.VALVE_COMMAND, Command(1.0, 1.0), T0 - 500 * MS))  # stale
    assert _wait(lambda: bench.bridge.drops.counts.get("non_finite") == 1
                 and bench.bridge.drops.counts.get("stale") == 1)
    assert bench.bridge.forwarded == 2
    # the next measurement reports the voltage forwarded last
    bench.sample(T0 + 5 * MS, 0.0)
    assert _wait(lambda: len(bench.measurements) == 2)


def test_without_commands_the_valve_gets_0_v_every_period(bench):
    assert _wait(lambda: len(bench.forwarded) >= 20)
    assert all(c == [0.0] for c in bench.forwarded) and bench.bridge.safe_sent >= 20


@pytest.mark.parametrize("overrides, match", [
    ({"joint_states_topic": "bad topic"}, "joint_states_topic"),
    ({"command_topic": "9lives"}, "not a topic name"),
    ({"joint_name": ""}, "joint_name must not be empty"),
    ({"applied_voltage_joint": "cylinder_joint"}, "applied_voltage_joint must differ"),
    ({"max_age_s": 5.0}, "max_age_s"),
    ({"rate_hz": 0.0}, "rate_hz"),
])
def test_bad_parameters_are_refused_at_startup(ros_context, overrides, match):
    with pytest.raises(UsageError, match=match):
        Ros2ControlBridge(context=ros_context, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


def test_runtime_changes_are_validated(bench):
    b = bench.bridge
    ok = b.set_parameters([Parameter("max_age_s", value=0.05)])[0]
    assert ok.successful and b.assembler.max_age_ns == 50 * MS
    for p in (Parameter("max_age_s", value=math.nan), Parameter("command_timeout_s", value=-1.0),
              Parameter("joint_name", value="other")):
        assert not b.set_parameters([p])[0].successful, p.name
    assert b.assembler.max_age_ns == 50 * MS
    for d in b.describe_parameters(list(b.params.specs)):
        assert d.description, d.name
        if d.type == Parameter.Type.DOUBLE.value:
            assert len(d.floating_point_range) == 1, d.name


def _doc_params_file(tmp_path) -> str:
    """The parameter file of docs/hardware/ros2_control.md."""
    text = (REPO / "docs" / "hardware" / "ros2_control.md").read_text()
    block = re.search(r"starts the bridge with this file -->\n```yaml\n(.*?)```", text, re.S)
    assert block is not None
    path = tmp_path / "bridge.yaml"
    path.write_text(block.group(1))
    return str(path)


def test_the_executable_starts_with_the_doc_parameter_file_and_stops_cleanly(node_env, tmp_path):
    cmd = node_cmd("pneumatic_control.nodes.ros2_control_bridge", "--params-file", _doc_params_file(tmp_path),
                   "-p", "strict_parameters:=true")
    log = tmp_path / "bridge.log"
    with open(log, "wb") as f:
        p = subprocess.Popen(cmd, env=node_env, stdout=f, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60.0  # up: its start line (a crash at start would have exited)
        while "bridging " not in log.read_text() and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert p.poll() is None and "bridging " in log.read_text(), log.read_text()
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=10.0) == 0, log.read_text()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert "Traceback" not in log.read_text() and "safe (0 V) commands" in log.read_text()
    bad = subprocess.run(node_cmd("pneumatic_control.nodes.ros2_control_bridge", "-p", "max_age_s:=-1.0"),
                         env=node_env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
