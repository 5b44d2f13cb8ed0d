"""The Python API reference builds without a warning (``pdoc``, test/api_docs.py; ``make docs``
writes it to out/api). A docstring pdoc cannot parse, an annotation it cannot resolve or an
``__all__`` name that does not resolve fails here, so CI (``make test``) checks the build."""
from __future__ import annotations

import subprocess
import sys

import pytest

from test.docs_check import REPO


@pytest.mark.slow
def test_api_reference_builds_without_warnings(tmp_path):
    r = subprocess.run([sys.executable, "-m", "test.api_docs", str(tmp_path / "api")], cwd=REPO,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"pdoc warned or failed:\n{r.stdout}\n{r.stderr}"
    assert "Warn" not in r.stderr, r.stderr
    for page in ("index.html", "pneumatic_control/core/simulate.html", "pneumatic_sim/params.html",
                 "pneumatic_msgs_py/topics.html"):
        assert (tmp_path / "api" / page).is_file(), f"no {page} in the built reference"
