#!/usr/bin/env python3
"""Identification through the Modbus TCP driver against the offline identification, same plant.

Runs case ``ident`` (the PID excitation) through :class:`~pneumatic_control.plant.modbus.ModbusPlant`
against the lockstep Modbus twin (a pymodbus server on a loopback port; raw registers, ADC
counts, a wrapping 32-bit encoder counter: the whole driver path), identifies from the record,
and compares each identified parameter with the identification of the offline simulator's run of
the same plant (``pneumatic simulate --case ident``'s data). Prints one line per parameter and a
one-line figure (the largest difference, %) with the machine, the command and the commit.

Usage: python bench/bench_ident_twin.py [--seed N]
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pneumatic_control.core.identify import IDENTIFIED_UNITS, IdentData, IdentResult, identify  # noqa: E402
from pneumatic_control.core.model import DesignModel  # noqa: E402
from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_control.core.simulate import simulate  # noqa: E402
from pneumatic_control.plant.devices import bundled_device, load_device  # noqa: E402
from pneumatic_control.plant.excitation import run_excitation  # noqa: E402
from pneumatic_control.plant.modbus import open_device  # noqa: E402
from pneumatic_control.plant.modbus_twin import ModbusTwin  # noqa: E402

#: Reply timeout of the driver in this run, s (the lockstep twin steps its plant inside a read).
REPLY_TIMEOUT_S = 1.0


def offline(seed: int = 0) -> IdentResult:
    """The offline identification: the simulator's case-ident run of the case's plant."""
    sc = get_scenario("ident")
    r = simulate(sc, "pid", plant=sc.plant, model=DesignModel(sc.plant), seed=seed)
    return identify(IdentData(sc.dt, r["position"], r["pressure_1"], r["pressure_2"], r["voltage"]), sc.plant)


def through_twin(seed: int = 0) -> tuple[IdentResult, dict]:
    """Case ident through the Modbus driver against the lockstep twin; the fit and run facts."""
    sc = get_scenario("ident")
    cfg = load_device(bundled_device("modbus_twin.yaml"))
    with ModbusTwin(cfg, port=0, case="ident", seed=seed, rate_hz=1.0 / sc.dt, lockstep=True) as twin:
        dev = cfg.with_section(dict(cfg.section, port=twin.port, timeout_s=REPLY_TIMEOUT_S))
        plant = open_device(dev)
        t0 = time.perf_counter()
        try:
            data = run_excitation(plant, sc)
        finally:
            plant.close()
        wall = time.perf_counter() - t0
        facts = {"samples": len(data), "wall_s": wall, "reads": twin.reads, "writes": twin.writes}
    return identify(data, sc.plant), facts


def differences(twin: IdentResult, ref: IdentResult) -> dict[str, tuple[float, float, float]]:
    """name -> (twin value, offline value, difference %) of each parameter both adopted. The load
    force (about 0 N in case ident) is compared relative to the Coulomb friction (the force
    scale of the fit)."""
    out = {}
    for name in IDENTIFIED_UNITS:
        a, b = twin.estimates.get(name), ref.estimates.get(name)
        if a is None or b is None or not (a.adopted and b.adopted):
            continue
        scale = abs(ref.estimates["coulomb_friction"].value) if name == "load_force" else abs(b.value)
        out[name] = (a.value, b.value, 100.0 * abs(a.value - b.value) / scale)
    return out


def commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0, help="pressure-noise seed of both runs")
    args = ap.parse_args()
    ref = offline(args.seed)
    res, facts = through_twin(args.seed)
    diffs = differences(res, ref)
    for name, (a, b, d) in diffs.items():
        unit = IDENTIFIED_UNITS[name]
        print(f"  {name:18s} twin {a:.6g} {unit}, offline {b:.6g} {unit}: {d:.2f} %")
    worst = max(diffs.items(), key=lambda kv: kv[1][2])
    print(f"identification through the Modbus twin vs offline, case ident: {len(diffs)} parameters, "
          f"largest difference {worst[1][2]:.2f} % ({worst[0]}); {facts['samples']} samples in "
          f"{facts['wall_s']:.1f} s wall; machine {platform.node()} ({os.cpu_count()} cores, "
          f"{platform.machine()}); command python bench/bench_ident_twin.py --seed {args.seed}; commit {commit()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
