"""Analysis from a bag alone: the reference bags in bags/ (fixtures) and one live 10 s run."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

from pneumatic_control.bag.analyze import analyze_bag, rerun_eso
from pneumatic_control.bag.reader import open_bag
from pneumatic_control.cli import main as cli_main
from pneumatic_control.errors import BagError

from bagtest_helpers import BAGS, read_with_mcap, read_with_rosbags
from test.ros.graph_checks import estimate_check

REFERENCE = sorted(p.name for p in BAGS.iterdir() if p.is_dir()) if BAGS.is_dir() else []
#: Timing keys measured at the receiver: the live monitor and the recorder are two subscribers.
RECEIVER_KEYS = {"rate_hz"}


def _live(name: str) -> dict:
    return json.loads((BAGS / f"{name}.live.json").read_text())


def _same_as_live(result, live: dict) -> None:
    assert result.metrics == live["metrics"]  # bit for bit: the same samples, the same functions
    for k, v in live["timing"].items():
        if k in RECEIVER_KEYS:
            assert result.timing[k] == pytest.approx(v, rel=0.01), k
        else:
            assert result.timing[k] == v, k
    assert set(result.timing) == set(live["timing"])


def test_reference_bags_exist_and_are_small():
    assert {"case1_bsmc_10s", "case1_pid_10s"} <= set(REFERENCE)
    for name in REFERENCE:
        bag = open_bag(BAGS / name)
        assert bag.mcap_path.stat().st_size < 5_000_000
        assert bag.duration == pytest.approx(10.0, abs=0.1)
        assert set(bag.counts.values()) == {2000}  # 200 Hz x 10 s on every topic


@pytest.mark.parametrize("name", REFERENCE)
def test_analyze_reference_bag_equals_the_live_run(name):
    bag = open_bag(BAGS / name)
    live = _live(name)
    result = analyze_bag(bag)
    _same_as_live(result, live)
    assert result.run["case"] == live["case"] and result.run["controller"] == live["controller"]
    assert result.samples == 2000


@pytest.mark.parametrize("name", REFERENCE)
def test_rerun_observer_reproduces_the_recorded_estimates(name):
    cmp = rerun_eso(open_bag(BAGS / name))
    assert cmp.passed and cmp.samples == 2000 and cmp.unmatched == 0 and cmp.resets == 1
    assert max(cmp.max_abs.values()) == 0.0  # same kernel, same float64 inputs


def _heavier_model() -> str:
    from pneumatic_control.core.scenarios import get_scenario

    p = get_scenario("1").plant
    return json.dumps(p.replace(mass=2.0 * p.mass).to_dict())


@pytest.mark.parametrize("change, field", [
    ({"eso_bandwidth": "60.0"}, "velocity"),  # a different observer
    ({"model_params": _heavier_model()}, "disturbance"),  # another plant as design model (mass x2)
])
def test_rerun_observer_catches_a_changed_observer(change, field):
    bag = open_bag(BAGS / "case1_bsmc_10s")
    bag.run_info.update(change)
    cmp = rerun_eso(bag)
    assert not cmp.passed and cmp.failed[field] > 0 and cmp.max_abs[field] > cmp.tolerance[field]


def test_rerun_observer_takes_the_measured_supply_as_eso_node_does():
    """Case 4's design model differs from case 1's only in its supply (3 MPa): the re-run, like
    eso_node with ``measured_supply`` (its default), takes the recorded 4 MPa supply into its
    model, so it still reproduces the recorded estimates exactly."""
    bag = open_bag(BAGS / "case1_bsmc_10s")
    bag.run_info.update({"case": "4"})
    cmp = rerun_eso(bag)
    assert cmp.passed and max(cmp.max_abs.values()) == 0.0


def test_cli_analyze_json_plot_and_rerun(tmp_path, capsys):
    bag = BAGS / "case1_bsmc_10s"
    png = tmp_path / "fig.png"
    assert cli_main(["analyze", str(bag), "--json", "--rerun-observer", "--plot", str(png)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["metrics"] == _live("case1_bsmc_10s")["metrics"]
    assert doc["observer"]["passed"] is True
    assert png.stat().st_size > 20_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert cli_main(["analyze", str(bag), "--plot", str(png)]) == 2  # exists, no --force
    assert "not overwriting" in capsys.readouterr().err
    assert cli_main(["analyze", str(bag)]) == 0
    text = capsys.readouterr().out
    assert "RMSE (usual)" in text and " mm\n" in text and "command latency p50 / p99 / max" in text and " ms" in text


def test_cli_rerun_fails_with_status_1_when_the_observer_differs(tmp_path, capsys):
    bag = tmp_path / "changed"
    shutil.copytree(BAGS / "case1_bsmc_10s", bag)
    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    doc["rosbag2_bagfile_information"]["custom_data"]["pneumatic_control.eso_bandwidth"] = "60.0"
    meta.write_text(yaml.safe_dump(doc))
    assert cli_main(["analyze", str(bag), "--rerun-observer"]) == 1
    assert "result: FAIL" in capsys.readouterr().out


@pytest.mark.parametrize("topics, match", [
    (["measurement"], r"no reference messages, needed for the metrics \(topics with messages: "
                      r"measurement\)"),
    (["measurement", "reference"], r"no valve_command messages"),
])
def test_analyze_bag_without_needed_topics(synthetic_bag, topics, match):
    bag = open_bag(synthetic_bag(ticks=20, topics=topics))
    with pytest.raises(BagError, match=match):
        analyze_bag(bag)


@pytest.mark.parametrize("key, value", [("adaptation", "maybe"), ("measured_supply", "2")])
def test_rerun_refuses_a_run_description_flag_that_is_not_true_or_false(synthetic_bag, key, value):
    bag = open_bag(synthetic_bag(ticks=20, run_info={"controller": "bsmc", "case": "1", key: value}))
    with pytest.raises(BagError, match=rf"run description {key}='{value}' is not true or false"):
        rerun_eso(bag)


def test_rerun_needs_a_model(synthetic_bag):
    bag = open_bag(synthetic_bag(ticks=20, run_info={"controller": "bsmc"}))
    with pytest.raises(BagError, match=r"cannot rebuild the observer: the bag stores nothing"):
        rerun_eso(bag)


@pytest.mark.ros
def test_replay_reference_bag_delivers_every_message(listener, tool):
    bag_dir = BAGS / "case1_pid_10s"
    bag = open_bag(bag_dir)
    names = ["/measurement", "/valve_command"]
    lst = listener(names)
    pr = tool("pneumatic_control.cli", "replay", bag_dir, "--topics", "measurement", "valve_command",
              "--rate", "5", "--wait-for-subscribers", "1")
    rc, err = pr.finish(timeout=60)
    assert rc == 0, err
    assert lst.wait_counts({n: 2000 for n in names}) == {n: 2000 for n in names}
    assert [d for _, d in lst.rx["/measurement"]] == [m.data for m in bag.iter_messages(["/measurement"])]


# -- one live 10 s run through the real graph ------------------------------------------------------
@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    from pneumatic_control.harness import run_graph
    out = tmp_path_factory.mktemp("live") / "case1_bsmc"
    # run_graph opens the recording window once the recorder printed "matched 7 topics"
    res = run_graph("1", "bsmc", duration=10.0, seed=0, record_dir=out,
                    log_dir=tmp_path_factory.mktemp("live_logs"))
    return res, out


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.exclusive  # (a live run of the whole graph and the recorder)
def test_live_10s_round_trip_two_independent_readers(live_run):
    res, out = live_run
    rec = next(n for n in res.nodes if n.name == "recorder")
    assert rec.signal == "SIGINT" and rec.returncode == 0 and not rec.traceback  # closed cleanly
    bag = open_bag(out)
    by_rosbags = read_with_rosbags(out)
    by_mcap = read_with_mcap(bag.mcap_path)
    # the recorder lost nothing: no gap in any publisher's sequence numbers, nothing sent before
    # it was matched (its last line: "recorded N messages ...; lost 0")
    last = Path(rec.log).read_text().strip().splitlines()[-1]
    assert last.startswith("recorded ") and last.endswith("; lost 0"), last
    restarted = estimate_check(res)[0] > 1  # eso_node restarted after a gap in its input
    for name, stats in res.topics.items():
        topic = "/" + name
        # every sample, on every topic: the plant's, and each node's answer to it (unless a
        # node the host stopped for > 0.5 s, its history, restarted and said so)
        if name.startswith(("measurement", "plant/")) or not restarted:
            assert stats.count == 2000, name
        else:
            assert stats.count < 2000, name
        # the bag holds exactly what was published in the window, read by two readers
        assert len(by_rosbags[topic]) == len(by_mcap[topic]) == stats.count, name
        logs = [t for t, _ in by_rosbags[topic]]
        assert logs == sorted(logs)
        stamps = [p for _, p, _ in by_mcap[topic]]
        assert stamps == sorted(stamps) and len(set(stamps)) == stats.count
        assert stamps == [int(s) for s, _ in res.samples[name]]  # header stamps == live samples


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.exclusive  # (a live run of the whole graph and the recorder)
def test_live_10s_analyze_equals_live_and_observer_reruns(live_run):
    res, out = live_run
    bag = open_bag(out)
    result = analyze_bag(bag, rerun_observer=True)
    _same_as_live(result, {"metrics": res.metrics, "timing": res.timing})
    assert result.observer.passed and result.observer.samples == 2000
