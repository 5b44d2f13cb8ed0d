"""Replay: the schedule (pure) and the real thing (a subprocess publishing to an rclpy subscriber)."""
from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest

from pneumatic_control.bag import replay
from pneumatic_control.bag.reader import open_bag
from pneumatic_control.errors import UsageError

TICKS = 400  # 2 s at 200 Hz, 7 topics


# -- the schedule, with a fake clock -------------------------------------------------------------
class FakeTime:
    def __init__(self) -> None:
        self.now = 100.0

    def clock(self) -> float:
        return self.now

    def sleep(self, d: float) -> None:
        self.now += d


def test_plan_selects_offsets_and_renames(synthetic_bag):
    bag = open_bag(synthetic_bag(ticks=TICKS))
    p = replay.plan(bag)
    assert len(p.out_topics) == 7 and len(p.times) == 7 * TICKS
    assert np.all(np.diff(p.times) >= 0)
    p = replay.plan(bag, topics=["measurement", "/rt/valve_command"], namespace="/other",
                    start_offset=1.0)
    assert p.out_topics == ("/other/measurement", "/other/valve_command")
    assert len(p.times) == 2 * TICKS // 2 and p.times[0] == bag.start_ns + 10**9
    p = replay.plan(bag, topics=["measurement"], clock_hz=100.0)
    ticks = int((p.pub < 0).sum())
    assert ticks == int(p.span_ns // 10_000_000) + 1  # bag time grid at 100 Hz, from the start
    assert p.pub[0] == -1  # a clock tick goes out before the messages of its instant


@pytest.mark.parametrize("kw, match", [
    ({"topics": ["nope"]}, r"topic 'nope' is not in the bag"),
    ({"start_offset": -1.0}, r"--start-offset must be >= 0 s"),
    ({"start_offset": 99.0}, r"past the end of the bag \(1.995 s long\)"),
    ({"clock_hz": 0.0}, r"--clock rate must be in"),
])
def test_plan_refuses_bad_options(synthetic_bag, kw, match):
    with pytest.raises(UsageError, match=match):
        replay.plan(open_bag(synthetic_bag(ticks=TICKS)), **kw)


@pytest.mark.parametrize("rate", [0.5, 1.0, 3.0])
def test_play_follows_the_recorded_timing(synthetic_bag, rate):
    bag = open_bag(synthetic_bag(ticks=TICKS))
    p = replay.plan(bag, topics=["measurement", "estimate"])
    ft = FakeTime()
    sent: list[tuple[float, bytes]] = []
    pubs = [lambda d, i=i: sent.append((ft.now, d)) for i in range(2)]
    stats = replay.play(p, pubs, None, rate=rate, clock=ft.clock, sleep=ft.sleep)
    assert stats.messages == 2 * TICKS and stats.passes == 1
    t = np.array([s[0] for s in sent])
    expected = (p.times - p.start_ns) / 1e9 / rate
    assert np.allclose(t - t[0], expected, atol=1e-9)
    assert [d for _, d in sent] == [m.data for m in bag.iter_messages(p.bag_topics)]


def test_play_loops_until_stopped(synthetic_bag):
    bag = open_bag(synthetic_bag(ticks=20))
    p = replay.plan(bag, topics=["measurement"])
    ft = FakeTime()
    stop = threading.Event()
    sent = []

    def pub(d: bytes) -> None:
        sent.append(ft.now)
        if len(sent) == 50:
            stop.set()
    stats = replay.play(p, [pub], None, loop=True, stop=stop, clock=ft.clock, sleep=ft.sleep)
    assert stats.passes == 2 and stats.stopped and len(sent) == 50
    assert np.allclose(np.diff(sent), 0.005)  # the wrap keeps the 200 Hz spacing


@pytest.mark.parametrize("rate", [0.0, -1.0, float("nan"), 5000.0])
def test_play_refuses_bad_rate(synthetic_bag, rate):
    p = replay.plan(open_bag(synthetic_bag(ticks=5)))
    with pytest.raises(UsageError, match=r"--rate must be in \(0, 1000\]"):
        replay.play(p, [lambda d: None] * 7, None, rate=rate)


# -- the real thing --------------------------------------------------------------------------------
def _slope(t_rx: np.ndarray, t_bag: np.ndarray) -> float:
    """Receive time per bag time: the median over pairs of messages half the run apart (robust to
    a burst delayed by a stall of either process, which a least-squares fit is not)."""
    h = len(t_rx) // 2
    n = len(t_rx) - h
    return float(np.median((t_rx[h:] - t_rx[:n]) / (t_bag[h:] - t_bag[:n])))



@pytest.mark.ros
@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_replay_delivers_every_message_at_the_rate(synthetic_bag, listener, tool, rate):
    bag_dir = synthetic_bag(ticks=TICKS)
    bag = open_bag(bag_dir)
    names = list(bag.topics)
    lst = listener(names)
    pr = tool("pneumatic_control.cli", "replay", bag_dir, "--rate", rate, "--wait-for-subscribers", 1)
    rc, err = pr.finish(timeout=60)
    assert rc == 0, err
    got = lst.wait_counts({n: TICKS for n in names})
    assert got == {n: TICKS for n in names}  # every message, none twice
    for n in names:
        assert [d for _, d in lst.rx[n]] == [m.data for m in bag.iter_messages([n])]
    t_rx = np.array([t for t, _ in lst.rx["/rt/measurement"]])
    t_bag = np.array([m.log_time for m in bag.iter_messages(["/rt/measurement"])]) / 1e9
    slope = _slope(t_rx, t_bag - t_bag[0])
    assert slope == pytest.approx(1.0 / rate, rel=0.02)  # requested rate within 2 %
    span = (t_rx[-1] - t_rx[0]) / ((t_bag[-1] - t_bag[0]) / rate)
    assert span == pytest.approx(1.0, abs=0.05)
    assert pr.stdout[0].startswith(f"replaying {bag_dir}: {7 * TICKS} messages on 7 topics")
    assert pr.stdout[-1].startswith(f"replayed {7 * TICKS} messages (1 passes")


@pytest.mark.ros
def test_replay_topics_namespace_offset_and_clock(synthetic_bag, listener, tool):
    bag_dir = synthetic_bag(ticks=TICKS)
    lst = listener(["/cyl_b/measurement", "/rt/valve_command"], clock=True)
    pr = tool("pneumatic_control.cli", "replay", bag_dir, "--topics", "measurement",
              "--namespace", "/cyl_b", "--start-offset", "1.0", "--clock", "50",
              "--wait-for-subscribers", 1)
    rc, err = pr.finish(timeout=60)
    assert rc == 0, err
    got = lst.wait_counts({"/cyl_b/measurement": TICKS // 2})
    assert got == {"/cyl_b/measurement": TICKS // 2, "/rt/valve_command": 0}
    bag = open_bag(bag_dir)
    start = bag.start_ns + 10**9
    deadline = time.monotonic() + 10
    while len(lst.clock) < 50 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert len(lst.clock) == 50  # 0.995 s of bag time at 50 Hz: ticks at 0, 20, ..., 980 ms
    assert lst.clock == sorted(lst.clock) and lst.clock[0] == start
    assert lst.clock[-1] <= bag.end_ns


@pytest.mark.ros
def test_replay_loop_stops_on_sigint(synthetic_bag, listener, tool):
    bag_dir = synthetic_bag(ticks=100, topics=["measurement"])
    lst = listener(["/rt/measurement"])
    pr = tool("pneumatic_control.cli", "replay", bag_dir, "--loop", "--rate", "4",
              "--wait-for-subscribers", 1)
    pr.wait_line("replaying ")
    assert lst.wait_counts({"/rt/measurement": 250})["/rt/measurement"] >= 250  # 2.5 passes
    pr.signal(signal.SIGINT)
    rc, err = pr.finish()
    assert rc == 0, err
    assert "passes" in pr.stdout[-1]
    assert int(pr.stdout[-1].split("(")[1].split()[0]) >= 2


@pytest.mark.ros
@pytest.mark.parametrize("args, status, match", [
    (["--rate", "0"], 2, r"--rate must be in \(0, 1000\]"),
    (["--start-offset", "50"], 2, r"past the end of the bag"),
    (["--topics", "nope"], 2, r"topic 'nope' is not in the bag"),
    (["--wait-for-subscribers", "1", "--wait-timeout", "0.5"], 1,
     r"no 1 subscriber\(s\) after 0.5 s on /rt/measurement"),
])
def test_replay_usage_errors(synthetic_bag, tool, args, status, match):
    import re
    bag_dir = synthetic_bag(ticks=10, topics=["measurement"])
    pr = tool("pneumatic_control.cli", "replay", bag_dir, *args)
    rc, err = pr.finish(timeout=60)
    assert rc == status and len(err.strip().splitlines()) == 1 and re.search(match, err), err


@pytest.mark.ros
def test_replay_of_a_broken_bag_is_one_line(tmp_path, tool):
    d = tmp_path / "empty"
    d.mkdir()
    pr = tool("pneumatic_control.cli", "replay", d)
    rc, err = pr.finish(timeout=60)
    assert rc == 1 and err.strip().endswith("not a rosbag2 bag (no metadata.yaml and no .mcap file; "
                                            "holds nothing)")
    assert len(err.strip().splitlines()) == 1
