"""Deterministic results are pinned exactly: the golden ``pneumatic compare`` table, and
``simulate --json`` against the API (issue 10, point 1). Regenerate with ``make golden``."""
from __future__ import annotations

import difflib
import io
import json
import subprocess
import sys
from contextlib import redirect_stdout

import pytest

from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate
from test.pneumatic_control.core import golden


def test_compare_table_equals_the_golden_file():
    """Every figure of ``pneumatic compare`` to the last bit. A change here is a change of
    behaviour: if it is intended (presets retuned, the offline loop changed), run ``make golden``
    and commit the diff with the reason (docs/TESTING.md)."""
    want = golden.GOLDEN.read_text().splitlines()
    got = golden.text(golden.compare_json()).splitlines()
    diff = list(difflib.unified_diff(want, got, "golden/compare.txt", "now", lineterm="", n=0))
    changed = sum(1 for d in diff if d.startswith("+") and not d.startswith("+++"))
    assert not diff, (f"{changed} figures differ from the golden table (intended? `make golden` and "
                      "review the diff):\n" + "\n".join(diff[:60]))


def test_golden_file_covers_every_case_controller_and_preset():
    rows = {tuple(line.split()[:3]) for line in golden.GOLDEN.read_text().splitlines()
            if not line.startswith(("#", "-")) and "bsmc-vs-pid" not in line}
    cases = {c for c, _, _ in rows}
    assert cases == {"sim", "1", "2", "3", "4"}
    for c in cases:
        presets = {(ctl, p) for cc, ctl, p in rows if cc == c}
        paper = "paper-sim" if c == "sim" else "paper-experiment"
        tuned = get_scenario(c).controller_preset
        assert presets == {("bsmc", tuned), ("pid", tuned), ("bsmc", paper), ("pid", paper)}


def _cli_json(*args: str) -> dict:
    from pneumatic_control.cli.main import main

    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(list(args)) == 0
    return json.loads(buf.getvalue())


@pytest.mark.parametrize("args, kw", [
    (("--case", "1", "--controller", "bsmc"), dict(case="1", controller="bsmc")),
    (("--case", "3", "--controller", "pid", "--seed", "7"), dict(case="3", controller="pid", seed=7)),
    (("--case", "sim", "--preset", "bandwidth-100", "--latency", "0.005"),
     dict(case="sim", controller="bsmc", preset="bandwidth-100", latency=0.005)),
    (("--case", "2", "--gain", "k3=80", "--eso-bandwidth", "120", "--duration", "6"),
     dict(case="2", controller="bsmc", gains={"k3": 80.0}, eso_bandwidth=120.0, duration=6.0)),
    (("--case", "1", "--adaptation", "--duration", "4"), dict(case="1", adaptation=True, duration=4.0)),
    (("--case", "1", "--no-adaptation", "--duration", "4"), dict(case="1", adaptation=False, duration=4.0)),
    (("--case", "1", "--duration", "4"), dict(case="1", duration=4.0)),  # (the default: adaptation on)
])
def test_simulate_json_equals_the_api_to_the_last_bit(args, kw):
    out = _cli_json("simulate", "--json", *args)
    case = kw.pop("case")
    res = simulate(get_scenario(case), **kw)
    assert out["metrics"] == res.metrics  # == on floats: exact
    assert out["gains"] == res.gains and out["eso_bandwidth_rad_s"] == res.eso_bandwidth
    assert out["preset"] == res.preset


def test_simulate_json_from_the_installed_command():
    """The console entry point (a fresh process: compiled-kernel cache, JSON printing) gives the
    same bits as the API in this process."""
    r = subprocess.run([sys.executable, "-m", "pneumatic_control.cli", "simulate", "--case", "4",
                        "--controller", "pid", "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["metrics"] == simulate(get_scenario("4"), "pid").metrics


def test_presets_are_the_ones_the_golden_table_was_made_with():
    """Fast (no simulation): every gain and observer bandwidth of the golden table's rows equals
    the preset table now. A retune without `make golden` fails here first."""
    from pneumatic_control.core.controllers import ESO_BANDWIDTH_PRESETS, PRESETS

    seen = 0
    for line in golden.GOLDEN.read_text().splitlines():
        parts = line.split()
        if line.startswith(("#", "-")) or len(parts) != 5 or parts[1] not in PRESETS:
            continue
        case, ctl, preset, key, value = parts
        if key.startswith("gain."):
            assert PRESETS[ctl][preset][key[5:]] == float(value), line
            seen += 1
        elif key == "eso_bandwidth_rad_s" and ctl == "bsmc":
            assert ESO_BANDWIDTH_PRESETS[preset] == float(value), line
            seen += 1
    assert seen == 5 * (7 + 5) * 2  # 5 cases x (BSMC: 6 gains + bandwidth; PID: 5 gains) x 2 presets
