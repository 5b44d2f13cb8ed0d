"""The Modbus TCP hardware twin: the simulated cylinder behind a real pymodbus server.

:class:`ModbusTwin` serves :class:`pneumatic_sim.plant.Plant` on a TCP port the way a bench's
Modbus I/O module would: the same register map as the device file's ``modbus:`` section, raw
values encoded with the device file's scaling (ADC counts of the 4-20 mA transmitters, a 32-bit
encoder counter that wraps, a signed valve output register), so a driver talking to it goes
through the whole path a bench has. The plant runs on the host's clock: every input read and
every valve write first advances it to the present (steps of at most 5 ms) with the valve
voltage held since the last write, so a read returns the sample of its own instant and
a written voltage holds from its write on, whoever reads and writes and whenever; a client never
paces it, and a busy twin process never loses plant time (the cylinder does not stop when its
I/O module is slow to answer; a gap over ``MAX_CATCH_UP_S`` is skipped and counted as an
overrun). Until the first non-zero valve command the cylinder stays parked at the case's
initial state (where an offline run starts, however long the client took to come up). With
``lockstep=True`` (``--lockstep``) there is no clock:
each input read first advances the plant one period with the valve voltage held, so a client
that writes and reads once per sample sees exactly the sampled plant of the offline simulator,
at whatever pace the machine allows (the identification bench's deterministic path; the period
is ``1 / rate_hz``, 1 ms by default).

Faults (``--fault KIND@TIME[:DURATION]``, TIME in s after the first non-zero valve command,
DURATION in s, default: to the end; or :meth:`ModbusTwin.inject` from Python):

- ``drop``: the server closes every connection and refuses new ones (device gone); the valve
  output goes to 0 V as an I/O module's fieldbus watchdog puts it;
- ``stall``: the next input read is answered DURATION s late (default 0.05 s);
- ``freeze``: the encoder counter stops;
- ``wire_break``: pressure_1's input reads 2 mA (below the 3.6 mA wire-break threshold).

``pneumatic twin modbus --port N [--case 1] [--device FILE] [--fault ...]`` runs one.
"""
from __future__ import annotations

import argparse
import asyncio
import gc
import math
import re
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pneumatic_control.errors import UsageError
from pneumatic_control.plant.devices import DeviceConfig, bundled_device, load_device
from pneumatic_control.plant.modbus import parse_section, s16, u16

#: The device file the twin uses by default (installed with the package's config).
DEFAULT_DEVICE = bundled_device("modbus_twin.yaml")
FAULT_KINDS = ("drop", "stall", "freeze", "wire_break")
#: Raw signal of a broken 4-20 mA loop in the wire_break fault, mA.
BROKEN_MA = 2.0
DEFAULT_STALL_S = 0.05
#: The twin's own sample rate, Hz (its registers' refresh rate).
DEFAULT_RATE_HZ = 1000.0
#: The longest stretch of plant time one read or write catches up, s (an idle twin: a client
#: that comes after minutes sees the cylinder as it settled, not minutes of steps)
MAX_CATCH_UP_S = 1.0
#: The longest plant step of a catch-up, s (the simulated plant node's sample period)
MAX_STEP_S = 0.005
#: s between two advances of an idle twin (no client reading)
IDLE_STEP_S = 0.02


@dataclass
class TwinFault:
    """A fault of the twin: ``kind`` from ``at`` s for ``duration`` s (inf: to the end)."""

    kind: str
    at: float
    duration: float = math.inf


def parse_twin_fault(text: str) -> TwinFault:
    """``KIND@TIME[:DURATION]`` -> TwinFault (UsageError with the reason)."""
    m = re.fullmatch(r"\s*(\w+)@([0-9.eE+-]+)(?::([0-9.eE+-]+))?\s*", text)
    if not m or m.group(1) not in FAULT_KINDS:
        raise UsageError(f"fault {text!r}: expected KIND@TIME[:DURATION], KIND one of {', '.join(FAULT_KINDS)}")
    try:
        at = float(m.group(2))
        dur = float(m.group(3)) if m.group(3) else (DEFAULT_STALL_S if m.group(1) == "stall" else math.inf)
    except ValueError as exc:
        raise UsageError(f"fault {text!r}: TIME and DURATION are numbers of s") from exc
    if not (math.isfinite(at) and at >= 0 and dur > 0):
        raise UsageError(f"fault {text!r}: TIME must be >= 0 s and DURATION > 0 s")
    return TwinFault(m.group(1), at, dur)


class ModbusTwin:
    """The simulated cylinder served over Modbus TCP on ``host:port`` (see the module docstring).

    Args:
        cfg: a ``driver: modbus`` device file (its map and scaling; host/port are the twin's own).
        port: TCP port (0: any free one; :attr:`port` says which after :meth:`start`).
        case: scenario whose plant is simulated. seed: pressure noise seed. rate_hz: 1 / the plant step of a lockstep read, Hz.
        faults: scheduled :class:`TwinFault` s.
    """

    def __init__(self, cfg: DeviceConfig, *, port: int, host: str = "127.0.0.1", case: str = "1",
                 seed: int = 0, rate_hz: float = DEFAULT_RATE_HZ, faults: tuple[TwinFault, ...] = (),
                 lockstep: bool = False) -> None:
        from pneumatic_control.core.scenarios import get_scenario
        from pneumatic_sim.plant import Plant

        if cfg.driver != "modbus":
            raise UsageError(f"the Modbus twin needs a driver: modbus device file, got {cfg.driver}")
        self.cfg, self.section = cfg, parse_section(cfg.section)
        self.host, self.port = host, int(port)
        self.period = 1.0 / rate_hz
        self.lockstep = bool(lockstep)  #: each input read advances the plant one period (no clock)
        self.plant = Plant(get_scenario(case).plant, seed=seed)
        self.meas = self.plant.reset()
        self.lock = threading.Lock()
        self.voltage = 0.0  #: V held from the valve register
        self.samples = 0  #: samples advanced
        self.overruns = 0  #: gaps longer than MAX_CATCH_UP_S between two accesses (skipped)
        self.t_plant: float | None = None  #: monotonic s the plant's state is at
        self.plant_lock = threading.Lock()  #: the plant's state (the server's and the idle thread)
        self.reads = self.writes = 0
        #: (reads served so far, monotonic s) of each valve write that took the valve from
        #: non-zero to 0 V: how many samples a driver took to go safe
        self.zero_writes: list[tuple[int, float]] = []
        self.fault_reads: dict[str, int] = {}  #: fault kind -> reads served when it became visible
        self.faults = list(faults)
        self.started_at: float | None = None  #: monotonic s of the first non-zero valve command
        self.active: dict[str, float] = {}  #: fault kind -> monotonic s it ends
        self.counter_frozen: int | None = None
        self._stop = threading.Event()
        self.loop: asyncio.AbstractEventLoop | None = None
        self.server: Any = None
        self._threads: list[threading.Thread] = []
        self.inputs = self._encode()

    # --- life cycle --------------------------------------------------------------------------

    def start(self) -> "ModbusTwin":
        """Serve and run the clock (threads); returns once the port listens."""
        ready = threading.Event()
        failed: list[BaseException] = []

        def serve() -> None:
            self.loop = asyncio.new_event_loop()
            try:
                self.loop.run_until_complete(self._listen())
            except BaseException as exc:  # noqa: BLE001 - reported to start()
                failed.append(exc)
                ready.set()
                return
            ready.set()
            self.loop.run_forever()

        t = threading.Thread(target=serve, name="modbus-twin-server", daemon=True)
        t.start()
        ready.wait(10.0)
        if failed:
            raise UsageError(f"Modbus twin: cannot listen on {self.host}:{self.port} ({failed[0]})")
        self.t_plant = time.monotonic()
        self._threads = [t]
        if not self.lockstep:
            idle = threading.Thread(target=self._keep_time, name="modbus-twin-time", daemon=True)
            idle.start()
            self._threads.append(idle)
        return self

    def stop(self) -> None:
        self._stop.set()
        if self.loop is not None:
            asyncio.run_coroutine_threadsafe(self._close(), self.loop).result(5.0)
            self.loop.call_soon_threadsafe(self.loop.stop)
        for t in self._threads:
            t.join(5.0)

    def __enter__(self) -> "ModbusTwin":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    async def _listen(self) -> None:
        import logging

        from pymodbus.server import ModbusTcpServer

        logging.getLogger("pymodbus").setLevel(logging.CRITICAL)  # (its debug lines are per frame)
        self.server = ModbusTcpServer(self._device(), address=(self.host, self.port))
        await self.server.serve_forever(background=True)
        if self.port == 0:
            self.port = self.server.transport.sockets[0].getsockname()[1]

    async def _close(self) -> None:
        if self.server is not None:
            await self.server.shutdown()
            self.server = None

    def _device(self) -> Any:
        from pymodbus.simulator import DataType, SimData, SimDevice

        n = max(self.section.inputs["encoder"] + 1, *self.section.inputs.values()) + 1
        return SimDevice(id=0, action=self._action, simdata=(
            [SimData(0, count=16, values=False, datatype=DataType.BITS)],
            [SimData(0, count=16, values=False, datatype=DataType.BITS)],
            [SimData(0, count=self.section.valve_register + 1, values=0, datatype=DataType.REGISTERS)],
            [SimData(0, count=n, values=0, datatype=DataType.REGISTERS)]))

    # --- the server's side ------------------------------------------------------------------

    async def _action(self, fc: int, start: int, address: int, count: int, regs: list[int],
                      values: Any) -> Any:
        if fc == 4:
            stall = self._take_stall()
            if stall:
                await asyncio.sleep(stall)
            if self.lockstep:
                self._advance()
            else:
                self._advance_to(time.monotonic())
            with self.lock:
                self.reads += 1
                for a, v in self.inputs.items():
                    regs[a - start] = v
        elif values is not None and address <= self.section.valve_register < address + len(values):
            v = self.cfg.valve.from_raw(s16(int(values[self.section.valve_register - address])))
            if not self.lockstep:
                self._advance_to(time.monotonic())  # (the old voltage held until now)
            with self.lock:
                self.writes += 1
                if "drop" in self.active:  # (a write that raced the drop: the link is gone, the output safe)
                    return None
                if self.voltage != 0.0 and abs(v) < 1e-9:
                    self.zero_writes.append((self.reads, time.monotonic()))
                self.voltage = max(-self.cfg.valve.u_max_v, min(self.cfg.valve.u_max_v, v))
                if self.started_at is None and abs(v) > 1e-3:
                    self.started_at = time.monotonic()
        return None

    def _take_stall(self) -> float:
        with self.lock:
            end = self.active.pop("stall", None)
        return 0.0 if end is None else min(end - time.monotonic(), 10.0) if math.isfinite(end) else 10.0

    # --- the clock ------------------------------------------------------------------------------

    def _keep_time(self) -> None:
        """Between clients' accesses too (every ``IDLE_STEP_S``): a first read after a pause finds
        the plant close to the present (no long catch-up inside a client's request)."""
        while not self._stop.wait(IDLE_STEP_S):
            self._advance_to(time.monotonic())

    def _advance_to(self, now: float) -> None:
        """Advance the plant to ``now`` (monotonic s) with the valve voltage held, in steps of at
        most :data:`MAX_STEP_S` (the simulated plant node's own sample step)."""
        with self.plant_lock:
            self._advance_locked(now)

    def _advance_locked(self, now: float) -> None:
        if self.started_at is None:  # (parked until the first non-zero valve command)
            self.t_plant = now
            return
        if self.t_plant is None or now <= self.t_plant:
            self.t_plant = now if self.t_plant is None else self.t_plant
            return
        left = now - self.t_plant
        if left > MAX_CATCH_UP_S:
            self.overruns += 1
            left = MAX_CATCH_UP_S
        self.t_plant = now
        while left > 1e-9:
            h = min(left, MAX_STEP_S)
            self._advance(h)
            left -= h

    def _advance(self, dt: float | None = None) -> None:
        """``dt`` s (default one period) of the plant with the valve voltage held; the registers of
        its sample."""
        with self.lock:
            u = self.voltage
        meas = self.plant.step(u, self.period if dt is None else dt)
        self._schedule()
        with self.lock:
            self.meas, self.samples = meas, self.samples + 1
            self.inputs = self._encode()

    def inject(self, kind: str, duration: float = math.inf) -> None:
        """Start fault ``kind`` now for ``duration`` s."""
        if kind not in FAULT_KINDS:
            raise UsageError(f"unknown twin fault {kind!r}; one of {', '.join(FAULT_KINDS)}")
        end = time.monotonic() + duration
        with self.lock:
            self.active[kind] = end
            self.fault_reads[kind] = self.reads
            if kind == "freeze":
                self.counter_frozen = self._counter()
            elif kind == "wire_break":
                self.inputs = self._encode()  # (visible from the next read on)
            elif kind == "drop":  # the module's fieldbus watchdog: outputs safe on a lost connection
                self.voltage = 0.0
        if kind == "drop" and self.loop is not None:
            asyncio.run_coroutine_threadsafe(self._drop(duration), self.loop)
        print(f"twin: fault {kind} for {duration:g} s", file=sys.stderr, flush=True)

    async def _drop(self, duration: float) -> None:
        await self._close()
        if math.isfinite(duration):
            await asyncio.sleep(duration)
            if not self._stop.is_set():
                await self._listen()
                print("twin: listening again", file=sys.stderr, flush=True)

    def _schedule(self) -> None:
        now = time.monotonic()
        with self.lock:
            for kind, end in list(self.active.items()):
                if kind != "stall" and now >= end:
                    del self.active[kind]
                    if kind == "freeze":
                        self.counter_frozen = None
            due = [f for f in self.faults if self.started_at is not None and now - self.started_at >= f.at]
            self.faults = [f for f in self.faults if f not in due]
        for f in due:
            self.inject(f.kind, f.duration)

    def _counter(self) -> int:
        return self.cfg.encoder.to_count(self.meas.position) & 0xFFFFFFFF

    def _encode(self) -> dict[int, int]:
        """The input registers of the newest sample (address -> raw u16)."""
        inp, m = self.section.inputs, self.meas
        counter = self.counter_frozen if self.counter_frozen is not None else self._counter()
        out = {inp["encoder"]: counter & 0xFFFF, inp["encoder"] + 1: counter >> 16}
        values = {"pressure_1": m.pressure_1, "pressure_2": m.pressure_2, "supply_pressure": m.supply_pressure}
        for name, a in inp.items():
            if name == "encoder":
                continue
            ch = self.cfg.pressures[name]
            raw = ch.to_raw(values[name]) if math.isfinite(values[name]) else 0
            if name == "pressure_1" and "wire_break" in self.active:
                raw = u16(int(round(BROKEN_MA * ch.counts_per_unit)) if ch.signal == "current" else 0)
            out[a] = raw
        return out


# --- the CLI: pneumatic twin modbus --------------------------------------------------------------

def register(twin_sub: Any) -> None:
    """Add ``pneumatic twin modbus`` to the ``twin`` subparsers."""
    p = twin_sub.add_parser("modbus", help="the simulated cylinder behind a Modbus TCP server (loopback)",
                            description="The simulated cylinder behind a real pymodbus server: the device file's "
                                        "register map and scaling, faults on demand. Runs until interrupted or "
                                        "--duration s.")
    p.add_argument("--port", type=int, required=True, help="TCP port to listen on (0: any free one)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--case", default="1", help="scenario whose plant is simulated (default 1)")
    p.add_argument("--device", type=Path, default=DEFAULT_DEVICE,
                   help="device file: register map and scaling (default config/devices/modbus_twin.yaml)")
    p.add_argument("--seed", type=int, default=0, help="pressure-noise seed")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ,
                   help=f"with --lockstep: each input read advances the plant 1 / RATE s, Hz (default "
                        f"{DEFAULT_RATE_HZ:g}; without it the plant follows the host's clock)")
    p.add_argument("--lockstep", action="store_true",
                   help="no clock: each input read advances the plant one period (1 / --rate s)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this long, s (0: run until interrupted)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND@TIME[:DURATION]",
                   help=f"inject a fault ({', '.join(FAULT_KINDS)}) TIME s after the first non-zero valve "
                        f"command, for DURATION s (default: to the end; stall: the read's delay, 0.05 s)")
    p.set_defaults(func=run_twin)


def run_twin(args: argparse.Namespace) -> int:
    from pneumatic_control.core.scenarios import SCENARIO_NAMES

    if args.case not in SCENARIO_NAMES:
        raise UsageError(f"--case {args.case!r} is not one of {', '.join(SCENARIO_NAMES)}")
    if not (0 <= args.port <= 65535):
        raise UsageError(f"--port {args.port} is outside 0..65535")
    if not (1.0 <= args.rate <= 2000.0):
        raise UsageError(f"--rate {args.rate} Hz is outside 1..2000 Hz")
    if args.duration < 0:
        raise UsageError(f"--duration {args.duration} s is negative")
    faults = tuple(parse_twin_fault(f) for f in args.fault)
    twin = ModbusTwin(load_device(args.device), port=args.port, host=args.host, case=args.case,
                      seed=args.seed, rate_hz=args.rate, faults=faults, lockstep=args.lockstep)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))  # (stop as on ^C)
    gc.freeze()  # (the start-up's objects out of the collector: a full pass over them is a stall)
    twin.start()
    print(f"twin: case {args.case} on modbus tcp {twin.host}:{twin.port} at {args.rate:g} Hz "
          f"({args.device})", flush=True)
    t0 = time.monotonic()
    try:
        while args.duration <= 0 or time.monotonic() - t0 < args.duration:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        twin.stop()
        print(f"twin: {twin.samples} samples, {twin.reads} reads, {twin.writes} writes, "
              f"{twin.overruns} gaps over {MAX_CATCH_UP_S:g} s skipped", flush=True)
    return 0
