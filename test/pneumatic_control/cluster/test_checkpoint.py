"""The checkpoint file: round trip to the bit, atomic rewrite, another job's file refused."""
from __future__ import annotations

import numpy as np
import pytest

from pneumatic_control.cluster.checkpoint import Checkpoint, canonical, job_key
from pneumatic_control.errors import UsageError

JOB = {"job": "tune", "seed": 1, "cases": ["1"], "model": None}


def _filled(path, params=JOB):
    ck = Checkpoint(path, params, interval=3600.0)
    ck.put("round0:0", "d0", {"rmse_m": np.array([0.1, np.inf, 1 / 3])})
    ck.put("round0:1", "d1", {"rmse_m": np.array([np.nan])})
    return ck


def test_round_trip_is_exact_and_written_only_when_flushed(tmp_path):
    f = tmp_path / "ck.npz"
    ck = _filled(f)
    assert f.exists()  # the first put writes at once (a run killed early keeps its first chunk)
    ck.flush()
    back = Checkpoint(f, dict(JOB))
    assert len(back) == 2
    np.testing.assert_array_equal(back.get("round0:0", "d0")["rmse_m"], [0.1, np.inf, 1 / 3])
    assert back.get("round0:0", "d0")["rmse_m"].tobytes() == np.array([0.1, np.inf, 1 / 3]).tobytes()
    assert np.isnan(back.get("round0:1", "d1")["rmse_m"][0]) and back.get("round0:2", "d2") is None
    assert [p.name for p in tmp_path.iterdir()] == ["ck.npz"]  # no temporary file left


def test_key_is_canonical_and_covers_objects():
    assert job_key({"a": 1, "b": [1, 2]}) == job_key({"b": [1, 2], "a": 1})
    assert job_key({"m": np.arange(3)}) != job_key({"m": np.arange(4)})
    assert canonical({"f": lambda x: x})["f"].endswith("<lambda>")


@pytest.mark.parametrize("change, differs", [
    ({"seed": 2}, "seed"),
    ({"cases": ["1", "2"]}, "cases"),
    ({"extra": True}, "extra"),
])
def test_another_jobs_file_is_refused_in_one_line(tmp_path, change, differs):
    f = tmp_path / "ck.npz"
    _filled(f).flush()
    with pytest.raises(UsageError, match=rf"is of another job \(differs in: {differs}\)") as e:
        Checkpoint(f, {**JOB, **change})
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("content, message", [
    (b"not a zip", "not a readable checkpoint file"),
    (b"", "not a readable checkpoint file"),
    (b"\x93NUMPY\x01\x00v\x00{'descr': '<f8', 'fortran_order': False, 'shape': (0,), }" + b" " * 59 + b"\n",
     "not a readable checkpoint file"),
])
def test_a_file_that_is_not_a_checkpoint_is_refused(tmp_path, content, message):
    f = tmp_path / "ck.npz"
    f.write_bytes(content)
    with pytest.raises(UsageError, match=message):
        Checkpoint(f, JOB)


def test_a_chunk_of_other_inputs_is_refused(tmp_path):
    f = tmp_path / "ck.npz"
    _filled(f).flush()
    with pytest.raises(UsageError, match="chunk round0:0 was computed from other inputs"):
        Checkpoint(f, JOB).get("round0:0", "another digest")


def test_a_missing_folder_is_a_usage_error(tmp_path):
    with pytest.raises(UsageError, match="does not exist"):
        Checkpoint(tmp_path / "no" / "ck.npz", JOB)
