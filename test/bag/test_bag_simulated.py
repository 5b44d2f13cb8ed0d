"""Bags of ``pneumatic simulate --record``: laid out as a live recording, analysed to the offline
run's numbers, read by independent readers, and identified exactly as the in-memory run."""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from pneumatic_control.bag.analyze import analyze_bag, rerun_eso
from pneumatic_control.bag.reader import open_bag
from pneumatic_control.bag.segments import measurement_segments
from pneumatic_control.bag.simulated import held_voltages, write_simulated_bag
from pneumatic_control.bag.writer import BagWriter
from pneumatic_control.cli import main as cli_main
from pneumatic_control.core import identify as idf
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate
from pneumatic_control.errors import UsageError
from pneumatic_msgs_py import topics as tp
from rclpy.serialization import deserialize_message

from bagtest_helpers import BAGS, read_with_mcap, read_with_rosbags

LIVE = BAGS / "case1_pid_10s"


def _sim_bag(path, case="1", controller="pid", duration=3.0, plant=None, model=None, latency=0.0):
    sc = get_scenario(case).with_duration(duration)
    plant = plant or sc.plant
    model = model or DesignModel(sc.plant)
    res = simulate(sc, controller, plant=plant, model=model, latency=latency)
    write_simulated_bag(path, res, sc, latency=latency, start_ns=1_800_000_000 * 10**9)
    return res, sc


def _topic_metadata(bag_dir):
    doc = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {e["topic_metadata"]["name"]: e["topic_metadata"] for e in doc["topics_with_message_count"]}, doc


def test_simulated_bag_has_the_live_bags_topics_types_qos_and_run_keys(tmp_path):
    _sim_bag(tmp_path / "sim")
    sim, sim_doc = _topic_metadata(tmp_path / "sim")
    live, live_doc = _topic_metadata(LIVE)
    assert sim == live  # names, types, serialization, offered QoS, type hashes
    assert sim_doc["storage_identifier"] == live_doc["storage_identifier"] == "mcap"
    assert set(open_bag(LIVE).run_info) <= set(open_bag(tmp_path / "sim").run_info)
    assert set(open_bag(tmp_path / "sim").counts.values()) == {600}


@pytest.mark.parametrize("controller", ["bsmc", "pid"])
def test_analyze_gives_the_offline_numbers_and_the_observer_reruns_exactly(tmp_path, controller):
    res, _ = _sim_bag(tmp_path / "b", controller=controller)
    result = analyze_bag(open_bag(tmp_path / "b"))
    for k in ("rmse_m", "mae_m", "max_error_m", "saturation_fraction"):
        assert result.metrics[k] == pytest.approx(res.metrics[k], rel=1e-12, abs=1e-15), k
    assert result.timing["missing_samples"] == 0 and result.timing["late_commands"] == 0
    cmp = rerun_eso(open_bag(tmp_path / "b"))
    assert cmp.passed and cmp.samples == 600 and cmp.resets == 1
    assert max(cmp.max_abs.values()) == 0.0


def test_mismatched_model_is_recorded_and_used_by_the_rerun(tmp_path):
    sc = get_scenario("1")
    plant = sc.plant.replace(mass=4 * sc.plant.mass)
    _sim_bag(tmp_path / "b", controller="bsmc", plant=plant, duration=2.0)
    run = open_bag(tmp_path / "b").run_info
    assert json.loads(run["plant_params"])["mass"] == plant.mass
    assert json.loads(run["model_params"])["mass"] == sc.plant.mass  # nominal design model
    assert rerun_eso(open_bag(tmp_path / "b")).passed


def test_independent_readers_read_a_simulated_bag(tmp_path):
    _sim_bag(tmp_path / "b", duration=1.0)
    bag = open_bag(tmp_path / "b")
    a = read_with_rosbags(tmp_path / "b")
    b = read_with_mcap(bag.mcap_path)
    assert {k: len(v) for k, v in a.items()} == {k: len(v) for k, v in b.items()} == bag.counts
    t, _, msg = b["/measurement"][5]
    assert list(msg.name) == ["position", "pressure_1", "pressure_2", "applied_voltage", "supply_pressure"]
    assert msg.position[4] == get_scenario("1").plant.supply_pressure  # (the supply sensor)
    assert t == 1_800_000_000 * 10**9 + 5 * 5_000_000


def test_held_voltage_is_what_the_plant_held_before_each_sample():
    u = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(held_voltages(u, 0.005, 0.0, 8), [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(held_voltages(u, 0.005, 0.005, 8), [0.0, 0.0, 1.0, 2.0])
    np.testing.assert_allclose(held_voltages(u, 0.005, 0.0025, 8), [0.0, 0.5, 1.5, 2.5])


def test_identification_from_the_bag_equals_the_in_memory_run(tmp_path):
    sc = get_scenario("ident")
    plant = sc.plant.replace(mass=6.4)
    res, _ = _sim_bag(tmp_path / "b", case="ident", plant=plant, duration=sc.duration)
    segs = measurement_segments(open_bag(tmp_path / "b"))
    assert len(segs.data) == 1 and segs.gaps == 0 and segs.dt == pytest.approx(sc.dt)
    direct = idf.IdentData(sc.dt, res["position"], res["pressure_1"], res["pressure_2"], res["voltage"])
    d = segs.data[0]
    np.testing.assert_array_equal(d.position, direct.position)
    np.testing.assert_array_equal(d.voltage[:-1], direct.voltage[:-1])  # the last one is never held
    a, b = idf.identify(d, sc.plant), idf.identify(direct, sc.plant)
    assert {k: e.value for k, e in a.estimates.items()} == {k: e.value for k, e in b.estimates.items()}


def test_segments_drop_bad_rows_and_split_at_gaps(tmp_path):
    """A measurement stream with a hole, a NaN row and a repeated message."""
    from rclpy.serialization import deserialize_message, serialize_message

    from pneumatic_msgs_py import topics as tp

    _sim_bag(tmp_path / "src", case="ident", duration=8.0)
    src = open_bag(tmp_path / "src")
    specs = list(src.topics.values())
    meas = [m for m in src.messages if m.topic == "/measurement"]
    rows = []
    for k, m in enumerate(meas):
        if 700 <= k < 720:
            continue  # lost in transport
        data = m.data
        if k == 300:
            stamp, row = tp.decode(tp.MEASUREMENT, deserialize_message(m.data, tp.MEASUREMENT.msg_type))
            data = serialize_message(tp.encode(tp.MEASUREMENT, row._replace(pressure_1=float("nan")), stamp))
        rows.append((m.log_time, m.publish_time, data))
        if k == 1000:
            rows.append((m.log_time, m.publish_time, data))  # delivered twice
    with BagWriter(tmp_path / "holes", specs, run_info=src.run_info, threaded=False) as w:
        index = [s.name for s in specs].index("/measurement")
        for log, pub, data in rows:
            w.write(index, log, pub, data)
    segs = measurement_segments(open_bag(tmp_path / "holes", require_project_topics=True), min_samples=2)
    assert (segs.dropped_nonfinite, segs.dropped_repeated, segs.gaps) == (1, 1, 2)
    assert [len(d) for d in segs.data] == [300, 399, 1600 - 720]
    assert segs.samples == 1600 - 20 - 1


def test_simulate_record_refuses_an_existing_directory_before_running(tmp_path, capsys):
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "notes.txt").write_text("mine")
    assert cli_main(["simulate", "--case", "1", "--duration", "1", "--record", str(tmp_path / "b")]) == 2
    assert "exists" in capsys.readouterr().err
    with pytest.raises(UsageError):
        write_simulated_bag(tmp_path / "b", None, None)


def test_cdr_bytes_equal_what_dds_delivered_in_a_live_recording():
    from pneumatic_control.bag.simulated import JointStateCdr

    bag = open_bag(LIVE)
    cdr = JointStateCdr()
    for name in ("measurement", "controller/diagnostics"):
        s = bag.samples(name)
        raw = [m.data for m in bag.messages if m.topic == "/" + name]
        for k in (0, 1, 777, len(s) - 1):
            # (the labels as recorded: the reference bags predate the measurement's supply_pressure,
            # which decodes as NaN: test_reference_bags_decode_with_the_supply_unknown)
            names = tuple(deserialize_message(raw[k], tp.MEASUREMENT.msg_type).name)
            assert cdr(names, s.values[k][:len(names)], int(s.stamp_ns[k])) == raw[k]


def test_bag_of_the_old_measurement_decodes_with_the_supply_unknown(tmp_path):
    """A bag recorded before the measurement had supply_pressure (4 labels, as bags/ held until
    2026-12-18): it still decodes, the supply NaN (not measured), every other value as recorded."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from pneumatic_control.bag import format as fmt

    spec = fmt.TopicSpec(name="/measurement", type_name=tp.MEASUREMENT.type_name)
    with BagWriter(tmp_path / "old", [spec], threaded=False) as w:
        for k in range(5):
            msg = JointState(name=list(tp.MEASUREMENT.legacy[0]), position=[0.001 * k, 1.5e6, 2.5e6, 0.5])
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1, 5_000_000 * k
            w.write(0, 10 + k, 10 + k, serialize_message(msg))
    bag = open_bag(tmp_path / "old")
    raw = next(m.data for m in bag.messages if m.topic == "/measurement")
    assert len(deserialize_message(raw, tp.MEASUREMENT.msg_type).name) == 4
    s = bag.samples("measurement")
    assert s.fields == tp.MEASUREMENT.fields and np.isnan(s.column("supply_pressure")).all()
    np.testing.assert_array_equal(s.column("position"), [0.001 * k for k in range(5)])
    assert np.isfinite(s.values[:, :4]).all()


def test_reference_bags_carry_the_measured_supply():
    s = open_bag(LIVE).samples("measurement")
    assert s.fields == tp.MEASUREMENT.fields and np.isfinite(s.values).all()


@pytest.mark.parametrize("controller, adaptation, has_estimate", [
    ("bsmc", True, True),  # the estimate the BSMC's model used, sample for sample
    ("bsmc", False, False),  # no adaptation: the contract's six labels only
    ("pid", True, False),  # the PID has no model to adapt
])
def test_the_estimates_are_recorded_and_plotted(tmp_path, controller, adaptation, has_estimate):
    from pneumatic_control.bag.analyze import plot_bag, plot_signals

    sc = get_scenario("1").with_duration(3.0)
    plant = sc.plant.replace(sonic_conductance=0.7 * sc.plant.sonic_conductance)
    res = simulate(sc, controller, plant=plant, adaptation=adaptation)
    write_simulated_bag(tmp_path / "b", res, sc, start_ns=1_800_000_000 * 10**9)
    bag = open_bag(tmp_path / "b")
    diag = bag.samples(tp.CONTROLLER_DIAGNOSTICS.name)
    assert (tp.FLOW_GAIN_FIELD[0] in diag.fields) == has_estimate
    _, signals = plot_signals(bag, "/")
    assert ("flow_gain" in signals) == has_estimate
    if has_estimate:
        assert np.array_equal(diag.column("flow_gain"), res["flow_gain"])
        assert np.array_equal(signals["flow_gain"], res["flow_gain"])
        assert abs(signals["flow_gain"][-1] - 0.7) < 0.1  # (it moved toward the valve's 0.7)
        # ... and the Coulomb friction the feedforward used (N), the estimate moved off the model's
        assert np.array_equal(diag.column(tp.FRICTION_FIELD[0]), res["coulomb_friction"])
        assert np.array_equal(signals["coulomb_friction"], res["coulomb_friction"])
        assert signals["coulomb_friction"][-1] != sc.plant.coulomb_friction
    assert (tp.FRICTION_FIELD[0] in diag.fields) == has_estimate
    assert plot_bag(bag, tmp_path / "run.png").stat().st_size > 10_000
