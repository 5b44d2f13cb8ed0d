#!/usr/bin/env python3
"""Offline simulator speed: one 20 s run vs real time, a 1,000-parameter-set batch, and the same
plant under scipy.integrate.solve_ivp.

The batch's plants differ from the scenario's; it is timed with the design model nominal (the
scenario's plant, so each run is a mismatch run) and its RMSE is printed both that way and with the
design model matched to each plant (`pneumatic robustness` is the mismatch study proper).

Usage: python bench/bench_sim.py [--case 1] [--batch 1000] [--repeats 7] [--ivp-seconds 20]

Prints figures with the machine and the command; asserts nothing (not a test).
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_control.core.simulate import MATCHED, simulate, simulate_batch  # noqa: E402
from pneumatic_sim import dynamics as dyn  # noqa: E402
from pneumatic_sim.plant import DEFAULT_SUBSTEPS  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", default="1")
    ap.add_argument("--controller", default="bsmc", choices=("bsmc", "pid"))
    ap.add_argument("--batch", type=int, default=1000, help="parameter sets in the batch (default 1000)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--ivp-seconds", type=float, default=20.0, help="simulated seconds for solve_ivp")
    args = ap.parse_args()
    sc = get_scenario(args.case)
    print(f"command: python {' '.join(sys.argv)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"{platform.platform()}, load average {os.getloadavg()[0]:.2f} (1 min) at the start")
    print(f"scenario: case {sc.name} ({sc.title}), {sc.duration:g} s at {1 / sc.dt:g} Hz, "
          f"{DEFAULT_SUBSTEPS} RK4 sub-steps per sample")

    t0 = time.perf_counter()
    simulate(sc, args.controller)
    print(f"first call (numba compile or cache load): {time.perf_counter() - t0:.2f} s")
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        res = simulate(sc, args.controller)
        times.append(time.perf_counter() - t0)
    best, med = min(times), float(np.median(times))
    print(f"single run: best {best * 1e3:.1f} ms, median {med * 1e3:.1f} ms for {sc.duration:g} s simulated "
          f"-> {sc.duration / best:.0f}x (best) / {sc.duration / med:.0f}x (median) faster than real time "
          f"(target >= 1000x)")

    rng = np.random.default_rng(0)
    p = sc.plant
    plants = []
    for _ in range(args.batch):
        f = rng.uniform(0.5, 1.5)  # friction scale (Coulomb and static together)
        plants.append(p.replace(mass=p.mass * rng.uniform(0.8, 1.2),
                                supply_pressure=p.supply_pressure * rng.uniform(0.8, 1.2),
                                coulomb_friction=p.coulomb_friction * f, static_friction=p.static_friction * f,
                                load_force=p.load_force * rng.uniform(0.0, 2.0)))
    simulate_batch(sc, args.controller, plants=plants[:4])
    t0 = time.perf_counter()
    nominal = simulate_batch(sc, args.controller, plants=plants)  # design model: case's plant
    tb = time.perf_counter() - t0
    matched = simulate_batch(sc, args.controller, plants=plants, models=MATCHED)
    import numba

    print(f"batch: {args.batch} plants (mass and supply x0.8-1.2, Coulomb/static friction x0.5-1.5, "
          f"load x0-2 of case {sc.name}'s, drawn with seed 0) x {sc.duration:g} s in {tb:.2f} s on "
          f"{numba.get_num_threads()} threads (target < 10 s)")
    for label, out in (("design model nominal (case's plant; each run a mismatch)", nominal),
                       ("design model matched to each plant", matched)):
        r = out["rmse_m"] * 1e3
        print(f"  RMSE, {label}: median {np.median(r):.3f} mm, p95 {np.percentile(r, 95):.3f} mm, "
              f"max {np.max(r):.3f} mm")

    # The same plant, the same held command sequence, under solve_ivp (RK45, one call per sample).
    from scipy.integrate import solve_ivp

    n = int(round(args.ivp_seconds / sc.dt))
    u = res["voltage"][:n]
    P = sc.plant.to_array()
    dx = np.zeros(dyn.N_STATES)

    def rhs(t, x, uk):
        dyn.dynamics(t, x, uk, P, dx)
        return dx.copy()

    x = np.array([sc.plant.initial_position, 0.0, *dyn.equilibrium_pressures(P, sc.plant.initial_position), 0.0, 0.0])
    scale = np.array([1e-3, 1e-2, 1e5, 1e5, 1.0, 1e3])
    ys = np.empty(n)
    t0 = time.perf_counter()
    nfev = 0
    for k in range(n):
        sol = solve_ivp(rhs, (k * sc.dt, (k + 1) * sc.dt), x, args=(u[k],), method="RK45",
                        rtol=1e-6, atol=1e-6 * scale)
        nfev += sol.nfev
        x = sol.y[:, -1].copy()
        dyn.project(x, P)
        ys[k] = x[0]
    tivp = time.perf_counter() - t0
    xr = np.array([sc.plant.initial_position, 0.0, *dyn.equilibrium_pressures(P, sc.plant.initial_position), 0.0, 0.0])
    work = np.zeros((6, dyn.N_STATES))
    yr = np.empty(n)
    t0 = time.perf_counter()
    for k in range(n):
        dyn.rk4_sample(k * sc.dt, xr, u[k], sc.dt, DEFAULT_SUBSTEPS, P, work)
        yr[k] = xr[0]
    trk = time.perf_counter() - t0
    print(f"solve_ivp (RK45, rtol 1e-6, per-sample zero-order hold, {nfev} evaluations): {tivp:.2f} s for "
          f"{args.ivp_seconds:g} s simulated; the project's RK4 on the same held commands from Python: "
          f"{trk * 1e3:.1f} ms -> ratio {tivp / trk:.0f}x; compiled closed loop incl. ESO and controller: "
          f"{best * args.ivp_seconds / sc.duration * 1e3:.1f} ms -> ratio {tivp / (best * args.ivp_seconds / sc.duration):.0f}x; "
          f"max |y_rk4 - y_ivp| = {np.max(np.abs(yr - ys)) * 1e3:.3f} mm (open loop, stick-slip events "
          f"included)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
