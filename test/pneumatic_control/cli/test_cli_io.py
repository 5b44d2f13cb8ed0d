"""``pneumatic io check | jog | home`` against the Modbus TCP twin (a real pymodbus server in this
process on an ephemeral loopback port; the CLI in a subprocess, its stdin a pipe: the dead-man)."""
from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import pytest

from pneumatic_control.cli.main import main
from pneumatic_control.plant.devices import bundled_device, load_device
from pneumatic_control.plant.modbus_twin import ModbusTwin

REPO = Path(__file__).resolve().parents[3]
#: The home test's device file starts this many counts (30 mm) off the twin's mid-stroke.
ZERO_ERROR = 30000


def device_text(port: int, *, zero_shift: int = 0, timeout_s: float = 0.05) -> str:
    """The bundled twin device file (comments and all) on ``port``, a reply timeout of ``timeout_s``."""
    text = bundled_device("modbus_twin.yaml").read_text()
    text = re.sub(r"port: \d+", f"port: {port}", text, count=1)
    text = re.sub(r"timeout_s: [0-9.]+ ", f"timeout_s: {timeout_s:g}  ", text, count=1)
    zero = load_device(bundled_device("modbus_twin.yaml")).encoder.zero_count
    return re.sub(r"zero_count: -?\d+", f"zero_count: {zero + zero_shift}", text, count=1)


@pytest.fixture
def twin() -> Iterator[ModbusTwin]:
    cfg = load_device(bundled_device("modbus_twin.yaml"))
    with ModbusTwin(cfg, port=0) as tw:
        yield tw


@pytest.fixture
def dev(twin: ModbusTwin, tmp_path: Path) -> Path:
    path = tmp_path / "bench.yaml"
    path.write_text(device_text(twin.port))
    return path


def cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "pneumatic_control.cli", "io", *args], cwd=REPO,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, timeout: float = 120) -> tuple[int, str, str]:
    """Wait for the CLI with its stdin still open (closing it is the dead-man); its output."""
    proc.wait(timeout=timeout)
    out, err = proc.stdout.read(), proc.stderr.read()
    for f in (proc.stdin, proc.stdout, proc.stderr):
        if not f.closed:
            f.close()
    return proc.returncode, out, err


def wait_for(cond, timeout: float = 30.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"timeout waiting for {what}"
        time.sleep(0.01)


@pytest.mark.parametrize("action", ["check", "jog", "home"])
def test_help(action: str, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["io", action, "--help"])
    assert exc.value.code == 0 and "DEVICE.yaml" in capsys.readouterr().out


def test_check_prints_si_values_and_passes(twin: ModbusTwin, dev: Path) -> None:
    rc, out, err = finish(cli("check", str(dev), "--samples", "5"))
    assert rc == 0, out + err
    for channel in ("pressure_1", "pressure_2", "supply_pressure", "encoder"):
        assert re.search(rf"^  {channel}\s+OK ", out, re.M), out
    assert re.search(r"pressure_1\s+OK  \d+\.\d{3} mA -> \d+ Pa, range \[50000, 5000000\] Pa", out), out
    assert re.search(r"encoder\s+OK  count -?\d+ -> [+-]\d\.\d{6} m, range \[-0\.26, 0\.26\] m", out), out
    assert len(re.findall(r"sample \d: position [+-]\d\.\d{6} m, p1 \d+ Pa", out)) == 5, out
    assert "all channels within range" in out and twin.voltage == 0.0


def test_check_fails_on_a_wire_break(twin: ModbusTwin, dev: Path) -> None:
    twin.inject("wire_break", 60.0)
    rc, out, err = finish(cli("check", str(dev), "--samples", "3"))
    assert rc == 1, out + err
    assert re.search(r"pressure_1\s+OUT 2\.000 mA -> wire break, range \[50000, 5000000\] Pa: "
                     r"2\.00 mA is below 3\.6 mA", out), out
    assert re.search(r"pressure_2\s+OK ", out) and "out of range: pressure_1" in out, out


@pytest.mark.parametrize("stop", ["end", "stdin", "sigterm", "sighup", "sigtstp"])
def test_jog_leaves_the_valve_safe(twin: ModbusTwin, dev: Path, stop: str) -> None:
    duration = "1.0" if stop == "end" else "10"
    proc = cli("jog", str(dev), "--volts", "1.5", "--duration", duration)
    try:
        started = time.monotonic()
        if stop != "end":  # (the 1 s step: its zero write after 1.5 V is the twin's record below)
            wait_for(lambda: abs(twin.voltage - 1.5) < 1e-6 or proc.poll() is not None, 60, "the jog's 1.5 V")
            assert proc.poll() is None, finish(proc)
            started = time.monotonic()
        if stop == "stdin":
            proc.stdin.close()
        elif stop != "end":
            proc.send_signal(getattr(signal, stop.upper()))
        rc, out, err = finish(proc, 60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 0, out + err
    assert twin.voltage == 0.0 and twin.zero_writes, (twin.voltage, twin.zero_writes)
    why = {"end": "step over", "stdin": "stdin closed"}.get(stop, stop.upper())
    assert re.search(rf"jog: {why} after \d+\.\d{{3}} s: valve at 0 V; position [+-]\d\.\d{{6}} m "
                     rf"\(moved [+-]\d\.\d{{6}} m\)", out), out
    if stop != "end":  # the dead-man ended the 10 s step at once
        assert twin.zero_writes[-1][1] - started < 5.0, twin.zero_writes


def test_home_puts_mid_stroke_at_zero(twin: ModbusTwin, tmp_path: Path) -> None:
    path = tmp_path / "bench.yaml"
    # (a 1 s reply timeout and --still 1 s: the in-process twin's server thread and counter stand
    # still while a loaded machine stalls its thread; 50 ms timed out once under the suite's load)
    path.write_text(device_text(twin.port, zero_shift=ZERO_ERROR, timeout_s=1.0))
    rc, out, err = finish(cli("home", str(path), "--volts", "2.5", "--still", "1.0"), 180)
    assert rc == 0, out + err
    cfg = load_device(path)
    enc = cfg.encoder
    error_m = (enc.zero_count - twin.cfg.encoder.zero_count) * enc.metres_per_count
    assert abs(error_m) < 1e-3, (error_m, out)  # mid-stroke at 0 m within 1 mm (was 30 mm off)
    assert "# count at mid-stroke (pneumatic io home)" in path.read_text()  # (comments kept)
    assert re.search(r"home: stroke 0\.\d{4} m between counts", out) and twin.voltage == 0.0, out
    # the twin's piston seen through the homed file: its own position, in m
    rc, out, err = finish(cli("check", str(path), "--samples", "2"))
    y = float(re.findall(r"position ([+-]\d\.\d{6}) m", out)[-1])
    assert rc == 0 and abs(y - twin.meas.position) < 1e-3, (y, twin.meas.position, out + err)


@pytest.mark.parametrize("edit, args, match", [
    (lambda t: t.replace("  counts_per_volt: 3200.0", ""), ["check"], r"valve\.counts_per_volt: missing"),
    (lambda t: t.replace("signal: current           #", "signal: amps  #"), ["check"],
     r"pressure_1\.signal: 'amps' is not one of current, voltage"),
    (lambda t: t.replace("frozen_samples: 20", "frozen_samples: lots"), ["home"],
     r"encoder\.frozen_samples: expected an integer"),
    (lambda t: t + "  [unclosed", ["check"], r"not YAML"),
    (None, ["check"], r"No such file"),
    (lambda t: t, ["jog", "--volts", "5", "--duration", "1"], r"above the jog limit of \+-2 V \(--force-limit"),
    (lambda t: t, ["jog", "--volts", "nan", "--duration", "1"], r"--volts nan is not a finite"),
    (lambda t: t, ["jog", "--volts", "1", "--duration", "60"], r"--duration 60.0 s is outside"),
    (lambda t: t, ["jog", "--volts", "12", "--duration", "1", "--force-limit"], r"above the device's valve\.u_max_v"),
    (lambda t: t, ["home", "--volts", "8"], r"--volts 8.0 V: \|V\| must be within"),
    (lambda t: t, ["check", "--samples", "0"], r"--samples 0 is outside"),
])
def test_bad_usage_exits_2_with_one_line(tmp_path: Path, capsys, edit, args: list[str], match: str) -> None:
    path = tmp_path / "bench.yaml"
    if edit is not None:
        path.write_text(edit(device_text(1)))  # (no device on port 1: the usage error comes first)
    assert main(["io", args[0], str(path), *args[1:]]) == 2
    err = capsys.readouterr().err
    assert re.search(match, err) and err.count("\n") == 1 and err.startswith("pneumatic io: error:"), err
