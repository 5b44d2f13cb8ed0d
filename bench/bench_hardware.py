"""The graph on the hardware twins beside the simulated plant, in real time (not a test).

    scripts/isolated .venv/bin/python bench/bench_hardware.py              (10 s per run)
    scripts/isolated .venv/bin/python bench/bench_hardware.py --quick      (a smoke run, 3 s per run)

In one run, on the same machine state, one after the other:

1. the machine itself: a bare Python loop sleeping to absolute 5 ms deadlines (``--baseline`` s,
   no ROS) and the fraction of its wake-ups more than 2.5 ms late;
2. for each layout (four node processes, ``separate``; the composed ``graph_node``,
   ``composed``), case 1 with the BSMC controller in real time on three plants: the simulated
   plant (``backend: sim``), the Modbus TCP twin (``pneumatic twin modbus``, a process of its
   own on loopback) and the serial I/O board twin (``pneumatic twin serial``, a process of its
   own on a pty), the last two through the plant node's ``backend: device`` with a device file
   (the bundled one with the twin's port).

Per row: RMSE (mm, measured position against the reference, as the harness computes it for every
plant), its ratio to the simulated plant's RMSE in the same layout (goal <= 1.25x, PASS/MISS),
the driver's step per sample p50/p99 (ms) and late commands (missed the next tick).

The driver's step is the plant node's own timer around the driver call (``DeviceBackend``: write
the command, read the sample), over the run's last samples (its summary line at the stop). For
the Modbus twin that is two requests over loopback TCP; for the serial board, whose own 200 Hz
clock paces the samples, it also holds the wait for the board's next sample frame (the phase of
the board's clock against the node's timer): time the measurement comes later than the node's
tick, taken from the controller's 5 ms, so it is counted as added latency, not as I/O overhead.

The twins simulate the same plant as the simulated backend (case 1, seed 0) behind their wire
protocols: a ratio near 1 says that the drivers' scaling, quantisation and timing cost little.
A verdict marked ``(loaded)`` comes from a run (its own or the simulated plant's) with more than
1 % of its commands late: on a loaded machine the plant's overload guard holds the valve at 0 V
and the RMSE measures the machine. Exit status 1 when a row misses its goal or did not run.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import re
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Iterator

import yaml

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_loop import sleep_baseline  # noqa: E402
from pneumatic_control.harness import run_graph  # noqa: E402
from pneumatic_control.nodes.env import isolated_env  # noqa: E402
from pneumatic_control.plant.devices import bundled_device  # noqa: E402

LAYOUTS = ("separate", "composed")
PLANTS = ("sim", "modbus", "serial")
RATIO_GOAL = 1.25  #: RMSE on a twin / RMSE on the simulated plant, at most
#: The plant's summary line: the device backend's driver step percentiles (pneumatic_sim/nodes/plant_node.py).
STEP = re.compile(r"device: (\d+) I/O faults, (\d+) reopens, driver step p50 ([\d.na]+) ms, "
                  r"p99 ([\d.na]+) ms over its last (\d+) samples")


def machine() -> dict[str, Any]:
    """CPU model, cores, kernel and Python of this machine."""
    model = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return {"host": platform.node(), "cpu": model, "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version()}


def git_commit() -> str:
    """The worktree's commit, ``(modified)`` when it has uncommitted changes."""
    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (no git)"
    return head + (" (modified)" if dirty else "")


def loadavg() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


# --- the twins, each a process of its own --------------------------------------------------------

def _wait_line(proc: subprocess.Popen, pattern: str, timeout: float) -> re.Match:
    """The first line of ``proc``'s stdout matching ``pattern`` (RuntimeError if it exits first)."""
    deadline = time.monotonic() + timeout
    fd = proc.stdout.fileno()
    os.set_blocking(fd, False)
    buf = ""
    while time.monotonic() < deadline:
        try:
            chunk = os.read(fd, 4096)
        except BlockingIOError:  # (nothing yet)
            chunk = None
        if chunk:
            buf += chunk.decode(errors="replace")
            m = re.search(pattern, buf)
            if m:
                return m
        elif proc.poll() is not None:
            raise RuntimeError(f"the twin exited ({proc.returncode}): {buf}")
        time.sleep(0.02)
    raise RuntimeError(f"the twin did not start within {timeout:g} s: {buf}")


@contextlib.contextmanager
def twin(kind: str, tmp: Path, io_timeout: float, env: dict[str, str], case: str, seed: int) -> Iterator[Path]:
    """Start the ``kind`` twin (scenario ``case``, noise seed ``seed``) as a process; yields its device file (the bundled
    one with the twin's port, and ``io_timeout`` as the driver's own wait for one reply/sample)."""
    data = yaml.safe_load(bundled_device(f"{kind}_twin.yaml").read_text())
    py = sys.executable
    if kind == "modbus":
        cmd = [py, "-m", "pneumatic_control.cli", "twin", "modbus", "--port", "0", "--case", case, "--seed", str(seed),
               "--device", str(bundled_device("modbus_twin.yaml"))]
    else:
        link = tmp / "tty_serial_twin"
        cmd = [py, "-m", "pneumatic_control.plant.serial_twin", "--device", str(bundled_device("serial_twin.yaml")),
               "--pty", str(link), "--case", case, "--seed", str(seed)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        if kind == "modbus":
            m = _wait_line(proc, r"modbus tcp ([\d.]+):(\d+)", 30.0)
            data["modbus"].update(host=m.group(1), port=int(m.group(2)), timeout_s=io_timeout)
        else:
            _wait_line(proc, r"serial twin: .* slave (\S+)", 30.0)
            data["serial"].update(port=str(link), timeout_periods=io_timeout * data["serial"].get("rate_hz", 200.0))
        path = tmp / f"{kind}.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        yield path
    finally:
        if proc.poll() is None:
            proc.send_signal(2)  # SIGINT: the twins stop on Ctrl-C
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


# --- one row -----------------------------------------------------------------------------------

def run_row(a: argparse.Namespace, layout: str, plant: str, tmp: Path) -> dict[str, Any]:
    """One real-time run of case ``a.case`` on ``plant`` in ``layout``; its figures."""
    env = isolated_env()
    with contextlib.ExitStack() as stack:
        params: dict[str, Any] = {}
        if plant != "sim":
            path = stack.enter_context(twin(plant, tmp, a.io_timeout, env, a.case, a.seed))
            params = {"backend": "device", "device_file": str(path), "io_timeout": a.io_timeout}
        res = run_graph(a.case, a.controller, duration=a.duration, seed=a.seed, composed=layout == "composed",
                        params={"plant_node": params} if params else None, start_timeout=90.0)
    t = res.timing
    row = {"layout": layout, "plant": plant, "rmse_m": res.metrics["rmse_m"],
           "late_commands": int(t.get("late_commands", 0)), "commands": int(t.get("timing_rows", 0)),
           "late_fraction": t.get("late_fraction", math.nan), "latency_p50_ms": t.get("latency_p50_ms"),
           "latency_p99_ms": t.get("latency_p99_ms"), "summary": res.plant_summary}
    m = STEP.search(res.plant_summary)
    if plant != "sim":
        if m is None:
            raise RuntimeError(f"no driver step figures in the plant's summary line: {res.plant_summary!r}")
        row.update(io_faults=int(m.group(1)), step_p50_ms=float(m.group(3)), step_p99_ms=float(m.group(4)),
                   step_samples=int(m.group(5)))
    return row


LOADED = 0.01  #: late-command fraction above which a run says more about the machine than the plant


def judge(r: dict[str, Any], sim: dict[str, Any] | None) -> None:
    """Add ``ratio`` (RMSE / the simulated plant's, NaN without it) and ``loaded`` (this run or
    the simulated plant's had more than :data:`LOADED` of its commands late) to row ``r``."""
    ok = sim is not None and "error" not in sim
    r["ratio"] = r["rmse_m"] / sim["rmse_m"] if ok else math.nan
    r["loaded"] = r["late_fraction"] > LOADED or (ok and sim["late_fraction"] > LOADED)


def io_fault_of(error: str) -> str:
    """The plant's ``device I/O fault`` line from the logs a harness error names ('' if none): why
    a run on a twin stopped publishing."""
    m = re.search(r"logs: (\S+?)\)", error)
    if m is None:
        return ""
    for log in sorted(Path(m.group(1)).glob("*.log")):
        with contextlib.suppress(OSError):
            for line in log.read_text(errors="replace").splitlines():
                at = line.find("device I/O fault at sample")
                if at >= 0:
                    return "; the plant: " + line[at:]
    return ""


def fmt_row(r: dict[str, Any]) -> str:
    if "error" in r:
        return f"  {r['layout']:<9} {r['plant']:<7} did not complete: {r['error']}"
    ratio = r["ratio"]
    verdict = " ".join(([] if r["plant"] == "sim" else ["PASS" if ratio <= RATIO_GOAL else "MISS"])
                       + (["(loaded)"] if r["loaded"] else []))
    step = ("driver step p50 {:.3f} ms, p99 {:.3f} ms ({} samples), {} I/O faults".format(
        r["step_p50_ms"], r["step_p99_ms"], r["step_samples"], r["io_faults"]) if r["plant"] != "sim"
        else "driver step -- (no driver)")
    return (f"  {r['layout']:<9} {r['plant']:<7} RMSE {1e3 * r['rmse_m']:8.4f} mm, {ratio:5.3f}x sim {verdict:<13} | "
            f"{step} | late {r['late_commands']}/{r['commands']} ({100 * r['late_fraction']:.2f} %), "
            f"command latency p50 {r['latency_p50_ms']:.3f} ms, p99 {r['latency_p99_ms']:.3f} ms")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                epilog="Run inside scripts/isolated (loopback only). Prints every figure "
                                       "with its unit; exit status 1 when a row misses its goal or did not run.")
    p.add_argument("--duration", type=float, default=10.0, help="s of real time per run (default 10)")
    p.add_argument("--quick", action="store_true", help="a smoke run: 3 s per run, 1 s baseline")
    p.add_argument("--case", default="1", help="scenario (default 1)")
    p.add_argument("--controller", default="bsmc", choices=("bsmc", "pid"), help="controller (default bsmc)")
    p.add_argument("--seed", type=int, default=0, help="noise seed of the simulated plant and the twins (default 0)")
    p.add_argument("--layouts", default="separate,composed", help="comma-separated: separate, composed")
    p.add_argument("--plants", default="sim,modbus,serial",
                   help="comma-separated: sim, modbus, serial (sim is the reference of the ratios)")
    p.add_argument("--io-timeout", type=float, default=0.05, metavar="S",
                   help="s a driver step may take before it is an I/O fault: the plant node's io_timeout, "
                        "the Modbus reply timeout and the serial sample timeout (default 0.05)")
    p.add_argument("--baseline", type=float, default=5.0, metavar="S",
                   help="s of the bare 200 Hz sleep loop (default 5; 0 = skip)")
    p.add_argument("--json", action="store_true", help="also print every figure as JSON")
    a = p.parse_args(argv)
    if a.quick:
        a.duration, a.baseline = 3.0, min(a.baseline, 1.0)
    a.layouts = tuple(x for x in a.layouts.split(",") if x)
    a.plants = tuple(x for x in a.plants.split(",") if x)
    if (not (math.isfinite(a.duration) and a.duration > 0) or not (math.isfinite(a.baseline) and a.baseline >= 0)
            or not (math.isfinite(a.io_timeout) and 0 < a.io_timeout <= 1.0)
            or not a.layouts or set(a.layouts) - set(LAYOUTS) or not a.plants or set(a.plants) - set(PLANTS)):
        p.error(f"--duration must be > 0 s, --baseline >= 0 s, --io-timeout in (0, 1] s, --layouts of "
                f"{', '.join(LAYOUTS)}, --plants of {', '.join(PLANTS)}")
    mach = machine()
    print(f"machine: {mach['host']}: {mach['cpu']}, {mach['cores']} cores (nproc), {mach['platform']}, "
          f"Python {mach['python']}")
    print(f"command: {shlex.join([sys.executable] + sys.argv)}")
    print(f"commit: {git_commit()}")
    print(f"load average before: {loadavg()}")
    base = None
    if a.baseline > 0:
        base = sleep_baseline(a.baseline)
        print(f"bare 200 Hz sleep loop ({a.baseline:g} s, no ROS): wake-up lateness p50 {base['late_p50_ms']:.3f} ms, "
              f"p99 {base['late_p99_ms']:.3f} ms, max {base['late_max_ms']:.3f} ms; {base['over_2_5_ms']} of "
              f"{base['wakeups']} ({100 * base['late_fraction']:.3f} %) > 2.5 ms late", flush=True)
    print(f"case {a.case}, {a.controller}, seed {a.seed}, {a.duration:g} s real time per run; driver timeouts "
          f"{1e3 * a.io_timeout:g} ms; RMSE goal <= {RATIO_GOAL:g}x the simulated plant's in the same layout")
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench_hardware_") as tmp:
        for layout in a.layouts:
            sim = None
            for plant in a.plants:
                try:
                    r = run_row(a, layout, plant, Path(tmp))
                except Exception as exc:  # noqa: BLE001 - reported, the other rows still run
                    r = {"layout": layout, "plant": plant, "error": f"{type(exc).__name__}: {exc}"[:400]
                         + io_fault_of(str(exc))}
                if plant == "sim":
                    sim = r
                if "error" not in r:
                    judge(r, sim)
                print(fmt_row(r), flush=True)
                rows.append(r)
    print(f"load average after: {loadavg()}")
    if any(r.get("loaded") for r in rows):
        print(f"note: (loaded): that run or its simulated plant's had more than {100 * LOADED:g} % of its commands "
              "late, a loaded machine (the plant's overload "
              "guard holds the valve at 0 V while commands come late): its RMSE and ratio say more about the "
              "machine than about the driver")
    judged = [r for r in rows if r["plant"] != "sim"]
    ok = all("error" not in r for r in rows) and all(r.get("ratio", math.inf) <= RATIO_GOAL for r in judged)
    if a.json:
        print(json.dumps({"machine": mach, "command": sys.argv, "commit": git_commit(), "baseline": base,
                          "rows": rows}, indent=2, default=str))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
