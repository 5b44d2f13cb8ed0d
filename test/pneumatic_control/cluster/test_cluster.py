"""Sweeps in chunks: here and on a real Dask cluster of separate processes on loopback (a
scheduler and two workers started as `dask scheduler` / `dask worker`), the same bits as one
process; a worker killed mid-run (SIGKILL) costs its chunks, not the result; an interrupted tune
or Monte Carlo study (Ctrl-C, the head process killed, the scheduler killed) resumes from its
checkpoint with the same result; bad ``--cluster`` values are one line and exit 2.

The tests assert no timing (deadlines only), so they run with the rest (``-m "not realtime"``);
one cluster serves the module (its start is most of the cost), the lost-scheduler test has its own.
The tests of real processes are marked ``slow``."""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from pneumatic_control import cluster
from pneumatic_control.cluster import BatchCall, Runner, parse_cluster
from pneumatic_control.core import robustness as rb
from pneumatic_control.core import tuning
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate_batch
from pneumatic_control.harness import forkserver
from pneumatic_control.errors import UsageError

REPO = Path(__file__).resolve().parents[3]
DEADLINE_S = 120.0
#: A small Monte Carlo study: 2 s of case 1, two rows and 20 draws, both controllers (46 runs).
ENVELOPE = rb.Envelope({"mass": (2.0,), "friction": (3.0,)}, dict(rb.DEFAULT_ENVELOPE.monte_carlo))
STUDY = dict(n_monte_carlo=20, seed=4, duration=2.0)
#: A small tune: 12 candidates + 4 refinements on case 1 on time (16 runs of 20 s).
TUNE = dict(samples=12, refine=4, latencies=(0.0,), seed=3)
#: The Monte Carlo study of the command line: 2 s of case 1, the nominal plant, the default
#: envelope's 15 rows and 40 draws, PID only, in 28 chunks of 2 runs (long enough to be stopped
#: after its first chunk).
STUDY_ARGS = ("robustness", "--cases", "1", "--controllers", "pid", "--monte-carlo", "40", "--duration", "2",
              "--seed", "2", "--json", "--quiet", "--chunk-size", "2")
TUNE_ARGS = ("tune", "pid", "--cases", "1", "--samples", "12", "--refine", "4", "--latencies", "0",
             "--seed", "3", "--json", "--quiet", "--chunk-size", "2")


def _equal(a, b) -> bool:
    return a.keys() == b.keys() and all(np.asarray(a[k]).tobytes() == np.asarray(b[k]).tobytes() for k in a)


def _study_equal(x: rb.StudyResult, y: rb.StudyResult) -> bool:
    return x.runs.keys() == y.runs.keys() and all(
        _equal(x.runs[c][k], y.runs[c][k]) for c in x.runs for k in x.runs[c])


def _tune_fields(r: tuning.TuneResult) -> tuple:
    return r.gains, r.rmse_per_case, r.saturation_per_case, r.objective, r.evaluated


@pytest.mark.parametrize("text, want", [
    (None, None), ("local:2", ("local", 2)), ("tcp://127.0.0.1:8786", ("address", "tcp://127.0.0.1:8786")),
    ("127.0.0.1:8786", ("address", "tcp://127.0.0.1:8786")), ("[::1]:8786", ("address", "tcp://[::1]:8786")),
])
def test_parse_cluster(text, want):
    assert parse_cluster(text) == want


@pytest.mark.parametrize("text, message", [
    ("local:0", "local:N needs N within 1 .. 256"), ("local:x", "local:N needs N"),
    ("local:999", "local:N needs N"), ("somewhere", "expected local:N or a scheduler address"),
    ("tcp://host", "expected local:N"), ("http://a b:1", "expected local:N"),
])
def test_bad_cluster_is_one_line(text, message):
    with pytest.raises(UsageError, match=message):
        parse_cluster(text)


@pytest.mark.parametrize("size", [0, -1, 2.5, True])
def test_bad_chunk_size(size):
    with pytest.raises(UsageError, match="chunk size must be an integer >= 1"):
        Runner(chunk_size=size)


@pytest.mark.parametrize("chunk", [1, 3, 7, 64])
def test_chunks_give_the_bits_of_one_batch(chunk):
    sc = get_scenario("2").with_duration(1.0)
    plants = [sc.plant.replace(mass=sc.plant.mass * (0.5 + 0.1 * i)) for i in range(7)]
    gains = [{"kp": 100.0 + 20 * i} for i in range(7)]
    whole = simulate_batch(sc, "pid", plants=plants, gains=gains, seed=5)
    calls = BatchCall(sc, "pid", {"plants": plants, "gains": gains, "seed": 5})
    assert sum(c.rows for c in calls.split(chunk)) == 7 and len(calls.split(chunk)) == -(-7 // chunk)
    with Runner(chunk_size=chunk) as r:
        assert _equal(r.simulate_batch(sc, "pid", plants=plants, gains=gains, seed=5), whole)


def test_progress_in_a_log_is_a_line_with_rate_and_time_left(capsys, monkeypatch):
    monkeypatch.setattr(cluster._Bar, "LOG_EVERY_S", 0.0)
    sc = get_scenario("1").with_duration(0.5)
    with Runner(chunk_size=2, progress=True) as r:
        r.map([BatchCall(sc, "pid", {"plants": [sc.plant] * 5})], stage="s", label="study")
    lines = capsys.readouterr().err.splitlines()
    assert [x.split(",")[0] for x in lines] == ["study: 2/5 runs", "study: 4/5 runs", "study: 5/5 runs"]
    assert all(" runs/s, " in x and x.endswith(" left") for x in lines)
    with Runner(chunk_size=2, progress=False) as r:
        r.map([BatchCall(sc, "pid", {"plants": [sc.plant] * 5})], stage="s")
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("value, message", [
    ("local:0", "--cluster local:0: local:N needs N within 1 .. 256"),
    ("tcp://host", "--cluster tcp://host: expected local:N or a scheduler address"),
    ("tcp://127.0.0.1:1", "--cluster tcp://127.0.0.1:1: no scheduler with a worker answered within 1 s"),
])
@pytest.mark.parametrize("command", [("tune", "pid", "--cases", "1", "--samples", "2", "--refine", "0"),
                                     ("robustness", "--cases", "1", "--monte-carlo", "2")], ids=["tune", "robustness"])
def test_bad_cluster_on_the_command_line_is_one_line_and_exit_2(command, value, message, capsys, monkeypatch):
    from pneumatic_control.cli.main import main

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    assert main([*command, "--quiet", "--cluster", value]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and message in err


def test_rows_of_unequal_length_are_refused():
    sc = get_scenario("1")
    with pytest.raises(UsageError, match=r"differ in length: \[1, 2\]"):
        BatchCall(sc, "pid", {"plants": [sc.plant], "gains": [{}, {}]}).rows


@pytest.fixture
def python_sigint():
    """Python's own SIGINT handler in place for the test (as in a command), the old one after."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def _sigint_self() -> None:
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.01)  # (the handler runs in the main thread at its next bytecode)


def test_a_ctrl_c_while_waiting_on_the_cluster_is_raised_where_the_run_loop_says(python_sigint):
    with pytest.raises(KeyboardInterrupt) as raised, cluster._sigint_deferred() as hit:
        _sigint_self()  # not raised here (in distributed's calls, in a checkpoint write) ...
        assert hit.is_set()
        cluster._raise_if(hit)  # ... but by the run loop's own check
    assert raised.traceback[-1].name == "_raise_if"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_ctrl_c_nobody_checked_is_raised_as_the_wait_ends(python_sigint):
    with pytest.raises(KeyboardInterrupt), cluster._sigint_deferred():
        _sigint_self()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_second_ctrl_c_while_waiting_raises_at_once(python_sigint):
    with pytest.raises(KeyboardInterrupt), cluster._sigint_deferred():
        _sigint_self()
        with pytest.raises(KeyboardInterrupt):
            _sigint_self()
        assert signal.getsignal(signal.SIGINT) is not signal.default_int_handler  # (still deferring)


def test_an_ignored_ctrl_c_stays_ignored_and_a_thread_defers_nothing(python_sigint):
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with cluster._sigint_deferred() as hit:
        _sigint_self()
    assert not hit.is_set() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    signal.signal(signal.SIGINT, signal.default_int_handler)
    seen: list = []

    def in_thread():
        with cluster._sigint_deferred() as hit:
            seen.append((hit.is_set(), signal.getsignal(signal.SIGINT)))

    t = threading.Thread(target=in_thread)
    t.start()
    t.join()
    assert seen == [(False, signal.default_int_handler)]


class _Engine:
    def __init__(self, exc: BaseException | None) -> None:
        self.exc, self.timeout = exc, None

    def close(self, timeout=None):
        self.timeout = timeout
        if self.exc is not None:
            raise self.exc


@pytest.mark.parametrize("exc", [TimeoutError("timed out after 5 s"), OSError("connection reset"), None])
def test_an_engine_that_fails_to_close_is_logged_and_left(exc):
    lines: list[str] = []
    r = Runner(log=lines.append)
    r._client = engine = _Engine(exc)
    r.close()  # (never in the place of the run's own result or KeyboardInterrupt)
    assert engine.timeout == cluster.CLOSE_TIMEOUT_S and r._client is None
    assert lines == ([] if exc is None else
                     [f"cluster None: the client did not close within {cluster.CLOSE_TIMEOUT_S:g} s "
                      f"({type(exc).__name__}); left to the scheduler"])


def test_a_second_ctrl_c_while_the_engine_closes_is_not_swallowed():
    r = Runner()
    r._client = _Engine(KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        r.close()


def test_interrupted_serial_run_resumes_from_its_checkpoint(tmp_path, monkeypatch):
    ck = tmp_path / "ck.npz"
    want = rb.run_study(["1"], ["pid"], ENVELOPE, **STUDY)
    real, calls = cluster.run_call, []

    def interrupted(call):
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append(call)
        return real(call)

    monkeypatch.setattr(cluster, "run_call", interrupted)
    with pytest.raises(KeyboardInterrupt), Runner(checkpoint=ck, chunk_size=4) as r:
        rb.run_study(["1"], ["pid"], ENVELOPE, runner=r, **STUDY)
    monkeypatch.setattr(cluster, "run_call", real)
    with Runner(checkpoint=ck, chunk_size=4) as r:
        got = rb.run_study(["1"], ["pid"], ENVELOPE, runner=r, **STUDY)
    assert (r.resumed, r.computed) == (3, 3)  # 23 runs in 6 chunks: 3 kept, 3 run
    assert _study_equal(got, want)
    with pytest.raises(UsageError, match=r"another job \(differs in: seed\)"), Runner(checkpoint=ck, chunk_size=4) as r:
        rb.run_study(["1"], ["pid"], ENVELOPE, runner=r, **{**STUDY, "seed": 5})


# --- a real cluster: scheduler and two workers, separate processes on loopback -----------------
def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _wait(what: str, ok, deadline_s: float = DEADLINE_S, poll_s: float = 0.05) -> None:
    end = time.monotonic() + deadline_s
    while not ok():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(poll_s)


@contextlib.contextmanager
def _paused(pids):
    """The processes stopped (SIGSTOP) inside, continued after: a run on their workers cannot
    finish meanwhile, so a signal sent to its head lands mid-run, however fast the machine."""
    stopped = []
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGSTOP)
            stopped.append(pid)
    try:
        yield
    finally:
        for pid in stopped:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGCONT)


def _first_checkpoint(ck: Path) -> None:
    _wait("the first checkpoint", ck.exists, poll_s=0.005)


class Cluster:
    """`dask scheduler` and `dask worker` processes (no nanny: a killed worker stays dead)."""

    def __init__(self, tmp: Path, workers: int = 2) -> None:
        self.file = tmp / "scheduler.json"
        self.scheduler = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
             "--no-dashboard", "--scheduler-file", str(self.file)], **self._common())
        _wait("the scheduler file", lambda: self.file.exists() and "address" in self.file.read_text())
        self.address = json.loads(self.file.read_text())["address"]
        self.workers: list[subprocess.Popen] = []
        for _ in range(workers):
            self.add_worker()

    @staticmethod
    def _common() -> dict:
        return dict(cwd=REPO, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def add_worker(self) -> subprocess.Popen:
        """One more worker (one thread); returns when the scheduler has every worker."""
        self.workers.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(self.file),
             "--nthreads", "1", "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"], **self._common()))
        from distributed import Client

        with Client(self.address, timeout=DEADLINE_S) as c:
            c.wait_for_workers(sum(w.poll() is None for w in self.workers), timeout=DEADLINE_S)
        return self.workers[-1]

    def close(self) -> None:
        """The workers first (they would wait for a scheduler that is gone), then the scheduler."""
        for group in (self.workers, [self.scheduler]):
            for p in group:
                if p.poll() is None:
                    p.terminate()
            for p in group:
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def _warm_cache() -> None:
    simulate_batch(get_scenario("1").with_duration(0.05), "bsmc")  # numba's cache, for the workers


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    _warm_cache()
    c = Cluster(tmp_path_factory.mktemp("cluster"))
    yield c
    c.close()


def _cli(args, **kw):
    """``pneumatic ARGS`` as a process of its own (forked from the warm parent under pytest)."""
    return [sys.executable, "-m", "pneumatic_control.cli", *args], dict(cwd=REPO, env=_env(), text=True, **kw)


def _study_json(stdout: str) -> tuple:
    got = json.loads(stdout)
    return got["one_at_a_time"], got["monte_carlo"]


_WHOLE: dict = {}


def _whole_study() -> tuple:
    """The tables of STUDY_ARGS run in one process without a checkpoint (computed once)."""
    if not _WHOLE:
        cmd, kw = _cli(STUDY_ARGS, capture_output=True, timeout=DEADLINE_S)
        whole = forkserver.run(cmd, **kw)
        assert whole.returncode == 0, whole.stderr
        _WHOLE["tables"] = _study_json(whole.stdout)
    return _WHOLE["tables"]


@pytest.mark.slow
def test_tune_and_monte_carlo_on_a_cluster_equal_one_process(dask_cluster):
    with Runner(dask_cluster.address, chunk_size=3) as r:
        study = rb.run_study(["1"], ["bsmc", "pid"], ENVELOPE, runner=r, **STUDY)
        tuned = tuning.tune("pid", ["1"], runner=r, **TUNE)
        assert len(r.warmup_s) == 2 and all(s > 0 for s in r.warmup_s)
    assert _study_equal(study, rb.run_study(["1"], ["bsmc", "pid"], ENVELOPE, **STUDY))
    assert _tune_fields(tuned) == _tune_fields(tuning.tune("pid", ["1"], **TUNE))
    sc = get_scenario("2").with_duration(0.5)
    plants = [sc.plant.replace(mass=sc.plant.mass * (0.6 + 0.1 * i)) for i in range(5)]
    assert _equal(simulate_batch(sc, "pid", plants=plants, seed=2, cluster=dask_cluster.address, chunk_size=2),
                  simulate_batch(sc, "pid", plants=plants, seed=2))


@pytest.mark.slow
def test_a_worker_killed_mid_run_costs_its_chunks_not_the_result(dask_cluster):
    want = rb.run_study(["1"], ["bsmc", "pid"], ENVELOPE, **STUDY)
    doomed = dask_cluster.add_worker()  # the module's two stay
    out: dict = {}
    with Runner(dask_cluster.address, chunk_size=2) as r:
        r._connect()  # the workers warm before the clock of the run starts
        run = threading.Thread(target=lambda: out.update(
            res=rb.run_study(["1"], ["bsmc", "pid"], ENVELOPE, runner=r, **STUDY)))
        run.start()
        _wait("a first chunk", lambda: r.computed >= 1, poll_s=0.005)
        with _paused(w.pid for w in dask_cluster.workers if w.poll() is None):  # (mid-run, surely)
            done_at_kill = r.computed
            doomed.send_signal(signal.SIGKILL)
            doomed.wait()
        run.join(DEADLINE_S)
        assert not run.is_alive()
        assert len(r._client.scheduler_info()["workers"]) == 2  # the run finished on the others
    assert done_at_kill < 24  # 46 runs in 24 chunks: killed mid-run
    assert _study_equal(out["res"], want)


@pytest.mark.slow
@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGKILL], ids=["ctrl-c", "head-lost"])
@pytest.mark.parametrize("job", ["tune", "monte-carlo"])
def test_an_interrupted_run_resumes_from_its_checkpoint_with_the_same_result(dask_cluster, tmp_path, job, stop):
    ck = tmp_path / f"{job}.npz"
    args = [*(TUNE_ARGS if job == "tune" else STUDY_ARGS), "--cluster", dask_cluster.address, "--checkpoint", str(ck)]
    cmd, kw = _cli(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = forkserver.popen(cmd, **kw)
    _first_checkpoint(ck)
    with _paused(w.pid for w in dask_cluster.workers if w.poll() is None):
        first.send_signal(stop)
        _, err = first.communicate(timeout=DEADLINE_S)
    if stop == signal.SIGINT:  # stopped before the end, saying so
        assert first.returncode == 130 and "interrupted" in err, f"status {first.returncode}: {err}"
    else:
        assert first.returncode == -signal.SIGKILL
    cmd, kw = _cli(args, capture_output=True, timeout=DEADLINE_S)
    again = forkserver.run(cmd, **kw)
    assert again.returncode == 0, again.stderr
    if job == "tune":
        got = json.loads(again.stdout)
        want = tuning.tune("pid", ["1"], **TUNE)
        assert (got["gains"], got["rmse_per_case"], got["objective"]) == (want.gains, want.rmse_per_case, want.objective)
    else:
        assert _study_json(again.stdout) == _whole_study()
    cmd, kw = _cli([*args, "--seed", "4"], capture_output=True, timeout=DEADLINE_S)
    other = forkserver.run(cmd, **kw)
    assert other.returncode == 2 and "is of another job (differs in: seed)" in other.stderr
    assert len(other.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_a_lost_scheduler_stops_the_run_in_one_line_and_it_resumes(tmp_path):
    _warm_cache()
    lone = Cluster(tmp_path, workers=1)
    ck = tmp_path / "study.npz"
    try:
        cmd, kw = _cli([*STUDY_ARGS, "--cluster", lone.address, "--checkpoint", str(ck)],
                       stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        first = forkserver.popen(cmd, **kw)
        _first_checkpoint(ck)
        with _paused(w.pid for w in lone.workers):  # (the run cannot end before the scheduler does)
            lone.scheduler.send_signal(signal.SIGKILL)
            lone.scheduler.wait()
        _, err = first.communicate(timeout=DEADLINE_S)
    finally:
        lone.close()
    assert first.returncode == 1, err
    assert err.strip().splitlines() == [
        next(x for x in err.splitlines() if "lost the scheduler mid-run" in x)]
    assert "chunks kept in checkpoint" in err and "the same command resumes from them" in err
    cmd, kw = _cli([*STUDY_ARGS, "--checkpoint", str(ck)], capture_output=True, timeout=DEADLINE_S)
    again = forkserver.run(cmd, **kw)  # resumed here, without the cluster: the same bits
    assert again.returncode == 0, again.stderr
    assert _study_json(again.stdout) == _whole_study()


@pytest.mark.slow
def test_ctrl_c_on_local_workers_stops_in_one_line_and_resumes(tmp_path):
    """A terminal's Ctrl-C reaches the whole process group, the local workers too: the command
    stops them itself (no worker's traceback), keeps its checkpoint, and the run resumes."""
    _warm_cache()
    ck = tmp_path / "study.npz"
    cmd, kw = _cli([*STUDY_ARGS, "--cluster", "local:2", "--checkpoint", str(ck)],
                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    first = forkserver.popen(cmd, **kw)
    _first_checkpoint(ck)
    with _paused(p.pid for p in psutil.Process(first.pid).children(recursive=True)):
        os.killpg(first.pid, signal.SIGINT)  # (the workers go on before the command stops them)
    _, err = first.communicate(timeout=DEADLINE_S)
    assert first.returncode == 130, err
    assert err.strip().splitlines() == ["pneumatic robustness: interrupted"]  # --quiet: nothing else
    cmd, kw = _cli([*STUDY_ARGS, "--checkpoint", str(ck)], capture_output=True, timeout=DEADLINE_S)
    again = forkserver.run(cmd, **kw)
    assert again.returncode == 0, again.stderr
    assert _study_json(again.stdout) == _whole_study()
