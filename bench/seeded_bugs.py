#!/usr/bin/env python3
"""Seeded bugs: does the test suite catch each bug of issue 10's table?

Each bug is a one-line edit of the source. For every bug this script copies the working tree's
tracked files into a temporary directory, applies the edit there (the checkout is never
touched), runs the named tests against the copy (``python -m pytest`` from the copy, so the copy's
packages shadow the installed ones; the node processes get the copy on ``PYTHONPATH`` from the
harness), and reports whether they failed. A bug is *caught* when at least one named test
fails; the script also runs the unmodified copy once to show that those tests pass.

    make bugs                          # every bug (ROS ones inside scripts/isolated)
    .venv/bin/python bench/seeded_bugs.py --list
    .venv/bin/python bench/seeded_bugs.py --only z4_sign,eso_z3_gain

Prints one line per bug with the tests run, their result and the wall time, and the machine,
date and commit. Exit status 1 if a bug was not caught or a clean run failed.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scratch import copy_tree, header  # noqa: E402


@dataclass(frozen=True)
class Bug:
    key: str
    what: str  #: the bug, as the issue's table words it
    path: str  #: file to edit (repository-relative)
    old: str  #: exact text replaced (must occur once)
    new: str
    tests: tuple[str, ...]  #: pytest node ids that must catch it


GRAPH = "test/ros/test_ros_graph.py::test_graph_tracks_case_1"
LOCKSTEP = "test/ros/test_ros_lockstep.py::test_lockstep_bag_equals_offline[3-bsmc-5.0-False]"
BUGS = (
    Bug("z4_sign", "BSMC: the disturbance estimate z4 enters Eq. (25) with the wrong sign",
        "pneumatic_control/core/controllers.py", "R2 * z3 + z4 - dz3d", "R2 * z3 - z4 - dz3d",
        ("test/pneumatic_control/core/test_controllers.py::test_eq25_sensitivity_to_each_input",
         "test/pneumatic_control/core/test_golden.py::test_compare_table_equals_the_golden_file")),
    Bug("r3_branch", "BSMC: the R3 branch of Eq. (25) swapped (R3 of u >= 0 used for u < 0)",
        "pneumatic_control/core/controllers.py", "r3 = r3n if num > 0.0 else r3p",
        "r3 = r3p if num > 0.0 else r3n",
        ("test/pneumatic_control/core/test_controllers.py::test_eq25_term_by_term_on_each_r3_branch",)),
    Bug("eso_z3_gain", "ESO: correction gain of z3 x0.8 in eso_update",
        "pneumatic_control/core/eso.py", "z[2] = a2 + L[2] * e", "z[2] = a2 + 0.8 * L[2] * e",
        ("test/pneumatic_control/core/test_eso.py::test_implemented_update_has_its_poles_at_exp_minus_w_t",
         "test/pneumatic_control/core/test_golden.py::test_compare_table_equals_the_golden_file")),
    Bug("reference_late", "reference_node publishes the reference 50 ms late",
        "pneumatic_control/nodes/reference_node.py", "self.trajectory.sample(k * self.dt + rest / 1e9)",
        "self.trajectory.sample(k * self.dt + rest / 1e9 - 0.05)", (GRAPH, LOCKSTEP)),
    Bug("controller_sleeps", "controller_node sleeps 3 ms before each answer",
        "pneumatic_control/nodes/controller_node.py",
        "        self.pub_cmd.publish(cdr.encode(tp.VALVE_COMMAND",
        "        __import__('time').sleep(0.003)\n        self.pub_cmd.publish(cdr.encode(tp.VALVE_COMMAND",
        (GRAPH,)),
    Bug("controller_drops", "controller_node drops 1 command in 25",
        "pneumatic_control/nodes/controller_node.py",
        "        self.pub_cmd.publish(cdr.encode(tp.VALVE_COMMAND",
        "        if r.stamp_ns // 5_000_000 % 25 == 0:\n            return\n"
        "        self.pub_cmd.publish(cdr.encode(tp.VALVE_COMMAND", (GRAPH, LOCKSTEP)),
    Bug("eso_half_bandwidth", "eso_node at half its bandwidth",
        "pneumatic_control/nodes/eso_node.py", 'dt=dt, bandwidth=p["bandwidth"],',
        'dt=dt, bandwidth=p["bandwidth"] / 2,', (GRAPH, LOCKSTEP)),
    Bug("eso_three_substeps", "ESO: 3 RK4 sub-steps in the prediction instead of 4 (a mutant the "
        "fast unit tests miss)", "pneumatic_control/core/eso.py", "PREDICTION_SUBSTEPS = 4",
        "PREDICTION_SUBSTEPS = 3",
        ("test/pneumatic_control/core/test_golden.py::test_compare_table_equals_the_golden_file",)),
    Bug("pid_no_d", "PID: u = p + i (derivative term left out)",
        "pneumatic_control/core/controllers.py", "u = p + i + d", "u = p + i",
        ("test/pneumatic_control/core/test_controllers.py::test_pid_is_p_plus_i_plus_d_with_both_saturation_sides",)),
    Bug("pid_clamp_one_side", "PID: output clamped on the upper side only",
        "pneumatic_control/core/controllers.py",
        "us = min(max(u, -u_max), u_max)\n    state[0]", "us = min(u, u_max)\n    state[0]",
        ("test/pneumatic_control/core/test_controllers.py::test_pid_is_p_plus_i_plus_d_with_both_saturation_sides",)),
)


def apply(bug: Bug, root: Path) -> None:
    p = root / bug.path
    text = p.read_text()
    if text.count(bug.old) != 1:
        raise SystemExit(f"bug {bug.key}: {bug.old!r} occurs {text.count(bug.old)} times in {bug.path} "
                         "(the source changed: update bench/seeded_bugs.py)")
    p.write_text(text.replace(bug.old, bug.new))


def run_tests(root: Path, tests: tuple[str, ...], cache: Path) -> tuple[int, list[str], float, str]:
    """(pytest exit status, failed test ids, wall s, pytest's summary line and the first
    assertion message: what the test saw)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONDONTWRITEBYTECODE="1")
    env.pop("PYTHONPATH", None)
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rf", "-p", "no:cacheprovider", *tests],
                       cwd=root, env=env, capture_output=True, text=True)
    out = r.stdout.strip().splitlines()
    failed = sorted({line.split()[1].split("[")[0] for line in out if line.startswith("FAILED ")})
    first_e = next((line[1:].strip() for line in out if line.startswith("E ") and line[1:].strip()), "")
    summary = out[-1] if out else r.stderr.strip()[-200:]
    return r.returncode, failed, time.monotonic() - t0, summary + (f"; first error: {first_e[:160]}" if first_e else "")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", default="", help="comma-separated bug keys (default: all)")
    ap.add_argument("--list", action="store_true", help="list the bugs and their tests")
    ap.add_argument("--no-clean-run", action="store_true", help="skip the run of the unmodified copy")
    ap.add_argument("--tests-matching", default="", metavar="TEXT",
                    help="run only the named tests whose id contains TEXT (e.g. lockstep: the "
                         "simulated-time ones, which do not depend on how loaded the machine is)")
    a = ap.parse_args(argv)
    bugs = [b for b in BUGS if not a.only or b.key in a.only.split(",")]
    if a.tests_matching:
        from dataclasses import replace

        bugs = [replace(b, tests=tuple(t for t in b.tests if a.tests_matching in t)) for b in bugs]
        bugs = [b for b in bugs if b.tests]
    if a.list:
        for b in bugs:
            print(f"{b.key}: {b.what}\n  {b.path}: {b.old!r} -> {b.new!r}")
            for t in b.tests:
                print(f"  test {t}")
        return 0
    print(header(), flush=True)
    failures = 0
    with tempfile.TemporaryDirectory(prefix="seeded_bugs_") as td:
        cache = Path(td) / "numba"
        if not a.no_clean_run:
            clean = Path(td) / "clean"
            copy_tree(clean)
            tests = tuple(sorted({t for b in bugs for t in b.tests}))
            status, failed, wall, tail = run_tests(clean, tests, cache)
            print(f"clean copy: the {len(tests)} named tests {'pass' if status == 0 else 'FAIL'} "
                  f"({wall:.0f} s): {tail}", flush=True)
            failures += status != 0
        for b in bugs:
            root = Path(td) / b.key
            copy_tree(root)
            apply(b, root)
            status, failed, wall, tail = run_tests(root, b.tests, cache)
            caught = status == 1 and bool(failed)
            failures += not caught
            print(f"{b.key:<18} {'caught' if caught else 'NOT CAUGHT':<10} ({wall:4.0f} s) {b.what}", flush=True)
            for t in b.tests:
                print(f"{'':<18}   {'FAILED' if t.split('[')[0] in failed else 'passed'}  {t.split('/')[-1]}")
            print(f"{'':<18}   pytest: {tail}", flush=True)
            shutil.rmtree(root, ignore_errors=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
