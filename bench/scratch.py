"""Scratch copies of the checkout for the benches that edit source (seeded_bugs.py, mutate.py).

The copy holds the working tree's files that git tracks or would track (uncommitted edits
included, ignored files such as .venv left out). Run ``python -m pytest`` with the copy as the
working directory: its packages then shadow the installed ones.
"""
from __future__ import annotations

import datetime
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def copy_tree(dst: Path) -> Path:
    """Copy the checkout's files into ``dst`` (created); returns ``dst``."""
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                           cwd=REPO, check=True, capture_output=True).stdout
    for rel in filter(None, files.decode().split("\0")):
        src = REPO / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    return dst


def commit() -> str:
    """``git describe --always --dirty`` of the checkout."""
    r = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=REPO, capture_output=True, text=True)
    return r.stdout.strip() or "unknown"


def header() -> str:
    """The command, machine, load, date and commit lines every bench prints first."""
    return (f"command : {' '.join([Path(sys.executable).name] + sys.argv)}\n"
            f"machine : {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"{platform.platform()}; load average {os.getloadavg()[0]:.1f}\n"
            f"date    : {datetime.datetime.now().isoformat(timespec='seconds')}, commit {commit()}")
