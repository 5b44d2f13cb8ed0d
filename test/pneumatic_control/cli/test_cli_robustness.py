"""``pneumatic robustness`` from the command line, as a user runs it (issue 8, point 1)."""
from __future__ import annotations

import json

import pytest

from test.pneumatic_control.cli.test_cli_sim import run

SHORT = ("--cases", "1", "--duration", "2", "--monte-carlo", "3")


@pytest.fixture
def envelope(tmp_path):
    f = tmp_path / "env.yaml"
    f.write_text("one_at_a_time:\n  mass: [2]\n  supply_pressure: [5]\nmonte_carlo:\n  mass: [0.8, 1.2]\n")
    return str(f)


def test_table_with_progress_and_plot(tmp_path, envelope):
    png = tmp_path / "rob.png"
    r = run("robustness", *SHORT, "--envelope", envelope, "--plot", str(png))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert "| 1 | mass x2 |" in r.stdout and "| 1 | supply 5 MPa |" in r.stdout
    assert sum(1 for x in lines if x.startswith("| 1 | ")) == 3 + 2  # 3 rows + 2 Monte Carlo lines
    assert "bsmc RMSE mm" in r.stdout and "p95 x nominal" in r.stdout and "mass x0.8-1.2 (log-uniform)" in r.stdout
    assert "robustness: case 1 bsmc: 6 runs" in r.stderr and "(2/2," in r.stderr
    assert png.stat().st_size > 20_000


def test_json_has_every_figure(envelope):
    r = run("robustness", *SHORT, "--envelope", envelope, "--controllers", "bsmc", "--json", "--quiet")
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    out = json.loads(r.stdout)
    assert out["design_model"] == "nominal" and out["controllers"] == ["bsmc"]
    assert [x["row"] for x in out["one_at_a_time"]] == ["nominal", "mass x2", "supply 5 MPa"]
    assert set(out["one_at_a_time"][1]["bsmc"]) >= {"rmse_m", "max_error_m", "saturation_fraction",
                                                    "x_nominal", "flags"}
    mc = out["monte_carlo"]
    assert mc["n"] == 3 and len(mc["draws"]["mass"]) == 3 and len(mc["runs"]["1"]["bsmc"]["rmse_m"]) == 3
    assert mc["summary"]["1"]["bsmc"]["p95_over_nominal"] > 0
    assert out["thresholds"]["saturation_flag"] == 0.05


@pytest.mark.parametrize("args, message", [
    (("--cases", "9"), "unknown case"),
    (("--cases", ","), "--cases is empty"),
    (("--controllers", "lqr"), "--controllers: unknown lqr; choose from bsmc, pid"),
    (("--monte-carlo", "-1"), "--monte-carlo must be within 0 .. 100000"),
    (("--monte-carlo", "many"), "invalid int value"),
    (("--latency", "0.02"), "must be within 0 .. 0.005 s"),
    (("--duration", "-2"), "finite number > 0"),
    (("--bsmc-preset", "nope"), "unknown bsmc preset 'nope'"),
    (("--model", "exact"), "invalid choice"),
    (("--envelope", "/nonexistent/env.yaml"), "cannot read envelope file /nonexistent/env.yaml"),
    (("--model-file", "/nonexistent/plant.yaml"), "/nonexistent/plant.yaml"),
    (("--model-file", "x.yaml", "--model", "matched"), "--model-file and --model matched exclude each other"),
])
def test_bad_input_one_line_exit_2(args, message):
    r = run("robustness", "--duration", "1", "--monte-carlo", "0", "--quiet", *args)
    assert r.returncode == 2, r.stdout
    assert message in r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) <= 2  # argparse adds a usage line


@pytest.mark.parametrize("text, message", [
    ("one_at_a_time:\n  mass: [0.5\n", "not valid YAML at line"),
    ("one_at_a_time:\n  payload: [2]\n", "unknown factor 'payload'"),
    ("monte_carlo:\n  mass: [3, 1]\n", "monte_carlo.mass: low 3 > high 1"),
    ("- mass\n", "expected a mapping"),
])
def test_bad_envelope_file_one_line_exit_2(tmp_path, text, message):
    f = tmp_path / "env.yaml"
    f.write_text(text)
    r = run("robustness", "--duration", "1", "--quiet", "--envelope", str(f))
    assert r.returncode == 2
    assert message in r.stderr and str(f) in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_model_file_is_the_design_model_of_every_case(tmp_path):
    """A model file that says the supply is 5 MPa makes a 5 MPa row a matched run (the row equals
    `simulate --plant-set supply... --model-file`)."""
    f = tmp_path / "plant.yaml"
    f.write_text("base: case:1\nparameters:\n  supply_pressure: 5.101325e+06\n")
    env = tmp_path / "env.yaml"
    env.write_text("one_at_a_time:\n  supply_pressure: [5]\n")
    r = run("robustness", "--cases", "1", "--controllers", "bsmc", "--duration", "2", "--monte-carlo", "0",
            "--envelope", str(env), "--model-file", str(f), "--json", "--quiet")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["model_file"] == str(f) and out["design_model"] == "model file"
    s = run("simulate", "--case", "1", "--duration", "2", "--plant-set", "supply_pressure=5.101325e6",
            "--model-file", str(f), "--json")
    assert s.returncode == 0, s.stderr
    want = json.loads(s.stdout)["metrics"]["rmse_m"]  # (the batch sums in the kernel: equal to 1e-12)
    assert out["one_at_a_time"][1]["bsmc"]["rmse_m"] == pytest.approx(want, rel=1e-12)


def test_table_ends_with_the_targets_line(envelope):
    r = run("robustness", *SHORT, "--envelope", envelope, "--quiet")
    assert r.returncode == 0, r.stderr
    last = r.stdout.strip().splitlines()[-1]
    assert last.startswith("Robustness targets (BSMC, docs/ROBUSTNESS.md): ") and " of 3 met" in last


@pytest.mark.parametrize("args, message", [
    (("--nominal-weight", "0.3"), "--envelope, --robust-draws and --nominal-weight need --robust"),
    (("--robust", "--nominal-weight", "2"), "nominal weight must be within 0 .. 1"),
    (("--robust", "--robust-draws", "-1"), "robust draws must be >= 0"),
    (("--robust", "--envelope", "/nonexistent.yaml"), "cannot read envelope file /nonexistent.yaml"),
])
def test_tune_robust_bad_input_one_line_exit_2(args, message):
    r = run("tune", "pid", "--cases", "1", "--samples", "1", "--refine", "0", "--latencies", "0", *args)
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr


def test_the_supply_is_measured_unless_told_otherwise(tmp_path):
    """Default: each true plant's supply is the design model's (a supply sensor); a 3 MPa row then
    tracks as the nominal plant does, --no-measured-supply gives the assumed 4 MPa model's error;
    the row equals `pneumatic simulate` with the same flag."""
    env = tmp_path / "env.yaml"
    env.write_text("one_at_a_time:\n  supply_pressure: [3]\n")
    rows = {}
    for flag in ((), ("--no-measured-supply",)):
        r = run("robustness", "--cases", "1", "--controllers", "bsmc", "--duration", "4", "--monte-carlo", "0",
                "--envelope", str(env), "--json", "--quiet", *flag)
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        assert out["measured_supply"] is (not flag)
        rows[flag] = out["one_at_a_time"][1]["bsmc"]["rmse_m"]
        s = run("simulate", "--case", "1", "--duration", "4", "--plant-set", "supply_pressure=3.101325e6",
                "--json", *flag)
        assert s.returncode == 0, s.stderr
        assert rows[flag] == pytest.approx(json.loads(s.stdout)["metrics"]["rmse_m"], rel=1e-12)
    assert rows[("--no-measured-supply",)] > 3.0 * rows[()]


def test_robustness_with_adaptation_says_so_and_cuts_the_conductance_rows(capsys):
    """``--adaptation``: the header says so and the BSMC's conductance x0.7 row of case 1 drops
    from 11x its nominal RMSE to below 1.5x."""
    from pneumatic_control.cli.main import main

    rows = {}
    for flag in ("--no-adaptation", "--adaptation"):
        assert main(["robustness", "--cases", "1", "--controllers", "bsmc", "--monte-carlo", "0",
                     "--quiet", flag]) == 0
        text = capsys.readouterr().out
        assert ("flow gain and Coulomb friction estimated online" in text) == (flag == "--adaptation")
        line = next(l for l in text.splitlines() if l.startswith("| 1 | conductance x0.7 |"))
        rows[flag] = float(line.split("|")[4])
    assert rows["--no-adaptation"] > 5.0 and rows["--adaptation"] < 1.5


def test_friction_adaptation_says_so_and_cuts_the_friction_rows(capsys):
    """``--no-friction-adaptation``: the header says so (the flow gain alone) and the BSMC's
    friction x2 row of case 1 is worse than with the default (both estimates)."""
    from pneumatic_control.cli.main import main

    rows = {}
    for flag in ("--no-friction-adaptation", "--friction-adaptation"):
        assert main(["robustness", "--cases", "1", "--controllers", "bsmc", "--monte-carlo", "0",
                     "--quiet", flag]) == 0
        text = capsys.readouterr().out
        assert ("--no-friction-adaptation" in text) == (flag == "--no-friction-adaptation")
        assert ("and Coulomb friction estimated" in text) == (flag == "--friction-adaptation")
        line = next(l for l in text.splitlines() if l.startswith("| 1 | friction x2 |"))
        rows[flag] = float(line.split("|")[3])
    assert rows["--friction-adaptation"] < 0.9 * rows["--no-friction-adaptation"]
