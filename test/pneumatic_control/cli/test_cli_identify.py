"""``pneumatic identify`` and the identification options of ``pneumatic simulate``, as a user runs
them: a simulated identification bag, the report, the model file, and every bad input (one line)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pneumatic_control.harness import forkserver

from pneumatic_control.cli.main import main
from pneumatic_control.core.model_file import load_model_file


def run(*args: str) -> subprocess.CompletedProcess:
    return forkserver.run([sys.executable, "-m", "pneumatic_control.cli", *args],
                          capture_output=True, text=True, timeout=300)


def status(argv, capsys) -> tuple[int, str]:
    """Exit status and stderr of ``pneumatic ARGV`` in this process (argparse errors included)."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def ident_bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("ident")
    r = run("simulate", "--case", "ident", "--plant-set", "mass=6.4", "--plant-set", "sonic_conductance=1.4e-8",
            "--record", str(d / "bag"))
    assert r.returncode == 0, r.stderr
    assert "simulated plant differs from the case's: mass = 6.4, sonic_conductance = 1.4e-08" in r.stdout
    return d / "bag"


def test_identify_report_model_file_and_plot(ident_bag, tmp_path):
    out, png = tmp_path / "plant.yaml", tmp_path / "fit.png"
    r = run("identify", str(ident_bag), "--out", str(out), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    assert "identify: force balance over 5600 samples" in r.stderr  # progress on stderr
    for text in ("mass", " kg ", "m^3/(s Pa)", " Pa ", "N s/m", "truth", "error %", "residual RMS",
                 "condition", f"model file: {out}"):
        assert text in r.stdout, text
    model = load_model_file(out)
    assert model.mass == pytest.approx(6.4, rel=0.05)
    assert model.sonic_conductance == pytest.approx(1.4e-8, rel=0.01)
    assert png.stat().st_size > 30_000
    # the model file drives the offline loop as its design model
    r = run("simulate", "--case", "1", "--duration", "4", "--plant-set", "mass=6.4",
            "--plant-set", "sonic_conductance=1.4e-8", "--model-file", str(out), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["model_file"] == str(out) and d["metrics"]["rmse_m"] < 1e-3


def test_identify_json_is_exact_and_complete(ident_bag, capsys):
    assert main(["identify", str(ident_bag), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["samples"] == 5600 and d["stretches"] == 1 and d["gaps"] == 0
    assert set(d["fits"]) == {"force", "flow"}
    e = d["estimates"]["mass"]
    assert e["unit"] == "kg" and e["truth"] == 6.4 and abs(e["value"] - 6.4) < 0.05 * 6.4
    assert d["estimates"]["supply_pressure"]["unit"] == "Pa"


def test_known_supply_pressure_is_taken(ident_bag, capsys):
    assert main(["identify", str(ident_bag), "--json", "--supply-pressure", "4101325"]) == 0
    e = json.loads(capsys.readouterr().out)["estimates"]["supply_pressure"]
    assert e["value"] == 4101325.0 and e["std"] == 0.0


@pytest.fixture(scope="module")
def slow_bag(tmp_path_factory):
    """Case 2 for 3 s: 20 mm/s ramps, slower than the force windows' minimum speed."""
    d = tmp_path_factory.mktemp("slow")
    assert main(["simulate", "--case", "2", "--duration", "3", "--record", str(d / "bag"), "--json"]) == 0
    assert main(["simulate", "--case", "ident", "--duration", "0.5", "--record", str(d / "short"), "--json"]) == 0
    return d


@pytest.mark.parametrize("args, code, match", [
    (["--out", "{tmp}/plant.txt"], 2, "--out must end in .yaml or .yml"),
    (["--out", "{tmp}/no/such/dir/p.yaml"], 2, "does not exist"),
    (["--plot", "{tmp}/fit.gif"], 2, "--plot must end in .png, .pdf or .svg"),
    (["--supply-pressure", "-5"], 2, "must be a finite number > 0"),
    (["--supply-pressure", "4e3"], 2, "absolute pressure in Pa expected"),
    (["--kernel-half-width", "0"], 2, "must be a finite number > 0"),
    (["--min-speed", "nan"], 2, "must be a finite number > 0"),
    (["--window", "inf"], 2, "must be a finite number > 0"),
    (["--base", "nowhere"], 2, "base 'nowhere' is neither a plant preset"),
    (["--base", "case:9"], 2, "unknown case '9'"),
    (["--base", "{tmp}/missing.yaml"], 2, "cannot read the model file"),
    (["--namespace", "/cyl_b"], 1, "no project topics in namespace /cyl_b"),
])
def test_bad_option_is_one_line(ident_bag, tmp_path, capsys, args, code, match):
    args = [a.format(tmp=tmp_path) for a in args]
    got, err = status(["identify", str(ident_bag), *args], capsys)
    assert got == code, err
    assert match in err and len(err.strip().splitlines()) == 1, err


def test_existing_output_is_not_overwritten(ident_bag, tmp_path, capsys):
    (tmp_path / "p.yaml").write_text("mine")
    got, err = status(["identify", str(ident_bag), "--out", str(tmp_path / "p.yaml")], capsys)
    assert got == 2 and "exists; not overwriting it (pass --force)" in err
    assert (tmp_path / "p.yaml").read_text() == "mine"


@pytest.mark.parametrize("which, code, match", [
    ("bag", 2, "cannot identify: force balance: 0 of 48 windows move at >= 0.05 m/s"),
    ("short", 2, "no stretch of 200 contiguous measurements (100 in the bag"),
    ("missing", 1, "missing"),
    ("empty", 1, "empty"),
])
def test_a_bag_without_a_run_to_identify_from(slow_bag, tmp_path, capsys, which, code, match):
    path = slow_bag / which
    if which == "empty":
        path = tmp_path / "empty"
        path.mkdir()
    got, err = status(["identify", str(path), "--quiet"], capsys)
    assert got == code, err
    assert match in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("args, match", [
    (["--plant-set", "mas=6.4"], "unknown plant parameter 'mas'; did you mean 'mass'?"),
    (["--plant-set", "mass=-1"], "--plant-set mass = -1 kg is outside [0.001, 10000] kg"),
    (["--plant-set", "mass"], "--plant-set expects NAME=VALUE"),
    (["--model-file", "{tmp}/none.yaml"], "cannot read the model file"),
    (["--model-file", "{tmp}/bad.yaml"], "parameters.mass must be finite"),
])
def test_simulate_identification_options_refuse_bad_input(tmp_path, capsys, args, match):
    (tmp_path / "bad.yaml").write_text("parameters: {mass: .nan}\n")
    got, err = status(["simulate", "--duration", "1", *[a.format(tmp=tmp_path) for a in args]], capsys)
    assert got == 2, err
    assert match in err and len(err.strip().splitlines()) == 1, err


def test_tune_takes_the_model_file_as_design_model(tmp_path, capsys):
    from pneumatic_control.core.model import DesignModel
    from pneumatic_control.core.model_file import write_model_file
    from pneumatic_control.core.scenarios import get_scenario
    from pneumatic_control.core.tuning import evaluate, sample_bsmc

    import numpy as np

    heavy = get_scenario("1").plant.replace(mass=6.4)
    path = write_model_file(tmp_path / "heavy.yaml", heavy)
    argv = ["tune", "bsmc", "--cases", "1", "--samples", "2", "--refine", "0", "--quiet", "--json"]
    assert main(argv + ["--model-file", str(path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["model_file"] == str(path) and out["evaluated"] >= 2
    cands = [sample_bsmc(np.random.default_rng(1)) for _ in range(2)]
    nominal = evaluate("bsmc", ["1"], cands, latencies=(0.0,))[0]
    with_file = evaluate("bsmc", ["1"], cands, latencies=(0.0,), model=DesignModel(heavy))[0]
    assert not np.allclose(nominal, with_file)  # the file's model is the one used
    got, err = status(argv + ["--model-file", str(tmp_path / "none.yaml")], capsys)
    assert got == 2 and "cannot read the model file" in err


def test_identify_refuses_a_failed_excitation_with_exit_2_and_writes_no_model(tmp_path):
    """A valve 10x the model's: the ident run hits the end stops; identify says why, exits 2 and
    writes no model file (and --json marks the result refused)."""
    bag, out = tmp_path / "bag", tmp_path / "plant.yaml"
    r = run("simulate", "--case", "ident", "--plant-set", "sonic_conductance=2e-7", "--record", str(bag))
    assert r.returncode == 0, r.stderr
    r = run("identify", str(bag), "--out", str(out))
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "fit refused, nothing adopted (no model file written)" in r.stderr
    assert "end-stop contact" in r.stderr and "REFUSED" in r.stdout
    assert not out.exists()
    r = run("identify", str(bag), "--json")
    assert r.returncode == 2
    d = json.loads(r.stdout)
    assert d["accepted"] is False and any("end-stop contact" in x for x in d["refused"])
    assert not any(e["adopted"] for e in d["estimates"].values())
