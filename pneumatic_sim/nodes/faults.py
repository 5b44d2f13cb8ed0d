"""Fault injection into the simulated plant (pure Python, no rclpy).

A fault is written ``KIND@TIME[:ARG[:ARG]]``: ``TIME`` is s of plant time from the first sample
(a time already past applies at the next sample), the arguments are SI or ms as listed in
:data:`FAULT_KINDS`. ``plant_node`` takes a list of them in its ``faults`` parameter (at start or
while running, separated by ``;`` or spaces) and ``pneumatic run --fault`` passes them on.

:class:`FaultInjector` keeps the schedule and the state of the active faults; the plant node asks
it, sample by sample, which parameter changes to make, whether to publish the measurement and what
the sensors read.
"""
from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass
from typing import Iterable

from pneumatic_msgs_py.samples import Measurement
from pneumatic_sim.errors import PlantError

#: kind -> (argument names with units, what it does). Optional arguments are in brackets.
FAULT_KINDS: dict[str, tuple[str, str]] = {
    "supply_pressure": ("PA", "supply pressure becomes PA (absolute, Pa) from TIME on"),
    "load": ("N", "N is added to the load force (N, + opposes extension) from TIME on"),
    "flow_gain": ("FACTOR", "the valve's flow gain (sonic conductance, paper law's g) becomes FACTOR "
                  "times nominal from TIME on (a clogging filter: < 1)"),
    "encoder_dropout": ("MS", "no measurement is published for MS ms (the plant runs on)"),
    "encoder_freeze": ("MS", "the encoder reads its TIME value for MS ms (0: until cleared)"),
    "pressure_bias": ("PA[:CHAMBER]", "pressure sensor CHAMBER (1, 2; default both) reads PA Pa high"),
    "pressure_fail": ("[CHAMBER]", "pressure sensor CHAMBER (1, 2; default both) reads NaN"),
    "command_delay": ("MS", "each valve command is applied MS ms after it arrives (0: no delay)"),
    "plant_stall": ("MS", "the plant's sample loop blocks for MS ms (its watchdog must not)"),
    "clock_jump": ("S", "the plant's clock jumps by S s (negative: backwards)"),
    "clear": ("", "every fault ends: nominal supply, load, sensors, no delay"),
}

#: Applied faults kept one by one (``FaultInjector.applied``, the diagnostics' list); older ones
#: count only in ``applied_count``.
APPLIED_HISTORY = 10

#: Range of each numeric argument (lo, hi).
_RANGES = {"supply_pressure": (1.2e5, 2.0e7), "load": (-1e4, 1e4), "flow_gain": (0.05, 10.0), "encoder_dropout": (0.0, 3.6e6),
           "encoder_freeze": (0.0, 3.6e6), "pressure_bias": (-1e7, 1e7), "command_delay": (0.0, 1e4),
           "plant_stall": (0.0, 6e4), "clock_jump": (-1e6, 1e6)}


class FaultError(PlantError):
    """A fault specification that cannot be applied (one-line reason)."""


@dataclass(frozen=True)
class Fault:
    """One scheduled fault."""

    kind: str
    at: float  #: s of plant time from the first sample
    value: float = math.nan  #: the numeric argument (unit per kind), NaN if none
    chamber: str = "both"  #: pressure faults: "1", "2" or "both"

    def __str__(self) -> str:
        args = "" if math.isnan(self.value) else f":{self.value:g}"
        if self.kind.startswith("pressure_") and self.chamber != "both":
            args += f":{self.chamber}"
        return f"{self.kind}@{self.at:g}{args}"


def parse_fault(text: str) -> Fault:
    """``KIND@TIME[:ARG[:ARG]]`` -> :class:`Fault`.

    Raises:
        FaultError: unknown kind, bad time or argument, with the accepted forms.
    """
    m = re.fullmatch(r"\s*([a-z_]+)@([^:]+)((?::[^:]*)*)\s*", text)
    if m is None:
        raise FaultError(f"fault {text!r}: expected KIND@TIME[:ARGS] (kinds: {', '.join(FAULT_KINDS)})")
    kind, at_text, rest = m.group(1), m.group(2), m.group(3)
    if kind not in FAULT_KINDS:
        raise FaultError(f"fault {text!r}: unknown kind {kind!r} (kinds: {', '.join(FAULT_KINDS)})")
    at = _number(at_text, text, "TIME")
    if not 0.0 <= at <= 1e6:
        raise FaultError(f"fault {text!r}: TIME must be in [0, 1e6] s, got {at_text}")
    args = [a for a in rest.split(":")[1:]]
    chamber = "both"
    if kind.startswith("pressure_") and args and args[-1] in ("1", "2", "both") and (
            kind == "pressure_fail" or len(args) == 2):
        chamber = args.pop()
    need = 0 if kind in ("pressure_fail", "clear") else 1
    if len(args) != need:
        raise FaultError(f"fault {text!r}: expected {form(kind)}")
    value = math.nan
    if need:
        value = _number(args[0], text, FAULT_KINDS[kind][0].split("[")[0])
        lo, hi = _RANGES[kind]
        if not lo <= value <= hi:
            raise FaultError(f"fault {text!r}: {FAULT_KINDS[kind][0].split('[')[0]} must be in [{lo:g}, {hi:g}]")
    return Fault(kind, at, value, chamber)


def parse_faults(text: str) -> list[Fault]:
    """A list of faults separated by ``;``, ``,`` or whitespace (empty text: none)."""
    return [parse_fault(t) for t in re.split(r"[;,\s]+", text.strip()) if t]


def _number(text: str, spec: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise FaultError(f"fault {spec!r}: {what} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise FaultError(f"fault {spec!r}: {what} must be finite")
    return v


class FaultInjector:
    """The schedule and the state of the faults of one plant.

    Args:
        supply_pressure: nominal supply pressure, Pa.
        load_force: nominal load force, N.
        sonic_conductance, paper_flow_gain: the valve's nominal flow gains (``flow_gain`` faults
            scale them; None: the plant's defaults are not known, a ``flow_gain`` fault is refused).
        rate_hz: sample rate, Hz (durations in ms become samples, rounded up).
    """

    def __init__(self, *, supply_pressure: float, load_force: float, rate_hz: float,
                 sonic_conductance: float | None = None, paper_flow_gain: float | None = None) -> None:
        self.nominal = (float(supply_pressure), float(load_force))
        self.nominal_flow = (sonic_conductance, paper_flow_gain)
        self.rate_hz = float(rate_hz)
        self.pending: list[Fault] = []
        #: (sample, fault) of the last APPLIED_HISTORY applied, in the order applied (bounded)
        self.applied: deque[tuple[int, Fault]] = deque(maxlen=APPLIED_HISTORY)
        self.applied_count = 0  #: faults applied in all
        self._clear()

    def _clear(self) -> None:
        self.supply_pressure, self.load_force = self.nominal
        self.flow_factor = 1.0  #: the valve's flow gain over nominal
        self.dropout_until = -1  #: no measurement published for samples < this
        self.freeze_until: int | None = None  #: encoder frozen for samples < this (None: not)
        self.frozen_position = math.nan
        self.bias = [0.0, 0.0]  #: Pa, per chamber
        self.failed = [False, False]
        self.command_delay_ns = 0

    def schedule(self, faults: Iterable[Fault]) -> None:
        """Replace the faults not applied yet by ``faults``.

        Raises:
            FaultError: a ``flow_gain`` fault for an injector not given the nominal flow gains.
        """
        faults = list(faults)
        if None in self.nominal_flow and any(f.kind == "flow_gain" for f in faults):
            raise FaultError("flow_gain faults need the plant's nominal flow gains")
        self.pending = sorted(faults, key=lambda f: f.at)

    def due(self, k: int) -> list[Fault]:
        """The faults whose time has come at sample ``k`` (applied now, in time order).

        ``plant_stall`` and ``clock_jump`` are returned for the node to carry out; the others
        change this injector's state (and the plant parameters, see :attr:`plant_changes`).
        """
        t = k / self.rate_hz
        now = [f for f in self.pending if f.at <= t + 1e-12]
        if not now:
            return []
        self.pending = [f for f in self.pending if f.at > t + 1e-12]
        for f in now:
            self._apply(k, f)
            self.applied.append((k, f))
            self.applied_count += 1
        return now

    def _samples(self, ms: float) -> int:
        return int(math.ceil(ms * 1e-3 * self.rate_hz - 1e-9))

    def _apply(self, k: int, f: Fault) -> None:
        chambers = (0, 1) if f.chamber == "both" else (int(f.chamber) - 1,)
        if f.kind == "supply_pressure":
            self.supply_pressure = f.value
        elif f.kind == "load":
            self.load_force = self.nominal[1] + f.value
        elif f.kind == "flow_gain":
            self.flow_factor = f.value
        elif f.kind == "encoder_dropout":
            self.dropout_until = k + self._samples(f.value)
        elif f.kind == "encoder_freeze":
            self.freeze_until = k + self._samples(f.value) if f.value > 0 else math.inf
            self.frozen_position = math.nan  # taken from the first frozen sample
        elif f.kind == "pressure_bias":
            for c in chambers:
                self.bias[c] = f.value
        elif f.kind == "pressure_fail":
            for c in chambers:
                self.failed[c] = True
        elif f.kind == "command_delay":
            self.command_delay_ns = int(round(f.value * 1e6))
        elif f.kind == "clear":
            self._clear()

    @property
    def plant_changes(self) -> dict[str, float]:
        """Plant parameters that differ from nominal now (``supply_pressure``, ``load_force``,
        ``sonic_conductance`` and ``paper_flow_gain``)."""
        out = {}
        if self.flow_factor != 1.0:
            out["sonic_conductance"] = self.flow_factor * self.nominal_flow[0]
            out["paper_flow_gain"] = self.flow_factor * self.nominal_flow[1]
        if self.supply_pressure != self.nominal[0]:
            out["supply_pressure"] = self.supply_pressure
        if self.load_force != self.nominal[1]:
            out["load_force"] = self.load_force
        return out

    def publishes(self, k: int) -> bool:
        """Measurement ``k`` is published (no encoder dropout)."""
        return k >= self.dropout_until

    def sense(self, k: int, meas: Measurement) -> Measurement:
        """What the sensors report for sample ``k``, given the true measurement."""
        if self.freeze_until is not None and k < self.freeze_until:
            if math.isnan(self.frozen_position):
                self.frozen_position = meas.position
            meas = meas._replace(position=self.frozen_position)
        elif self.freeze_until is not None:
            self.freeze_until = None
        p = [meas.pressure_1, meas.pressure_2]
        for c in (0, 1):
            p[c] = math.nan if self.failed[c] else p[c] + self.bias[c]
        return meas._replace(pressure_1=p[0], pressure_2=p[1])

    @property
    def active(self) -> bool:
        """Any fault is in effect."""
        return bool(self.plant_changes or self.freeze_until is not None or any(self.bias)
                    or any(self.failed) or self.command_delay_ns)


def form(kind: str) -> str:
    """How a fault of ``kind`` is written (``load@TIME:N``, ``pressure_fail@TIME[:CHAMBER]``)."""
    args = FAULT_KINDS[kind][0]
    return f"{kind}@TIME" + ("" if not args else f"[:{args[1:]}" if args.startswith("[") else f":{args}")


def describe() -> str:
    """The fault kinds as lines ``KIND@TIME:ARGS  what it does`` (for --help and the docs)."""
    rows = [(form(k), d) for k, (_, d) in FAULT_KINDS.items()]
    w = max(len(a) for a, _ in rows)
    return "\n".join(f"  {a:<{w}}  {d}" for a, d in rows)
