"""bench/bench_stack.py: one line per variant with its cost in us per sample; exit 2 on a bad
--repeat."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "bench_stack.py"


def test_prints_each_variant_with_its_cost():
    r = subprocess.run([sys.executable, str(SCRIPT), "--repeat", "1"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    costs = re.findall(r"^\s+(.+?)\s+([0-9.]+) us per sample", r.stdout, flags=re.M)
    assert [c[0] for c in costs] == ["neither estimate (--no-adaptation)", "flow gain only",
                                     "flow gain and friction",
                                     "flow gain, friction, valve law (the default)"]
    assert all(float(c[1]) > 0 for c in costs)


def test_bad_repeat_is_one_line_and_exit_2():
    r = subprocess.run([sys.executable, str(SCRIPT), "--repeat", "0"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--repeat must be >= 1" in r.stderr and "Traceback" not in r.stderr
