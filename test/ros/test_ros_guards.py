"""Rogue inputs over real DDS (issue 7, the attacks on eso_node, controller_node and
reference_node): malformed, non-finite, future- and past-stamped messages on ``measurement``,
``estimate`` and ``reference`` during a run, and a bogus first measurement before the plant
starts. Every node keeps running, drops and counts them, stops cleanly; the loop tracks.
The graph runs on lockstep (simulated time): what is checked is what the guards do, which the
machine's load must not change (in real time, a loaded CI machine held the valve for overload
and no tracking was left to check)."""
from __future__ import annotations

import math
import threading
import time

import pytest

from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate
from pneumatic_control.harness import run_graph
from pneumatic_msgs_py import topics as tp
from rostest_helpers import child_env

pytestmark = pytest.mark.ros

P = 5_000_000
HOUR = 3600 * 10**9
DURATION = 3.0


def _msg(stamp: int, names, values):
    from sensor_msgs.msg import JointState

    m = JointState()
    m.header.stamp = tp.ns_to_stamp(stamp)
    m.name, m.position = list(names), [float(v) for v in values]
    return m


def _attacks(last: int) -> list[tuple[tp.Topic, object]]:
    """(topic, message) for each attack; ``last`` is the newest real measurement stamp."""
    out = []
    for t in (tp.MEASUREMENT, tp.ESTIMATE, tp.REFERENCE):
        n = len(t.fields)
        ok = [0.0] * n
        out += [
            (t, _msg(last + P, list(reversed(t.fields)), ok)),  # wrong labels
            (t, _msg(last + P, t.fields[:-1], ok)),  # name/value count mismatch
            (t, _msg(last + P, t.fields, ok[:-1])),
            (t, _msg(last + HOUR, t.fields, [math.nan] * n)),  # NaN stamped +1 h
            (t, _msg(last + P, t.fields, [math.inf] + ok[1:])),  # non-finite, next sample
            (t, _msg(last + 10**6 * P, t.fields, [0.05] + ok[1:])),  # 1e6 samples ahead, on the grid
            (t, _msg(last + P + 1234, t.fields, [0.05] + ok[1:])),  # off the grid
            (t, _msg(last - 100 * P, t.fields, [0.05] + ok[1:])),  # stale: 100 samples back
            # an hour back (on sim time, which starts at 0: a negative stamp)
            (t, _msg(last - HOUR, t.fields, [0.05] + ok[1:])),
        ]
    return out


class Rogue:
    """A node in the test process publishing on the graph's topics (same domain and namespace)."""

    def __init__(self, ctx) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.node = Node("rogue", context=ctx)
        # the contract's publisher profile: the harness monitor's readers (transient local) match it
        self.pubs = {t.name: self.node.create_publisher(t.msg_type, t.name, tp.PUBLISHER_QOS)
                     for t in (tp.MEASUREMENT, tp.ESTIMATE, tp.REFERENCE)}
        self.stamps: list[int] = []
        self.node.create_subscription(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name,
                                      lambda m: self.stamps.append(tp.stamp_to_ns(m.header.stamp)),
                                      tp.listener_qos(depth=1000))
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)

    def spin_until(self, cond, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not cond() and time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.02)
        return cond()

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()


def _run_in_thread(domain_id, controller, out, log_dir, *, lockstep: bool = False, start_delay: float = 0.5):
    def run():
        try:
            out["res"] = run_graph("1", controller, duration=DURATION, seed=3, env=child_env(domain_id),
                                   log_dir=log_dir, lockstep=lockstep, start_delay=start_delay)
        except BaseException as exc:  # reported by the test
            out["res"] = exc
    t = threading.Thread(target=run)
    t.start()
    return t


def _check(res, controller):
    assert not isinstance(res, BaseException), res
    logs = {n.name: open(n.log).read() if n.log else "" for n in res.nodes}
    assert res.clean_stop, [(n.name, n.returncode, n.signal, logs[n.name][-800:]) for n in res.nodes]
    n = int(DURATION * 200)
    # the observer and the controller were neither killed nor latched (a node under a host stall
    # answers only the newest sample and says how many it skipped: the bound is generous)
    assert res.topics["estimate"].count >= 0.5 * n
    assert res.topics["valve_command"].count >= 0.5 * n
    offline = simulate(get_scenario("1"), controller, seed=3, duration=DURATION).metrics
    assert res.metrics["max_error_m"] < 0.01
    assert res.metrics["rmse_m"] <= 2.5 * offline["rmse_m"]
    return logs


@pytest.mark.parametrize("controller", ["bsmc", "pid"])
def test_rogue_messages_mid_run_are_dropped_and_counted(ros_context, domain_id, controller, tmp_path):
    out: dict = {}
    thread = _run_in_thread(domain_id, controller, out, tmp_path, lockstep=True)
    rogue = Rogue(ros_context)  # (with the graph's processes: Fast DDS connects them at once)
    try:
        assert rogue.spin_until(lambda: len(rogue.stamps) >= 200 or "res" in out, 120), out
        # three rounds 40 samples apart: a message reaches a node only once *its* reader has
        # matched our writer (matching is asymmetric; on a loaded machine that can lag behind our
        # writer's side)
        for _ in range(3):
            for topic, msg in _attacks(rogue.stamps[-1]):
                rogue.pubs[topic.name].publish(msg)
            n = len(rogue.stamps)
            rogue.spin_until(lambda: len(rogue.stamps) >= n + 40 or "res" in out, 10)
        rogue.spin_until(lambda: "res" in out, 120)
    finally:
        thread.join(timeout=120)
        rogue.close()
    res = out["res"]
    if isinstance(res, BaseException):
        raise res
    logs = _check(res, controller)
    # each node dropped what reached it, by reason (summary lines at shutdown); the stray
    # finite ones at +1e6 samples, off the grid and an hour back arrive mid-stream: dropped
    for node, topics in (("eso_node", 1), ("reference_node", 1), ("controller_node", 3 if controller == "bsmc" else 2)):
        line = [ln for ln in logs[node].splitlines() if ln.startswith(f"[{node}]")][-1]
        for reason in ("labels", "length", "non_finite", "future", "off_grid", "past"):
            assert f"{reason} " in line, (node, line)
    assert "message dropped (labels)" in logs["eso_node"]  # logged, rate-limited


def test_a_bogus_first_measurement_does_not_capture_the_graph(ros_context, domain_id, tmp_path):
    """A finite measurement stamped +1 h reaches every node before the plant's first sample (the
    harness holds the plant until every reader is matched): the nodes follow the real stream
    after two of its samples, and the loop tracks. On lockstep, whose subscriptions are reliable:
    with the best-effort ones of real time a node gets the message only if its own reader has
    matched our writer before we send (matching is asymmetric), which the plant's start does not
    wait for (the clean-clone CI of dc45160 failed 3 of 3 so: eso_node never saw it)."""
    out: dict = {}
    # (the plant waits 2 s once its readers are there: our writer must see the nodes first)
    thread = _run_in_thread(domain_id, "bsmc", out, tmp_path, lockstep=True, start_delay=2.0)
    rogue = Rogue(ros_context)  # (with the graph's processes: Fast DDS connects them at once)
    try:
        # the nodes' measurement subscriptions are matched once the plant can start: publish as
        # soon as all three (and the harness monitor) see our publisher
        pub = rogue.pubs[tp.MEASUREMENT.name]
        assert rogue.spin_until(lambda: pub.get_subscription_count() >= 5 or "res" in out, 120)
        assert not rogue.stamps, "the plant started before the bogus message"
        bogus = time.time_ns() + HOUR
        msg = _msg(bogus, tp.MEASUREMENT.fields, [0.05, 3e5, 3e5, 0.0, 4.1e6])
        # sent again every 10 ms until the plant's first sample (a node drops the copies after the
        # first as duplicates)
        deadline = time.monotonic() + 5.0
        while not rogue.stamps and "res" not in out and time.monotonic() < deadline:
            pub.publish(msg)
            rogue.spin_until(lambda: bool(rogue.stamps), 0.01)
        rogue.spin_until(lambda: "res" in out, 120)
    finally:
        thread.join(timeout=120)
        rogue.close()
    res = out["res"]
    assert not isinstance(res, BaseException), res
    assert res.clean_stop
    # the bogus sample (stamped an hour ahead) is the only one it affects: every real sample
    # after the first two is answered, and tracks
    a = res.arrays
    real = a["stamp_ns"] < bogus
    err = abs(a["position"][real] - a["reference"][real])
    assert real.sum() >= 0.9 * DURATION * 200
    assert err.max() < 0.01, err.max()
    logs = {n.name: open(n.log).read() for n in res.nodes}
    for node in ("eso_node", "reference_node"):  # followed the real stream: one restart each
        assert " 1 restarts" in logs[node], logs[node][-500:]
