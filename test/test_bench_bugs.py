"""The seeded bugs of bench/seeded_bugs.py (`make bugs`) still apply to the code: each one's
original text occurs exactly once in its file, and each test it names exists (a refactor that
moves the code must move the bug with it, or the bench would silently test nothing)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _bugs():
    spec = importlib.util.spec_from_file_location("seeded_bugs", REPO / "bench" / "seeded_bugs.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("seeded_bugs", mod)  # (its dataclasses look their module up)
    spec.loader.exec_module(mod)
    return mod.BUGS


@pytest.mark.parametrize("bug", _bugs(), ids=lambda b: b.key)
def test_each_seeded_bug_applies_once_and_names_existing_tests(bug):
    assert (REPO / bug.path).read_text().count(bug.old) == 1, (bug.key, bug.old)
    for test_id in bug.tests:
        path, _, name = test_id.partition("::")
        func = name.split("[")[0]
        assert f"def {func}(" in (REPO / path).read_text(), test_id
