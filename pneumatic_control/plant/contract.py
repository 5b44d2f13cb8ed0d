"""The plant contract: what the loop needs of any cylinder, simulated or real.

Like ros2_control's hardware interface against its controllers, the loop (observer, controller,
valve safety, sample clock) talks to a plant only through this contract, so the simulated
cylinder (:class:`pneumatic_sim.plant.Plant`), an I/O driver for a real bench and a user's own
model are interchangeable.

A plant is any object with

- ``reset() -> Measurement``: bring the plant up (valve centred) and return the sample at t = 0;
- ``step(u, dt) -> Measurement``: hold the valve voltage ``u`` (V) for ``dt`` (s) and return the
  sample at the end of the interval (``applied_voltage`` is the voltage the valve really got).

and, optionally,

- ``device_paced: bool``: True when the device's clock drives the loop (the DS1104's sample
  interrupt, a microcontroller streaming frames): ``step`` then blocks until the device's next
  sample and ``dt`` is the nominal period; False or absent: the caller paces the loop;
- ``write(u) -> None`` and ``read() -> Measurement`` (both or neither): the two halves of
  ``step``, for a device whose valve can be written the moment the loop has the command and whose
  sample is read at the sample instant (the plant node then writes each command as it comes,
  instead of holding it to the next tick: one sample period less of delay);
- ``safe() -> None``: put the valve in its safe state now (0 V, closed centre) without raising;
- ``close() -> None``: release the device (the valve left safe).

A plant that cannot vouch for a sample raises :class:`PlantIOError` with a short ``reason``; the
caller sends the valve to its safe state and latches the fault.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

from pneumatic_control.errors import PneumaticError
from pneumatic_msgs_py.samples import Measurement

#: The reasons a :class:`PlantIOError` may give (diagnostics and tests key on them).
IO_REASONS = ("device_gone", "timeout", "crc", "frozen_encoder", "out_of_range", "protocol")


class PlantIOError(PneumaticError):
    """A plant could not deliver a trustworthy sample or could not apply a command.

    Args:
        reason: one of :data:`IO_REASONS`.
        detail: one line for the log and ``/diagnostics``.
    """

    def __init__(self, reason: str, detail: str) -> None:
        if reason not in IO_REASONS:
            raise ValueError(f"unknown plant I/O reason {reason!r}; one of {', '.join(IO_REASONS)}")
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@runtime_checkable
class PlantInterface(Protocol):
    """The two calls every plant has (see the module docstring for the optional ones)."""

    def reset(self) -> Measurement:
        """Bring the plant up with the valve centred; the sample at t = 0."""

    def step(self, u: float, dt: float) -> Measurement:
        """Hold ``u`` V for ``dt`` s; the sample at the end of the interval."""


def is_device_paced(plant: object) -> bool:
    """True when ``plant``'s own clock paces the loop (its ``device_paced`` attribute)."""
    return bool(getattr(plant, "device_paced", False))


def has_split_io(plant: object) -> bool:
    """True when ``plant`` has the optional ``write(u)`` and ``read()`` (see the module docstring)."""
    return callable(getattr(plant, "write", None)) and callable(getattr(plant, "read", None))


def make_safe(plant: object) -> None:
    """Call ``plant.safe()`` if it has one; never raises (the caller is already failing safe)."""
    safe = getattr(plant, "safe", None)
    if safe is None:
        return
    try:
        safe()
    except Exception:  # noqa: BLE001 - the safe path must not raise; the caller reports the fault
        pass
