"""The checkpoint file of a sweep (``--checkpoint FILE``): every finished chunk's metrics, keyed by
the job's parameters, so an interrupted run resumes with the same result.

The file is a NumPy ``.npz`` archive read with ``allow_pickle=False`` (a checkpoint is untrusted
input: it cannot run code): a JSON header (``__meta__``: format, job key, job parameters, and per
chunk the digest of its inputs) and one float array per chunk and metric. Every write goes to a
temporary file beside it, is flushed to disk, then renamed over the old one (``os.replace``), so a
run killed at any instant leaves the previous complete checkpoint.

The job key is the SHA-256 of the job's parameters as canonical JSON (values that are not JSON,
e.g. a design model, enter as the digest of their pickle); a checkpoint of another job is refused
with a one-line :class:`~pneumatic_control.errors.UsageError` naming the parameters that differ.
"""
from __future__ import annotations

import hashlib
import json
import os
import pickle
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from pneumatic_control.errors import UsageError

FORMAT = 1


def digest(obj: Any) -> str:
    """SHA-256 (hex) of ``obj``'s pickle: the identity of a value that is not JSON."""
    return hashlib.sha256(pickle.dumps(obj, protocol=5)).hexdigest()


def _identity(obj: Any) -> str:
    try:
        return f"sha256:{digest(obj)}"
    except (pickle.PicklingError, AttributeError, TypeError):  # a lambda, a local function
        return f"{type(obj).__module__}.{getattr(obj, '__qualname__', type(obj).__qualname__)}"


def canonical(params: Mapping[str, Any]) -> dict[str, Any]:
    """``params`` as plain JSON values (anything else as ``"sha256:<digest of its pickle>"``, or
    its qualified name if it cannot be pickled), keys sorted."""
    return json.loads(json.dumps(params, sort_keys=True, default=_identity))


def job_key(params: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(canonical(params), sort_keys=True).encode()).hexdigest()


class Checkpoint:
    """Finished chunks of one job, kept in ``path`` (module docstring).

    Args:
        path: the checkpoint file (created on the first write; its folder must exist).
        params: the job's parameters (JSON-able or picklable values).
        interval: least time between two writes, s (a write is also forced by :meth:`flush`).
    """

    def __init__(self, path: str | Path, params: Mapping[str, Any], *, interval: float = 2.0) -> None:
        self.path = Path(path)
        self.params = canonical(params)
        self.key = job_key(params)
        self.interval = float(interval)
        self._digests: dict[str, str] = {}
        self._arrays: dict[str, dict[str, np.ndarray]] = {}
        self._dirty = False
        self._written = -float("inf")
        if not self.path.parent.is_dir():
            raise UsageError(f"checkpoint {path}: folder {self.path.parent} does not exist")
        if self.path.exists():
            self._load()

    def __len__(self) -> int:
        return len(self._digests)

    def _load(self) -> None:
        try:
            with np.load(self.path, allow_pickle=False) as z:
                meta = json.loads(str(z["__meta__"]))
                if meta.get("format") != FORMAT:
                    raise ValueError(f"format {meta.get('format')!r}, expected {FORMAT}")
                self._check_job(meta)
                digests = dict(meta["chunks"])
                arrays = {cid: {m: np.array(z[f"{cid}|{m}"]) for m in meta["metrics"][cid]} for cid in digests}
        except UsageError:
            raise
        except Exception as exc:  # noqa: BLE001 - untrusted file: any failure to read it is one line
            raise UsageError(f"checkpoint {self.path} is not a readable checkpoint file ({exc}); "
                             "remove it to start afresh") from None
        self._digests, self._arrays = digests, arrays

    def _check_job(self, meta: Mapping[str, Any]) -> None:
        if meta.get("key") == self.key:
            return
        old = meta.get("params", {})
        diff = sorted(k for k in set(old) | set(self.params) if old.get(k) != self.params.get(k))
        raise UsageError(f"checkpoint {self.path} is of another job (differs in: {', '.join(diff) or 'key'}); "
                         "give the same command as the interrupted run, or another --checkpoint file")

    def get(self, chunk: str, chunk_digest: str) -> dict[str, np.ndarray] | None:
        """The stored metrics of ``chunk`` if its inputs had ``chunk_digest``; None if not stored.
        UsageError if it was stored with other inputs (the code changed since)."""
        if chunk not in self._digests:
            return None
        if self._digests[chunk] != chunk_digest:
            raise UsageError(f"checkpoint {self.path}: chunk {chunk} was computed from other inputs "
                             "(a different code version?); remove the file to start afresh")
        return self._arrays[chunk]

    def put(self, chunk: str, chunk_digest: str, metrics: Mapping[str, np.ndarray]) -> None:
        """Store one finished chunk; written out at most every ``interval`` s."""
        self._digests[chunk] = chunk_digest
        self._arrays[chunk] = {k: np.asarray(v) for k, v in metrics.items()}
        self._dirty = True
        if time.monotonic() - self._written >= self.interval:
            self.flush()

    def flush(self) -> None:
        """Write the file now if anything changed (atomic: temporary file, fsync, rename)."""
        if not self._dirty:
            return
        meta = {"format": FORMAT, "key": self.key, "params": self.params, "chunks": self._digests,
                "metrics": {cid: sorted(a) for cid, a in self._arrays.items()}}
        arrays = {f"{cid}|{m}": v for cid, a in self._arrays.items() for m, v in a.items()}
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            with open(tmp, "wb") as f:
                np.savez(f, __meta__=np.array(json.dumps(meta)), **arrays)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise UsageError(f"cannot write checkpoint {self.path}: {exc.strerror or exc}") from None
        self._dirty = False
        self._written = time.monotonic()
