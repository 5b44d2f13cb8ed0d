"""The serial twin: the simulated cylinder behind the board's frame protocol, on a pty pair.

``pneumatic twin serial --device config/devices/serial_twin.yaml --pty /tmp/pneumatic_serial``
opens a pseudo-terminal pair (``os.openpty``), prints the slave's path (and links ``--pty`` to
it), and then behaves as the microcontroller board of :mod:`.serial_frame` (and the reference
firmware) does: at each tick of its own 200 Hz clock it samples the cylinder, applies the newest
valid command received since the last tick to the valve, holds it for the period ahead
(:class:`pneumatic_sim.plant.Plant` of the chosen case integrates the period) and sends the
sample frame. A command computed from frame n therefore drives the valve from tick n + 1: one
period of delay, as on the board. A twin thread that falls a few periods behind its clock catches
up period by period (the frames go out in a burst, as from a board whose link stalled); behind
by more than :data:`MAX_LATE_PERIODS` periods it starts its grid over (an overrun: the simulated
cylinder then loses that time, which a real one would not). Codes on the wire are made with the device file's channel scaling
(:mod:`pneumatic_control.plant.devices`), so :func:`.serial_link.open_device` on the slave reads the simulated cylinder in SI units.

Until the host's first enabling command the cylinder stays parked at the case's initial state
(the state an offline run starts from: a dry run through the twin starts where the simulated
plant does, however long the host took to come up); from then on it moves.

Like the firmware, the twin centres the valve (0 V, ``STATUS_SAFE``) when a command says
``CMD_SAFE``, before the first ``CMD_ENABLE``, and when no valid command came for
:data:`~.serial_frame.WATCHDOG_PERIODS` periods (``STATUS_CMD_TIMEOUT``).

Faults (:data:`FAULTS`; :meth:`SerialTwin.inject` or ``--fault KIND@START[+DURATION]``):
``unplug`` closes the pty (the driver's next read fails: device_gone), ``stall`` sends nothing
while the cylinder keeps moving (timeout), ``crc`` corrupts the CRC of every frame (crc),
``freeze`` holds the encoder count (frozen_encoder while the valve is open), ``wire_break_1``,
``wire_break_2``, ``wire_break_supply`` put 0 mA on that pressure channel (out_of_range).
"""
from __future__ import annotations

import argparse
import gc
import math
import os
import sys
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pneumatic_control.errors import UsageError
from pneumatic_control.plant import serial_frame as sf
from pneumatic_control.plant.devices import DeviceConfig
from pneumatic_control.plant.serial_link import check_device, read_device_file, wrap32

#: The faults the twin injects.
FAULTS = ("unplug", "stall", "crc", "freeze", "wire_break_1", "wire_break_2", "wire_break_supply")
#: Entries kept of each event history (safe_ticks, commands_at, valve_changes): 60 s at 200 Hz
HISTORY = 12000
#: Behind its clock by more than this many periods, the twin restarts its grid (counted as an
#: overrun); less, it catches up period by period. (A longer catch-up, tried with 200 periods,
#: starved a test's own loop in the same process under load: its frames came in bursts that held
#: the interpreter, the commands came late and the plant node held the valve for good.)
MAX_LATE_PERIODS = 5


@dataclass(frozen=True)
class ScheduledFault:
    """A fault from ``--fault KIND@START[+DURATION]``: s after the twin starts, s long (inf: for good)."""

    kind: str
    start: float
    duration: float = math.inf

    @classmethod
    def parse(cls, text: str) -> "ScheduledFault":
        """``crc@2+0.05`` -> crc at 2 s for 0.05 s; ``unplug@3`` -> unplugged at 3 s.

        Raises:
            UsageError: malformed, unknown kind, negative or non-finite times.
        """
        kind, at, rest = text.partition("@")
        if not at or kind not in FAULTS:
            raise UsageError(f"--fault {text!r}: expected KIND@START[+DURATION], KIND one of {', '.join(FAULTS)}")
        start, _, dur = rest.partition("+")
        try:
            t0 = float(start)
            d = float(dur) if dur else math.inf
        except ValueError:
            raise UsageError(f"--fault {text!r}: START and DURATION are seconds") from None
        if not (math.isfinite(t0) and t0 >= 0 and d > 0 and not math.isnan(d)):
            raise UsageError(f"--fault {text!r}: START must be >= 0 s and DURATION > 0 s")
        return cls(kind, t0, d)


class SerialTwin:
    """The simulated board on a pty (see the module docstring).

    Args:
        cfg: the device file (its channels' scaling and the ``serial:`` section's rate).
        case: scenario whose plant is simulated (``1``..``4``, ``sim``, ``ident``).
        seed: pressure-noise seed.
        schedule: faults to inject at given times.
        link: a symlink to make (and keep) pointing at the pty's slave; removed by :meth:`stop`.

    Raises:
        UsageError: ``link`` exists and is not a symlink.

    Attributes:
        slave_path: the path the driver opens.
        sent: sample frames sent; commands: valid command frames received; overruns: grid restarts.
        fault_ticks: kind -> the tick (period number) a fault was injected at; its first affected
            frame is the next one.
        safe_ticks: the ticks at which a command frame with CMD_SAFE arrived.
        commands_at: (tick, valve code) of every other command frame (one per host sample).
        valve_code: the valve code held over the newest period (0: safe).
        sample: the measurement (true, not quantised) of the newest frame.
        valve_changes: (tick, code) each time the held valve code changed. (The three histories
            keep their newest :data:`HISTORY` entries.)
    """

    def __init__(self, cfg: DeviceConfig, *, case: str = "1", seed: int = 0,
                 schedule: tuple[ScheduledFault, ...] = (), link: Path | None = None) -> None:
        from pneumatic_control.core.scenarios import get_scenario
        from pneumatic_sim.plant import Plant

        self.cfg = cfg
        self.section = check_device(cfg)
        self.period = self.section.period
        self.plant = Plant(get_scenario(case).plant, seed=seed)
        self.plant.step(0.0, self.period)  # compile the kernel before the clock starts
        self.meas = self.plant.reset()  #: the cylinder's state at the coming tick
        self.sample = self.meas  #: the measurement the newest frame carried
        self.link = link
        if link is not None and link.exists() and not link.is_symlink():
            raise UsageError(f"--pty {link}: exists and is not a symlink; choose another path")
        self._dec: sf.FrameDecoder[sf.CommandFrame] = sf.FrameDecoder(sf.COMMAND)
        self.unplugged = True
        self._plug()
        self._cmd: sf.CommandFrame | None = None
        self._cmd_age = 0
        self._enabled = False
        self.running = False  #: the cylinder moves (since the host's first enabling command)
        self._seq = 0
        self._tick = 0
        self._faults: dict[str, int] = {}  # kind -> last tick it is active on
        self._frozen_count: int | None = None
        self._schedule = sorted(schedule, key=lambda f: f.start)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sent = 0
        self.commands = 0
        self.overruns = 0
        self.write_drops = 0
        self.valve_code = 0  #: the valve code held over the newest period
        self.valve_changes: deque[tuple[int, int]] = deque(maxlen=HISTORY)
        self.fault_ticks: dict[str, int] = {}
        self.safe_ticks: deque[int] = deque(maxlen=HISTORY)
        self.commands_at: deque[tuple[int, int]] = deque(maxlen=HISTORY)

    # --- control --------------------------------------------------------------------------
    def start(self) -> "SerialTwin":
        """Start the 200 Hz clock in a thread."""
        self._thread = threading.Thread(target=self._run, name="serial-twin", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the clock and close the pty."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._unplug()
        if self.link is not None and self.link.is_symlink():
            self.link.unlink()

    def replug(self) -> None:
        """A new pty after ``unplug`` (the board plugged in again; ``link`` follows it)."""
        with self._lock:
            self._plug()

    def _plug(self) -> None:
        if not self.unplugged:
            return
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line editing: bytes pass unchanged
        os.set_blocking(self._master, False)
        self.slave_path = os.ttyname(self._slave)
        self._dec.reset()
        if self.link is not None:
            if self.link.is_symlink():
                self.link.unlink()
            self.link.symlink_to(self.slave_path)
        self.unplugged = False

    def __enter__(self) -> "SerialTwin":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def inject(self, kind: str, duration: float = math.inf) -> None:
        """Start fault ``kind`` (:data:`FAULTS`) now, for ``duration`` s (inf: until :meth:`clear`).

        Raises:
            ValueError: unknown kind or ``duration <= 0``.
        """
        if kind not in FAULTS:
            raise ValueError(f"unknown fault {kind!r}; one of {', '.join(FAULTS)}")
        if not duration > 0:
            raise ValueError(f"fault duration must be > 0 s, got {duration}")
        with self._lock:
            ticks = math.ceil(duration / self.period) if math.isfinite(duration) else 1 << 62
            self._faults[kind] = self._tick + ticks
            self.fault_ticks[kind] = self._tick
            if kind == "freeze":
                self._frozen_count = None
        if kind == "unplug":
            self._unplug()

    def clear(self) -> None:
        """End every fault (an unplugged pty stays closed)."""
        with self._lock:
            self._faults.clear()

    @property
    def position(self) -> float:
        """The simulated piston position, m (true, not quantised)."""
        return self.plant.state[0]

    # --- the clock ------------------------------------------------------------------------
    def _run(self) -> None:
        grid = time.monotonic()
        while not self._stop.is_set():
            grid += self.period
            late = time.monotonic() - grid
            if late < 0:
                self._stop.wait(-late)
            elif late > MAX_LATE_PERIODS * self.period:
                self.overruns += 1
                grid = time.monotonic()
            self._period()

    def _active(self, kind: str) -> bool:
        return self._faults.get(kind, -1) >= self._tick

    def _period(self) -> None:
        with self._lock:
            self._tick += 1
            t = self._tick * self.period
            while self._schedule and self._schedule[0].start <= t:
                f = self._schedule.pop(0)
                self._faults[f.kind] = self._tick + (math.ceil(f.duration / self.period)
                                                     if math.isfinite(f.duration) else 1 << 62)
                self.fault_ticks[f.kind] = self._tick - 1
                if f.kind == "unplug":
                    self._unplug()
            code, status = self._valve()
            if code != self.valve_code:
                self.valve_changes.append((self._tick, code))
            self.valve_code = code
            frame = self._frame(self.meas, code, status)  # sampled now, then the period ahead
            self.sample = self.meas
            self.running = self.running or self._enabled
            if self.running:  # (parked at the case's initial state until the host first enables)
                self.meas = self.plant.step(self.cfg.valve.from_raw(code), self.period)
        self._write(frame)

    def _valve(self) -> tuple[int, int]:
        """Drain the commands; (valve code held this period, status bits)."""
        self._read_commands()
        self._cmd_age += 1
        cmd = self._cmd
        if cmd is not None and cmd.flags & sf.CMD_SAFE:
            self._enabled = False
        elif cmd is not None and cmd.flags & sf.CMD_ENABLE:
            self._enabled = True
        if self._cmd_age > sf.WATCHDOG_PERIODS:
            return 0, sf.STATUS_SAFE | (sf.STATUS_CMD_TIMEOUT if self._enabled else 0)
        if not self._enabled or cmd is None:
            return 0, sf.STATUS_SAFE
        return cmd.valve, sf.STATUS_ENABLED

    def _read_commands(self) -> None:
        while not self.unplugged:
            try:
                data = os.read(self._master, 4096)
            except (BlockingIOError, OSError):
                return
            if not data:
                return
            for c in self._dec.feed(data):
                self._cmd, self._cmd_age = c, 0
                self.commands += 1
                if c.flags & sf.CMD_SAFE:
                    self.safe_ticks.append(self._tick)
                else:
                    self.commands_at.append((self._tick, c.valve))

    def _frame(self, m: Any, code: int, status: int) -> bytes | None:
        count = wrap32(self.cfg.encoder.to_count(m.position))
        if self._active("freeze"):
            if self._frozen_count is None:
                self._frozen_count = count
            count = self._frozen_count
        else:
            self._frozen_count = None

        def adc(name: str, pa: float, fault: str) -> int:
            channel = self.cfg.pressures.get(name)
            if channel is None:
                return 0
            return 0 if self._active(fault) else channel.to_raw(pa)

        frame = sf.encode_sample(sf.SampleFrame(
            seq=self._seq, encoder=count,
            adc_p1=adc("pressure_1", m.pressure_1, "wire_break_1"),
            adc_p2=adc("pressure_2", m.pressure_2, "wire_break_2"),
            adc_supply=adc("supply_pressure", m.supply_pressure, "wire_break_supply"),
            valve=code, status=status))
        self._seq = (self._seq + 1) % sf.SEQ_MODULO
        if self._active("stall"):
            return None
        if self._active("crc"):
            frame = frame[:-1] + bytes([frame[-1] ^ 0xFF])
        return frame

    def _write(self, frame: bytes | None) -> None:
        if frame is None or self.unplugged:
            return
        try:
            os.write(self._master, frame)
            self.sent += 1
        except BlockingIOError:  # nobody reads the slave: the pty's buffer is full
            self.write_drops += 1
        except OSError:
            self.write_drops += 1

    def _unplug(self) -> None:
        if self.unplugged:
            return
        self.unplugged = True
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


# --- CLI: pneumatic twin serial ----------------------------------------------------------------
def register(twin_subparsers: Any) -> None:
    """Add ``serial`` to ``pneumatic twin``'s subcommands."""
    from pneumatic_control.core.scenarios import SCENARIO_NAMES

    p = twin_subparsers.add_parser(
        "serial", help="the simulated cylinder behind the microcontroller frame protocol, on a pty",
        description="Simulate the serial I/O board (docs/hardware/serial.md): open a pty pair, print "
                    "the slave's path, send a sample frame every period (200 Hz) and apply the "
                    "commands received. Stop with Ctrl-C.")
    p.add_argument("--device", required=True, type=Path,
                   help="device file (driver: serial) whose channels scale the codes "
                        "(config/devices/serial_twin.yaml)")
    p.add_argument("--pty", metavar="LINK", type=Path, default=None,
                   help="also make LINK a symlink to the pty's slave (a stable port for the device file)")
    p.add_argument("--case", default="1", choices=SCENARIO_NAMES, help="scenario whose plant is simulated")
    p.add_argument("--seed", type=int, default=0, help="pressure-noise seed")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many s (0: until Ctrl-C)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND@START[+DURATION]",
                   help=f"inject a fault at START s for DURATION s (default: for good); KIND: {', '.join(FAULTS)}")
    p.set_defaults(func=run_cli)


def run_cli(args: argparse.Namespace) -> int:
    """``pneumatic twin serial``: run the twin until Ctrl-C or ``--duration``."""
    if not (math.isfinite(args.duration) and args.duration >= 0):
        raise UsageError(f"--duration must be >= 0 s, got {args.duration}")
    schedule = tuple(ScheduledFault.parse(f) for f in args.fault)
    cfg = read_device_file(args.device)
    link: Path | None = args.pty
    twin = SerialTwin(cfg, case=args.case, seed=args.seed, schedule=schedule, link=link)
    print(f"serial twin: case {args.case}, {twin.section.rate_hz:g} Hz, slave {twin.slave_path}"
          + (f" (linked from {link})" if link else ""), flush=True)
    t0 = time.monotonic()
    gc.freeze()  # (the start-up's objects out of the collector: a full collection of them held the
    try:  # frame thread for over 50 ms, 5 s into each run, and the host timed out)
        with twin:
            while args.duration == 0 or time.monotonic() - t0 < args.duration:
                time.sleep(min(5.0, args.duration or 5.0))
                print(f"serial twin: {time.monotonic() - t0:.0f} s, {twin.sent} samples sent, "
                      f"{twin.commands} commands, {twin.overruns} clock overruns", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        twin.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m pneumatic_control.plant.serial_twin [options]``: the same as
    ``pneumatic twin serial [options]``."""
    from pneumatic_control.errors import PneumaticError, report

    parser = argparse.ArgumentParser(prog="pneumatic twin")
    register(parser.add_subparsers(dest="twin", required=True))
    args = parser.parse_args(["serial", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except PneumaticError as exc:
        return report("pneumatic twin serial", exc)


if __name__ == "__main__":
    sys.exit(main())
