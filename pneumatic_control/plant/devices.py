"""Device files: what a bench's I/O is and how its raw values scale to SI (YAML, validated).

A device file names the driver (``driver: modbus`` or ``driver: serial``), the driver's own
section (``modbus:`` / ``serial:``, validated by that driver's module) and the channels, whose
scaling is the same whatever carries the raw values:

- ``valve``: the analog output to the proportional valve. ``counts_per_volt`` (raw counts per V,
  signed), ``null_offset_v`` (V added to every command so that a command of 0 V is the valve's
  mechanical centre), ``u_max_v`` (the command range +-u_max, V; at most 10 V).
- ``pressure_1``, ``pressure_2`` and (optional) ``supply_pressure``: analog inputs.
  ``signal``: ``current`` (4-20 mA transmitter) or ``voltage`` (0-10 V); ``counts_per_unit``
  (raw counts per mA or per V); ``span_pa`` (absolute pressure at the bottom and top of the
  signal range: 4 and 20 mA, or 0 and 10 V, Pa); ``offset_pa`` (added after scaling, Pa; the
  zero calibration); ``range_pa`` (the plausible range, Pa: a value outside it is
  ``out_of_range``); ``wire_break_ma`` (current inputs: below this the loop is open, a wire
  break; 3.6 mA by default, NAMUR NE 43).
- ``encoder``: a 32-bit up/down counter. ``metres_per_count`` (m), ``direction`` (+1 or -1:
  which way the count goes on extension), ``zero_count`` (the count at mid-stroke, set by
  ``pneumatic io home``), ``range_m`` (plausible positions, m), ``frozen_samples`` and
  ``frozen_voltage_v`` (the counter unchanged for that many samples while ``|u|`` is above
  that voltage: a frozen encoder), ``stroke_m`` (the end stops, m: within ``end_margin_m`` of
  one a still counter is the piston at its stop, no fault).

:func:`load_device` reads and checks a file (a :class:`~pneumatic_control.errors.UsageError`
naming the key on anything wrong); :func:`open_device` opens the driver it names;
:func:`update_device_file` writes values found by the bring-up commands back into the file,
keeping its comments and every other key.
"""
from __future__ import annotations

import importlib
import math
import re
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import yaml

from pneumatic_control.errors import UsageError

#: driver name -> module that has ``open_device(cfg)`` (imported when a file names it).
DRIVERS = {"modbus": "pneumatic_control.plant.modbus", "serial": "pneumatic_control.plant.serial_link"}
#: Largest valve command range of the drivers, V (a +-10 V proportional valve input).
VALVE_LIMIT_V = 10.0
#: NAMUR NE 43: a 4-20 mA loop below 3.6 mA is broken (wire break, dead transmitter).
WIRE_BREAK_MA = 3.6
#: The signal range of each analog signal kind (mA for current, V for voltage).
SIGNAL_RANGES = {"current": (4.0, 20.0), "voltage": (0.0, 10.0)}
PRESSURE_CHANNELS = ("pressure_1", "pressure_2", "supply_pressure")


def bundled_device(name: str) -> Path:
    """The path of a device file shipped with the package (``config/devices/NAME``): the source
    checkout's, else the installed one under ``share/pneumatic_control``."""
    here = Path(__file__).resolve().parents[2] / "config" / "devices" / name
    if here.is_file():
        return here
    return Path(sys.prefix) / "share" / "pneumatic_control" / "config" / "devices" / name


@dataclass(frozen=True)
class ValveChannel:
    """The valve's analog output: command V -> raw counts."""

    counts_per_volt: float  #: raw counts per V (signed)
    null_offset_v: float = 0.0  #: V added to every command (the valve's centre)
    u_max_v: float = VALVE_LIMIT_V  #: command range +-u_max, V

    def to_raw(self, volts: float) -> int:
        """The raw (signed) count for a command of ``volts`` V (saturated to +-u_max first)."""
        v = max(-self.u_max_v, min(self.u_max_v, float(volts))) + self.null_offset_v
        return int(round(v * self.counts_per_volt))

    def from_raw(self, counts: int) -> float:
        """The command, V, that a raw count stands for (the twin's side)."""
        return counts / self.counts_per_volt - self.null_offset_v


@dataclass(frozen=True)
class AnalogChannel:
    """A pressure transmitter on an analog input: raw counts -> signal (mA or V) -> Pa."""

    name: str
    signal: str  #: "current" (4-20 mA) or "voltage" (0-10 V)
    counts_per_unit: float  #: raw counts per mA or per V
    span_pa: tuple[float, float]  #: Pa at the bottom and top of the signal range
    range_pa: tuple[float, float]  #: plausible values, Pa
    offset_pa: float = 0.0  #: added after scaling, Pa
    wire_break_ma: float = WIRE_BREAK_MA  #: current inputs: below this, a wire break, mA

    @property
    def unit(self) -> str:
        return "mA" if self.signal == "current" else "V"

    def signal_of(self, counts: int) -> float:
        """The signal (mA or V) a raw count stands for."""
        return counts / self.counts_per_unit

    def to_pa(self, counts: int) -> float:
        """Pa from a raw count (no range check)."""
        lo, hi = SIGNAL_RANGES[self.signal]
        s = self.signal_of(counts)
        return self.span_pa[0] + (s - lo) * (self.span_pa[1] - self.span_pa[0]) / (hi - lo) + self.offset_pa

    def to_raw(self, pa: float) -> int:
        """The raw count of ``pa`` Pa (the twin's side), clipped to an unsigned 16-bit register."""
        lo, hi = SIGNAL_RANGES[self.signal]
        s = lo + (pa - self.offset_pa - self.span_pa[0]) * (hi - lo) / (self.span_pa[1] - self.span_pa[0])
        return max(0, min(0xFFFF, int(round(s * self.counts_per_unit))))

    def check(self, counts: int) -> tuple[float, str | None]:
        """(Pa, None) or (Pa or NaN, why the value cannot be trusted)."""
        s = self.signal_of(counts)
        if self.signal == "current" and s < self.wire_break_ma:
            return math.nan, f"{self.name}: {s:.2f} mA is below {self.wire_break_ma:g} mA (wire break)"
        pa = self.to_pa(counts)
        if not self.range_pa[0] <= pa <= self.range_pa[1]:
            return pa, (f"{self.name}: {pa:.0f} Pa ({s:.3f} {self.unit}) is outside "
                        f"[{self.range_pa[0]:.0f}, {self.range_pa[1]:.0f}] Pa")
        return pa, None


@dataclass(frozen=True)
class EncoderChannel:
    """A 32-bit counter of an incremental encoder: counts -> m."""

    metres_per_count: float  #: m per count
    direction: int = 1  #: +1: the count rises on extension, -1: it falls
    zero_count: int = 0  #: the count at mid-stroke (signed 32-bit view)
    range_m: tuple[float, float] = (-0.3, 0.3)  #: plausible positions, m
    frozen_samples: int = 20  #: samples of an unchanged count with the valve open = frozen
    frozen_voltage_v: float = 1.0  #: |u| above which the valve counts as open, V
    #: the end stops, m (None: unknown); at an end stop a still counter is no fault
    stroke_m: tuple[float, float] | None = None
    end_margin_m: float = 0.005  #: within this of an end stop counts as at it, m

    def at_end_stop(self, metres: float) -> bool:
        """True within ``end_margin_m`` of an end stop (always False without ``stroke_m``)."""
        s = self.stroke_m
        return s is not None and (metres <= s[0] + self.end_margin_m or metres >= s[1] - self.end_margin_m)

    def to_m(self, count: int) -> float:
        """m from an unwrapped count."""
        return self.direction * (count - self.zero_count) * self.metres_per_count

    def to_count(self, metres: float) -> int:
        """The unwrapped count of ``metres`` m (the twin's side)."""
        return int(round(metres / self.metres_per_count)) * self.direction + self.zero_count


@dataclass(frozen=True)
class DeviceConfig:
    """A validated device file (see the module docstring for each key)."""

    path: Path | None
    name: str
    driver: str
    valve: ValveChannel
    encoder: EncoderChannel
    pressures: Mapping[str, AnalogChannel]  #: pressure_1, pressure_2 (and supply_pressure)
    section: Mapping[str, Any] = field(default_factory=dict)  #: the driver's own section, raw

    def with_section(self, section: Mapping[str, Any]) -> "DeviceConfig":
        return replace(self, section=dict(section))


def load_device(path: str | Path) -> DeviceConfig:
    """Read and validate a device file.

    Raises:
        UsageError: the file is missing or not YAML, or a key is missing or wrong (the message
            names the file and the key).
    """
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise UsageError(f"device file {p}: {exc.strerror or exc}") from exc
    except yaml.YAMLError as exc:
        raise UsageError(f"device file {p}: not YAML ({str(exc).splitlines()[0]})") from exc
    try:
        return parse_device(data, path=p)
    except UsageError as exc:
        raise UsageError(f"device file {p}: {exc}") from exc


def parse_device(data: Any, *, path: Path | None = None) -> DeviceConfig:
    """Validate the mapping of a device file (:func:`load_device` without the file)."""
    top = _mapping(data, "(top level)")
    _known(top, ("name", "driver", "valve", "encoder", "modbus", "serial") + PRESSURE_CHANNELS, "")
    driver = _str(top, "driver", "")
    if driver not in DRIVERS:
        raise UsageError(f"driver: {driver!r} is not one of {', '.join(DRIVERS)}")
    section = top.get(driver)
    if not isinstance(section, Mapping):
        raise UsageError(f"{driver}: missing (the {driver} driver's section, a mapping)")
    pressures = {n: _analog(top, n) for n in PRESSURE_CHANNELS if n in top or n != "supply_pressure"}
    return DeviceConfig(path=path, name=str(top.get("name", driver)), driver=driver, valve=_valve(top),
                        encoder=_encoder(top), pressures=pressures, section=dict(section))


def open_device(cfg: DeviceConfig) -> Any:
    """Open the driver ``cfg`` names: a :class:`~pneumatic_control.plant.contract.PlantInterface`.

    Raises:
        UsageError: the driver's module is not installed or its section is wrong.
        PlantIOError: the device cannot be reached.
    """
    module = DRIVERS[cfg.driver]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and module.startswith(exc.name):
            raise UsageError(f"the {cfg.driver} driver ({module}) is not installed") from exc
        raise UsageError(f"the {cfg.driver} driver needs {exc.name}, which is not installed "
                         f"(pip install -r requirements.txt)") from exc
    return mod.open_device(cfg)


# --- validation helpers ------------------------------------------------------------------------

def _mapping(v: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(v, Mapping):
        raise UsageError(f"{where}: expected a mapping, got {type(v).__name__}")
    return v


def _known(m: Mapping[str, Any], keys: tuple[str, ...], where: str) -> None:
    for k in m:
        if k not in keys:
            raise UsageError(f"{where}{k}: unknown key (known: {', '.join(keys)})")


def _str(m: Mapping[str, Any], key: str, where: str) -> str:
    if key not in m:
        raise UsageError(f"{where}{key}: missing")
    if not isinstance(m[key], str):
        raise UsageError(f"{where}{key}: expected a string, got {m[key]!r}")
    return m[key]


def number(m: Mapping[str, Any], key: str, where: str, *, default: float | None = None,
           lo: float = -math.inf, hi: float = math.inf, nonzero: bool = False) -> float:
    """``m[key]`` as a finite float within [lo, hi] (a UsageError naming ``where + key``)."""
    if key not in m:
        if default is None:
            raise UsageError(f"{where}{key}: missing")
        return default
    v = m[key]
    if isinstance(v, str):  # (YAML 1.1 reads 6.0e6, without the exponent's sign, as a string)
        try:
            v = float(v)
        except ValueError:
            pass
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise UsageError(f"{where}{key}: expected a finite number, got {v!r}")
    if not lo <= v <= hi or (nonzero and v == 0):
        raise UsageError(f"{where}{key}: {v!r} is outside [{lo:g}, {hi:g}]" + (" or zero" if nonzero else ""))
    return float(v)


def integer(m: Mapping[str, Any], key: str, where: str, *, default: int | None = None,
            lo: int = -2**31, hi: int = 2**31 - 1) -> int:
    """``m[key]`` as an int within [lo, hi]."""
    if key not in m and default is not None:
        return default
    v = m.get(key)
    if isinstance(v, bool) or not isinstance(v, int):
        raise UsageError(f"{where}{key}: expected an integer, got {v!r}" if key in m else f"{where}{key}: missing")
    if not lo <= v <= hi:
        raise UsageError(f"{where}{key}: {v} is outside [{lo}, {hi}]")
    return v


def _pair(m: Mapping[str, Any], key: str, where: str, default: tuple[float, float] | None = None) -> tuple[float, float]:
    if key not in m and default is not None:
        return default
    v = m.get(key)
    if not (isinstance(v, list) and len(v) == 2):
        raise UsageError(f"{where}{key}: expected [low, high], got {v!r}" if key in m else f"{where}{key}: missing")
    lo, hi = (number({key: x}, key, where) for x in v)
    if not lo < hi:
        raise UsageError(f"{where}{key}: low {lo:g} must be below high {hi:g}")
    return lo, hi


def _valve(top: Mapping[str, Any]) -> ValveChannel:
    m = _mapping(top.get("valve"), "valve")
    _known(m, ("counts_per_volt", "null_offset_v", "u_max_v"), "valve.")
    return ValveChannel(counts_per_volt=number(m, "counts_per_volt", "valve.", nonzero=True),
                        null_offset_v=number(m, "null_offset_v", "valve.", default=0.0, lo=-1.0, hi=1.0),
                        u_max_v=number(m, "u_max_v", "valve.", default=VALVE_LIMIT_V, lo=0.1, hi=VALVE_LIMIT_V))


def _analog(top: Mapping[str, Any], name: str) -> AnalogChannel:
    m = _mapping(top.get(name), name)
    w = f"{name}."
    _known(m, ("signal", "counts_per_unit", "span_pa", "range_pa", "offset_pa", "wire_break_ma"), w)
    signal = _str(m, "signal", w)
    if signal not in SIGNAL_RANGES:
        raise UsageError(f"{w}signal: {signal!r} is not one of {', '.join(SIGNAL_RANGES)}")
    return AnalogChannel(name=name, signal=signal,
                         counts_per_unit=number(m, "counts_per_unit", w, lo=1e-9),
                         span_pa=_pair(m, "span_pa", w), range_pa=_pair(m, "range_pa", w),
                         offset_pa=number(m, "offset_pa", w, default=0.0, lo=-1e6, hi=1e6),
                         wire_break_ma=number(m, "wire_break_ma", w, default=WIRE_BREAK_MA, lo=0.0, hi=4.0))


def _encoder(top: Mapping[str, Any]) -> EncoderChannel:
    m = _mapping(top.get("encoder"), "encoder")
    w = "encoder."
    _known(m, ("metres_per_count", "direction", "zero_count", "range_m", "frozen_samples",
               "frozen_voltage_v", "stroke_m", "end_margin_m"), w)
    direction = integer(m, "direction", w, default=1)
    if direction not in (1, -1):
        raise UsageError(f"{w}direction: {direction} is not +1 or -1")
    return EncoderChannel(metres_per_count=number(m, "metres_per_count", w, lo=1e-12, hi=1.0),
                          direction=direction, zero_count=integer(m, "zero_count", w, default=0),
                          range_m=_pair(m, "range_m", w, (-0.3, 0.3)),
                          frozen_samples=integer(m, "frozen_samples", w, default=20, lo=2, hi=100000),
                          frozen_voltage_v=number(m, "frozen_voltage_v", w, default=1.0, lo=0.0, hi=VALVE_LIMIT_V),
                          stroke_m=_pair(m, "stroke_m", w) if "stroke_m" in m else None,
                          end_margin_m=number(m, "end_margin_m", w, default=0.005, lo=0.0, hi=0.1))


# --- writing found values back ---------------------------------------------------------------

def update_device_file(path: str | Path, values: Mapping[tuple[str, ...], Any]) -> None:
    """Set ``values`` (key path -> scalar) in the device file at ``path``, in place.

    Each key's line keeps its indentation and trailing comment; a missing key is added at the end
    of its section (the section must exist). The result is validated before it is written.

    Raises:
        UsageError: a section is missing, or the result is not a valid device file.
    """
    p = Path(path)
    lines = p.read_text().splitlines()
    for keys, value in values.items():
        lines = _set_key(lines, keys, value)
    text = "\n".join(lines) + "\n"
    parse_device(yaml.safe_load(text), path=p)  # (never write a file that does not load)
    p.write_text(text)


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _content(line: str) -> bool:
    return bool(line.strip()) and not line.lstrip().startswith("#")


def _set_key(lines: list[str], keys: tuple[str, ...], value: Any) -> list[str]:
    start, end, indent = 0, len(lines), -1
    for depth, key in enumerate(keys):
        child = next((_indent(lines[i]) for i in range(start, end) if _content(lines[i])), indent + 2)
        found = next((i for i in range(start, end) if _content(lines[i]) and _indent(lines[i]) == child
                      and re.match(rf"^\s*{re.escape(key)}:", lines[i])), None)
        if found is None:
            if depth < len(keys) - 1:
                raise UsageError(f"{'.'.join(keys[:depth + 1])}: missing section in the device file")
            insert = end
            while insert > start and not _content(lines[insert - 1]):
                insert -= 1
            return lines[:insert] + [f"{' ' * max(child, 0)}{key}: {_yaml_scalar(value)}"] + lines[insert:]
        indent = child
        if depth == len(keys) - 1:
            m = re.match(r"^(\s*[\w]+:)\s*([^#]*?)(\s+#.*)?$", lines[found])
            lines = list(lines)
            lines[found] = f"{m.group(1)} {_yaml_scalar(value)}{m.group(3) or ''}"
            return lines
        start = found + 1
        end = next((j for j in range(start, len(lines)) if _content(lines[j]) and _indent(lines[j]) <= indent),
                   len(lines))
    return lines


def _yaml_scalar(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml_scalar(v) for v in value) + "]"
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()
