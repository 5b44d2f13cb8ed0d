#!/usr/bin/env python3
"""Mutation testing as a bench (``make mutate``): how many small source edits do the tests notice?

Tool: cosmic-ray (``requirements-mutate.txt``), one session per target module, each with the
tests that cover that module. Every mutant is one edit (``+`` <-> ``-``, ``*`` <-> ``/``, a
comparison or boolean flipped, a number moved by one, a ``not`` added, a loop that never runs, a
``break`` <-> ``continue``, an exception type swapped); a mutant is *killed* when its tests fail.
Operator swaps that Python or numba reject on floats (``|``, ``&``, ``<<``, ``%``, ``//``,
``**``), ``is`` comparisons and the removal of ``@jit`` (a no-op without JIT) are filtered out
before the run: they would only inflate the score. A line marked ``# pragma: no mutate`` is
skipped (each such line is listed as equivalent in docs/TESTING.md).

The numba kernels: every mutant of a kernel module would recompile the whole closed loop
(the kernel cache is keyed by the sources, ~20-40 s a mutant here), so the tests run with
``NUMBA_DISABLE_JIT=1``: the same Python functions, interpreted. The unit tests of a module take
about a second that way; closed-loop tests are deselected (``-m 'not slow'`` plus the module's own
``deselect`` list) because they take seconds per run interpreted; they are covered by the golden
table with the JIT on.

Everything happens in a scratch copy of the checkout (``bench/scratch.py``): the checkout is
never edited. Prints, per module, mutants / killed / survived / timed out and the score, then
every survivor as a diff, and the total; also written to ``out/mutate/report.txt``.

    make mutate                       # all targets, niced
    .venv/bin/python bench/mutate.py --only eso,controllers
    .venv/bin/python bench/mutate.py --list
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scratch import REPO, copy_tree, header  # noqa: E402


@dataclass(frozen=True)
class Target:
    key: str
    module: str  #: repository-relative path of the mutated module
    tests: tuple[str, ...]  #: test files / node ids that must kill its mutants
    core: bool  #: counts towards the core score (goal >= 90 % killed)
    deselect: tuple[str, ...] = ()  #: slow interpreted tests left out (covered with the JIT on)


CORE = "test/pneumatic_control/core/"
TARGETS = (
    Target("eso", "pneumatic_control/core/eso.py", (CORE + "test_eso.py",), True,
           deselect=(CORE + "test_eso.py::test_estimates_converge_in_closed_loop",
                     CORE + "test_eso.py::test_disturbance_estimate_follows_xi",
                     CORE + "test_eso.py::test_class_matches_compiled_loop",
                     CORE + "test_eso.py::test_discrete_observer_stable_over_operating_range")),
    Target("controllers", "pneumatic_control/core/controllers.py",
           (CORE + "test_controllers.py",
            CORE + "test_golden.py::test_presets_are_the_ones_the_golden_table_was_made_with"), True),
    Target("model", "pneumatic_control/core/model.py",
           (CORE + "test_model.py", CORE + "test_controllers.py"), True),
    Target("metrics", "pneumatic_control/core/metrics.py", (CORE + "test_metrics.py",), True),
    Target("trajectories", "pneumatic_control/core/trajectories.py", (CORE + "test_trajectories.py",), True),
    Target("dynamics", "pneumatic_sim/dynamics.py",
           ("test/pneumatic_sim/test_dynamics.py", "test/pneumatic_sim/test_plant.py"), False,
           deselect=("test/pneumatic_sim/test_dynamics.py::test_substep_convergence_10s",
                     "test/pneumatic_sim/test_plant.py::test_encoder_quantisation_and_noise_stream")),
    Target("matching", "pneumatic_control/nodes/matching.py", ("test/ros/test_ros_pure.py",), False),
    Target("sampling", "pneumatic_sim/nodes/sampling.py",
           ("test/ros/test_ros_pure.py", "test/pneumatic_sim/nodes/test_sampling.py"), False),
    Target("bag_writer", "pneumatic_control/bag/writer.py",
           ("test/bag/test_bag_writer.py", "test/bag/test_bag_reader.py"), False),
    Target("bag_reader", "pneumatic_control/bag/reader.py", ("test/bag/test_bag_reader.py",), False),
)

#: Operators filtered out before the run (regular expressions on cosmic-ray's operator names).
EXCLUDED_OPERATORS = (
    r"core/ReplaceBinaryOperator_\w+_(BitOr|BitAnd|BitXor|LShift|RShift|Mod|FloorDiv|Pow)",
    r"core/ReplaceBinaryOperator_(BitOr|BitAnd|BitXor|LShift|RShift|Mod|FloorDiv|Pow)_\w+",
    r"core/ReplaceBinaryOperator_(Add|Sub)_(Mul|Div)",
    r"core/ReplaceBinaryOperator_(Mul|Div)_(Add|Sub)",
    r"core/ReplaceComparisonOperator_\w+_(Is|IsNot)",
    r"core/ReplaceComparisonOperator_(Is|IsNot)_\w+",
    r"core/ReplaceUnaryOperator_USub_(Invert|Not)",
    r"core/RemoveDecorator",
)


SERVER = Path(__file__).resolve().parent / "mutate_server.py"


def _config(t: Target, timeout: float, sock: Path) -> str:
    server = sock.parent / SERVER.name  # the run's own copy (bench/ may change during a run)
    tests = " ".join(t.tests)
    deselect = " ".join(f"--deselect {d}" for d in t.deselect)
    excluded = ", ".join(json.dumps(x) for x in EXCLUDED_OPERATORS)
    return (f'[cosmic-ray]\nmodule-path = "{t.module}"\ntimeout = {timeout}\nexcluded-modules = []\n'
            f'test-command = "{sys.executable} {server} run {sock} -- -x -q -p no:cacheprovider -m \'not slow\' '
            f'{deselect} {tests}"\n'
            f'[cosmic-ray.distributor]\nname = "local"\n'
            f'[cosmic-ray.filters.operators-filter]\nexclude-operators = [{excluded}]\n')


def _cr(*args: str, cwd: Path, env: dict) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).parent / args[0]
    return subprocess.run([str(exe), *args[1:]], cwd=cwd, env=env, capture_output=True, text=True)


def run_target(t: Target, root: Path, timeout: float, env: dict, sock: Path) -> dict:
    """Run one cosmic-ray session (tests through the warm server at ``sock``); counts and survivors."""
    cfg, db = root / f"cr_{t.key}.toml", root / f"cr_{t.key}.sqlite"
    cfg.write_text(_config(t, timeout, sock))
    for step in (("cosmic-ray", "init", cfg.name, db.name), ("cr-filter-operators", db.name, cfg.name),
                 ("cr-filter-pragma", db.name), ("cosmic-ray", "baseline", cfg.name),
                 ("cosmic-ray", "exec", cfg.name, db.name)):
        r = _cr(*step, cwd=root, env=env)
        if r.returncode != 0:
            raise SystemExit(f"{t.key}: {' '.join(step)} failed ({r.returncode}):\n{r.stdout[-2000:]}{r.stderr[-2000:]}")
    dump = _cr("cosmic-ray", "dump", db.name, cwd=root, env=env).stdout
    out = {"mutants": 0, "killed": 0, "survived": 0, "timeout": 0, "incompetent": 0, "skipped": 0,
           "survivors": []}
    for line in filter(None, dump.splitlines()):
        work, res = json.loads(line)
        if res is None:
            continue
        if res.get("worker_outcome") == "skipped":
            out["skipped"] += 1
            continue
        out["mutants"] += 1
        wo, to = res.get("worker_outcome"), res.get("test_outcome")
        if wo == "timeout":
            out["timeout"] += 1  # the tests hung: counted as killed (the mutant broke something)
        elif to == "killed":
            out["killed"] += 1
        elif to == "incompetent":
            out["incompetent"] += 1  # the mutant does not even import: killed
        else:
            out["survived"] += 1
            m = work["mutations"][0]
            out["survivors"].append({"module": m["module_path"], "line": m["start_pos"][0],
                                     "operator": m["operator_name"].split("/")[-1],
                                     "diff": _short_diff(res.get("diff") or "")})
    return out


def _short_diff(diff: str) -> str:
    return "\n".join(line for line in diff.splitlines()
                     if line[:1] in "+-" and not line.startswith(("+++", "---")))


def score(r: dict) -> float:
    dead = r["killed"] + r["timeout"] + r["incompetent"]
    return 100.0 * dead / r["mutants"] if r["mutants"] else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", default="", help="comma-separated target keys (default: all)")
    ap.add_argument("--list", action="store_true", help="list the targets and their tests")
    ap.add_argument("--timeout", type=float, default=60.0, help="s per mutant's tests (default 60)")
    ap.add_argument("--work-dir", default=str(REPO / "out" / "mutate" / "work"),
                    help="scratch copy and sessions (default out/mutate/work; replaced each run)")
    ap.add_argument("--report", default=str(REPO / "out" / "mutate" / "report.txt"))
    ap.add_argument("--recheck", action="store_true",
                    help="rerun only the survivors of the previous run in --work-dir (after a "
                         "recheck: those still surviving it) against the checkout's current tests "
                         "(after adding tests for them)")
    a = ap.parse_args(argv)
    targets = [t for t in TARGETS if not a.only or t.key in a.only.split(",")]
    if a.list:
        for t in targets:
            print(f"{t.key:<13} {'core ' if t.core else '     '} {t.module}: {' '.join(t.tests)}")
        return 0
    lines = [header(), "tool    : cosmic-ray " + _version() + ", tests with NUMBA_DISABLE_JIT=1"]
    print("\n".join(lines), flush=True)
    if a.recheck:
        return recheck(targets, Path(a.work_dir).resolve(), a.timeout, lines, a.report)
    n_head = len(lines)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONDONTWRITEBYTECODE="1")
    env.pop("PYTHONPATH", None)
    work = Path(a.work_dir).resolve()
    if work.exists():
        shutil.rmtree(work)
    root = copy_tree(work / "tree")
    # the scratch copy stays for a look at a session: cosmic-ray dump <work>/tree/cr_KEY.sqlite
    sock = work / "pytest.sock"
    shutil.copy2(SERVER, work / SERVER.name)  # a checkout that changes mid-run (a rebase) cannot break it
    server = subprocess.Popen([sys.executable, str(work / SERVER.name), "serve", str(sock), str(root), str(a.timeout)],
                              env=env, stdout=subprocess.PIPE, text=True)
    assert server.stdout.readline().strip() == "ready"
    try:
        results = _run_all(targets, root, a.timeout, env, sock, lines)
    finally:
        server.terminate()
        server.wait(timeout=30)
    _report(targets, results, lines, n_head, a.report)
    return 0


def _run_all(targets, root: Path, timeout: float, env: dict, sock: Path, lines: list[str]) -> dict:
    results = {}
    for t in targets:
        t0 = time.monotonic()
        r = run_target(t, root, timeout, env, sock)
        results[t.key] = r
        line = (f"{t.key:<13} {r['mutants']:5d} mutants, {r['killed']:5d} killed, {r['timeout']:3d} timed out, "
                f"{r['incompetent']:3d} incompetent, {r['survived']:4d} survived: {score(r):5.1f} % "
                f"({time.monotonic() - t0:.0f} s)")
        lines.append(line)
        print(line, flush=True)
    return results


def _report(targets, results: dict, lines: list[str], n_head: int, report: str) -> None:
    total = {k: sum(r[k] for r in results.values()) for k in ("mutants", "killed", "survived", "timeout", "incompetent")}
    core = [t.key for t in targets if t.core and t.key in results]
    core_total = {k: sum(results[c][k] for c in core) for k in total}
    lines.append(f"core ({', '.join(core)}): {score(core_total):.1f} % killed of {core_total['mutants']} "
                 f"(goal >= 90 %)")
    lines.append(f"all targets: {score(total):.1f} % killed of {total['mutants']}")
    lines.append("")
    lines.append("survivors (docs/TESTING.md says for each whether it is equivalent or has a test now):")
    for key, r in results.items():
        for s in r["survivors"]:
            lines.append(f"- {s['module']}:{s['line']} {s['operator']}")
            lines.extend("    " + d for d in s["diff"].splitlines())
    text = "\n".join(lines)
    print("\n".join(lines[n_head + len(targets):]))
    Path(report).parent.mkdir(parents=True, exist_ok=True)
    Path(report).write_text(text + "\n")
    print(f"report: {report}")


def _survivors(db: Path, root: Path) -> list[dict]:
    dump = _cr("cosmic-ray", "dump", db.name, cwd=root, env=dict(os.environ)).stdout
    out = []
    for line in filter(None, dump.splitlines()):
        work, res = json.loads(line)
        if res and res.get("test_outcome") == "survived":
            out.append({**work["mutations"][0], "diff": _short_diff(res.get("diff") or "")})
    return out


def recheck(targets, work: Path, timeout: float, lines: list[str], report: str) -> int:
    """The previous run's survivors, each applied to a fresh copy of the checkout and tested with
    the current tests: which are killed now."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONDONTWRITEBYTECODE="1")
    env.pop("PYTHONPATH", None)
    old_root = work / "tree"
    new_root = work / "recheck"
    if new_root.exists():
        shutil.rmtree(new_root)
    copy_tree(new_root)
    sock = work / "recheck.sock"
    shutil.copy2(SERVER, work / SERVER.name)
    server = subprocess.Popen([sys.executable, str(work / SERVER.name), "serve", str(sock), str(new_root), str(timeout)],
                              env=env, stdout=subprocess.PIPE, text=True)
    assert server.stdout.readline().strip() == "ready"
    still = []
    try:
        for t in targets:
            db = old_root / f"cr_{t.key}.sqlite"
            if not db.exists():
                continue
            if (old_root / t.module).read_bytes() != (new_root / t.module).read_bytes():
                lines.append(f"{t.key}: {t.module} changed since that run: run it again, not --recheck")
                continue
            pristine = (new_root / t.module).read_bytes()
            prev = work / f"still_{t.key}.json"  # a later recheck starts from what still survived
            if prev.exists():
                surv, source = json.loads(prev.read_text()), f"still surviving after the last recheck ({prev.name})"
            else:
                surv, source = _survivors(db, old_root), "survivors of the last run"
            keep = []
            cmd = _config(t, timeout, sock).split('test-command = "', 1)[1].split('"\n', 1)[0]
            cmd = cmd.replace(str(sock.parent / SERVER.name), str(work / SERVER.name))
            killed = 0
            for m in surv:
                _cr("cosmic-ray", "apply", m["module_path"], m["operator_name"], str(m["occurrence"]),
                    cwd=new_root, env=env)
                try:
                    r = subprocess.run(cmd, shell=True, cwd=new_root, env=env, timeout=timeout + 30,
                                       capture_output=True)
                    dead = r.returncode != 0
                except subprocess.TimeoutExpired:
                    dead = True
                finally:
                    (new_root / t.module).write_bytes(pristine)
                killed += dead
                if not dead:
                    keep.append(m)
                    still.append({"module": m["module_path"], "line": m["start_pos"][0],
                                  "operator": m["operator_name"].split("/")[-1], "diff": m["diff"]})
            prev.write_text(json.dumps(keep))
            line = f"{t.key:<13} {len(surv):4d} {source}, {killed:4d} killed now, {len(surv) - killed:4d} still survive"
            lines.append(line)
            print(line, flush=True)
    finally:
        server.terminate()
        server.wait(timeout=30)
    lines.append("")
    lines.append("still surviving (docs/TESTING.md: equivalent, with why):")
    for s_ in still:
        lines.append(f"- {s_['module']}:{s_['line']} {s_['operator']}")
        lines.extend("    " + d for d in s_["diff"].splitlines())
    Path(report).parent.mkdir(parents=True, exist_ok=True)
    Path(report).write_text("\n".join(lines) + "\n")
    print("\n".join(lines[-1 - sum(1 + len(x["diff"].splitlines()) for x in still):]))
    print(f"report: {report}")
    return 0


def _version() -> str:
    r = subprocess.run([sys.executable, "-c", "import importlib.metadata as m; print(m.version('cosmic-ray'))"],
                       capture_output=True, text=True)
    return r.stdout.strip() or "?"


if __name__ == "__main__":
    sys.exit(main())
