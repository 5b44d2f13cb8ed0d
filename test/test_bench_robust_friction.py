"""bench/robust_friction.py: its table for one short run (the estimate moves on a x2 plant and
cuts the RMSE; the case-2 row says it never moved), and one line with exit 2 for bad input."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "robust_friction.py"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=300)


def test_table_rows_for_a_short_run():
    r = _run("--cases", "1,2", "--factors", "2", "--duration", "6")
    assert r.returncode == 0, r.stderr
    rows = {tuple(c.strip() for c in l.split("|")[1:3]): [c.strip() for c in l.split("|")[3:-1]]
            for l in r.stdout.splitlines() if l.startswith("| 1 |") or l.startswith("| 2 |")}
    without, with_ = float(rows[("1", "x2")][0]), float(rows[("1", "x2")][1])
    assert with_ < without
    assert rows[("1", "x2")][5].endswith("(80)") and abs(float(rows[("1", "x2")][5].split()[0]) - 80) < 4
    assert rows[("2", "x2")][6] == "-"  # (20 mm/s ramps: below the velocity gate, never moves)


@pytest.mark.parametrize("args, match", [
    (("--factors", "two"), "--factors must be numbers"),
    (("--factors", "0,1"), "--factors must lie in"),
    (("--duration", "-1"), "--duration must be a positive"),
    (("--cases", "9"), "unknown"),
])
def test_bad_input_is_one_line_and_exit_2(args, match):
    r = _run(*args)
    assert r.returncode == 2 and match in r.stderr and "Traceback" not in r.stderr, r.stderr
