"""``pneumatic twin``: hardware twins, the simulated cylinder behind a real I/O protocol.

Each twin module in :data:`TWIN_MODULES` adds its sub-subcommand with ``register(twin_subparsers)``
(``pneumatic twin modbus``, ``pneumatic twin serial``); a module that is not installed is left out.
"""
from __future__ import annotations

import importlib
from typing import Any

#: Modules that contribute ``pneumatic twin`` sub-subcommands, in ``--help`` order.
TWIN_MODULES = ("pneumatic_control.plant.modbus_twin", "pneumatic_control.plant.serial_twin")


def register(sub: Any) -> None:
    """Add ``pneumatic twin`` and each twin module's sub-subcommand."""
    p = sub.add_parser("twin", help="hardware twins: the simulated cylinder behind a real I/O protocol",
                       description="Hardware twins: the simulated cylinder behind a real I/O protocol, for "
                                   "the drivers' whole path without a bench.")
    twins = p.add_subparsers(dest="twin", metavar="TWIN", parser_class=type(p))
    twins.required = True
    for name in TWIN_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        mod.register(twins)
