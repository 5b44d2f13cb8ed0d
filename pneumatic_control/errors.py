"""Errors of the pneumatic_control package."""
from __future__ import annotations


class PneumaticError(Exception):
    """Base class of this package's errors."""


class UsageError(PneumaticError, ValueError):
    """Bad input from a user (unknown name, out-of-range value); CLIs exit with status 2."""


class BagError(PneumaticError):
    """A bag cannot be read or written as asked (truncated, not a bag, missing topics)."""
