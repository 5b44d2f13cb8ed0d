"""A bag from an offline run (``pneumatic simulate --record DIR``), laid out as a live recording.

Same bag directory, topics, message types, QoS metadata and run description as the recorder
writes for ``pneumatic run --record`` (docs/BAGS.md), so ``pneumatic analyze``, ``replay``,
``identify`` and every ROS tool read it alike. Per sample ``k`` (stamp ``t0 + k dt``):

* ``measurement``: encoder position, noisy pressures, the voltage held over the interval that
  ended at ``k`` (0 V at ``k = 0``; with a command latency, its time average, as the observer is
  fed) and the plant's supply pressure;
* ``plant/truth``: the plant's true state; ``plant/timing``: the simulated command latency;
* ``reference``, ``valve_command``, ``controller/diagnostics``: what the controller used and sent;
* ``estimate``: the observer. For the BSMC the closed loop's own ESO; for the PID (which does not
  use one) the ESO run over the measurements as ``eso_node`` would, with the design model.

Log (receive) times are the stamps, plus the latency for the command and timing rows (which the
plant publishes when the command comes). The run description adds ``source``, ``latency``,
``plant_params`` (the simulated plant) and ``model_params`` (the design model), both JSON.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from pneumatic_control.bag import format as fmt
from pneumatic_control.bag.writer import BagWriter

NS_PER_S = 1_000_000_000


def _dt(res: Any) -> float:
    """Sample time of an offline run, s (from its time column)."""
    t = res["t"]
    return float(round((t[-1] - t[0]) / (len(t) - 1), 12)) if len(t) > 1 else 0.005


def held_voltages(voltage: np.ndarray, dt: float, latency: float, substeps: int) -> np.ndarray:
    """Voltage held over the interval ending at each sample (as ``closed_loop`` integrates it),
    V; entry 0 is 0 V (the plant at rest before the first command)."""
    u = np.asarray(voltage, dtype=float)
    prev = np.concatenate([[0.0], u[:-1]])
    if latency <= 0.0:
        held = u
    elif min(substeps, max(1, int(round(substeps * latency / dt)))) >= substeps:
        held = prev
    else:
        held = (latency * prev + (dt - latency) * u) / dt
    return np.concatenate([[0.0], held[:-1]])


def observer_estimates(res: Any, model: Any, meas: np.ndarray) -> np.ndarray:
    """Estimates ``(n, 5)`` the ESO gives on the measurement rows ``meas`` (eso_node's rules)."""
    from pneumatic_control.core.eso import ESO
    from pneumatic_msgs_py.samples import Measurement

    if res.controller == "bsmc":
        return np.column_stack([res[c] for c in ("est_position", "est_velocity", "est_acceleration",
                                                 "est_disturbance", "est_force")])
    dt = _dt(res)
    eso = ESO(model, bandwidth=res.eso_bandwidth, dt=dt)
    out = np.empty((len(meas), 5))
    for k, row in enumerate(meas):
        m = Measurement(*row)
        out[k] = eso.reset(m) if k == 0 else eso.update(m, dt)
    return out


def run_info(res: Any, scenario: Any, *, plant: Any, model: Any, latency: float,
             namespace: str = "/", extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The run description of a simulated bag (the live recorder's keys, plus the simulation's)."""
    info = {"namespace": namespace, "case": scenario.name, "controller": res.controller,
            "preset": res.preset, "seed": res.seed, "duration": scenario.duration, "dt": scenario.dt,
            "rate_hz": 1.0 / scenario.dt, "eso_bandwidth": res.eso_bandwidth,
            "adaptation": str(bool(res.adaptation)).lower(),
            "friction_adaptation": str(bool(getattr(res, "friction_adaptation", False))).lower(),
            "measured_supply": str(bool(res.measured_supply)).lower(),
            "source": "pneumatic simulate (offline closed loop)", "latency": latency,
            "gains": json.dumps(res.gains, sort_keys=True),
            "plant_params": json.dumps(plant.to_dict(), sort_keys=True),
            "model_params": json.dumps(model.params.to_dict(), sort_keys=True)}
    info.update(extra or {})
    return {k: str(v) for k, v in info.items()}


class JointStateCdr:
    """Serialises contract samples (``sensor_msgs/msg/JointState``) to the CDR bytes DDS delivers.

    rosbags' serializer writes exactly the bytes a live recording holds (zero padding; checked on
    the reference bags). ``rclpy.serialization.serialize_message`` appends 8 bytes of
    uninitialised buffer that strict readers (rosbags) refuse.
    """

    TYPE = "sensor_msgs/msg/JointState"

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.store = get_typestore(Stores.ROS2_JAZZY)
        self.msg = self.store.types[self.TYPE]
        self.header = self.store.types["std_msgs/msg/Header"]
        self.time = self.store.types["builtin_interfaces/msg/Time"]
        self.empty = np.zeros(0)

    def __call__(self, labels: Sequence[str], values: np.ndarray, stamp_ns: int) -> bytes:
        sec, nsec = divmod(int(stamp_ns), NS_PER_S)
        m = self.msg(header=self.header(stamp=self.time(sec=sec, nanosec=nsec), frame_id=""),
                     name=list(labels), position=np.asarray(values, dtype=np.float64),
                     velocity=self.empty, effort=self.empty)
        return bytes(self.store.serialize_cdr(m, self.TYPE))


def _topic_specs(namespace: str) -> list[fmt.TopicSpec]:
    from pneumatic_msgs_py import topics as tp

    return [fmt.TopicSpec(name=fmt.join_topic(namespace, t.name), type_name=t.type_name,
                          qos=(fmt.contract_qos_dict(),)) for t in tp.TOPICS]


def sample_rows(res: Any, model: Any, *, latency: float, substeps: int) -> dict[str, np.ndarray]:
    """Per-topic value rows (contract field order) of every sample of ``res``."""
    dt = _dt(res)
    u = res["voltage"]
    meas = np.column_stack([res["position"], res["pressure_1"], res["pressure_2"],
                            held_voltages(u, dt, latency, substeps),
                            np.full(len(u), res.plant.supply_pressure)])  # (the supply sensor)
    n = len(u)
    late = 1.0 if latency >= dt else 0.0
    return {
        "measurement": meas,
        "plant/truth": np.column_stack([res[c] for c in (
            "true_position", "true_velocity", "true_acceleration", "true_pressure_1",
            "true_pressure_2", "true_spool", "true_friction", "true_load")]),
        "plant/timing": np.column_stack([np.full(n, latency), np.full(n, late), np.zeros(n), np.full(n, dt)]),
        "estimate": observer_estimates(res, model, meas),
        "reference": np.column_stack([res[c] for c in ("ref_position", "ref_velocity",
                                                      "ref_acceleration", "ref_jerk")]),
        "valve_command": np.column_stack([u, res["unsaturated_voltage"]]),
        "controller/diagnostics": np.column_stack(
            [res[f"diag_{i}"] for i in range(4)] + [res["unsaturated_voltage"],
                                                    (u != res["unsaturated_voltage"]).astype(float)]
            + ([res["flow_gain"], res["coulomb_friction"]] if getattr(res, "adaptation", False) else [])),
    }


def write_simulated_bag(path: str | Path, res: Any, scenario: Any, *, latency: float = 0.0,
                        substeps: int = 8, namespace: str = "/", force: bool = False,
                        start_ns: int | None = None, extra_info: Mapping[str, str] | None = None,
                        progress: Callable[[str], None] | None = None) -> Path:
    """Write the offline run ``res`` (a :class:`~pneumatic_control.core.simulate.SimResult` of
    ``scenario``, with ``latency`` and ``substeps`` as simulated) as a bag directory at ``path``.

    Args:
        start_ns: stamp of sample 0, ns since the epoch (default: now, to the second).
        force: replace an existing bag directory (only one holding nothing but bag files).

    Raises:
        UsageError: ``path`` exists and ``force`` is False.
    """
    from pneumatic_msgs_py import topics as tp

    fmt.prepare_output_dir(Path(path), force=force)  # refuse before any work
    plant, model = res.plant, res.model
    rows = sample_rows(res, model, latency=latency, substeps=substeps)
    order = [t.name for t in tp.TOPICS]
    after_command = {"valve_command", "controller/diagnostics", "plant/timing"}
    diag_fields = tp.DIAGNOSTIC_FIELDS[res.controller]
    labels = tuple(f for f, _ in diag_fields) + ((tp.FLOW_GAIN_FIELD[0], tp.FRICTION_FIELD[0])
                                                 if getattr(res, "adaptation", False) else ())
    t0 = (int(time.time()) * NS_PER_S) if start_ns is None else int(start_ns)
    dt_ns = int(round(scenario.dt * NS_PER_S))
    lat_ns = int(round(latency * NS_PER_S))
    info = run_info(res, scenario, plant=plant, model=model, latency=latency, namespace=namespace,
                    extra=extra_info)
    n = len(rows["measurement"])
    sequence = ["measurement", "plant/truth", "reference", "estimate", "valve_command",
                "controller/diagnostics", "plant/timing"]
    cdr = JointStateCdr()
    fields = {name: (labels if tp.TOPICS_BY_NAME[name].row is None else tp.TOPICS_BY_NAME[name].fields)
              for name in sequence}
    with BagWriter(path, _topic_specs(namespace), force=force, run_info=info, threaded=False) as w:
        for k in range(n):
            stamp = t0 + k * dt_ns
            for name in sequence:
                log = stamp + (lat_ns if name in after_command else 0)
                w.write(order.index(name), log, stamp, cdr(fields[name], rows[name][k], stamp))
            if progress and k and k % 2000 == 0:
                progress(f"bag: {k} of {n} samples written")
    return Path(path)
