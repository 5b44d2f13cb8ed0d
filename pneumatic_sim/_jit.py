"""The project's numba decorators, with a cache that cannot go stale.

numba's on-disk cache checks only the source file of the function it compiled, not the files of
the kernels it inlined: after an edit to ``dynamics.py`` a cached ``closed_loop`` from
``simulate.py`` would still run the old physics. So the cache directory is keyed by a hash of every
module that defines kernels (``NUMBA_CACHE_DIR``, if the user set it, is used as its root).
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba
import numba as nb

_ROOT = Path(__file__).resolve().parent.parent
_KERNEL_MODULES = (
    "pneumatic_sim/_jit.py", "pneumatic_sim/params.py", "pneumatic_sim/dynamics.py",
    "pneumatic_control/core/trajectories.py", "pneumatic_control/core/model.py", "pneumatic_control/core/eso.py",
    "pneumatic_control/core/controllers.py", "pneumatic_control/core/simulate.py",
    "pneumatic_control/core/adaptation.py",
)


def _source_hash() -> str:
    h = hashlib.sha256()
    for rel in _KERNEL_MODULES:
        p = _ROOT / rel
        h.update(rel.encode())
        h.update(p.read_bytes() if p.exists() else b"")
    return h.hexdigest()[:16]


def _cache_dir() -> str:
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "pneumatic_control", "numba")
    return os.path.join(base, _source_hash())


numba.config.CACHE_DIR = _cache_dir()

#: Scalar kernels: compiled once, cached, GIL released.
jit = nb.njit(cache=True, nogil=True)
#: Parallel batch kernels.
pjit = nb.njit(cache=True, nogil=True, parallel=True)
