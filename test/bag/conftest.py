"""Fixtures of the bag tests: an isolated ROS domain, a real 200 Hz contract publisher, and the
recorder / replayer as real subprocesses.

Run the suite inside a loopback-only network namespace (``unshare -n``); every process here uses
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a domain ID of its own.
"""
from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence

import pytest

from bagtest_helpers import BAGS, REPO  # noqa: E402,F401

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from pneumatic_control.harness import forkserver  # noqa: E402
from pneumatic_control.nodes.env import isolated_env  # noqa: E402  (domain_id, ros_context: test/conftest.py)


def child_env(domain_id: int) -> dict[str, str]:
    """Environment of a tool subprocess on ``domain_id`` (package importable both ways)."""
    env = isolated_env(domain_id)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    return env


class Proc:
    """A tool subprocess whose stdout lines are collected by a thread."""

    def __init__(self, argv: Sequence[str], env: dict[str, str]) -> None:
        self.argv = list(argv)
        self.p = forkserver.popen(self.argv, env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, start_new_session=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.stdout: list[str] = []
        self._t = threading.Thread(target=self._pump, daemon=True)
        self._t.start()

    def _pump(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.stdout.append(line.rstrip("\n"))
            self.lines.put(line.rstrip("\n"))

    def wait_line(self, prefix: str, timeout: float = 30.0) -> str:
        """The first stdout line starting with ``prefix`` (fails after ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                line = self.lines.get(timeout=min(left, 0.5))
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    break
                continue
            if line.startswith(prefix):
                return line
        err = self.p.stderr.read() if self.p.poll() is not None and self.p.stderr else ""
        raise AssertionError(f"no line {prefix!r} from {self.argv} within {timeout} s; "
                             f"stdout={self.stdout} rc={self.p.poll()} stderr={err[-2000:]}")

    def signal(self, sig: int) -> None:
        self.p.send_signal(sig)

    def finish(self, timeout: float = 30.0) -> tuple[int, str]:
        """Wait for exit; ``(returncode, stderr)``."""
        try:
            rc = self.p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            # where is it stuck? tools that register faulthandler on SIGUSR1 (the recorder) print
            # every thread's stack on stderr
            self.p.send_signal(signal.SIGUSR1)
            time.sleep(1.0)  # (gives the dump time to be written; not waiting for a result)
            self.p.kill()
            self.p.wait()
            err = self.p.stderr.read() if self.p.stderr else ""
            raise AssertionError(f"{self.argv} did not exit within {timeout} s; stdout={self.stdout[-5:]} "
                                 f"stderr (stacks on SIGUSR1)={err[-6000:]}")
        self._t.join(timeout=5)
        err = self.p.stderr.read() if self.p.stderr else ""
        return rc, err

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait()


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    """Subprocesses started by a test; any still running at the end are killed (by pid)."""
    started: list[Proc] = []
    yield started
    for pr in started:
        pr.kill()


@pytest.fixture
def tool(procs: list[Proc], domain_id: int):
    """Start ``python -m MODULE ARGS...`` on this test's domain; returns the :class:`Proc`."""

    def start(module: str, *args: str) -> Proc:
        pr = Proc([sys.executable, "-m", module, *map(str, args)], child_env(domain_id))
        procs.append(pr)
        return pr
    return start


@pytest.fixture
def start_recorder(procs: list[Proc], domain_id: int):
    """Start ``python -m pneumatic_control.bag.recorder OUT ...`` and wait for ``recording``."""

    def start(out: Path, *extra: str, namespace: str = "/rt") -> Proc:
        pr = Proc([sys.executable, "-m", "pneumatic_control.bag.recorder", str(out),
                   "--namespace", namespace, *extra], child_env(domain_id))
        procs.append(pr)
        line = pr.wait_line("recording ")
        assert line == f"recording {out.absolute()}"
        return pr
    return start


@dataclass
class PublishReport:
    """What :class:`ContractPublisher` sent."""

    counts: dict[str, int] = field(default_factory=dict)  #: contract name -> messages
    stamps: dict[str, list[int]] = field(default_factory=dict)  #: contract name -> header stamps
    acked: bool = False


class ContractPublisher:
    """A real rclpy node publishing every contract topic at ``rate`` Hz (one sample per topic per
    tick, all with the tick's stamp) -- the load the recorder sees from the graph."""

    def __init__(self, context: object, namespace: str, *, rate: float = 200.0,
                 topics: Sequence[str] | None = None) -> None:
        from rclpy.node import Node
        from pneumatic_msgs_py import topics as tp

        self.tp = tp
        self.rate = rate
        self.node = Node("contract_pub", namespace=namespace, context=context)
        chosen = [tp.TOPICS_BY_NAME[n] for n in topics] if topics else list(tp.TOPICS)
        self.pubs = {t.name: (t, self.node.create_publisher(t.msg_type, t.name, tp.PUBLISHER_QOS))
                     for t in chosen}

    def wait_matched(self, n: int = 1, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while any(p.get_subscription_count() < n for _, p in self.pubs.values()):
            assert time.monotonic() < deadline, "recorder subscriptions never matched"
            time.sleep(0.01)

    def message(self, topic: object, k: int, stamp: int) -> object:
        tp = self.tp
        if topic.row is None:
            labels = [f for f, _ in tp.DIAGNOSTIC_FIELDS["bsmc"]]
            return tp.encode(topic, [0.001 * k, 0.0, 0.0, 1.0, 2.0, 0.0], stamp, fields=labels)
        return tp.encode(topic, [k + 0.25 * i for i in range(len(topic.fields))], stamp)

    @staticmethod
    def in_window(first_value: float) -> bool:
        """True for a message of the recording window (not a warm-up tick)."""
        return first_value >= 0.0

    def publish(self, n: int, *, warmup: int = 40) -> PublishReport:
        """Publish ``warmup`` then ``n`` ticks on the 200 Hz grid; wait until all are acknowledged.

        The warm-up ticks (negative sample index, so negative first value) cover DDS discovery
        for readers that are not transient local (a volatile reader gets nothing a writer sent
        before the reader itself matched the writer).
        The recording window is the ``n`` ticks after them; only those are in the report.
        """
        from rclpy.duration import Duration

        rep = PublishReport(counts={k: 0 for k in self.pubs}, stamps={k: [] for k in self.pubs})
        t0 = time.monotonic()
        period = 1.0 / self.rate
        for j in range(warmup + n):
            k = j - warmup
            stamp = time.time_ns()
            for name, (topic, pub) in self.pubs.items():
                pub.publish(self.message(topic, k, stamp))
                if k >= 0:
                    rep.counts[name] += 1
                    rep.stamps[name].append(stamp)
            delay = t0 + (j + 1) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # pacing the 200 Hz load, not waiting for a result
        rep.acked = all(p.wait_for_all_acked(Duration(seconds=10.0)) for _, p in self.pubs.values())
        return rep

    def close(self) -> None:
        self.node.destroy_node()


@pytest.fixture
def contract_publisher(ros_context: object):
    made: list[ContractPublisher] = []

    def make(namespace: str = "/rt", **kw: object) -> ContractPublisher:
        pub = ContractPublisher(ros_context, namespace, **kw)
        made.append(pub)
        return pub
    yield make
    for pub in made:
        pub.close()


def window_counts(bag_dir: Path, namespace: str = "/rt") -> dict[str, int]:
    """Messages per contract topic of the recording window (warm-up ticks left out)."""
    from pneumatic_control.bag.reader import open_bag
    from pneumatic_msgs_py import topics as tp

    bag = open_bag(bag_dir)
    out = {}
    for name in bag.contract_topics(namespace):
        s = bag.samples(name, namespace)
        out[name] = int((s.values[:, 0] >= 0.0).sum()) if len(s) else 0
    return out


@pytest.fixture
def count_window():
    return window_counts


@pytest.fixture
def recorded_bag(tmp_path: Path, start_recorder, contract_publisher) -> tuple[Path, PublishReport]:
    """A bag recorded live from the 200 Hz contract publisher (2 s), closed with SIGINT."""
    out = tmp_path / "live"
    rec = start_recorder(out, "--meta", "case=1", "--meta", "controller=bsmc")
    pub = contract_publisher("/rt")
    # the recording window: the recorder matched every topic (reader side) and every publisher
    # has its subscription (writer side); no warm-up ticks needed then
    assert rec.wait_line("matched ") == "matched 7 topics"
    pub.wait_matched()
    report = pub.publish(400, warmup=0)
    assert report.acked
    rec.signal(signal.SIGINT)
    rc, err = rec.finish()
    assert rc == 0, err
    return out, report


def write_synthetic_bag(path: Path, *, ticks: int = 400, namespace: str = "/rt",
                        topics: Sequence[str] | None = None, rate: float = 200.0,
                        chunk_size: int = 8 * 1024, run_info: dict[str, str] | None = None,
                        t0_ns: int = 1_700_000_000_000_000_000) -> Path:
    """A bag written directly with BagWriter: every contract topic on an exact ``rate`` Hz grid of
    log times (stamp = log time), small chunks. Value of tick ``k``: ``k + 0.25 i`` for field i."""
    from rclpy.serialization import serialize_message

    from pneumatic_control.bag import format as fmt
    from pneumatic_control.bag.writer import BagWriter
    from pneumatic_msgs_py import topics as tp

    chosen = [tp.TOPICS_BY_NAME[n] for n in topics] if topics else list(tp.TOPICS)
    specs = [fmt.TopicSpec(name=fmt.join_topic(namespace, t.name), type_name=t.type_name,
                           qos=(fmt.qos_dict(depth=10),)) for t in chosen]
    labels = [f for f, _ in tp.DIAGNOSTIC_FIELDS["bsmc"]]
    period = int(round(1e9 / rate))
    with BagWriter(path, specs, threaded=False, chunk_size=chunk_size,
                   run_info=run_info or {"case": "1"}) as w:
        for k in range(ticks):
            stamp = t0_ns + k * period
            for i, t in enumerate(chosen):
                if t.row is None:
                    msg = tp.encode(t, [k, 0.0, 0.0, 1.0, 2.0, 0.0], stamp, fields=labels)
                else:
                    msg = tp.encode(t, [k + 0.25 * j for j in range(len(t.fields))], stamp)
                w.write(i, stamp, stamp, serialize_message(msg))
    return path


@pytest.fixture
def synthetic_bag(tmp_path: Path):
    """Factory: ``synthetic_bag(name='syn', **kw)`` -> a fresh bag directory under tmp_path."""

    def make(name: str = "syn", **kw: object) -> Path:
        return write_synthetic_bag(tmp_path / name, **kw)
    return make


class Listener:
    """rclpy node in the test process: raw subscriptions, and of every message the time its
    publisher sent it (the middleware's ``source_timestamp``, s of system time): the replayer's
    pacing itself. The time this reader got it is no measure of that: a reliable reader delivers
    in order, so one sample that needs a repair holds back every later one and they arrive in a
    burst (seen: 400 measurements within 0.1 ms, 1 run in 6 at 2x)."""

    def __init__(self, context, names, *, clock: bool = False) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        self.node = Node("replay_listener", context=context)
        self.rx: dict[str, list[tuple[float, bytes]]] = {n: [] for n in names}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for n in names:
            self.node.create_subscription(
                JointState, n, lambda d, info, n=n: self.rx[n].append((info["source_timestamp"] / 1e9, d)),
                qos, raw=True)
        self.clock: list[int] = []
        if clock:
            from rosgraph_msgs.msg import Clock
            self.node.create_subscription(
                Clock, "/clock", lambda m: self.clock.append(m.clock.sec * 10**9 + m.clock.nanosec), 100)
        self.ex = SingleThreadedExecutor(context=context)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._spin, daemon=True)
        self._t.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.ex.spin_once(timeout_sec=0.05)

    def wait_counts(self, want: dict[str, int], timeout: float = 20.0) -> dict[str, int]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(len(self.rx[n]) >= c for n, c in want.items()):
                break
            time.sleep(0.02)
        return {n: len(v) for n, v in self.rx.items()}

    def close(self) -> None:
        self._stop.set()
        self._t.join(timeout=5)
        self.ex.shutdown()
        self.node.destroy_node()


@pytest.fixture
def listener(ros_context):
    made = []

    def make(names, **kw):
        lst = Listener(ros_context, names, **kw)
        made.append(lst)
        return lst
    yield make
    for lst in made:
        lst.close()
