"""The topic contract of the pneumatic_control graph.

This module is the only place that knows topic names, message types, QoS and field layout. Every
node, the harness, the recorder, the replayer and the bag analyser go through it.

Standard interfaces only: each topic is a ``sensor_msgs/msg/JointState`` used as a *stamped,
labelled vector* -- ``header.stamp`` is the sample time, ``name[i]`` labels entry ``i`` and
``position[i]`` holds its value in SI units (``velocity`` and ``effort`` stay empty). JointState is
the one stamped, named float64 vector in ``common_interfaces``, every ROS tool decodes it
(``ros2 topic echo``, Foxglove, PlotJuggler shows ``/<topic>/<label>/position``), and one message per
sample keeps each sample atomic. Node code never indexes by position: it uses the NamedTuples below.

Topic names are relative, so ``--ros-args -r __ns:=/cyl_a`` puts a whole graph in a namespace and
``-r measurement:=...`` remaps as usual. ``/clock`` is absolute (ROS convention).

Stamps: ``measurement`` is stamped with the sample instant of the plant's sampling grid
(``t_start + k * Ts`` on the plant node's clock). ``estimate``, ``valve_command`` and
``controller/diagnostics`` carry the stamp of the measurement they answer; ``reference`` carries the
time its values are evaluated at. ``plant/truth`` and ``plant/timing`` share the measurement's stamp.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64MultiArray

from pneumatic_msgs_py.samples import (
    Command, Estimate, Measurement, Reference, Timing, Truth)

#: Nominal sample rate of the loop (dSPACE DS1104 in the paper: 0.2 kHz).
RATE_HZ = 200.0

#: QoS of every 200 Hz topic: reliable (the recorder must lose nothing), keep last 100, volatile on
#: the nodes' subscriptions (best effort on a real-time clock: :func:`subscription_qos`); the
#: *publishers* offer transient local with a deep history (:data:`PUBLISHER_QOS`).
#: Reliable publishers: a best-effort publisher would never match a reliable subscriber. The
#: depth (0.5 s at 200 Hz) lets a node whose thread stalls (a loaded or virtual machine: stalls of
#: 50-150 ms are seen on the development VM) work through the backlog instead of losing samples;
#: with 10, such a stall dropped measurements and restarted the observer. The nodes' subscriptions
#: are volatile: a node that joins (or restarts in) a running graph starts from the newest sample,
#: never from the history.
#:
#: Deadline and liveliness (the health of the link, issue 7): every publisher *offers* and every
#: node *requests* a deadline of :data:`DEADLINE_S` (5 periods) and automatic liveliness with a
#: lease of :data:`LIVELINESS_LEASE_S`, so a subscriber learns from DDS that its input stopped
#: (``deadline`` event) or that its publisher's process is gone or stopped (``liveliness`` event).
#: Both ends must carry them: a subscriber that requests a deadline gets *nothing* from a
#: publisher that offers none. Tools that only listen (recorder, monitor) request neither, which
#: matches any publisher of the contract (:func:`listener_qos`); the replayer publishes with
#: :func:`publisher_qos`.
DEADLINE_S = 0.025
LIVELINESS_LEASE_S = 1.0
CONTROL_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
    deadline=Duration(nanoseconds=int(DEADLINE_S * 1e9)),
    liveliness=LivelinessPolicy.AUTOMATIC,
    liveliness_lease_duration=Duration(nanoseconds=int(LIVELINESS_LEASE_S * 1e9)),
)


def control_qos(*, depth: int) -> QoSProfile:
    """:data:`CONTROL_QOS` with another history depth (deadline and liveliness kept)."""
    q = CONTROL_QOS
    return QoSProfile(history=q.history, depth=int(depth), reliability=q.reliability,
                      durability=q.durability, deadline=q.deadline, liveliness=q.liveliness,
                      liveliness_lease_duration=q.liveliness_lease_duration)


#: History of every *publisher* of a 200 Hz topic (subscriptions keep :data:`CONTROL_QOS`'s 100): a
#: reliable reader that falls behind -- a recorder or monitor whose process the host stops, or a
#: lockstep run that goes ten times faster than real time -- gets the samples it missed from the
#: writer's history once it runs again, instead of losing the oldest. 10000 samples: 50 s at 200 Hz,
#: several seconds of a lockstep run.
PUBLISHER_DEPTH = 10_000


def publisher_qos(*, depth: int = PUBLISHER_DEPTH) -> QoSProfile:
    """What every publisher of a 200 Hz topic offers: :data:`CONTROL_QOS` (deadline and liveliness
    kept) with a ``depth``-sample history, *transient local*.

    Transient local because DDS matching is asymmetric: a reader matches a writer (its
    ``get_publisher_count()`` goes to 1, what a recorder reports as "matched") when it learns of
    the writer, the writer matches the reader when *it* learns of the reader, and the two learn it
    from different discovery messages. The writer side was seen here up to seconds later (a lost
    discovery message waits for the next heartbeat), and a volatile writer never sends a reader
    what it wrote before it matched that reader: a bag missed the first 91 commands of a run. A
    transient-local writer sends a late-matched transient-local reader its history, so the
    listeners (:func:`listener_qos`) get every sample however late the writer matches them, while
    the nodes' volatile subscriptions (:data:`CONTROL_QOS`) never get old samples.
    """
    q = control_qos(depth=depth)
    q.durability = DurabilityPolicy.TRANSIENT_LOCAL
    return q


def subscription_qos(*, real_time: bool) -> QoSProfile:
    """What a node's subscription to a 200 Hz topic requests: :data:`CONTROL_QOS` in lockstep
    (simulated time: the loop waits for every sample, none may be lost), and the same *best effort*
    on a real-time clock (``real_time``), where the newest sample is the one that counts.

    Why not reliable in real time: a reliable reader gets its samples in order, so a node whose
    process was stopped (SIGSTOP, a stalled VM) gets nothing new until the writer has repaired
    every sample it missed from its history (:data:`PUBLISHER_DEPTH` deep). Measured with a 1 s
    SIGSTOP of the controller (``test/ros/test_ros_bumpless.py``): the valve got its first fresh
    command about 1 s after SIGCONT (sample 796 of a stop at 400-600), against 2 samples with a
    100-sample writer history. A best-effort reader takes what reaches it at once; on one host
    (and over a veth link) a sample is lost only when the stopped process's socket buffer fills,
    and the nodes count a lost sample as a gap (:class:`~pneumatic_control.nodes.guard.StampGate`).
    A best-effort reader matches a reliable writer; the recorder and the monitor stay reliable
    (:func:`listener_qos`)."""
    if real_time:
        q = control_qos(depth=CONTROL_QOS.depth)
        q.reliability = ReliabilityPolicy.BEST_EFFORT
        return q
    return CONTROL_QOS


def listener_qos(*, depth: int) -> QoSProfile:
    """A profile that matches every publisher of a 200 Hz topic and asks for no deadline or
    liveliness (the recorder's and the harness monitor's: they listen, they do not act);
    transient local, so a writer that matches it late still sends what it published before
    (:func:`publisher_qos`; up to ``depth`` samples are kept)."""
    q = CONTROL_QOS
    return QoSProfile(history=q.history, depth=int(depth), reliability=q.reliability,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


@dataclass(frozen=True)
class Topic:
    """One entry of the contract."""

    name: str  #: relative topic name (namespaces and remaps apply)
    fields: tuple[str, ...]  #: labels, in wire order
    units: tuple[str, ...]  #: SI unit of each label
    publisher: str
    subscribers: tuple[str, ...]
    rate_hz: float
    description: str
    row: type | None = None  #: NamedTuple class of one sample; None: labels vary (diagnostics)
    type_name: str = "sensor_msgs/msg/JointState"
    msg_type: type = JointState
    qos: QoSProfile = field(default_factory=lambda: CONTROL_QOS)
    #: labels whose value may be NaN ("not measured"; the subscriber decides what to do with it)
    optional: tuple[str, ...] = ()
    #: older label sets that still decode: each a prefix of ``fields``, the missing fields NaN
    #: (bags recorded before a field was added)
    legacy: tuple[tuple[str, ...], ...] = ()


def _units(row: type, units: Sequence[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    fields = tuple(row._fields)
    if len(fields) != len(units):
        raise AssertionError(f"{row.__name__}: {len(fields)} fields, {len(units)} units")
    return fields, tuple(units)


def _topic(name: str, row: type, units: Sequence[str], **kw: Any) -> Topic:
    fields, u = _units(row, units)
    return Topic(name=name, fields=fields, units=u, row=row, **kw)


MEASUREMENT = _topic(
    "measurement", Measurement, ("m", "Pa", "Pa", "V", "Pa"),
    publisher="plant_node", subscribers=("eso_node", "controller_node", "reference_node"),
    rate_hz=RATE_HZ, description="encoder position, chamber pressures, held valve voltage, "
    "supply pressure (absolute, at the valve's supply port; NaN = not measured)",
    optional=("supply_pressure",), legacy=(Measurement._fields[:4],))
TRUTH = _topic(
    "plant/truth", Truth, ("m", "m/s", "m/s^2", "Pa", "Pa", "V", "N", "N"),
    publisher="plant_node", subscribers=("harness", "recorder"), rate_hz=RATE_HZ,
    description="simulated plant's true state (evaluation only)")
TIMING = _topic(
    "plant/timing", Timing, ("s", "1", "s", "s"),
    publisher="plant_node", subscribers=("harness", "recorder"), rate_hz=RATE_HZ,
    description="command latency, late flag, timer lateness and period")
ESTIMATE = _topic(
    "estimate", Estimate, ("m", "m/s", "m/s^2", "m/s^3", "N"),
    publisher="eso_node", subscribers=("controller_node",), rate_hz=RATE_HZ,
    description="ESO estimate, stamped with the measurement it used")
REFERENCE = _topic(
    "reference", Reference, ("m", "m/s", "m/s^2", "m/s^3"),
    publisher="reference_node", subscribers=("controller_node",), rate_hz=RATE_HZ,
    description="desired position and derivatives, stamped with their time")
VALVE_COMMAND = _topic(
    "valve_command", Command, ("V", "V"),
    publisher="controller_node", subscribers=("plant_node",), rate_hz=RATE_HZ,
    description="valve voltage, stamped with the measurement it answers")
CONTROLLER_DIAGNOSTICS = Topic(
    name="controller/diagnostics", fields=(), units=(), row=None,
    publisher="controller_node", subscribers=("harness", "recorder"), rate_hz=RATE_HZ,
    description="controller internals; labels per controller (see DIAGNOSTIC_FIELDS)")

#: Labels and units of ``controller/diagnostics`` for each controller.
DIAGNOSTIC_FIELDS: dict[str, tuple[tuple[str, str], ...]] = {
    "bsmc": (("e1", "m"), ("e2", "m/s"), ("e3", "m/s^2"), ("s", "m/s^2"),
             ("unsaturated_voltage", "V"), ("saturated", "1")),
    "pid": (("error", "m"), ("p", "V"), ("i", "V"), ("d", "V"),
            ("unsaturated_voltage", "V"), ("saturated", "1")),
}
#: The label a BSMC with adaptation on appends to ``controller/diagnostics``: the flow-gain factor
#: its design model uses at that sample (1 = the model's own valve; online estimate).
FLOW_GAIN_FIELD: tuple[str, str] = ("flow_gain", "1")
#: The label appended after :data:`FLOW_GAIN_FIELD`: the Coulomb friction its design model uses at
#: that sample (the friction feedforward's magnitude; the online estimate, or the model's own).
FRICTION_FIELD: tuple[str, str] = ("coulomb_friction", "N")

#: Every topic of one cylinder's graph, in a stable order.
TOPICS: tuple[Topic, ...] = (
    MEASUREMENT, TRUTH, TIMING, ESTIMATE, REFERENCE, VALVE_COMMAND, CONTROLLER_DIAGNOSTICS)
TOPICS_BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}

# --- the ros2_control bridge's topics outside the graph (pneumatic_control.nodes.ros2_control_bridge)
#: QoS of the bridge's subscriptions to ros2_control's and the sensors' topics: best effort, keep
#: last 10, volatile (rclcpp's SensorDataQoS): it matches a reliable publisher
#: (joint_state_broadcaster) as well as a best-effort one (a sensor driver), and the newest sample
#: is the one that counts.
SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
#: QoS of the bridge's command publisher: reliable, keep last 10, volatile, what
#: forward_command_controller's ``~/commands`` subscription requests (rclcpp's SystemDefaultsQoS).
FORWARD_COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                                 reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


@dataclass(frozen=True)
class ExternalTopic:
    """A topic of another package's interface the bridge reads or writes (its name is a node
    parameter; this is the default)."""

    name: str  #: default name, relative (namespaces and remaps apply)
    type_name: str
    msg_type: type
    qos: QoSProfile
    description: str


JOINT_STATES = ExternalTopic(
    "joint_states", "sensor_msgs/msg/JointState", JointState, SENSOR_QOS,
    "joint_state_broadcaster's joint states: the cylinder joint's position, m")
PRESSURE_1 = ExternalTopic(
    "pressure_1", "sensor_msgs/msg/FluidPressure", FluidPressure, SENSOR_QOS,
    "cap-side chamber pressure, absolute, Pa")
PRESSURE_2 = ExternalTopic(
    "pressure_2", "sensor_msgs/msg/FluidPressure", FluidPressure, SENSOR_QOS,
    "rod-side chamber pressure, absolute, Pa")
SUPPLY_PRESSURE = ExternalTopic(
    "supply_pressure", "sensor_msgs/msg/FluidPressure", FluidPressure, SENSOR_QOS,
    "supply pressure at the valve, absolute, Pa (optional)")
FORWARD_COMMANDS = ExternalTopic(
    "valve_controller/commands", "std_msgs/msg/Float64MultiArray", Float64MultiArray, FORWARD_COMMAND_QOS,
    "forward_command_controller's commands: one entry, the valve voltage, V")
#: What the bridge reads (outside topics and the graph's ``valve_command``) and writes.
BRIDGE_SUBSCRIBES = (JOINT_STATES, PRESSURE_1, PRESSURE_2, SUPPLY_PRESSURE, VALVE_COMMAND)
BRIDGE_PUBLISHES = (MEASUREMENT, FORWARD_COMMANDS)
#: Topics of the nodes outside the graph's contract (:data:`TOPICS` names the graph's own):
#: node -> (published, subscribed).
NODE_TOPICS = {"ros2_control_bridge": (BRIDGE_PUBLISHES, BRIDGE_SUBSCRIBES)}


@dataclass(frozen=True)
class DiagnosticsTopic:
    """``/diagnostics``: the ROS-wide health topic (rqt_robot_monitor, Foxglove, the aggregator)."""

    name: str = "/diagnostics"  #: absolute: one topic for the whole ROS graph, by convention
    type_name: str = "diagnostic_msgs/msg/DiagnosticArray"
    msg_type: type = DiagnosticArray
    #: as diagnostic_updater's publisher (reliable, volatile; a little deeper than its depth 1)
    qos: QoSProfile = field(default_factory=lambda: QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE))
    rate_hz: float = 1.0


#: Every node's health, one DiagnosticStatus per node and task, 1 Hz (pneumatic_control.nodes.diagnostics).
DIAGNOSTICS = DiagnosticsTopic()

#: ``/clock`` (rosgraph_msgs/msg/Clock): published by ``plant_node`` with ``clock:=lockstep``
#: (sample ``k``'s stamp, just before measurement ``k``) and by ``pneumatic replay --clock``.
CLOCK_TOPIC = "/clock"
CLOCK_TYPE_NAME = "rosgraph_msgs/msg/Clock"
#: QoS of ``/clock``: what rclpy's and rclcpp's time sources subscribe with (best effort, keep
#: last 1, volatile): a node on ``use_sim_time`` only ever needs the newest time.
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)


def clock_message(stamp_ns: int) -> Any:
    """The ``/clock`` message for simulated time ``stamp_ns`` (ns)."""
    from rosgraph_msgs.msg import Clock

    return Clock(clock=ns_to_stamp(stamp_ns))


class ContractError(ValueError):
    """A message does not match the contract (wrong labels or length)."""


def stamp_to_ns(stamp: TimeMsg) -> int:
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(ns: int) -> TimeMsg:
    """Integer nanoseconds to ``builtin_interfaces/Time``."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return TimeMsg(sec=sec, nanosec=nsec)


def encode(topic: Topic, values: Sequence[float], stamp_ns: int,
           fields: Sequence[str] | None = None) -> JointState:
    """Build the message of ``topic`` from one sample.

    Args:
        topic: contract entry.
        values: one value per field, SI units, in ``topic.fields`` order (a row NamedTuple works).
        stamp_ns: header stamp, ns.
        fields: labels, only for topics whose labels vary (``controller/diagnostics``).
    """
    labels = topic.fields if fields is None else tuple(fields)
    if len(values) != len(labels):
        raise ContractError(f"{topic.name}: {len(values)} values for {len(labels)} fields")
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(labels)
    msg.position = [float(v) for v in values]
    return msg


def decode(topic: Topic, msg: JointState) -> tuple[int, Any]:
    """Read one sample of ``topic``: ``(stamp_ns, row)``.

    ``row`` is the topic's NamedTuple, or a ``dict`` label -> value for topics whose labels vary.

    Raises:
        ContractError: the labels or lengths differ from the contract.
    """
    stamp = stamp_to_ns(msg.header.stamp)
    names = tuple(msg.name)
    values = msg.position
    if len(names) != len(values):
        raise ContractError(f"{topic.name}: {len(names)} names but {len(values)} values")
    if topic.row is None:
        return stamp, dict(zip(names, values))
    if names != topic.fields:
        if names not in topic.legacy:
            raise ContractError(f"{topic.name}: labels {list(names)}, expected {list(topic.fields)}")
        values = complete(topic, values)
    return stamp, topic.row(*values)


def complete(topic: Topic, values: Sequence[float]) -> list[float]:
    """The values of a message with a :attr:`Topic.legacy` label set, padded with NaN for the
    fields it lacks."""
    return list(values) + [math.nan] * (len(topic.fields) - len(values))


def markdown_table() -> str:
    """The contract as a Markdown table (README)."""
    head = ("| topic | type | publisher | subscribers | rate | fields (unit) | QoS |\n"
            "|---|---|---|---|---|---|---|\n")
    rows = []
    for t in TOPICS:
        if t.row is None:
            f = "; ".join(f"{c}: " + ", ".join(f"{n} ({u})" for n, u in fl)
                          for c, fl in DIAGNOSTIC_FIELDS.items())
            f += (f"; bsmc with adaptation: then {FLOW_GAIN_FIELD[0]} ({FLOW_GAIN_FIELD[1]}), "
                  f"{FRICTION_FIELD[0]} ({FRICTION_FIELD[1]})")
        else:
            f = ", ".join(f"{n} ({u}{', NaN = not measured' if n in t.optional else ''})"
                          for n, u in zip(t.fields, t.units))
            f += "".join(f"; {len(old)}-label messages ({', '.join(old)}) still decode, the rest NaN"
                         for old in t.legacy)
        rows.append(f"| `{t.name}` | `{t.type_name}` | {t.publisher} | {', '.join(t.subscribers)} "
                    f"| {t.rate_hz:g} Hz | {f} | deadline {DEADLINE_S * 1e3:g} ms, liveliness automatic "
                    f"{LIVELINESS_LEASE_S:g} s; publisher reliable, transient local, keep last {PUBLISHER_DEPTH}; "
                    f"nodes' subscriptions volatile, keep last {t.qos.depth}, best effort on a real-time "
                    f"clock, reliable in lockstep; recorder reliable |")
    return head + "\n".join(rows) + "\n"


#: What every publisher of a 200 Hz topic offers (:func:`publisher_qos`): transient local, keep
#: last :data:`PUBLISHER_DEPTH`.
PUBLISHER_QOS = publisher_qos()
