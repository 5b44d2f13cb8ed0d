"""The composed graph on a hardware twin, case 1 for 8 s, against the same loop offline on the
simulated plant (same seed): the shared part of the Modbus and serial twin tests."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate
from pneumatic_control.harness import run_graph
from rostest_helpers import REPO, child_env

#: s of plant time of each run
DURATION = 8.0


def run_on_twin(domain_id: int, tmp_path: Path, twin_args: Sequence[str], ready: str, device_file: Path,
                io_timeout: float) -> tuple[Any, float]:
    """``pneumatic twin TWIN_ARGS`` (its first line contains ``ready``), the graph on it with
    ``backend: device``; (the device run, the RMSE of the same case offline, m)."""
    twin = subprocess.Popen([sys.executable, "-m", "pneumatic_control.cli", "twin", *twin_args],
                            env=child_env(domain_id), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=REPO)
    try:
        assert ready in twin.stdout.readline()
        dev = run_graph("1", "bsmc", duration=DURATION, seed=0, composed=True, env=child_env(domain_id),
                        log_dir=tmp_path / "device", params={"plant_node": {
                            "backend": "device", "device_file": str(device_file), "io_timeout": io_timeout}})
    finally:
        twin.terminate()
        twin_out = twin.communicate(timeout=20)[0]
    s = simulate(get_scenario("1"), "bsmc", seed=0, duration=DURATION).metrics["rmse_m"]
    d = dev.metrics["rmse_m"]
    load = os.getloadavg()[0] / (os.cpu_count() or 1)
    print(f"case 1 RMSE: twin {d * 1e3:.3f} mm, offline {s * 1e3:.3f} mm (ratio {d / s:.2f}); "
          f"late {dev.timing['late_fraction'] * 100:.2f} %; load {load:.2f} per core; "
          f"{dev.plant_summary.split('; device: ')[-1]}; {(twin_out.strip().splitlines() or [''])[-1]}")
    return dev, s


#: share of late commands above which a run says more about the machine than about the loop
LOADED = 0.01


def assert_tracks_or_held(dev: Any, sim_rmse: float, bound: Callable[[float], float], *,
                          loaded_factor: float = 1.5) -> None:
    """No I/O fault latched (the backend's account at the end of the plant's summary); the RMSE
    within ``bound(sim_rmse)`` (times ``loaded_factor`` when the run had more than
    :data:`LOADED` of its commands late: a busy machine). A run with over a quarter of its
    commands late gives no tracking figure: the machine overloaded the loop (if the node held the
    valve safe for it, its summary says so)."""
    assert "device: 0 I/O faults," in dev.plant_summary, dev.plant_summary
    held = [line for line in dev.overload if line.startswith("overloaded:")]
    late = dev.timing["late_fraction"]
    if late > 0.25:
        print(f"twin graph overloaded by the machine ({late * 100:.1f} % of its commands late"
              f"{'; ' + held[0] if held else ''}): no tracking figure")
        if held:
            assert re.search(r"overloaded [1-9]\d* times", dev.plant_summary), dev.plant_summary
        return
    limit = bound(sim_rmse) * (loaded_factor if late > LOADED else 1.0)
    assert dev.metrics["rmse_m"] < limit, (dev.metrics["rmse_m"], sim_rmse, limit, dev.plant_summary)
