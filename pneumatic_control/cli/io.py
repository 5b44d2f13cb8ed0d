"""``pneumatic io``: bring-up of a bench through its device file (check, jog, home).

- ``pneumatic io check DEVICE.yaml``: reads a few samples through the driver with the valve at
  its centre (0 V), prints each sample in SI units and each channel's range check (the signal
  in mA or V, the value, the plausible range of the device file). Exit 1 if a channel is out of
  range or the device fails.
- ``pneumatic io jog DEVICE.yaml --volts V --duration S``: holds the valve at ``V`` V for ``S`` s
  and puts it back to its safe state (0 V) when the step ends, on Ctrl-C, Ctrl-Z, SIGTERM or
  SIGHUP, on any I/O fault, or when stdin closes or cannot be read (the dead-man: ``Ctrl-D`` on
  a terminal, the end of a pipe, a read from the background).
  ``|V|`` above :data:`JOG_LIMIT_V` is refused unless ``--force-limit``.
- ``pneumatic io home DEVICE.yaml``: moves slowly (``--volts``, default :data:`HOME_VOLTS_V`) to
  the retracted end stop until the encoder count stops changing, then to the extended one, and sets
  ``encoder.zero_count`` to the count half-way between them (mid-stroke = 0 m), written into the
  device file in place (its comments and other keys kept). The encoder's range and frozen
  checks are off while homing (the old zero is not trusted); the pressure checks stay on.

Exit status: 0 done; 1 a channel out of range or an I/O fault (the valve left safe); 2 usage
error (bad option, a device file that is missing or wrong: one line naming the key); 130
interrupted (the valve left safe).
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

from pneumatic_control.errors import UsageError
from pneumatic_control.plant.contract import PlantIOError, make_safe
from pneumatic_control.plant.devices import DeviceConfig, load_device, open_device, update_device_file

#: Largest |valve voltage| of ``io jog`` without ``--force-limit``, V.
JOG_LIMIT_V = 2.0
#: Longest ``io jog`` step, s.
JOG_MAX_S = 10.0
#: Valve voltage of ``io home``, V, and its largest value.
HOME_VOLTS_V = 1.5
HOME_LIMIT_V = 3.0
#: ``io home``: the count unchanged this long at an end stop means the piston is there, s.
HOME_STILL_S = 0.25
DEFAULT_PERIOD_S = 0.005


def register(sub: Any) -> None:
    """Add ``pneumatic io`` and its ``check``, ``jog`` and ``home`` subcommands."""
    p = sub.add_parser("io", help="bring-up of a bench: check its channels, jog the valve, home the encoder",
                       description="Bring-up of a bench through its device file: check the channels, jog the "
                                   "valve with a dead-man, home the encoder.")
    io = p.add_subparsers(dest="io", metavar="ACTION", parser_class=type(p))
    io.required = True

    c = io.add_parser("check", help="read a few samples with the valve centred; each channel's range check",
                      description="Reads --samples samples through the driver with the valve at 0 V, prints "
                                  "them in SI units and each channel's range check. Exit 1 if one is out of "
                                  "range or the device fails, 2 on a bad device file.")
    _common(c)
    c.add_argument("--samples", type=int, default=10, help="samples to read (1..1000, default 10)")
    c.set_defaults(func=run_check)

    j = io.add_parser("jog", help="a small valve step with a dead-man (valve safe at the end, ^C, SIGTERM, "
                                  "stdin closed)",
                      description=f"Holds the valve at --volts V for --duration s, then 0 V. The valve goes "
                                  f"to 0 V at once on Ctrl-C, Ctrl-Z, SIGTERM, SIGHUP, an I/O fault or when "
                                  f"stdin closes. "
                                  f"|V| above {JOG_LIMIT_V:g} V needs --force-limit.")
    _common(j)
    j.add_argument("--volts", type=float, required=True, help="valve voltage of the step, V")
    j.add_argument("--duration", type=float, required=True, help=f"length of the step, s (at most {JOG_MAX_S:g})")
    j.add_argument("--force-limit", action="store_true",
                   help=f"allow |V| above {JOG_LIMIT_V:g} V (up to the device's u_max_v)")
    j.set_defaults(func=run_jog)

    h = io.add_parser("home", help="find both end stops at a small voltage; zero_count = mid-stroke, "
                                   "written to the device file",
                      description="Moves to the retracted end stop (-V), then the extended one (+V), at "
                                  "--volts V until the encoder count stops changing; sets encoder.zero_count "
                                  "so that mid-stroke is 0 m and writes it into DEVICE in place (comments kept).")
    _common(h)
    h.add_argument("--volts", type=float, default=HOME_VOLTS_V,
                   help=f"valve voltage of the moves, V (default {HOME_VOLTS_V:g}, at most {HOME_LIMIT_V:g})")
    h.add_argument("--timeout", type=float, default=30.0, help="longest move to one end stop, s (default 30)")
    h.add_argument("--still", type=float, default=HOME_STILL_S,
                   help=f"count unchanged this long = at the end stop, s (default {HOME_STILL_S:g})")
    h.add_argument("--dry-run", action="store_true", help="print the new zero_count, do not write the file")
    h.set_defaults(func=run_home)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("device", type=Path, metavar="DEVICE.yaml", help="the bench's device file")
    p.add_argument("--period", type=float, default=DEFAULT_PERIOD_S,
                   help=f"sample period, s (default {DEFAULT_PERIOD_S:g})")


def _period(args: argparse.Namespace) -> float:
    if not (math.isfinite(args.period) and 1e-4 <= args.period <= 1.0):
        raise UsageError(f"--period {args.period} s is outside [0.0001, 1] s")
    return float(args.period)


class Paced:
    """Steps a driver on a fixed grid of ``period`` s (a caller-paced plant)."""

    def __init__(self, plant: Any, period: float) -> None:
        self.plant, self.period = plant, period
        self.next = time.monotonic()

    def step(self, u: float) -> Any:
        self.next += self.period
        delay = self.next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -self.period:  # (late by more than a period: start the grid over)
            self.next = time.monotonic()
        return self.plant.step(u, self.period)


# --- check ---------------------------------------------------------------------------------

def channel_checks(cfg: DeviceConfig, plant: Any) -> list[tuple[str, str, bool]]:
    """(channel, its value and range in SI units, within range) of the driver's newest raw
    sample (its ``raw`` registers and unwrapped ``position_count``)."""
    raw = getattr(plant, "raw", None) or {}
    out = []
    for name, ch in cfg.pressures.items():
        if name not in raw:
            continue
        pa, why = ch.check(raw[name])
        sig = ch.signal_of(raw[name])
        value = "wire break" if math.isnan(pa) else f"{pa:.0f} Pa"
        text = f"{sig:.3f} {ch.unit} -> {value}, range [{ch.range_pa[0]:.0f}, {ch.range_pa[1]:.0f}] Pa"
        out.append((name, text if why is None else f"{text}: {why.removeprefix(name + ': ')}", why is None))
    count = getattr(plant, "position_count", None)
    if count is not None:
        enc = cfg.encoder
        y = enc.to_m(count)
        out.append(("encoder", f"count {count} -> {y:+.6f} m, range [{enc.range_m[0]:g}, {enc.range_m[1]:g}] m",
                    enc.range_m[0] <= y <= enc.range_m[1]))
    return out


def run_check(args: argparse.Namespace) -> int:
    period = _period(args)
    if not 1 <= args.samples <= 1000:
        raise UsageError(f"--samples {args.samples} is outside 1..1000")
    cfg = load_device(args.device)
    print(f"device {cfg.name} ({cfg.driver}, {args.device}): valve at 0 V, {args.samples} samples "
          f"every {period * 1e3:g} ms")
    plant = open_device(cfg)
    bad: dict[str, str] = {}
    fault: PlantIOError | None = None
    try:
        pace = Paced(plant, period)
        try:
            plant.reset()
        except PlantIOError as exc:
            if exc.reason != "out_of_range":
                raise
        for k in range(args.samples):
            try:
                m = pace.step(0.0)
                print(f"  sample {k}: position {m.position:+.6f} m, p1 {m.pressure_1:.0f} Pa, "
                      f"p2 {m.pressure_2:.0f} Pa, supply {m.supply_pressure:.0f} Pa, valve {m.applied_voltage:.3f} V")
            except PlantIOError as exc:
                if exc.reason != "out_of_range":
                    raise
                print(f"  sample {k}: out of range: {exc.detail}")
            for name, text, ok in channel_checks(cfg, plant):
                if not ok:
                    bad[name] = text
    except PlantIOError as exc:
        fault = exc
    finally:
        close = getattr(plant, "close", None)
        close() if close is not None else make_safe(plant)
    if fault is not None:
        print(f"pneumatic io check: error: I/O fault ({fault.reason}): {fault.detail}; valve at 0 V", file=sys.stderr)
        return 1
    print("channels (the last sample; OUT: out of range in any sample):")
    for name, text, ok in channel_checks(cfg, plant):
        print(f"  {name:16s} {'OK ' if ok and name not in bad else 'OUT'} {bad.get(name, text)}")
    print(f"  {'valve':16s} OK  0.000 V written (raw {cfg.valve.to_raw(0.0)} counts), "
          f"range +-{cfg.valve.u_max_v:g} V, null offset {cfg.valve.null_offset_v:g} V")
    times = sorted(getattr(plant, "io_times", ()) or ())
    if times:
        print(f"I/O time per sample: median {times[len(times) // 2] * 1e3:.2f} ms, max {times[-1] * 1e3:.2f} ms")
    if bad:
        print(f"out of range: {', '.join(bad)}")
        return 1
    print("all channels within range")
    return 0


# --- the dead-man --------------------------------------------------------------------------

#: Signals that end a move at once (the process would otherwise be stopped or killed with the
#: valve open: SIGTSTP is Ctrl-Z, SIGHUP the terminal gone). SIGTTIN is ignored, so a read of a
#: terminal from the background fails (EIO) and trips the dead-man instead of stopping the process.
DEADMAN_SIGNALS = ("SIGTERM", "SIGHUP", "SIGTSTP")


class DeadMan:
    """Set on SIGTERM, SIGHUP, SIGTSTP (Ctrl-Z), or when stdin closes or cannot be read
    (Ctrl-C raises KeyboardInterrupt as usual)."""

    def __init__(self) -> None:
        self.why: str | None = None
        self.event = threading.Event()
        self._old: dict[int, Any] = {}

    def trip(self, why: str) -> None:
        if self.why is None:
            self.why = why
        self.event.set()

    def __enter__(self) -> "DeadMan":
        if threading.current_thread() is threading.main_thread():
            for name in DEADMAN_SIGNALS:
                sig = getattr(signal, name, None)
                if sig is not None:
                    self._old[sig] = signal.signal(sig, lambda *_, n=name: self.trip(n))
            if hasattr(signal, "SIGTTIN"):
                self._old[signal.SIGTTIN] = signal.signal(signal.SIGTTIN, signal.SIG_IGN)
        try:
            fd = sys.stdin.fileno()
        except (AttributeError, OSError, ValueError):
            fd = None
        if fd is None:
            self.trip("no stdin")
        else:
            threading.Thread(target=self._watch, args=(fd,), daemon=True, name="io-deadman").start()
        return self

    def _watch(self, fd: int) -> None:
        try:
            while os.read(fd, 4096):
                pass
        except OSError as exc:
            self.trip(f"stdin unreadable ({exc.strerror or exc})")
        self.trip("stdin closed")

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _hold(pace: Paced, volts: float, until: Callable[[Any], bool], deadman: DeadMan, timeout: float) -> tuple[Any, str]:
    """Step at ``volts`` until ``until(meas)``, the dead-man trips or ``timeout`` s pass."""
    t0 = time.monotonic()
    meas = None
    while True:
        if deadman.event.is_set():
            return meas, deadman.why or "dead-man"
        meas = pace.step(volts)
        if until(meas):
            return meas, "done"
        if time.monotonic() - t0 >= timeout:
            return meas, "timeout"


def run_jog(args: argparse.Namespace) -> int:
    period = _period(args)
    v, dur = args.volts, args.duration
    if not math.isfinite(v):
        raise UsageError(f"--volts {v} is not a finite number of V")
    if abs(v) > JOG_LIMIT_V and not args.force_limit:
        raise UsageError(f"--volts {v:g} V is above the jog limit of +-{JOG_LIMIT_V:g} V (--force-limit to allow)")
    if not (math.isfinite(dur) and 0 < dur <= JOG_MAX_S):
        raise UsageError(f"--duration {dur} s is outside (0, {JOG_MAX_S:g}] s")
    cfg = load_device(args.device)
    if abs(v) > cfg.valve.u_max_v:
        raise UsageError(f"--volts {v:g} V is above the device's valve.u_max_v of {cfg.valve.u_max_v:g} V")
    plant = open_device(cfg)
    status, why, start, meas = 0, "done", None, None
    t0 = time.monotonic()
    try:
        with DeadMan() as deadman:
            start = plant.reset()
            print(f"jog: {v:+.3f} V for {dur:g} s from {start.position:+.6f} m (valve to 0 V on ^C, ^Z, "
                  f"SIGTERM, SIGHUP or stdin closed)", flush=True)
            pace = Paced(plant, period)
            t0 = time.monotonic()
            meas, why = _hold(pace, v, lambda m: time.monotonic() - t0 >= dur, deadman, dur + 1.0)
            if why == "done" or why == "timeout":
                why = "step over"
    except PlantIOError as exc:
        why, status = f"I/O fault ({exc.reason}): {exc.detail}", 1
    except KeyboardInterrupt:
        why, status = "interrupted", 130
    finally:
        make_safe(plant)
        close = getattr(plant, "close", None)
        if close is not None:
            close()
    took = time.monotonic() - t0
    if start is not None and meas is not None:
        print(f"jog: {why} after {took:.3f} s: valve at 0 V; position {meas.position:+.6f} m "
              f"(moved {meas.position - start.position:+.6f} m)")
    else:
        print(f"jog: {why}: valve at 0 V")
    if status == 1:
        print(f"pneumatic io jog: error: {why}; valve at 0 V", file=sys.stderr)
    return status


# --- home ----------------------------------------------------------------------------------

def _homing_config(cfg: DeviceConfig) -> DeviceConfig:
    """``cfg`` with the encoder's range and frozen checks off (the zero is not known yet)."""
    enc = replace(cfg.encoder, range_m=(-1e9, 1e9), frozen_samples=10**9, stroke_m=None)
    return replace(cfg, encoder=enc)


def s32(count: int) -> int:
    """A count as a signed 32-bit value (the counter wraps at 2^32)."""
    return ((int(count) + 2**31) % 2**32) - 2**31


def run_home(args: argparse.Namespace) -> int:
    period = _period(args)
    v = args.volts
    if not (math.isfinite(v) and 0.1 <= abs(v) <= HOME_LIMIT_V):
        raise UsageError(f"--volts {v} V: |V| must be within [0.1, {HOME_LIMIT_V:g}] V")
    if not (math.isfinite(args.timeout) and 0 < args.timeout <= 600):
        raise UsageError(f"--timeout {args.timeout} s is outside (0, 600] s")
    if not (math.isfinite(args.still) and period * 5 <= args.still <= 10):
        raise UsageError(f"--still {args.still} s is outside [{period * 5:g}, 10] s")
    cfg = load_device(args.device)
    enc = cfg.encoder
    still_n = max(5, int(round(args.still / period)))
    plant = open_device(_homing_config(cfg))
    ends: dict[str, int] = {}  #: end stop -> its count
    status, why = 0, ""
    try:
        with DeadMan() as deadman:
            plant.reset()
            pace = Paced(plant, period)
            for end, sign in (("retracted", -1), ("extended", +1)):
                volts = sign * abs(v)
                last: list[int] = [plant.position_count, 0]  # [count, samples unchanged]

                def at_stop(_m: Any) -> bool:
                    c = plant.position_count
                    last[1] = last[1] + 1 if c == last[0] else 0
                    last[0] = c
                    return last[1] >= still_n

                t0 = time.monotonic()
                _meas, why = _hold(pace, volts, at_stop, deadman, args.timeout)
                if why != "done":
                    raise _Stop(f"moving to the {end} end stop: {why} after {time.monotonic() - t0:.2f} s")
                ends[end] = plant.position_count
                print(f"home: {end} end stop at count {ends[end]} ({volts:+.2f} V, {time.monotonic() - t0:.2f} s)",
                      flush=True)
    except _Stop as exc:
        why, status = str(exc), 1
    except PlantIOError as exc:
        why, status = f"I/O fault ({exc.reason}): {exc.detail}", 1
    except KeyboardInterrupt:
        why, status = "interrupted", 130
    finally:
        make_safe(plant)
        close = getattr(plant, "close", None)
        if close is not None:
            close()
    if status:
        print(f"pneumatic io home: error: {why}; valve at 0 V; {args.device} unchanged", file=sys.stderr)
        return status
    lo, hi = sorted((ends["retracted"], ends["extended"]))
    stroke = (hi - lo) * enc.metres_per_count
    if stroke <= 0:
        print(f"pneumatic io home: error: both end stops at count {lo}: the piston did not move "
              f"(supply pressure? valve wiring?); {args.device} unchanged", file=sys.stderr)
        return 1
    zero = s32((lo + hi) // 2)
    print(f"home: stroke {stroke:.4f} m between counts {lo} and {hi}; valve at 0 V")
    if enc.stroke_m is not None:
        expected = enc.stroke_m[1] - enc.stroke_m[0]
        print(f"home: encoder.stroke_m gives {expected:.4f} m ({(stroke - expected) * 1e3:+.1f} mm measured)")
    print(f"home: encoder.zero_count {enc.zero_count} -> {zero} (mid-stroke = 0 m)")
    if args.dry_run:
        print(f"home: --dry-run: {args.device} unchanged")
    else:
        update_device_file(args.device, {("encoder", "zero_count"): zero})
        print(f"home: written to {args.device}")
    return 0


class _Stop(Exception):
    """A move of ``io home`` that did not end at a stop."""
