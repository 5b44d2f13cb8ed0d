"""The example serial device file as a mapping, with changes (tests of the serial link and twin)."""
from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from pneumatic_control.plant.devices import DeviceConfig, parse_device
from pneumatic_control.plant.serial_link import check_device

DEVICE_FILE = Path(__file__).resolve().parents[3] / "config" / "devices" / "serial_twin.yaml"
_BASE = yaml.safe_load(DEVICE_FILE.read_text())


def device(**changes: Any) -> dict:
    """The example file's mapping; ``changes`` are keys with ``__`` for nesting
    (``serial__crc_burst=2``, ``encoder__zero_count=5``); a value of ``...`` deletes the key."""
    cfg = copy.deepcopy(_BASE)
    for dotted, value in changes.items():
        node = cfg
        *parents, last = dotted.split("__")
        for p in parents:
            node = node[p]
        if value is ...:
            node.pop(last, None)
        else:
            node[last] = value
    return cfg


def config(**changes: Any) -> DeviceConfig:
    """:func:`device`, loaded and checked as the serial link does."""
    cfg = parse_device(device(**changes))
    check_device(cfg)
    return cfg
