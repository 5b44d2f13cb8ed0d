"""Errors of the pneumatic_sim package."""
from __future__ import annotations


class PlantError(ValueError):
    """Bad plant parameters or input (non-finite value, dt <= 0, unknown preset)."""
