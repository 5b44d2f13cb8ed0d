"""Run the ROS 2 graph headless from Python: ``run_graph(case, controller, duration=...)``.

Each node runs as its own process, as ``ros2 run`` would start it
(``[python, -m, module, --ros-args, -r __ns:=..., -p name:=value ...]``), with the environment
of :func:`pneumatic_control.ros_env.isolated_env`: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
and a ``ROS_DOMAIN_ID`` of its own per run, so parallel runs do not see each other (the nodes
hard-code neither). An in-process *monitor* node, in its own rclpy context on the same domain,
subscribes to the graph's topics (serialized, decoded after the run) and records when each
message arrived.

Sequence: start the nodes (and the recorder if ``record_dir`` is given) -> the plant waits until
``measurement`` has every subscriber (ESO, controller, reference, monitor, recorder) plus
``start_delay`` -> it publishes ``duration * rate_hz`` samples and stops -> the harness waits for
the last sample's command and timing row -> SIGINT to every node (SIGTERM, then SIGKILL, after
``grace`` s; :class:`NodeExit` says which was needed) -> SIGINT to the recorder -> metrics.

Metrics come from :func:`pneumatic_control.run_metrics.metrics_from_arrays` (tracking metrics of
``pneumatic simulate`` on measured position vs reference, plus loop timing).
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from pneumatic_control import ros_env
from pneumatic_control.errors import PneumaticError, UsageError
from pneumatic_control.run_metrics import arrays_from_samples, metrics_from_arrays
from pneumatic_msgs_py import topics as tp

#: The graph's node processes: name -> module run with ``python -m``.
NODE_MODULES = {
    "eso_node": "pneumatic_control.nodes.eso_node",
    "reference_node": "pneumatic_control.nodes.reference_node",
    "controller_node": "pneumatic_control.nodes.controller_node",
    "plant_node": "pneumatic_sim.nodes.plant_node",
}
RECORDER_MODULE = "pneumatic_control.bag.recorder"
#: Topics the monitor collects.
MONITORED = (tp.MEASUREMENT, tp.TRUTH, tp.TIMING, tp.REFERENCE, tp.VALVE_COMMAND, tp.ESTIMATE,
             tp.CONTROLLER_DIAGNOSTICS)


class GraphError(PneumaticError):
    """The graph did not start or did not finish the run."""


@dataclass
class NodeExit:
    """How one process ended."""

    name: str
    returncode: int | None
    stop_s: float  #: s from the stop request to the exit
    signal: str  #: what stopped it: SIGINT, SIGTERM, SIGKILL, or "exited" (before the stop)
    traceback: bool  #: "Traceback" appeared on its stderr
    log: str  #: path of its stdout+stderr log


@dataclass
class TopicStats:
    name: str  #: resolved topic name
    type_names: list[str]  #: types its publishers advertise
    publishers: list[str]  #: publishing nodes
    count: int
    rate_hz: float  #: messages per second at the monitor (NaN if < 2)


@dataclass
class RunResult:
    """Everything one headless run measured."""

    case: str
    controller: str
    preset: str
    seed: int
    duration: float  #: s of plant time
    rate_hz: float
    namespace: str
    domain_id: int
    metrics: dict[str, float]  #: tracking metrics (metrics.METRIC_UNITS)
    timing: dict[str, float]  #: loop timing (run_metrics.TIMING_UNITS)
    topics: dict[str, TopicStats]
    nodes: list[NodeExit]
    wall_s: float  #: s of wall time, start to all stopped
    bag: str | None = None
    arrays: dict[str, Any] = field(default_factory=dict, repr=False)
    samples: dict[str, list] = field(default_factory=dict, repr=False)  #: topic -> [(stamp, row)]

    @property
    def clean_stop(self) -> bool:
        """Every process stopped on SIGINT with status 0 and no traceback."""
        return all(n.signal == "SIGINT" and n.returncode == 0 and not n.traceback for n in self.nodes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (no arrays)."""
        d = {k: v for k, v in asdict(self).items() if k not in ("arrays", "samples")}
        d["clean_stop"] = self.clean_stop
        return d


def _pdeathsig() -> None:  # in the child: SIGINT if the harness dies (no orphaned 200 Hz loops)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGINT))  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _ros_args(namespace: str, params: Mapping[str, Any], params_file: str | None) -> list[str]:
    args = ["--ros-args"]
    if namespace != "/":
        args += ["-r", f"__ns:={namespace}"]
    if params_file:
        args += ["--params-file", str(params_file)]
    for k, v in params.items():
        text = ("true" if v else "false") if isinstance(v, bool) else (
            repr(float(v)) if isinstance(v, float) else str(v))
        args += ["-p", f"{k}:={text}"]
    return args


class _Monitor:
    """In-process reader of every graph topic, in its own context.

    No executor: a thread takes every waiting message (serialized, not decoded) from each reader
    every ``poll_interval`` s, with its DDS receive time, as the recorder does -- a few times less
    CPU per message than executor callbacks, which matters on two cores. The readers' history
    (1000 samples) holds the messages between polls.
    """

    def __init__(self, domain_id: int, namespace: str, env: Mapping[str, str], *,
                 poll_interval: float = 0.01) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.node import Node
        from rclpy.qos import QoSProfile
        from rclpy.signals import SignalHandlerOptions

        self.context = Context()
        saved = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS")}
        try:  # discovery settings are read from the environment when the context starts
            for k in saved:
                if k in env:
                    os.environ[k] = env[k]
                else:
                    os.environ.pop(k, None)
            rclpy.init(context=self.context, domain_id=domain_id,
                       signal_handler_options=SignalHandlerOptions.NO)
            self.node = Node("pneumatic_monitor", namespace=namespace, context=self.context,
                             enable_rosout=False, start_parameter_services=False)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        self.received: dict[str, list[tuple[int, bytes]]] = {t.name: [] for t in MONITORED}
        self._qos = {t.name: QoSProfile(history=t.qos.history, depth=1000, reliability=t.qos.reliability,
                                        durability=t.qos.durability) for t in MONITORED}
        # measurement last (open_gate): the plant starts when it has every subscriber, so the
        # monitor's other readers are matched before the first sample
        self.subs = {t.name: self.node.create_subscription(t.msg_type, t.name, _never_called,
                                                           self._qos[t.name], raw=True)
                     for t in MONITORED if t is not tp.MEASUREMENT}
        self.poll_interval = float(poll_interval)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="pneumatic-monitor", daemon=True)
        self.thread.start()

    def poll(self) -> int:
        """Take every waiting message; returns how many."""
        n = 0
        with self._lock:
            for name, sub in self.subs.items():
                box = self.received[name]
                with sub.handle:
                    while True:
                        got = sub.handle.take_message(sub.msg_type, True)
                        if got is None:
                            break
                        data, info = got
                        box.append((info.get("received_timestamp") or time.time_ns(), data))
                        n += 1
        return n

    def unmatched(self, subscribers: Mapping[str, int]) -> list[str]:
        """Topics not ready yet: no publisher matched to our reader, or (graph view) fewer
        subscribers than ``subscribers[topic]`` besides the monitor."""
        out = [n for n, sub in self.subs.items() if sub.get_publisher_count() < 1]
        for name, need in subscribers.items():
            have = self.node.count_subscribers(self.node.resolve_topic_name(name)) - (name in self.subs)
            if have < need:
                out.append(f"{name} ({have} of {need} subscribers)")
        return out

    def open_gate(self) -> None:
        """Subscribe to ``measurement`` (the plant counts this subscriber before it starts)."""
        t = tp.MEASUREMENT
        with self._lock:
            self.subs[t.name] = self.node.create_subscription(t.msg_type, t.name, _never_called,
                                                              self._qos[t.name], raw=True)

    def _run(self) -> None:
        while not self._stop.wait(self.poll_interval):
            self.poll()

    def count(self, topic: str) -> int:
        return len(self.received[topic])

    def topic_info(self) -> dict[str, tuple[str, list[str], list[str]]]:
        out = {}
        for t in MONITORED:
            name = self.node.resolve_topic_name(t.name)
            infos = self.node.get_publishers_info_by_topic(name)
            out[t.name] = (name, sorted({i.topic_type for i in infos}),
                           sorted({i.node_name for i in infos}))
        return out

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self.thread.join(timeout=5.0)
        self.poll()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _never_called(_msg: Any) -> None:  # the monitor takes messages itself (_Monitor.poll)
    raise AssertionError("no executor spins the monitor")


def _decode(topic: tp.Topic, raw: Sequence[tuple[int, bytes]]) -> tuple[list[tuple[int, Any]], list[int]]:
    from rclpy.serialization import deserialize_message

    rows, rx = [], []
    for t_rx, data in raw:
        rows.append(tp.decode(topic, deserialize_message(data, topic.msg_type)))
        rx.append(t_rx)
    return rows, rx


def _stop(procs: Mapping[str, subprocess.Popen], grace: float) -> dict[str, tuple[int | None, float, str]]:
    """SIGINT every process, then SIGTERM / SIGKILL the ones still running after ``grace`` s."""
    t0 = time.monotonic()
    out: dict[str, tuple[int | None, float, str]] = {}
    for name, p in procs.items():
        if p.poll() is not None:
            out[name] = (p.returncode, 0.0, "exited")
        else:
            p.send_signal(signal.SIGINT)
    for sig, wait in (("SIGINT", grace), ("SIGTERM", 2.0), ("SIGKILL", 5.0)):
        deadline = time.monotonic() + wait
        for name, p in procs.items():
            if name in out:
                continue
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
                out[name] = (p.returncode, time.monotonic() - t0, sig)
            except subprocess.TimeoutExpired:
                pass
        alive = [p for n, p in procs.items() if n not in out]
        if not alive:
            break
        for p in alive:
            if sig == "SIGINT":
                p.terminate()
            elif sig == "SIGTERM":
                p.kill()
    for name, p in procs.items():  # unkillable: report it
        out.setdefault(name, (p.poll(), time.monotonic() - t0, "SIGKILL"))
    return out


def run_graph(case: str, controller: str, *, duration: float, seed: int = 0, preset: str | None = None,
              rate_hz: float = tp.RATE_HZ, namespace: str = "/", params: Mapping[str, Mapping[str, Any]] | None = None,
              params_file: str | Path | None = None, record_dir: str | Path | None = None,
              record_force: bool = False, env: Mapping[str, str] | None = None, domain_id: int | None = None,
              start_delay: float = 0.5, start_timeout: float = 60.0, grace: float = 2.0,
              log_dir: str | Path | None = None, python: str = sys.executable,
              rt_priority: int | None = None) -> RunResult:
    """Start the graph, run one case for ``duration`` s of plant time, stop it, measure it.

    Args:
        case: scenario name (``sim``, ``1``..``4``).
        controller: ``bsmc`` or ``pid``.
        duration: s of plant time (``duration * rate_hz`` samples).
        seed: pressure-noise seed of the plant.
        preset: gain preset (default: the case's).
        rate_hz: sample rate, Hz.
        namespace: namespace of the whole graph (``/cyl_a``).
        params: extra ``-p`` parameters per node name (``{"plant_node": {"load_force": 80.0}}``).
        params_file: ``--params-file`` given to every node.
        record_dir: also record the run into this bag directory (recorder process).
        record_force: replace an existing bag directory.
        env: environment of the node processes (default: ``ros_env.isolated_env(domain_id)``);
            its ``ROS_DOMAIN_ID`` is the run's domain.
        domain_id: ``ROS_DOMAIN_ID`` when ``env`` is None (default: a random one).
        start_delay: s the plant waits after every subscriber is there.
        start_timeout: s allowed from the start of the processes to the first measurement.
        grace: s each node gets to stop on SIGINT before SIGTERM, then SIGKILL.
        log_dir: where the processes' logs go (default: a temporary directory, removed unless
            a process failed).
        python: interpreter of the node processes.
        rt_priority: run the four nodes with SCHED_FIFO at this priority (1-99; needs
            CAP_SYS_NICE, else they warn and run normally). None: the normal scheduler.

    Raises:
        UsageError: bad arguments (unknown case or controller, duration <= 0).
        GraphError: a node exited early or the run did not complete; the message names the node
            and the last line of its log.
    """
    from pneumatic_control.controllers import CONTROLLER_NAMES
    from pneumatic_control.scenarios import get_scenario

    sc = get_scenario(case)
    if controller not in CONTROLLER_NAMES:
        raise UsageError(f"unknown controller {controller!r}; choose one of {list(CONTROLLER_NAMES)}")
    if not (duration > 0 and duration < 1e6):
        raise UsageError(f"duration must be > 0 s, got {duration}")
    if not (0 < rate_hz <= 2000):
        raise UsageError(f"rate must be in (0, 2000] Hz, got {rate_hz}")
    namespace = "/" + namespace.strip("/")
    preset = preset or sc.controller_preset
    env = dict(env) if env is not None else ros_env.isolated_env(domain_id)
    if "ROS_DOMAIN_ID" not in env:
        env["ROS_DOMAIN_ID"] = str(ros_env.pick_domain_id())
    env.setdefault("PYTHONUNBUFFERED", "1")
    root = str(Path(__file__).resolve().parent.parent)  # works from a checkout and an install
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    dom = int(env["ROS_DOMAIN_ID"])
    node_env = dict(env)
    if rt_priority is not None:
        if not 1 <= int(rt_priority) <= 99:
            raise UsageError(f"rt_priority must be in 1..99, got {rt_priority}")
        from pneumatic_control.ros_params import RT_PRIORITY_ENV
        node_env[RT_PRIORITY_ENV] = str(int(rt_priority))
    n_samples = int(round(duration * rate_hz))
    subscribers = 4 + (record_dir is not None)
    common = {"case": sc.name}
    node_params: dict[str, dict[str, Any]] = {
        "eso_node": {**common, "preset": preset, "rate_hz": float(rate_hz)},
        "reference_node": dict(common),
        "controller_node": {**common, "controller": controller, "preset": preset, "rate_hz": float(rate_hz)},
        "plant_node": {**common, "seed": int(seed), "rate_hz": float(rate_hz), "duration": float(duration),
                       "wait_for_subscribers": subscribers, "start_delay": float(start_delay)},
    }
    for name, extra in (params or {}).items():
        if name not in node_params:
            raise UsageError(f"params for unknown node {name!r}; nodes: {', '.join(node_params)}")
        node_params[name].update(extra)
    own_logs = log_dir is None
    logs = Path(tempfile.mkdtemp(prefix="pneumatic_run_")) if own_logs else Path(log_dir)
    logs.mkdir(parents=True, exist_ok=True)

    t_start = time.monotonic()
    monitor = _Monitor(dom, namespace, env)
    procs: dict[str, subprocess.Popen] = {}
    files = []
    recorder: subprocess.Popen | None = None
    failed = True
    try:
        if record_dir is not None:
            meta = {"case": sc.name, "controller": controller, "preset": preset, "seed": seed,
                    "duration": duration, "dt": 1.0 / rate_hz, "rate_hz": rate_hz}
            from pneumatic_control.controllers import ESO_BANDWIDTH_PRESETS  # eso_node runs with either

            meta["eso_bandwidth"] = node_params["eso_node"].get("bandwidth", ESO_BANDWIDTH_PRESETS.get(preset))
            cmd = [python, "-m", RECORDER_MODULE, str(record_dir), "--namespace", namespace]
            cmd += [a for k, v in meta.items() for a in ("--meta", f"{k}={v}")]
            cmd += ["--force"] if record_force else []
            f = open(logs / "recorder.log", "wb")
            files.append(f)
            recorder = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, preexec_fn=_pdeathsig)
        for name, module in NODE_MODULES.items():
            cmd = [python, "-m", module] + _ros_args(namespace, node_params[name],
                                                      str(params_file) if params_file else None)
            f = open(logs / f"{name}.log", "wb")
            files.append(f)
            procs[name] = subprocess.Popen(cmd, env=node_env, stdout=f, stderr=subprocess.STDOUT,
                                           stdin=subprocess.DEVNULL, preexec_fn=_pdeathsig)
        everyone = dict(procs, **({"recorder": recorder} if recorder else {}))

        def check_alive(stage: str) -> None:
            for name, p in everyone.items():
                if p.poll() is not None:
                    raise GraphError(f"{name} exited with status {p.returncode} {stage}: "
                                     f"{_last_line(logs / (name + '.log'))}")

        deadline = time.monotonic() + start_timeout
        need = {tp.VALVE_COMMAND.name: 1, tp.REFERENCE.name: 1}
        if controller == "bsmc":
            need[tp.ESTIMATE.name] = 1
        while True:  # every reader matched (ours, the recorder's, the controller's) before the start
            check_alive("while the graph connects")
            missing = monitor.unmatched(need)
            if recorder is not None and b"matched" not in (logs / "recorder.log").read_bytes():
                missing.append("recorder")
            if not missing:
                break
            if time.monotonic() > deadline:
                raise GraphError(f"graph not connected within {start_timeout:g} s: waiting for "
                                 f"{', '.join(missing)} (logs: {logs})")
            time.sleep(0.05)
        monitor.open_gate()
        while monitor.count(tp.MEASUREMENT.name) == 0:
            check_alive("before the first measurement")
            if time.monotonic() > deadline:
                raise GraphError(f"no measurement within {start_timeout:g} s (is every node up? logs: {logs})")
            time.sleep(0.05)
        # the run itself: plant time, with a generous allowance for a loaded machine
        deadline = time.monotonic() + 2.0 * duration + 30.0
        while monitor.count(tp.MEASUREMENT.name) < n_samples:
            check_alive("during the run")
            if time.monotonic() > deadline:
                raise GraphError(f"run incomplete: {monitor.count(tp.MEASUREMENT.name)} of {n_samples} "
                                 f"measurements (logs: {logs})")
            time.sleep(0.05)
        # then the answers to the last samples; what has not come after 2 s quiet never will
        last, quiet_since = -1, time.monotonic()
        while True:
            counts = tuple(monitor.count(t.name) for t in MONITORED)
            if min(counts) >= n_samples or time.monotonic() - quiet_since > 2.0:
                break
            if counts != last:
                last, quiet_since = counts, time.monotonic()
            time.sleep(0.05)
        info = monitor.topic_info()
        exits = _stop(procs, grace)
        if recorder is not None:
            exits.update(_stop({"recorder": recorder}, 15.0))
        failed = False
    finally:
        if failed:
            _stop(dict(procs, **({"recorder": recorder} if recorder else {})), 0.5)
        for f in files:
            f.close()
        monitor.close()
    wall = time.monotonic() - t_start

    nodes = []
    for name, (rc, t_stop, sig) in exits.items():
        text = (logs / f"{name}.log").read_text(errors="replace")
        nodes.append(NodeExit(name, rc, t_stop, sig, "Traceback" in text, str(logs / f"{name}.log")))
    samples, rx = {}, {}
    topics = {}
    for t in MONITORED:
        samples[t.name], rx[t.name] = _decode(t, monitor.received[t.name])
        r = rx[t.name]
        rate = (len(r) - 1) / ((r[-1] - r[0]) * 1e-9) if len(r) >= 2 and r[-1] > r[0] else float("nan")
        name, types, pubs = info[t.name]
        topics[t.name] = TopicStats(name, types, pubs, len(r), rate)
    arrays = arrays_from_samples(samples[tp.MEASUREMENT.name], samples[tp.REFERENCE.name],
                                 samples[tp.VALVE_COMMAND.name], samples[tp.TIMING.name],
                                 measurement_receive_ns=rx[tp.MEASUREMENT.name])
    metrics, timing = metrics_from_arrays(arrays, u_max=sc.plant.u_max, rate_hz=rate_hz)
    res = RunResult(case=sc.name, controller=controller, preset=preset, seed=int(seed), duration=float(duration),
                    rate_hz=float(rate_hz), namespace=namespace, domain_id=dom, metrics=metrics,
                    timing=timing, topics=topics, nodes=nodes, wall_s=wall,
                    bag=str(record_dir) if record_dir is not None else None, arrays=arrays, samples=samples)
    if own_logs and res.clean_stop:
        for p in logs.iterdir():
            p.unlink()
        logs.rmdir()
    return res


def _last_line(path: Path) -> str:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "(no log)"
    return lines[-1] if lines else "(empty log)"
