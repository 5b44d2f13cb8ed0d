"""The example serial device file as a mapping, with changes (tests of the serial link and twin)."""
from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from pneumatic_control.plant.serial_link import SerialConfig, parse_config

DEVICE_FILE = Path(__file__).resolve().parents[3] / "config" / "devices" / "serial_twin.yaml"
_BASE = yaml.safe_load(DEVICE_FILE.read_text())


def device(**changes: Any) -> dict:
    """The example file's mapping; ``changes`` are dotted keys under ``serial`` (``adc.bits=12``),
    a value of ``...`` deletes the key."""
    cfg = copy.deepcopy(_BASE)
    for dotted, value in changes.items():
        node = cfg["serial"]
        *parents, last = dotted.split("__")
        for p in parents:
            node = node[p]
        if value is ...:
            node.pop(last, None)
        else:
            node[last] = value
    return cfg


def config(**changes: Any) -> SerialConfig:
    """:func:`device` validated."""
    return parse_config(device(**changes))
