"""Run the ROS 2 graph headless from Python: ``run_graph(case, controller, duration=...)``.

Each node runs as its own process, as ``ros2 run`` would start it
(``[python, -m, module, --ros-args, -r __ns:=..., -p name:=value ...]``), or, with
``composed=True``, all four in one ``graph_node`` process (one hot loop; their parameters in a
params file with one ``/**/<node>`` section each, written to the log directory), with the environment
of :func:`pneumatic_control.nodes.env.isolated_env`: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
and a ``ROS_DOMAIN_ID`` of its own per run, so parallel runs do not see each other (the nodes
hard-code neither). An in-process *monitor* node, in its own rclpy context on the same domain,
subscribes to the graph's topics (serialized, decoded after the run) and records when each
message arrived.

Sequence: start the nodes (and the recorder if ``record_dir`` is given) -> the plant waits until
``measurement`` has every subscriber (ESO, controller, reference, monitor, recorder) plus
``start_delay`` -> it publishes ``duration * rate_hz`` samples and stops -> the harness waits for
the last sample's command and timing row (and, recording, for the recorder's ``received N
messages on every topic``) -> SIGINT to every node (SIGTERM, then SIGKILL, after
``grace`` s; :class:`NodeExit` says which was needed) -> SIGINT to the recorder -> metrics.

``lockstep=True`` runs the graph on simulated time: the plant (``clock:=lockstep``) publishes
``/clock`` and computes sample ``k + 1`` once the command answering sample ``k`` is in, the other
nodes run on ``use_sim_time`` and the controller waits for the reference of each sample
(``exact_reference``), so the run goes as fast as the loop allows and computes what
``pneumatic simulate`` computes for the same case and seed (``test/ros/test_ros_lockstep.py``).
Tests that assert tracking numbers use it; tests of timing use real time.

Metrics come from :func:`pneumatic_control.harness.run_metrics.metrics_from_arrays` (tracking metrics of
``pneumatic simulate`` on measured position vs reference, plus loop timing).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Mapping

from pneumatic_control.errors import PneumaticError, UsageError
from pneumatic_control.harness import forkserver, shm
from pneumatic_control.harness.monitor import MONITORED, Monitor, decode_raw
from pneumatic_control.harness.processes import cpu_seconds, last_line, pdeathsig, ros_args, stop_processes
from pneumatic_control.harness.run_metrics import arrays_from_samples, metrics_from_arrays
from pneumatic_control.nodes import env as ros_env
from pneumatic_msgs_py import topics as tp

#: The graph's node processes: name -> module run with ``python -m``.
NODE_MODULES = {
    "eso_node": "pneumatic_control.nodes.eso_node",
    "reference_node": "pneumatic_control.nodes.reference_node",
    "controller_node": "pneumatic_control.nodes.controller_node",
    "plant_node": "pneumatic_sim.nodes.plant_node",
}
#: The composed graph: the four nodes in one process.
COMPOSED_MODULE = "pneumatic_control.nodes.graph_node"
RECORDER_MODULE = "pneumatic_control.bag.recorder"
#: Root of the installed (or checked-out) packages, put on the nodes' PYTHONPATH.
PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])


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
    loop_s: float  #: s of wall time from the first measurement to the last command (at the monitor)
    lockstep: bool = False  #: ran on simulated time (plant ``clock:=lockstep``)
    composed: bool = False  #: the four nodes in one process (``graph_node``)
    #: % of one core each node process (and the recorder) used from the first measurement to the
    #: last command; empty where /proc cannot be read
    cpu: dict[str, float] = field(default_factory=dict)
    bag: str | None = None
    #: the plant's overload lines (``overloaded: ...`` and ``no longer overloaded ...``), in order
    overload: list[str] = field(default_factory=list)
    plant_summary: str = ""  #: the plant's summary line at its stop (samples, commands, watchdog)
    #: eso_node (and a BSMC's controller_node) estimated the flow gain and the Coulomb friction:
    #: the ``adaptation=`` value of their ``adaptation`` and ``friction_adaptation`` parameters
    #: (``core.adaptation.choice``: True = both, the defaults; a mapping; False = neither)
    adaptation: Any = True
    arrays: dict[str, Any] = field(default_factory=dict, repr=False)
    samples: dict[str, list] = field(default_factory=dict, repr=False)  #: topic -> [(stamp, row)]

    @property
    def cpu_percent(self) -> float:
        """% of one core the graph's node processes used during the run (recorder excluded)."""
        return sum(v for k, v in self.cpu.items() if k != "recorder") if self.cpu else float("nan")

    @property
    def clean_stop(self) -> bool:
        """Every process stopped on SIGINT with status 0 and no traceback."""
        return all(n.signal == "SIGINT" and n.returncode == 0 and not n.traceback for n in self.nodes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (no arrays)."""
        d = {k: v for k, v in asdict(self).items() if k not in ("arrays", "samples")}
        d["clean_stop"] = self.clean_stop
        return d


@dataclass
class _Plan:
    """A validated run: what to start, with which parameters and environment."""

    case: str
    controller: str
    preset: str
    seed: int
    duration: float
    rate_hz: float
    namespace: str
    env: dict[str, str]  #: the monitor's and the recorder's environment
    node_env: dict[str, str]  #: the nodes' (with the SCHED_FIFO request, if any)
    node_params: dict[str, dict[str, Any]]
    params_file: str | None
    python: str
    u_max: float
    lockstep: bool
    composed: bool

    @property
    def domain_id(self) -> int:
        return int(self.env["ROS_DOMAIN_ID"])

    @property
    def n_samples(self) -> int:
        return int(round(self.duration * self.rate_hz))


def run_graph(case: str, controller: str, *, duration: float, seed: int = 0, preset: str | None = None,
              rate_hz: float = tp.RATE_HZ, namespace: str = "/", params: Mapping[str, Mapping[str, Any]] | None = None,
              params_file: str | Path | None = None, record_dir: str | Path | None = None,
              record_force: bool = False, env: Mapping[str, str] | None = None, domain_id: int | None = None,
              start_delay: float = 0.5, start_timeout: float = 60.0, grace: float = 2.0,
              log_dir: str | Path | None = None, python: str = sys.executable,
              rt_priority: int | None = None, cpu_affinity: str = "", lockstep: bool = False,
              composed: bool = False, during: Callable[["RunHandle"], None] | None = None) -> RunResult:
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
        rt_priority: the nodes' ``rt_priority`` parameter: every thread under SCHED_FIFO at this
            priority, with mlockall (1-99; needs root or CAP_SYS_NICE, else they warn and run
            normally). None or 0: the normal scheduler.
        cpu_affinity: the nodes' ``cpu_affinity`` parameter: the CPUs they run on (``0``,
            ``0,1``, ``0-1``; '' = all).
        lockstep: run on simulated time, as fast as the loop allows (module docstring).
        composed: the four nodes in one ``graph_node`` process instead of four processes.
        during: called about every 50 ms while the samples come, with a :class:`RunHandle`
            (kill, restart, pause or add node processes mid-run: fault benches and tests).

    Raises:
        UsageError: bad arguments (unknown case or controller, duration <= 0).
        GraphError: a node exited early or the run did not complete; the message names the node
            and the last line of its log.
    """
    plan = _plan(case, controller, duration=duration, seed=seed, preset=preset, rate_hz=rate_hz,
                 namespace=namespace, params=params, params_file=params_file, recording=record_dir is not None,
                 env=env, domain_id=domain_id, start_delay=start_delay, python=python, rt_priority=rt_priority,
                 cpu_affinity=cpu_affinity, lockstep=lockstep, composed=composed)
    own_logs = log_dir is None
    logs = Path(tempfile.mkdtemp(prefix="pneumatic_run_")) if own_logs else Path(log_dir)
    logs.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    shm_before = shm.segment_names()  # (a killed node's shared memory is removed at the end)
    monitor = Monitor(plan.domain_id, plan.namespace, plan.env, depth=_reader_depth(plan))
    procs: dict[str, subprocess.Popen] = {}
    files: list[IO[bytes]] = []
    failed = True
    try:
        if record_dir is not None:
            procs["recorder"] = _start_recorder(plan, record_dir, record_force, logs, files)
        for name, cmd in _node_commands(plan, logs).items():
            procs[name] = _spawn(cmd, plan.node_env, logs / f"{name}.log", files)
        _wait_connected(monitor, plan, procs, logs, start_timeout)
        pids = {n: p.pid for n, p in procs.items()}
        cpu0, t0 = cpu_seconds(pids), time.monotonic()
        handle = RunHandle(plan, procs, logs, files, monitor)
        _wait_finished(monitor, plan, procs, logs, during and (lambda: during(handle)), handle.expected)
        cpu1, t1 = cpu_seconds(pids), time.monotonic()
        if "recorder" in procs:
            _wait_recorded(monitor, plan, procs, logs)
        cpu = {n: 100.0 * (cpu1[n] - cpu0[n]) / (t1 - t0) for n in cpu1 if n in cpu0 and t1 > t0}
        info = monitor.topic_info()
        nodes = {n: p for n, p in procs.items() if n != "recorder"}
        exits = stop_processes(nodes, grace)
        if "recorder" in procs:
            exits.update(_stop_recorder(procs["recorder"], 15.0))
        failed = False
    finally:
        if failed:
            stop_processes(procs, 0.5)
        for f in files:
            f.close()
        monitor.close()
        shm.remove_zombie_segments(shm_before)
    res = _result(plan, monitor, info, exits, logs, time.monotonic() - t_start, record_dir)
    res.cpu = cpu
    if own_logs and res.clean_stop:
        for p in logs.iterdir():
            p.unlink()
        logs.rmdir()
    return res


def _realtime_params(rt_priority: int | None, cpu_affinity: str) -> dict[str, Any]:
    """The ``rt_priority`` / ``cpu_affinity`` parameters of every node ({} for the defaults).

    Raises:
        UsageError: a priority outside 0..99, a malformed CPU list or a CPU not present.
    """
    from pneumatic_control.nodes.params import CPU_AFFINITY, RT_PRIORITY

    out: dict[str, Any] = {}
    for spec, value in ((RT_PRIORITY, rt_priority or 0), (CPU_AFFINITY, cpu_affinity or "")):
        reason = spec.check(value)
        if reason:
            raise UsageError(reason)
        if value != spec.default:
            out[spec.name] = value
    return out


def _plan(case: str, controller: str, *, duration: float, seed: int, preset: str | None, rate_hz: float,
          namespace: str, params: Mapping[str, Mapping[str, Any]] | None, params_file: str | Path | None,
          recording: bool, env: Mapping[str, str] | None, domain_id: int | None, start_delay: float,
          python: str, rt_priority: int | None, cpu_affinity: str = "", lockstep: bool = False,
          composed: bool = False) -> _Plan:
    """Validate the arguments of :func:`run_graph` and work out every node's parameters."""
    from pneumatic_control.core.controllers import CONTROLLER_NAMES
    from pneumatic_control.core.scenarios import get_scenario

    sc = get_scenario(case)
    if controller not in CONTROLLER_NAMES:
        raise UsageError(f"unknown controller {controller!r}; choose one of {list(CONTROLLER_NAMES)}")
    if not (duration > 0 and duration < 1e6):
        raise UsageError(f"duration must be > 0 s, got {duration}")
    if not (0 < rate_hz <= 2000):
        raise UsageError(f"rate must be in (0, 2000] Hz, got {rate_hz}")
    preset = preset or sc.controller_preset
    env = dict(env) if env is not None else ros_env.isolated_env(domain_id)
    if "ROS_DOMAIN_ID" not in env:
        env["ROS_DOMAIN_ID"] = str(ros_env.pick_domain_id())
    env.setdefault("PYTHONUNBUFFERED", "1")
    env["PYTHONPATH"] = os.pathsep.join([PACKAGE_ROOT] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    node_env = dict(env)
    common: dict[str, Any] = {"case": sc.name, **_realtime_params(rt_priority, cpu_affinity)}
    node_params: dict[str, dict[str, Any]] = {
        "eso_node": {**common, "preset": preset, "rate_hz": float(rate_hz)},
        "reference_node": {**common, "rate_hz": float(rate_hz)},
        "controller_node": {**common, "controller": controller, "preset": preset, "rate_hz": float(rate_hz)},
        "plant_node": {**common, "seed": int(seed), "rate_hz": float(rate_hz), "duration": float(duration),
                       "wait_for_subscribers": 4 + int(recording), "start_delay": float(start_delay)},
    }
    if lockstep:
        node_params["plant_node"]["clock"] = "lockstep"
        for name in ("eso_node", "reference_node", "controller_node"):
            node_params[name]["use_sim_time"] = True
        node_params["controller_node"]["exact_reference"] = True
        # each node's first sample waits for its output's readers (the harness's monitor, the
        # recorder, and the node that takes it): a volatile reader matched after sample 0 never
        # gets it, and the lockstep plant would wait out its timeout for that command
        listeners = 1 + int(recording)
        node_params["reference_node"]["first_sample_subscribers"] = listeners + 1  # + controller
        node_params["eso_node"]["first_sample_subscribers"] = listeners + int(controller == "bsmc")
        node_params["controller_node"]["first_sample_subscribers"] = listeners + 1  # + plant
    for name, extra in (params or {}).items():
        if name not in node_params:
            raise UsageError(f"params for unknown node {name!r}; nodes: {', '.join(node_params)}")
        node_params[name].update(extra)
    return _Plan(sc.name, controller, preset, int(seed), float(duration), float(rate_hz),
                 "/" + namespace.strip("/"), env, node_env, node_params,
                 str(params_file) if params_file else None, python, sc.plant.u_max, bool(lockstep),
                 bool(composed))


def _node_command(plan: _Plan, logs: Path, process: str, module: str,
                  nodes: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The command line of one process (``python -m module``, its log name ``process``) running
    ``nodes`` (node name -> parameters). The parameters go in a params file after
    ``params_file``, under ``/**/<node>`` keys: rcl ranks a node's own entries above ``/**``
    ones, which ``-p`` gives, so a ``-p controller:=pid`` would lose to a params file's
    ``/**/controller_node`` entry (the shipped case files have one); of two own entries the
    later one counts. (In one process ``-p`` would also reach every node.)"""
    import yaml

    path = logs / f"{process}_params.yaml"
    path.write_text(yaml.safe_dump({f"/**/{n}": {"ros__parameters": dict(values)} for n, values in nodes.items()},
                                   sort_keys=False))
    return [plan.python, "-m", module] + ros_args(plan.namespace, {}, plan.params_file) + ["--params-file", str(path)]


def _node_commands(plan: _Plan, logs: Path) -> dict[str, list[str]]:
    """Process name -> command line: one per node, or the one ``graph_node`` (composed)."""
    if not plan.composed:
        return {name: _node_command(plan, logs, name, module, {name: plan.node_params[name]})
                for name, module in NODE_MODULES.items()}
    return {"graph_node": _node_command(plan, logs, "graph_node", COMPOSED_MODULE, plan.node_params)}


def _reader_depth(plan: _Plan) -> int:
    """History of the monitor's and the recorder's readers: 1000 samples (5 s at 200 Hz), or, in
    lockstep, the writers' whole history (several seconds of a run ten times faster than real
    time), so a reader whose process the host stops catches up instead of losing samples."""
    return tp.PUBLISHER_DEPTH if plan.lockstep else 1000


def _spawn(cmd: list[str], env: Mapping[str, str], log: Path, files: list[IO[bytes]]) -> subprocess.Popen:
    f = open(log, "wb")
    files.append(f)
    return forkserver.popen(cmd, env=dict(env), stdout=f, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, preexec_fn=pdeathsig)


def _start_recorder(plan: _Plan, record_dir: str | Path, force: bool, logs: Path,
                    files: list[IO[bytes]]) -> subprocess.Popen:
    from pneumatic_control.core.controllers import ESO_BANDWIDTH_PRESETS  # eso_node runs with either

    meta = {"case": plan.case, "controller": plan.controller, "preset": plan.preset, "seed": plan.seed,
            "duration": plan.duration, "dt": 1.0 / plan.rate_hz, "rate_hz": plan.rate_hz,
            "eso_bandwidth": plan.node_params["eso_node"].get("bandwidth",
                                                              ESO_BANDWIDTH_PRESETS.get(plan.preset)),
            "adaptation": str(bool(_adaptation(plan))).lower(),
            "friction_adaptation": str(_friction_on(_adaptation(plan))).lower(),
            "valve_law_selection": str(_law_on(_adaptation(plan))).lower(),
            "measured_supply": str(bool(plan.node_params["eso_node"].get("measured_supply", True))).lower()}
    model_file = plan.node_params["eso_node"].get("model_file")
    if model_file:  # the design model the observer ran with (analyze --rerun-observer uses it)
        from pneumatic_control.core.model_file import load_model_file

        meta.update(model_file=model_file,
                    model_params=json.dumps(load_model_file(model_file).to_dict(), sort_keys=True))
    cmd = [plan.python, "-m", RECORDER_MODULE, str(record_dir), "--namespace", plan.namespace,
           "--depth", str(_reader_depth(plan)), "--expect-messages", str(plan.n_samples)]
    cmd += [a for k, v in meta.items() for a in ("--meta", f"{k}={v}")]
    cmd += ["--force"] if force else []
    return _spawn(cmd, plan.env, logs / "recorder.log", files)


def _stop_recorder(proc: subprocess.Popen, grace: float) -> dict[str, tuple[int | None, float, str]]:
    """SIGINT the recorder; if it is still running after ``grace`` s, SIGUSR1 first (its
    faulthandler writes every thread's stack to its log: where it hangs), then SIGTERM/SIGKILL."""
    import signal

    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=grace)
        return {"recorder": (proc.returncode, time.monotonic() - t0, "SIGINT")}
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGUSR1)
        time.sleep(0.5)
    rc, t, sig = stop_processes({"recorder": proc}, 0.0)["recorder"]
    return {"recorder": (rc, time.monotonic() - t0, "SIGTERM" if sig == "SIGINT" else sig)}


def _check_alive(procs: Mapping[str, subprocess.Popen], logs: Path, stage: str,
                 expected: frozenset[str] | set[str] = frozenset()) -> None:
    for name, p in procs.items():
        if name not in expected and p.poll() is not None:
            raise GraphError(f"{name} exited with status {p.returncode} {stage}: "
                             f"{last_line(logs / (name + '.log'))}")


def _wait_connected(monitor: Monitor, plan: _Plan, procs: Mapping[str, subprocess.Popen], logs: Path,
                    start_timeout: float) -> None:
    """Every reader matched (ours, the recorder's, the controller's), then the gate opens and the
    plant starts; returns at the first measurement."""
    deadline = time.monotonic() + start_timeout
    need = {tp.VALVE_COMMAND.name: 1, tp.REFERENCE.name: 1}
    if plan.controller == "bsmc":
        need[tp.ESTIMATE.name] = 1
    if plan.composed:  # (its nodes take these from each other inside the process: no DDS reader)
        need = {}
    while True:
        _check_alive(procs, logs, "while the graph connects")
        missing = [m for m in monitor.unmatched(need) if m != tp.TRUTH.name or _has_truth(plan)]
        if "recorder" in procs and b"matched" not in (logs / "recorder.log").read_bytes():
            missing.append("recorder")
        if not missing:
            break
        if time.monotonic() > deadline:
            raise GraphError(f"graph not connected within {start_timeout:g} s: waiting for "
                             f"{', '.join(missing)} (logs: {logs})")
        time.sleep(0.05)
    monitor.open_gate()
    while monitor.count(tp.MEASUREMENT.name) == 0:
        _check_alive(procs, logs, "before the first measurement")
        if time.monotonic() > deadline:
            raise GraphError(f"no measurement within {start_timeout:g} s (is every node up? logs: {logs})")
        time.sleep(0.05)


def _has_truth(plan: _Plan) -> bool:
    """The plant publishes ``plant/truth`` (the simulated backend; a bench has none)."""
    return plan.node_params["plant_node"].get("backend", "sim") != "device"


def _wait_finished(monitor: Monitor, plan: _Plan, procs: Mapping[str, subprocess.Popen], logs: Path,
                   during: Callable[[], None] | None = None, expected: set[str] | None = None) -> None:
    """Every sample of the plant (its ``plant/truth``, published also while an injected encoder
    dropout withholds the measurement; plant time, with a generous allowance for a loaded
    machine), then the answers to the last samples: a topic is complete with ``n`` messages or
    when its newest one answers the plant's last sample (each writer's messages come in order;
    a run with an outage has fewer); what has not come after 2 s quiet never will."""
    n = plan.n_samples
    deadline = time.monotonic() + 2.0 * plan.duration + 30.0
    while max(monitor.count(tp.MEASUREMENT.name), monitor.count(tp.TRUTH.name)) < n:
        if during is not None:
            during()
        _check_alive(procs, logs, "during the run", expected or set())
        if time.monotonic() > deadline:
            raise GraphError(f"run incomplete: {monitor.count(tp.MEASUREMENT.name)} of {n} "
                             f"measurements (logs: {logs})")
        time.sleep(0.05)
    last, quiet_since = None, time.monotonic()
    final = max(s for s in (monitor.last_stamp(tp.MEASUREMENT.name), monitor.last_stamp(tp.TRUTH.name), -1)
                if s is not None)
    while True:
        topics = MONITORED if _has_truth(plan) else tuple(t for t in MONITORED if t is not tp.TRUTH)
        counts = tuple(monitor.count(t.name) for t in topics)
        if all(c >= n or (monitor.last_stamp(t.name) or -1) >= final >= 0 for t, c in zip(topics, counts)):
            return
        if time.monotonic() - quiet_since > 2.0:
            return
        if counts != last:
            last, quiet_since = counts, time.monotonic()
        time.sleep(0.05)


class RunHandle:
    """What a ``during`` callback of :func:`run_graph` may do to the running graph.

    Attributes:
        procs: name -> process of every node (and the recorder); restarted ones are replaced.
        expected: nodes that are down on purpose (killed and not restarted yet).
    """

    def __init__(self, plan: _Plan, procs: dict[str, subprocess.Popen], logs: Path,
                 files: list[IO[bytes]], monitor: Monitor) -> None:
        self.plan, self.procs, self.logs, self._files, self.monitor = plan, procs, logs, files, monitor
        self.expected: set[str] = set()
        self._cmds: dict[str, list[str]] = {}
        self._starts: dict[str, int] = {}

    @property
    def samples(self) -> int:
        """Measurements the harness has received so far."""
        return self.monitor.count(tp.MEASUREMENT.name)

    @property
    def rate_hz(self) -> float:
        return self.plan.rate_hz

    def _cmd(self, name: str) -> list[str]:
        if name not in self._cmds:
            self._cmds[name] = _node_command(self.plan, self.logs, name, NODE_MODULES[name],
                                             {name: self.plan.node_params[name]})
        return self._cmds[name]

    def signal(self, name: str, sig: int) -> None:
        """Send ``sig`` to node ``name`` (SIGKILL: it is down on purpose until :meth:`restart`)."""
        import signal as _signal

        if sig in (_signal.SIGKILL, _signal.SIGTERM, _signal.SIGINT):
            self.expected.add(name)
        self.procs[name].send_signal(sig)

    def restart(self, name: str) -> None:
        """Start node ``name`` again (after a kill), with the same command line; its log is
        ``NAME.N.log``."""
        old = self.procs[name]
        if old.poll() is None:
            old.kill()
        old.wait()
        self._cmd(name)
        n = self._starts[name] = self._starts.get(name, 1) + 1
        self.procs[name] = _spawn(self._cmds[name], self.plan.node_env, self.logs / f"{name}.{n}.log", self._files)
        self.expected.discard(name)

    def trigger(self, node: str, service: str, *, timeout: float = 10.0) -> tuple[bool, str]:
        """Call the ``std_srvs/srv/Trigger`` service ``~/service`` of node ``node`` (in the graph's
        namespace: ``plant_node``, ``emergency_stop``) and return its (success, message); raises
        :class:`GraphError` if it does not answer within ``timeout`` s."""
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from std_srvs.srv import Trigger

        mon = self.monitor  # (a node of its own in the monitor's context: an executor must never
        # spin the monitor's node, whose readers the monitor's thread takes from)
        caller = Node("pneumatic_harness_caller", namespace=mon.node.get_namespace(), context=mon.context,
                      enable_rosout=False, start_parameter_services=False)
        name = f"{mon.node.get_namespace().rstrip('/')}/{node}/{service}"
        client = caller.create_client(Trigger, name)
        ex = SingleThreadedExecutor(context=mon.context)
        try:
            ex.add_node(caller)
            deadline = time.monotonic() + timeout
            while not client.service_is_ready():
                if time.monotonic() > deadline:
                    raise GraphError(f"service {name} did not appear within {timeout:g} s")
                ex.spin_once(timeout_sec=0.05)
            future = client.call_async(Trigger.Request())
            ex.spin_until_future_complete(future, timeout_sec=max(0.0, deadline - time.monotonic()))
            if not future.done():
                raise GraphError(f"service {name} did not answer within {timeout:g} s")
            res = future.result()
            return bool(res.success), str(res.message)
        finally:
            ex.shutdown()
            caller.destroy_node()

    def add(self, name: str, node: str, params: Mapping[str, Any]) -> subprocess.Popen:
        """Start one more process of ``node`` (a NODE_MODULES name) as ``name`` in the graph's
        namespace, with the run's parameters for it updated by ``params`` (a second controller)."""
        cmd = _node_command(self.plan, self.logs, name, NODE_MODULES[node],
                            {node: {**self.plan.node_params[node], **params}})
        self.procs[name] = _spawn(cmd, self.plan.node_env, self.logs / f"{name}.log", self._files)
        return self.procs[name]


def _wait_recorded(monitor: Monitor, plan: _Plan, procs: Mapping[str, subprocess.Popen], logs: Path,
                   timeout: float = 30.0) -> None:
    """When the monitor has every sample, wait until the recorder says so too (``received N
    messages on every topic``) before the graph stops: its "matched" line is the reader's side,
    and a writer that matched the recorder late sends its history only while it is alive."""
    if min(monitor.count(t.name) for t in MONITORED) < plan.n_samples:
        return  # an incomplete run: the recorder cannot have more than the monitor
    deadline = time.monotonic() + timeout
    while b"messages on every topic" not in (logs / "recorder.log").read_bytes():
        _check_alive({"recorder": procs["recorder"]}, logs, "while the bag takes the run")
        if time.monotonic() > deadline:
            return  # the bag is short; its loss report and the reader say by how much
        time.sleep(0.05)


def _result(plan: _Plan, monitor: Monitor, info: Mapping[str, tuple[str, list[str], list[str]]],
            exits: Mapping[str, tuple[int | None, float, str]], logs: Path, wall: float,
            record_dir: str | Path | None) -> RunResult:
    """Decode what the monitor received and compute the metrics."""
    nodes = []
    for name, (rc, t_stop, sig) in exits.items():
        text = (logs / f"{name}.log").read_text(errors="replace")
        nodes.append(NodeExit(name, rc, t_stop, sig, "Traceback" in text, str(logs / f"{name}.log")))
    samples, rx, topics = {}, {}, {}
    for t in MONITORED:
        samples[t.name], rx[t.name] = decode_raw(t, monitor.received[t.name])
        r = rx[t.name]
        rate = (len(r) - 1) / ((r[-1] - r[0]) * 1e-9) if len(r) >= 2 and r[-1] > r[0] else float("nan")
        name, types, pubs = info[t.name]
        topics[t.name] = TopicStats(name, types, pubs, len(r), rate)
    arrays = arrays_from_samples(samples[tp.MEASUREMENT.name], samples[tp.REFERENCE.name],
                                 samples[tp.VALVE_COMMAND.name], samples[tp.TIMING.name],
                                 measurement_receive_ns=rx[tp.MEASUREMENT.name])
    metrics, timing = metrics_from_arrays(arrays, u_max=plan.u_max, rate_hz=plan.rate_hz)
    rx_cmd, rx_meas = rx[tp.VALVE_COMMAND.name], rx[tp.MEASUREMENT.name]
    loop = (max(rx_cmd) - min(rx_meas)) / 1e9 if rx_cmd and rx_meas else float("nan")
    overload, summary = plant_lines(nodes)
    return RunResult(case=plan.case, controller=plan.controller, preset=plan.preset, seed=plan.seed,
                     duration=plan.duration, rate_hz=plan.rate_hz, namespace=plan.namespace,
                     domain_id=plan.domain_id, metrics=metrics, timing=timing, topics=topics, nodes=nodes,
                     wall_s=wall, loop_s=loop, lockstep=plan.lockstep, composed=plan.composed,
                     bag=str(record_dir) if record_dir is not None else None,
                     overload=overload, plant_summary=summary, arrays=arrays, samples=samples,
                     adaptation=_adaptation(plan))


def _adaptation(plan: _Plan) -> Any:
    """The ``adaptation=`` value of eso_node's ``adaptation`` and ``friction_adaptation``
    parameters in this run (the nodes' defaults unless given)."""
    from pneumatic_control.core.adaptation import DEFAULT, FRICTION_DEFAULT, LAW_SELECTION_DEFAULT, choice

    p = plan.node_params["eso_node"]
    return choice(bool(p.get("adaptation", DEFAULT)), bool(p.get("friction_adaptation", FRICTION_DEFAULT)),
                  bool(p.get("valve_law_selection", LAW_SELECTION_DEFAULT)))


def _law_on(adaptation: Any) -> bool:
    from pneumatic_control.core.adaptation import law_selection_on

    return law_selection_on(adaptation)


def _friction_on(adaptation: Any) -> bool:
    from pneumatic_control.core.adaptation import friction_on

    return friction_on(adaptation)


def plant_lines(nodes: list[NodeExit]) -> tuple[list[str], str]:
    """From the plant's log (or the composed process's): its ``overloaded: ...`` / ``no longer
    overloaded`` lines (the text after the logger's prefix), and its summary line at the stop."""
    overload, summary = [], ""
    for n in nodes:
        if n.name not in ("plant_node", "graph_node") or not n.log:
            continue
        try:
            text = Path(n.log).read_text(errors="replace")
        except OSError:
            continue
        for line in text.splitlines():
            if line.startswith(("[plant_node] ", "[graph_node/plant_node] ")):
                summary = line.split("] ", 1)[1]
            for marker in ("]: overloaded: ", "]: no longer overloaded"):
                at = line.find(marker)
                if at >= 0:
                    overload.append(line[at + 3:])
    return overload, summary
