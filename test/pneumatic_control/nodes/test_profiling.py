"""The opt-in profiler of the 200 Hz path (pure parts)."""
from __future__ import annotations

import json
import time

import pytest

from pneumatic_control.nodes import profiling
from pneumatic_control.nodes.profiling import PROFILE_ENV, Profiler


def busy(n: int = 20000) -> int:
    return sum(i * i for i in range(n))


def test_self_time_per_node_and_kind_excludes_the_kinds_called():
    prof = Profiler()
    enc = prof.wrap("encode", lambda: busy())
    pub = prof.wrap("publish", lambda: busy())

    def callback():
        busy()
        enc()
        pub()

    cb = prof.wrap("callback", callback, node="eso_node")
    prof.start()
    t0 = time.perf_counter()
    for _ in range(3):
        cb()
    inclusive = time.perf_counter() - t0
    enc()  # outside any callback: the process's
    row = prof.seconds["eso_node"]
    assert set(row) == {"callback", "encode", "publish"} and set(prof.seconds["process"]) == {"encode"}
    # self times partition the callbacks' time (nothing counted twice: the callback's own time
    # excludes the encode and publish inside it)
    assert 0.8 * inclusive < sum(row.values()) <= inclusive
    assert all(v > 0 for v in row.values())
    assert prof.node == "process"  # (restored after each callback)


def test_an_exception_still_counts_and_restores_the_node():
    prof = Profiler()
    bad = prof.wrap("compute", lambda: 1 / 0, node="plant_node")
    with pytest.raises(ZeroDivisionError):
        bad()
    assert prof.node == "process" and prof.seconds["plant_node"]["compute"] > 0 and not prof._stack


def test_start_forgets_what_came_before_and_the_report_adds_the_loop():
    prof = Profiler()
    prof.wrap("compute", busy, node="plant_node")()  # (a node's construction: warm-up calls)
    prof.start()
    prof.waited(2_000_000)
    busy(200000)
    rep = prof.report(executor_cpu_s=0.25)
    assert rep["nodes"] == {} and rep["wait_cpu_s"] == 0.002 and rep["executor_thread_cpu_s"] == 0.25
    assert rep["loop_thread_cpu_s"] > 0 and rep["unattributed_loop_s"] >= 0


def test_install_does_nothing_without_the_variable(monkeypatch):
    monkeypatch.delenv(PROFILE_ENV, raising=False)
    assert profiling.install() is None


def test_install_wraps_the_hot_path_and_restore_puts_it_back(monkeypatch, tmp_path):
    from rclpy.publisher import Publisher

    from pneumatic_control.core.eso import ESO
    from pneumatic_msgs_py import cdr

    before = (Publisher.publish, cdr.encode, ESO.update)
    monkeypatch.setenv(PROFILE_ENV, str(tmp_path / "prof"))
    prof = profiling.install()
    try:
        assert prof is not None and all(hasattr(f, "__wrapped__") for f in (Publisher.publish, cdr.encode, ESO.update))
        prof.start()
        from pneumatic_msgs_py import topics as tp
        cdr.encode(tp.ESTIMATE, (0.0,) * len(tp.ESTIMATE.fields), 5)
        path = profiling.write(prof, "eso_node")
    finally:
        prof.restore()
    assert (Publisher.publish, cdr.encode, ESO.update) == before
    rep = json.loads(path.read_text())
    assert path.name.startswith("eso_node-") and rep["nodes"]["process"]["encode"] > 0
