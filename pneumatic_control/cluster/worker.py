"""Worker side of :mod:`pneumatic_control.cluster`: the warm-up plugin (imports distributed, so it
is loaded only when a cluster is used)."""
from __future__ import annotations

import asyncio
import time
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from pneumatic_control import cluster


class WarmUp(WorkerPlugin):
    """On each worker, before its first task: numba's thread count for the chunks is the worker's
    (``dask worker --nthreads K``: K threads, chunks one at a time), and the batch kernel is
    compiled or loaded from numba's cache (``seconds``: how long that took, s)."""

    name = "pneumatic-warmup"

    def __init__(self) -> None:
        self.seconds = float("nan")
        self.threads = 0

    async def setup(self, worker: Any) -> None:
        import numba

        self.threads = max(1, min(int(worker.state.nthreads), numba.config.NUMBA_NUM_THREADS))
        cluster.WORKER_THREADS = self.threads
        await asyncio.get_running_loop().run_in_executor(None, self._warm)

    def _warm(self) -> None:
        t0 = time.perf_counter()
        from pneumatic_control.core.scenarios import get_scenario

        cluster.run_call(cluster.BatchCall(get_scenario("1").with_duration(0.05), "bsmc"))
        self.seconds = time.perf_counter() - t0


def worker_info(dask_worker: Any) -> dict[str, Any]:
    """``client.run`` target: the worker's warm-up time (s, NaN before it ran) and the hash of its
    kernel sources (a worker on other code would give other numbers)."""
    from pneumatic_sim import _jit

    plugin = dask_worker.plugins.get(WarmUp.name)
    return {"seconds": float(getattr(plugin, "seconds", float("nan"))), "kernels": _jit._source_hash()}
