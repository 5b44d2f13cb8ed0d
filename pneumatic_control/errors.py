"""Errors of the pneumatic_control package."""
from __future__ import annotations

import sys


class PneumaticError(Exception):
    """Base class of this package's errors."""


class UsageError(PneumaticError, ValueError):
    """Bad input from a user (unknown name, out-of-range value); CLIs exit with status 2."""


class ClusterError(PneumaticError):
    """A sweep's cluster failed mid-run (scheduler lost, a chunk's workers died too often); the
    finished chunks are in the checkpoint, if any, and the same command resumes from them."""


class BagError(PneumaticError):
    """A bag cannot be read or written as asked (truncated, not a bag, missing topics)."""


def report(prog: str, exc: PneumaticError) -> int:
    """Print ``exc`` as one line on stderr; the exit status: 2 for a UsageError, else 1."""
    print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
    return 2 if isinstance(exc, UsageError) else 1
