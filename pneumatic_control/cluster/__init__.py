"""Sweeps of :func:`~pneumatic_control.core.simulate.simulate_batch` calls in chunks, in this
process or on a Dask.distributed cluster (``--cluster``), with a progress bar and a checkpoint.

A sweep (``pneumatic tune``, ``pneumatic robustness``) is a list of :class:`BatchCall` (one
``simulate_batch`` call each: a scenario, a controller and per-row sequences). :class:`Runner`
splits every call into chunks of ``chunk_size`` rows (each chunk is still one vectorised
``simulate_batch`` call), runs the chunks here (no cluster: exactly the computation of one
process) or on the engine's workers, and joins each call's chunks back in row order.

Same answer anywhere: a row's metrics depend only on its own parameters and the noise seed, which
every row of a call shares (``simulate_batch``'s contract); every random draw of a sweep (the
tuning candidates, the Monte Carlo plants) is made by the caller before the chunks are cut, and
each chunk carries its seed with it. No worker draws anything, and results are gathered by chunk
index, whatever the order they finish in. So a seed gives the same bits on one process, on ``N``
local workers and on a cluster (``test/pneumatic_control/cluster/test_cluster.py``).

Engines (:func:`parse_cluster`):
    * ``None``: this process, chunk after chunk (numba's threads use every core);
    * ``"local:N"``: a Dask ``LocalCluster`` of ``N`` worker processes on this host, one task at a
      time each, numba on one thread each (``N`` = the cores to use);
    * ``"tcp://HOST:PORT"`` (or ``HOST:PORT``): the scheduler of a cluster started by hand
      (``dask scheduler``, ``dask worker ADDRESS --nthreads K``; docs/RESULTS.md).

On every worker :class:`~pneumatic_control.cluster.worker.WarmUp` compiles (or loads from
numba's cache) the batch kernel once, before its first chunk, and gives numba the worker's thread
count; a worker runs its chunks one at a time (a lock), each on all of those threads. A worker
whose kernel sources differ from this process's (another commit) is refused when the runner
connects. A worker lost mid-run costs only the chunks it held:
the scheduler runs them again on the others (Dask's ``allowed-failures``, 3 by default).
"""
from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import re
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from pneumatic_control.cluster.checkpoint import Checkpoint, digest
from pneumatic_control.errors import ClusterError, UsageError

#: Rows (runs) per chunk unless told: about a second of one core on a 20 s case, so the engine's
#: per-task cost (ms) is nothing and a lost worker costs a second of work per chunk it held.
DEFAULT_CHUNK_SIZE = 64
#: Keyword arguments of ``simulate_batch`` that hold one value per row.
ROW_ARGS = ("plants", "gains", "eso_bandwidths", "models")
#: Largest ``N`` of ``local:N``.
MAX_LOCAL_WORKERS = 256
#: s to wait for a scheduler to answer and for its first worker.
CONNECT_TIMEOUT_S = 30.0
#: s to wait for the engine to close (distributed's default is twice the connect timeout, 60 s);
#: a client or local cluster that takes longer is left to the scheduler, which drops a lost
#: client's tasks itself.
CLOSE_TIMEOUT_S = 5.0
#: s between looks at the cluster's finished chunks (and at a Ctrl-C) while none is ready.
POLL_S = 0.05

_ADDRESS = re.compile(r"^(?:(?:tcp|tls|ws|wss)://)?[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")


@dataclass(frozen=True)
class BatchCall:
    """One ``simulate_batch(scenario, controller, **kwargs)`` call (its public signature)."""

    scenario: Any
    controller: str
    kwargs: Mapping[str, Any] = field(default_factory=dict)

    @property
    def rows(self) -> int:
        lengths = {len(v) for k, v in self.kwargs.items()
                   if k in ROW_ARGS and v is not None and not isinstance(v, str)}
        if len(lengths) > 1:
            raise UsageError(f"batch sequences differ in length: {sorted(lengths)}")
        return lengths.pop() if lengths else 1

    def split(self, chunk_size: int) -> list["BatchCall"]:
        """The call as consecutive chunks of at most ``chunk_size`` rows."""
        n = self.rows
        per_row = {k: v for k, v in self.kwargs.items()
                   if k in ROW_ARGS and v is not None and not isinstance(v, str)}
        if not per_row:
            return [self]
        return [replace(self, kwargs={**self.kwargs, **{k: list(v[a:a + chunk_size]) for k, v in per_row.items()}})
                for a in range(0, n, chunk_size)]


def join(parts: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The metrics of consecutive chunks of one call, concatenated in row order."""
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


_LOCK = threading.Lock()
#: numba threads of a chunk on a worker (set by :class:`~pneumatic_control.cluster.worker.WarmUp`;
#: None here: numba's default, every core).
WORKER_THREADS: int | None = None


def run_call(call: BatchCall) -> dict[str, np.ndarray]:
    """Run one chunk (on a worker or here): ``simulate_batch`` through its public signature, one
    chunk at a time per process, on the worker's numba threads (numba's count is per thread)."""
    from pneumatic_control.core.simulate import simulate_batch

    with _LOCK:
        if WORKER_THREADS is not None:
            import numba

            numba.set_num_threads(WORKER_THREADS)
        return simulate_batch(call.scenario, call.controller, **call.kwargs)


def parse_cluster(text: str | None) -> tuple[str, int] | tuple[str, str] | None:
    """``None`` -> None; ``"local:N"`` -> ("local", N); a scheduler address -> ("address", it).
    UsageError, one line, on anything else."""
    if text is None:
        return None
    t = text.strip()
    if t.startswith("local:"):
        n = t[len("local:"):]
        if not n.isdigit() or not 1 <= int(n) <= MAX_LOCAL_WORKERS:
            raise UsageError(f"--cluster {text}: local:N needs N within 1 .. {MAX_LOCAL_WORKERS}")
        return "local", int(n)
    if not _ADDRESS.match(t):
        raise UsageError(f"--cluster {text}: expected local:N or a scheduler address such as "
                         "tcp://127.0.0.1:8786")
    return "address", t if "://" in t else f"tcp://{t}"


class _Bar:
    """Progress of one map on stderr: a tqdm bar (runs done, runs/s, time left) on a terminal; in a
    log (stderr not a terminal) one line every ``LOG_EVERY_S`` with the same figures."""

    LOG_EVERY_S = 30.0

    def __init__(self, enabled: bool, total: int, initial: int, label: str) -> None:
        self._bar = None
        self._enabled, self._total, self._done, self._label = enabled, total, initial, label
        self._t0 = self._last = time.monotonic()
        self._initial = initial
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm

            self._bar = tqdm(total=total, initial=initial, desc=label, unit="run", file=sys.stderr,
                             mininterval=0.5, dynamic_ncols=True)

    def update(self, n: int) -> None:
        self._done += n
        if self._bar is not None:
            self._bar.update(n)
        elif self._enabled and time.monotonic() - self._last >= self.LOG_EVERY_S:
            from tqdm import tqdm

            self._last = now = time.monotonic()
            rate = (self._done - self._initial) / max(now - self._t0, 1e-9)
            left = (self._total - self._done) / rate if rate > 0 else float("inf")
            print(f"{self._label}: {self._done}/{self._total} runs, {rate:.1f} runs/s, "
                  f"{tqdm.format_interval(left) if left < 1e7 else '?'} left", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


class Runner:
    """Runs :class:`BatchCall` lists in chunks, here or on a Dask cluster (module docstring).

    Args:
        cluster: None (this process), ``"local:N"`` or a scheduler address.
        checkpoint: file of the finished chunks (resumes a run of the same job; see
            :mod:`~pneumatic_control.cluster.checkpoint`); None: none.
        chunk_size: rows per chunk (>= 1).
        progress: show the progress of each map on stderr (a tqdm bar on a terminal, a line every
            30 s in a log).
        log: one-line messages (engine started, workers, warm-up), or None.
    """

    def __init__(self, cluster: str | None = None, *, checkpoint: str | Path | None = None,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, progress: bool = False,
                 log: Callable[[str], None] | None = None) -> None:
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise UsageError(f"chunk size must be an integer >= 1, got {chunk_size!r}")
        self.engine = parse_cluster(cluster)
        self.cluster = cluster
        self.checkpoint_path = None if checkpoint is None else Path(checkpoint)
        self.chunk_size = chunk_size
        self.progress = progress
        self.log = log
        self.checkpoint: Checkpoint | None = None
        self.start_s = 0.0  #: s to start or reach the engine (0 without one)
        self.warmup_s: list[float] = []  #: per worker, s to compile / load the kernel
        self.computed = 0  #: chunks computed by this runner (not taken from the checkpoint)
        self.resumed = 0  #: chunks taken from the checkpoint
        self._client: Any = None
        self._local: Any = None

    # --- engine ------------------------------------------------------------------------------
    def __enter__(self) -> "Runner":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _connect(self) -> Any:
        if self.engine is None or self._client is not None:
            return self._client
        from distributed import Client, LocalCluster

        t0 = time.perf_counter()
        kind, what = self.engine
        try:
            if kind == "local":
                # The worker processes ignore SIGINT (inherited through their exec): a Ctrl-C reaches
                # the terminal's whole process group, and it is this process that stops the run and
                # then the workers, in order, not each worker with a traceback of its own.
                main = threading.current_thread() is threading.main_thread()
                old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
                try:
                    self._local = LocalCluster(n_workers=int(what), threads_per_worker=1, processes=True,
                                               host="127.0.0.1", dashboard_address=None,
                                               # (no dashboard; its HTTP server, which the scheduler
                                               # starts anyway, on a free port: not 8787's warning
                                               # beside another cluster)
                                               scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                               silence_logs=logging.CRITICAL)  # (errors reach us as ours)
                finally:
                    if main:
                        signal.signal(signal.SIGINT, old)
                self._client = Client(self._local)
            else:
                self._client = Client(str(what), timeout=CONNECT_TIMEOUT_S)
                self._client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            self.close()
            raise UsageError(f"--cluster {self.cluster}: no scheduler with a worker answered "
                             f"within {CONNECT_TIMEOUT_S:g} s ({type(exc).__name__}: {exc})") from None
        from pneumatic_control.cluster.worker import WarmUp, worker_info
        from pneumatic_sim import _jit

        self._client.register_plugin(WarmUp(), name=WarmUp.name)
        self.start_s = time.perf_counter() - t0
        info = self._client.run(worker_info)
        other = sorted(w for w, i in info.items() if i["kernels"] != _jit._source_hash())
        if other:
            self.close()
            raise UsageError(f"--cluster {self.cluster}: worker {other[0]} runs other code (kernel sources "
                             "differ from this checkout's); install the same commit on every worker")
        self.warmup_s = sorted(i["seconds"] for i in info.values())
        if self.log:
            w = ", ".join(f"{s:.2f}" for s in self.warmup_s)
            self.log(f"cluster {self.cluster}: {len(self.warmup_s)} workers ready in {self.start_s:.2f} s "
                     f"(numba warm-up per worker: {w} s)")
        return self._client

    def close(self) -> None:
        """Write the checkpoint and stop the engine (a local cluster) or leave it (an address).

        Closing the engine never raises: it runs on the way out of a run, often of a Ctrl-C, and
        an engine that does not close within ``CLOSE_TIMEOUT_S`` (distributed's own limit is
        60 s) or fails to is logged and left, not put in the place of the run's own result or
        its KeyboardInterrupt. A second Ctrl-C still stops the wait."""
        if self.checkpoint is not None:
            self.checkpoint.flush()
        # A local cluster first: its scheduler would otherwise tell a closed client of the results
        # its stopping workers held (distributed logs that as CRITICAL after a Ctrl-C).
        for what, obj in (("local cluster", self._local), ("client", self._client)):
            if obj is None:
                continue
            try:
                obj.close(timeout=CLOSE_TIMEOUT_S)
            except Exception as exc:  # noqa: BLE001 - distributed's TimeoutError, CommClosedError, ...
                if self.log:
                    self.log(f"cluster {self.cluster}: the {what} did not close within {CLOSE_TIMEOUT_S:g} s "
                             f"({type(exc).__name__}); left to the scheduler")
        self._client = self._local = None

    # --- jobs --------------------------------------------------------------------------------
    def begin(self, params: Mapping[str, Any]) -> None:
        """Start a job with these parameters: opens the checkpoint (resuming it if it is this job's;
        UsageError if it is another's). The chunk size enters the parameters."""
        if self.checkpoint_path is not None:
            from pneumatic_sim import _jit

            self.checkpoint = Checkpoint(self.checkpoint_path, {**params, "chunk_size": self.chunk_size,
                                                                "kernels": _jit._source_hash()})
            if len(self.checkpoint) and self.log:
                self.log(f"checkpoint {self.checkpoint_path}: resuming, {len(self.checkpoint)} chunks done")

    def simulate_batch(self, scenario: Any, controller: str, **kwargs: Any) -> dict[str, np.ndarray]:
        """``simulate_batch`` (same signature, same result) run in chunks on this runner."""
        return self.map([BatchCall(scenario, controller, kwargs)], stage="batch")[0]

    def map(self, calls: Sequence[BatchCall], *, stage: str, label: str | None = None
            ) -> list[dict[str, np.ndarray]]:
        """The metrics of every call, in order; ``stage`` names this map within the job (chunk ids
        of the checkpoint are ``<stage>:<index>``)."""
        chunks = [(ci, c) for ci, call in enumerate(calls) for c in call.split(self.chunk_size)]
        done: dict[int, dict[str, np.ndarray]] = {}
        digests = [digest(c) for _, c in chunks] if self.checkpoint is not None else []
        for i in range(len(chunks) if self.checkpoint is not None else 0):
            got = self.checkpoint.get(f"{stage}:{i}", digests[i])
            if got is not None:
                done[i] = got
        self.resumed += len(done)
        todo = [i for i in range(len(chunks)) if i not in done]
        if todo and self.engine is not None:
            self._connect()
        bar = _Bar(self.progress, sum(c.rows for _, c in chunks), sum(chunks[i][1].rows for i in done),
                   label or stage)

        def finished(i: int, metrics: dict[str, np.ndarray]) -> None:
            done[i] = metrics
            self.computed += 1
            if self.checkpoint is not None:
                self.checkpoint.put(f"{stage}:{i}", digests[i], metrics)
            bar.update(chunks[i][1].rows)

        try:
            if self.engine is None:
                for i in todo:
                    finished(i, run_call(chunks[i][1]))
            elif todo:  # (all from the checkpoint: the engine is not even started)
                self._run_on_cluster(chunks, todo, finished)
        except KeyboardInterrupt:
            if self.checkpoint is not None and self.log:
                self.checkpoint.flush()
                self.log(f"checkpoint {self.checkpoint_path}: {len(self.checkpoint)} chunks kept; "
                         "the same command resumes from them")
            raise
        except ClusterError as exc:
            if self.checkpoint is None:
                raise ClusterError(f"{exc}; no --checkpoint, so the run starts afresh next time") from None
            self.checkpoint.flush()
            raise ClusterError(f"{exc}; {len(self.checkpoint)} chunks kept in checkpoint {self.checkpoint_path}, "
                               "the same command resumes from them") from None
        finally:
            bar.close()
            if self.checkpoint is not None:
                self.checkpoint.flush()
        per_call: list[list[dict[str, np.ndarray]]] = [[] for _ in calls]
        for i, (ci, _) in enumerate(chunks):
            per_call[ci].append(done[i])
        return [join(p) for p in per_call]

    def _run_on_cluster(self, chunks: Sequence[tuple[int, BatchCall]], todo: Sequence[int],
                        finished: Callable[[int, dict[str, np.ndarray]], None]) -> None:
        """Submit every chunk of ``todo``; ``finished`` as each comes back (any order). A lost
        worker's chunks run again on the others (the scheduler's); a lost scheduler or a chunk
        whose workers died ``allowed-failures`` times is a :class:`ClusterError`."""
        from concurrent.futures import CancelledError

        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        client = self._connect()
        futures: dict[Any, int] = {}
        with _sigint_deferred() as interrupted:
            try:
                for i in todo:
                    futures[client.submit(run_call, chunks[i][1], pure=False)] = i
                    _raise_if(interrupted)
                pending = as_completed(list(futures))
                while not pending.is_empty():
                    _raise_if(interrupted)
                    batch = pending.next_batch(block=False)
                    for fut, metrics in zip(batch, _gathered(client, batch, interrupted)):
                        finished(futures[fut], metrics)
                    if not batch:  # (as_completed notifies this condition as a future comes back)
                        with pending.thread_condition:
                            if not pending.has_ready():
                                pending.thread_condition.wait(POLL_S)
                _raise_if(interrupted)  # (a Ctrl-C as the last chunk came back: honoured too)
            except (CancelledError, OSError) as exc:  # FutureCancelledError, CommClosedError
                raise ClusterError(f"--cluster {self.cluster}: lost the scheduler mid-run "
                                   f"({type(exc).__name__})") from None
            except KilledWorker as exc:
                raise ClusterError(f"--cluster {self.cluster}: a chunk's workers died too often, the "
                                   f"scheduler gave it up ({type(exc).__name__})") from None
            finally:
                try:  # the finished ones too: their results are ours now, the cluster need not keep them
                    client.cancel(list(futures))
                except Exception:  # noqa: BLE001 - the scheduler may be gone; nothing left to cancel
                    pass


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[threading.Event]:
    """While the run waits on the cluster, SIGINT (Ctrl-C) sets the event yielded here instead of
    raising KeyboardInterrupt wherever the main thread is: inside distributed's client calls
    (whose state after an exception thrown into them is not this code's to vouch for) or inside a
    checkpoint write. The run loop raises it itself between calls (:func:`_raise_if`, within
    ``POLL_S``), or this context as it ends; a second SIGINT raises at once. Only where Python's
    own handler is in place, in the main thread (elsewhere no signal comes; an ignored SIGINT
    stays ignored)."""
    hit = threading.Event()
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield hit
        return

    def on_sigint(signum: int, frame: Any) -> None:
        if hit.is_set():
            raise KeyboardInterrupt
        hit.set()

    signal.signal(signal.SIGINT, on_sigint)
    try:
        yield hit
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    _raise_if(hit)


def _raise_if(interrupted: threading.Event) -> None:
    if interrupted.is_set():
        raise KeyboardInterrupt


def _gathered(client: Any, batch: Sequence[Any], interrupted: threading.Event) -> list[Any]:
    """The results of these finished futures (their exceptions raised as ``gather`` raises
    them), fetched on the client's event loop while this thread looks at ``interrupted`` every
    ``POLL_S``: a worker that holds a result and stops answering cannot hold a Ctrl-C up."""
    if not batch:
        return []
    job = asyncio.run_coroutine_threadsafe(client.gather(list(batch), asynchronous=True),
                                           client.loop.asyncio_loop)
    while True:
        try:
            return job.result(timeout=POLL_S)
        except TimeoutError:  # (concurrent.futures.TimeoutError: the builtin since Python 3.11)
            if job.done():  # (the gather's own: a comm timeout, an OSError for the caller)
                raise
            if interrupted.is_set():
                job.cancel()
                raise KeyboardInterrupt from None


def runner_from_args(args: Any, *, log: Callable[[str], None] | None = None) -> Runner:
    """The :class:`Runner` of a CLI's ``--cluster``, ``--checkpoint``, ``--chunk-size`` and
    ``--quiet`` (:func:`add_arguments`)."""
    if args.cluster is not None:  # a lost scheduler is one line of ours, not distributed's tracebacks
        try:
            import distributed  # noqa: F401 - (its import sets its loggers' levels: after it)
        except ImportError:
            raise UsageError(f"--cluster {args.cluster}: needs the distributed package "
                             "(pip install distributed, requirements.txt)") from None

        for name in ["distributed", *[n for n in logging.root.manager.loggerDict if n.startswith("distributed.")]]:
            logging.getLogger(name).setLevel(logging.CRITICAL)
    return Runner(args.cluster, checkpoint=args.checkpoint, chunk_size=args.chunk_size,
                  progress=not args.quiet, log=log)


def _chunk_size(text: str) -> int:
    import argparse

    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return int(text)


def add_arguments(p: Any) -> None:
    """``--cluster``, ``--checkpoint`` and ``--chunk-size`` of a sweep subcommand."""
    p.add_argument("--cluster", metavar="ADDRESS", default=None,
                   help="run the chunks on a Dask cluster: a scheduler address (tcp://HOST:PORT) "
                        "or local:N (N worker processes on this host); default: this process. "
                        "Same result to the bit either way")
    p.add_argument("--checkpoint", metavar="FILE", type=Path, default=None,
                   help="keep finished chunks in FILE; the same command resumes an interrupted run "
                        "from it (another job's file is refused)")
    p.add_argument("--chunk-size", type=_chunk_size, default=DEFAULT_CHUNK_SIZE, metavar="RUNS",
                   help=f"runs per chunk (one vectorised batch each; default {DEFAULT_CHUNK_SIZE})")


__all__ = ["BatchCall", "Runner", "run_call", "join", "parse_cluster", "add_arguments",
           "runner_from_args", "DEFAULT_CHUNK_SIZE", "Checkpoint"]
