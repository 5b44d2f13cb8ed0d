"""docs/TUTORIAL.md runs: every ```bash block, in order, in one temporary working directory.

Each block runs with ``bash -e -o pipefail`` inside ``scripts/isolated`` (a loopback-only network
namespace when root, as the Makefile runs ROS things), with the venv's ``bin`` first on ``PATH``,
the venv as the ROS prefix, discovery on localhost and a ROS domain of the test's own (so a
recorder and a replayer of one block find each other). A block passes if it exits 0 and every file
it claims to write exists afterwards: the paths of its ``# writes:`` lines and the arguments of
``--plot``, ``--record`` and ``--out``. Blocks that are not ```bash (```text: ``ros2 ...``, which
needs a ROS install, the clone and set-up) are not run; every other fence is an error, so a new
block is either run or marked not to run.
"""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from pneumatic_control.nodes.env import pick_domain_id
from test.docs_check import REPO

TUTORIAL = REPO / "docs/TUTORIAL.md"
RUN, NOT_RUN = "bash", "text"
_FENCE = re.compile(r"^```(\S*)\n(.*?)^```\s*$", re.S | re.M)
_WRITES = re.compile(r"^\s*#\s*writes:\s*(.+)$", re.M)
_OUTPUT_OPTION = re.compile(r"--(?:plot|record|out)[ =](\S+)")
#: s a block may run before the test stops it and fails (a hung block; not a speed limit: the
#: tutorial's blocks take seconds each, a loaded CI machine makes them several times slower)
BLOCK_TIMEOUT_S = 600.0


def blocks() -> list[tuple[str, str]]:
    """(language, text) of every fenced block of the tutorial, in order."""
    return [(m.group(1), m.group(2)) for m in _FENCE.finditer(TUTORIAL.read_text())]


def claimed_files(text: str) -> list[str]:
    """What a block says it writes: its ``# writes:`` paths and its output options' arguments."""
    out = [p for line in _WRITES.findall(text) for p in line.split()]
    for line in text.splitlines():
        code = line.split("#", 1)[0]
        out += _OUTPUT_OPTION.findall(code)
    return sorted(set(out))


def test_every_block_is_run_or_marked_not_to_run():
    langs = [lang for lang, _ in blocks()]
    assert set(langs) <= {RUN, NOT_RUN}, (
        f"docs/TUTORIAL.md: blocks marked {sorted(set(langs) - {RUN, NOT_RUN})}: mark each "
        f"```{RUN} (run by this test) or ```{NOT_RUN} (not run)")
    run = "\n".join(text for lang, text in blocks() if lang == RUN)
    for command in ("pneumatic simulate", "pneumatic compare", "pneumatic run", "--record",
                    "pneumatic record", "pneumatic replay", "pneumatic analyze",
                    "pneumatic identify", "pneumatic tune", "--model-file"):
        assert command in run, f"docs/TUTORIAL.md: no ```{RUN} block runs {command!r}"
    not_run = "\n".join(text for lang, text in blocks() if lang == NOT_RUN)
    assert "pneumatic" not in re.sub(r"pneumatic[._]\w+|pneumatic_control", "", not_run), (
        "a `pneumatic` command in a block that is not run: put it in a ```bash block")


def test_claimed_files_are_parsed():
    text = "# writes: a/b.yaml c.png\npneumatic run --record bags/x  # --plot not/this.png\n--out=m.yaml\n"
    assert claimed_files(text) == ["a/b.yaml", "bags/x", "c.png", "m.yaml"]


@pytest.mark.ros
@pytest.mark.slow
def test_tutorial_runs(tmp_path):
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["AMENT_PREFIX_PATH"] = sys.prefix
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(pick_domain_id())
    env["MPLBACKEND"] = "Agg"
    to_run = [text for lang, text in blocks() if lang == RUN]
    assert len(to_run) >= 8, "docs/TUTORIAL.md: fewer runnable blocks than the tutorial's steps"
    ran, failures = 0, []
    for i, text in enumerate(to_run, 1):
        r = subprocess.run([str(REPO / "scripts/isolated"), "bash", "-e", "-o", "pipefail", "-c", text],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=BLOCK_TIMEOUT_S)
        ran += 1
        missing = [f for f in claimed_files(text) if not (tmp_path / f).exists()]
        if r.returncode != 0 or missing:
            failures.append(f"block {i} (exit {r.returncode}; missing: {missing or 'none'}):\n{text}\n"
                            f"--- stdout (tail)\n{r.stdout[-2000:]}\n--- stderr (tail)\n{r.stderr[-2000:]}")
    assert not failures, "docs/TUTORIAL.md blocks failed:\n\n" + "\n\n".join(failures)
    assert ran == len(to_run), f"ran {ran} of {len(to_run)} ```{RUN} blocks"
