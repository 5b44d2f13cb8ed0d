"""``pneumatic simulate / compare / tune`` from the command line, as a user runs them."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pneumatic_control.harness import forkserver


def run(*args: str) -> subprocess.CompletedProcess:
    return forkserver.run([sys.executable, "-m", "pneumatic_control.cli", *args],
                          capture_output=True, text=True, timeout=300)


def test_simulate_json_and_plot(tmp_path):
    png = tmp_path / "run.png"
    r = run("simulate", "--case", "1", "--controller", "bsmc", "--duration", "3", "--json", "--plot", str(png))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["case"] == "1" and out["metrics"]["rmse_m"] < 0.01
    assert png.stat().st_size > 20_000


def test_simulate_table_has_units():
    r = run("simulate", "--case", "2", "--controller", "pid", "--duration", "2")
    assert r.returncode == 0, r.stderr
    assert "RMSE (usual)" in r.stdout and " mm" in r.stdout and "% of samples" in r.stdout


@pytest.mark.parametrize("flag, says", [
    ((), "flow gain estimated online (at the end"), (("--no-adaptation",), "flow gain the model's own")])
def test_simulate_says_whether_the_flow_gain_is_estimated(flag, says):
    r = run("simulate", "--case", "1", "--duration", "1", *flag)
    assert r.returncode == 0, r.stderr
    assert says in r.stdout and "friction_velocity = 0.003 m/s" in r.stdout


@pytest.mark.parametrize("args, message", [
    (("simulate", "--case", "9"), "unknown case"),
    (("simulate", "--controller", "lqr"), "invalid choice"),
    (("simulate", "--duration", "-3"), "duration must be > 0"),
    (("simulate", "--gain", "k3=nan"), "must be finite"),
    (("simulate", "--gain", "k3"), "NAME=VALUE"),
    (("simulate", "--eso-bandwidth", "inf"), "finite number > 0"),
    (("compare", "--cases", "1,x"), "unknown case"),
    (("tune", "pid", "--cases", "zz"), "unknown case"),
    (("simulate", "--latency", "0.02"), "latency must be within 0 .. 0.005 s"),
    (("tune", "pid", "--latencies", "0,fast"), "--latencies"),
    (("tune", "pid", "--samples", "2", "--refine", "0", "--latencies", "0.05"), "latency must be within"),
])
def test_bad_input_one_line_exit_2(args, message):
    r = run(*args)
    assert r.returncode == 2
    assert message in r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) <= 2  # argparse adds a usage line


def test_help_everywhere():
    for cmd in ("simulate", "compare", "tune"):
        r = run(cmd, "--help")
        assert r.returncode == 0 and "usage:" in r.stdout


@pytest.mark.parametrize("flag, line", [
    (None, "valve law at the end paper (the model's gas; chosen online"),
    ("--no-law-selection", None),
])
def test_simulate_says_which_valve_law_it_ended_on(flag, line):
    """On the paper valve law (``--plant-set model=paper``: the simulated plant only, the design
    model the case's, gas) the default run ends on the paper law and says so;
    ``--no-law-selection`` keeps the model's and prints no such line."""
    r = run("simulate", "--case", "1", "--plant-set", "model=paper", "--duration", "3",
            *([flag] if flag else []))
    assert r.returncode == 0, r.stderr
    assert "simulated plant differs from the case's: model = paper" in r.stdout
    if line:
        assert line in r.stdout
    else:
        assert "valve law at the end" not in r.stdout
