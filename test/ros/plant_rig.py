"""plant_node as a process, driven from the test over real DDS: a scripted controller (in this
process, or as a process of its own that can be killed and stopped), rogue publishers, and
clients of the plant's services and parameters."""
from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

from rostest_helpers import node_cmd
from pneumatic_control.harness import forkserver
from pneumatic_msgs_py import topics as tp

PERIOD_NS = 5_000_000
#: plant_node's start line, with the stamp of its sample 0.
START = re.compile(r"starting: .* sample 0 stamped (\d+) ns")
HERE = Path(__file__).resolve().parent


class PlantRig:
    """Start plant_node (``params`` as ``-p``) and watch it.

    Args:
        ctx: the test's rclpy context.
        env: environment of the node processes.
        params: plant parameters.
        answer: V to answer measurement ``k`` with from this process (None: no answer; the
            whole callable None: no in-process controller at all).
        clock: also record ``/clock`` (ns) in :attr:`clock`.
    """

    def __init__(self, ctx: Any, env: dict[str, str], params: dict[str, str],
                 answer: Callable[[int], float | None] | None = None, *, clock: bool = False) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile

        self.ctx, self.env = ctx, env
        args = [a for k, v in {"case": "1", "wait_for_subscribers": "1", **params}.items()
                for a in ("-p", f"{k}:={v}")]
        self.plant = forkserver.popen(node_cmd("pneumatic_sim.nodes.plant_node", *args), env=env,
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.children: list[subprocess.Popen] = []
        self._lines: list[str] = []  # the plant's output so far
        self._started = threading.Event()  # the plant's start line: the stamp of its sample 0
        self.reader = threading.Thread(target=self._read_output, daemon=True)
        self.reader.start()
        self.node = Node("plant_test", context=ctx)
        self.applied: dict[int, float] = {}  #: k -> applied_voltage of measurement k (held over k-1)
        self.meas: dict[int, Any] = {}
        self.truth: dict[int, Any] = {}
        self.late: dict[int, float] = {}
        self.latency: dict[int, float] = {}  #: k -> command latency of sample k, s (plant/timing)
        self.first: list[int] = []  #: stamp of the plant's sample 0, ns (from its start line)
        self.answer = answer
        self.pub = self.node.create_publisher(tp.VALVE_COMMAND.msg_type, tp.VALVE_COMMAND.name, tp.CONTROL_QOS)
        deep = QoSProfile(history=tp.CONTROL_QOS.history, depth=1000, reliability=tp.CONTROL_QOS.reliability)
        self.node.create_subscription(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name, self._on_meas, deep)
        self.node.create_subscription(tp.TRUTH.msg_type, tp.TRUTH.name, self._on_truth, deep)
        self.node.create_subscription(tp.TIMING.msg_type, tp.TIMING.name, self._on_timing, deep)
        self.diagnostics: dict[str, tuple[int, str, dict[str, str]]] = {}  #: status name -> newest
        self.node.create_subscription(tp.DIAGNOSTICS.msg_type, tp.DIAGNOSTICS.name, self._on_diag,
                                      tp.DIAGNOSTICS.qos)
        self.clock: list[int] = []
        if clock:  # best effort, as the plant offers (and every time source takes)
            from rclpy.qos import ReliabilityPolicy
            from rosgraph_msgs.msg import Clock

            self.node.create_subscription(Clock, tp.CLOCK_TOPIC, lambda m: self.clock.append(tp.stamp_to_ns(m.clock)),
                                          QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    # --- callbacks (executor thread) ---------------------------------------------------------

    def _spin(self) -> None:
        while not self._stop.is_set():
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001  (shutting down)
                if not self._stop.is_set():
                    raise

    def _read_output(self) -> None:
        for line in self.plant.stdout:
            self._lines.append(line)
            m = START.search(line)
            if m and not self.first:
                self.first.append(int(m.group(1)))
                self._started.set()

    def k_of(self, stamp: int) -> int:
        """The plant's own number of the sample stamped ``stamp`` (as in its log lines), whenever
        this rig's readers were matched (a late DDS match loses the first samples, not the count)."""
        if not self._started.wait(timeout=30):
            raise AssertionError("a sample before the plant's start line")
        return (stamp - self.first[0]) // PERIOD_NS

    def stamp_of(self, k: int) -> int:
        return self.first[0] + k * PERIOD_NS

    def _on_meas(self, msg: Any) -> None:
        stamp, meas = tp.decode(tp.MEASUREMENT, msg)
        with self._lock:
            k = self.k_of(stamp)
            self.applied[k], self.meas[k] = meas.applied_voltage, meas
        volts = self.answer(k) if self.answer is not None else None
        if volts is not None:
            self.pub.publish(tp.encode(tp.VALVE_COMMAND, (volts, volts), stamp))

    def _on_truth(self, msg: Any) -> None:
        stamp, row = tp.decode(tp.TRUTH, msg)
        with self._lock:
            self.truth[self.k_of(stamp)] = row

    def _on_diag(self, msg: Any) -> None:
        with self._lock:
            for st in msg.status:
                self.diagnostics[st.name] = (st.level[0] if isinstance(st.level, bytes) else int(st.level),
                                             st.message, {kv.key: kv.value for kv in st.values})

    def diag(self, task: str) -> tuple[int, str, dict[str, str]] | None:
        """The newest ``/plant_node: <task>`` status (level, message, values), or None."""
        with self._lock:
            return self.diagnostics.get(f"/plant_node: {task}")

    def _on_timing(self, msg: Any) -> None:
        stamp, row = tp.decode(tp.TIMING, msg)
        with self._lock:
            k = self.k_of(stamp)
            self.late[k], self.latency[k] = row.command_late, row.command_latency

    # --- what a test does ----------------------------------------------------------------------

    @property
    def newest(self) -> int:
        """Newest sample seen (truth: published even while the encoder drops out)."""
        with self._lock:
            return max(self.truth, default=-1)

    def wait_for(self, cond: Callable[[], bool], timeout: float = 60.0, what: str = "condition") -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            if self.plant.poll() is not None:
                self.reader.join(timeout=10)
                raise AssertionError(f"plant_node exited ({self.plant.returncode}) waiting for {what}: "
                                     f"{''.join(self._lines)}")
            if time.monotonic() > deadline:
                out = self.stop()
                raise AssertionError(f"timeout waiting for {what} (newest sample {self.newest}); the plant: {out}")
            time.sleep(0.005)

    def wait_sample(self, k: int, timeout: float = 60.0) -> None:
        self.wait_for(lambda: self.newest >= k, timeout, f"sample {k}")

    def publisher(self, name: str) -> Any:
        """A publisher of valve_command on a node of its own (another GID)."""
        from rclpy.node import Node

        node = Node(name, context=self.ctx)
        self.ex.add_node(node)
        return node.create_publisher(tp.VALVE_COMMAND.msg_type, tp.VALVE_COMMAND.name, tp.CONTROL_QOS)

    def controller_process(self, volts: float, name: str = "controller_node") -> subprocess.Popen:
        """A scripted controller as a process of its own (can be SIGKILLed, SIGSTOPped)."""
        p = forkserver.popen([sys.executable, str(HERE / "scripted_controller.py"), str(volts), name],
                             env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.children.append(p)
        return p

    def _wait_future(self, fut: Any, timeout: float) -> Any:
        deadline = time.monotonic() + timeout
        while not fut.done():
            if time.monotonic() > deadline:
                raise AssertionError("no answer from the plant")
            time.sleep(0.005)
        return fut.result()

    def trigger(self, service: str, timeout: float = 10.0) -> Any:
        """Call ``/plant_node/<service>`` (std_srvs/srv/Trigger); returns the response."""
        from std_srvs.srv import Trigger

        cli = self.node.create_client(Trigger, f"/plant_node/{service}")
        assert cli.wait_for_service(timeout_sec=timeout), service
        return self._wait_future(cli.call_async(Trigger.Request()), timeout)

    def set_param(self, name: str, value: Any, timeout: float = 10.0) -> Any:
        """``ros2 param set /plant_node NAME VALUE``; returns the SetParametersResult."""
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(self.node, "plant_node")
        assert client.wait_for_services(timeout_sec=timeout)
        (res,) = self._wait_future(client.set_parameters([Parameter(name, value=value)]), timeout).results
        return res

    def stop(self) -> str:
        """SIGINT the plant (and the children), stop watching; returns the plant's output."""
        import signal

        for p in [self.plant, *self.children]:
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.send_signal(signal.SIGINT)
        self.plant.wait(timeout=20)
        self.reader.join(timeout=10)
        out = "".join(self._lines)
        for p in self.children:
            try:
                p.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
        self._stop.set()
        self.thread.join(timeout=5)
        self.ex.shutdown()
        for n in list(self.ex.get_nodes()):
            n.destroy_node()
        self.output = out
        return out

    def __enter__(self) -> "PlantRig":
        return self

    def __exit__(self, *exc: Any) -> None:
        if not self._stop.is_set():
            self.stop()
