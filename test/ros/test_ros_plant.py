"""plant_node over real DDS against a scripted controller in the test process: the fail-safe
(``command_timeout``: the valve goes to 0 V when commands stop; a non-finite command is refused)
and the catch-up after the plant itself stalls (``catch_up``: lockstep or hold); on simulated time
(``clock:=lockstep``): ``/clock``, and the wall-clock timeout taking the safe path."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import time
from typing import Callable

import pytest

from rostest_helpers import node_cmd
from pneumatic_msgs_py import topics as tp

pytestmark = pytest.mark.ros

PERIOD_NS = 5_000_000


def run_plant(ctx, env, params: dict[str, str], answer: Callable[[int], float | None], *,
              samples: int, during: Callable[[int, subprocess.Popen], None] | None = None,
              clock: list[int] | None = None):
    """Start plant_node (``params`` as ``-p``), answer measurement ``k`` with ``answer(k)`` V (None:
    no answer) until sample ``samples - 1`` came; ``during(k, proc)`` is called on each sample;
    ``/clock`` times (ns) are appended to ``clock`` if given.

    Returns:
        ({k: applied_voltage V}, {k: command_late 0/1}, the plant's output).
    """
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

    args = [a for k, v in {"case": "1", "wait_for_subscribers": "1", **params}.items()
            for a in ("-p", f"{k}:={v}")]
    plant = subprocess.Popen(node_cmd("pneumatic_sim.nodes.plant_node", *args), env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    node = Node("scripted_controller", context=ctx)
    applied: dict[int, float] = {}
    late: dict[int, float] = {}
    first: list[int] = []
    pub = node.create_publisher(tp.VALVE_COMMAND.msg_type, tp.VALVE_COMMAND.name, tp.CONTROL_QOS)
    deep = QoSProfile(history=tp.CONTROL_QOS.history, depth=1000, reliability=tp.CONTROL_QOS.reliability)

    def on_measurement(msg):
        stamp, meas = tp.decode(tp.MEASUREMENT, msg)
        if not first:
            first.append(stamp)
        k = (stamp - first[0]) // PERIOD_NS
        applied[k] = meas.applied_voltage
        volts = answer(k)
        if volts is not None:
            pub.publish(tp.encode(tp.VALVE_COMMAND, (volts, volts), stamp))
        if during is not None:
            during(k, plant)

    def on_timing(msg):
        stamp, row = tp.decode(tp.TIMING, msg)
        if first:
            late[(stamp - first[0]) // PERIOD_NS] = row.command_late

    node.create_subscription(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name, on_measurement, deep)
    node.create_subscription(tp.TIMING.msg_type, tp.TIMING.name, on_timing, deep)
    if clock is not None:  # best effort, as the plant offers (and every time source takes)
        from rclpy.qos import ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        node.create_subscription(Clock, tp.CLOCK_TOPIC, lambda m: clock.append(tp.stamp_to_ns(m.clock)),
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        deadline = time.monotonic() + 60.0
        while samples - 1 not in applied and time.monotonic() < deadline and plant.poll() is None:
            ex.spin_once(timeout_sec=0.05)
        end = time.monotonic() + 0.5  # the last timing rows
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown()
        node.destroy_node()
        if plant.poll() is None:
            plant.send_signal(signal.SIGINT)
        out = plant.communicate(timeout=10)[0]
    assert samples - 1 in applied and len(applied) > samples - 10, out
    return applied, late, out


ANSWERED = 60  # samples the scripted controller answers with VOLTS, then it goes silent
VOLTS = 2.0
TIMEOUT_SAMPLES = 50  # command_timeout 0.25 s at 200 Hz (longer than this machine's stalls)


def test_valve_goes_to_zero_when_commands_stop(ros_context, node_env):
    def answer(k):
        if k >= ANSWERED:
            return None
        return math.nan if k == ANSWERED // 2 else VOLTS  # one non-finite command: refused

    applied, _, out = run_plant(ros_context, node_env, {"command_timeout": "0.25", "duration": "1.0"},
                                answer, samples=200)
    # applied_voltage of sample k is what was held over [t_(k-1), t_k], i.e. the command of k-1:
    # VOLTS up to TIMEOUT_SAMPLES samples after the last answered one, 0 V from then on
    trip = ANSWERED + TIMEOUT_SAMPLES + 1
    assert {v for k, v in applied.items() if 2 <= k < trip} == {VOLTS}, out
    assert {v for k, v in applied.items() if k >= trip} == {0.0}, out
    assert "valve to 0 V until one comes" in out
    assert "watchdog tripped 1 times" in out and "1 non-finite refused" in out, out


STOP_AT, STOP_S = 100, 0.25  # the plant process is stopped (SIGSTOP) for 0.25 s = 50 samples


@pytest.mark.parametrize("mode", ["lockstep", "hold"])
def test_catch_up_after_the_plant_itself_stalls(ros_context, node_env, mode):
    """A stall of the plant process: in lockstep the missed samples wait for their commands (none
    late); with hold they go out at once with the held command (all late)."""
    def stall(k, proc):
        if k == STOP_AT:
            os.kill(proc.pid, signal.SIGSTOP)
            time.sleep(STOP_S)  # (the stall being simulated, not a wait for a result)
            os.kill(proc.pid, signal.SIGCONT)

    _, late, out = run_plant(ros_context, node_env, {"catch_up": mode, "catch_up_wait": "0.05", "duration": "1.5"},
                             lambda k: 1.0, samples=300, during=stall)
    after = [late[k] for k in range(STOP_AT + 1, STOP_AT + 40) if k in late]
    assert len(after) > 30, out
    if mode == "lockstep":
        assert sum(after) <= 3, (after, out)
        assert "samples caught up (lockstep)" in out
    else:
        assert sum(after) >= 30, (after, out)
        assert "samples caught up (hold)" in out


def test_lockstep_publishes_clock_and_waits_for_each_command(ros_context, node_env):
    """Sim time: sample k stamped k Ts with /clock = k Ts, every command applied from the next
    sample on (none late), however slowly the scripted controller answers."""
    clock: list[int] = []
    answer = lambda k: 0.01 * k  # noqa: E731
    applied, late, out = run_plant(ros_context, node_env, {"clock": "lockstep", "duration": "0.5"},
                                   answer, samples=100, clock=clock)
    assert clock == [k * PERIOD_NS for k in range(100)], out
    assert applied == {k: (0.0 if k == 0 else answer(k - 1)) for k in range(100)}, out
    assert set(late.values()) == {0.0} and len(late) >= 99, out
    assert "0 samples advanced on the 5 s wall-clock timeout" in out


def test_lockstep_timeout_takes_the_safe_path(ros_context, node_env):
    """Commands stop: each sample after the wall-clock timeout goes with the valve at 0 V (the
    first after 0.5 s, then one per Ts), counted and logged."""
    applied, _, out = run_plant(ros_context, node_env,
                                {"clock": "lockstep", "lockstep_timeout": "0.5", "duration": "1.0"},
                                lambda k: VOLTS if k < ANSWERED else None, samples=200)
    assert {v for k, v in applied.items() if 1 <= k <= ANSWERED} == {VOLTS}, out
    assert {v for k, v in applied.items() if k > ANSWERED} == {0.0}, out
    assert f"lockstep: no valve command for sample {ANSWERED} within 0.5 s: valve to 0 V" in out
    assert f"{200 - ANSWERED - 1} samples advanced on the 0.5 s wall-clock timeout" in out
