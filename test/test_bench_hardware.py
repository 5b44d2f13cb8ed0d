"""bench_hardware's own logic, without a run: the plant's summary line parses into the driver
step figures the bench prints (the device backend writes it, the bench reads it: a change of
either breaks the other), the ratio and the (loaded) mark, and the usage errors."""
from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

from pneumatic_control.plant.devices import bundled_device
from pneumatic_msgs_py.samples import Measurement
from pneumatic_sim.nodes.backend import DeviceBackend
from pneumatic_sim.params import PlantParams

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(REPO / "bench"))
    try:
        spec = importlib.util.spec_from_file_location("bench_hardware", REPO / "bench" / "bench_hardware.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(REPO / "bench"))
    return mod


class Still:
    """A device whose step takes no I/O time (the backend times the call)."""

    def reset(self) -> Measurement:
        return Measurement(0.0, 2e5, 2e5, 0.0)

    def step(self, u: float, dt: float) -> Measurement:
        return Measurement(0.0, 2e5, 2e5, u)

    def safe(self) -> None:
        pass


@pytest.mark.parametrize("steps", [0, 1, 30])
def test_the_backends_summary_gives_the_bench_its_figures(bench, steps):
    dev = DeviceBackend(str(bundled_device("serial_twin.yaml")), params=PlantParams(), period=0.005,
                        opener=lambda cfg: Still())
    for _ in range(steps):
        dev.step(1.0, 0.005)
    m = bench.STEP.search("1000 samples, ...; overloaded 0 times (0 samples); " + dev.summary())
    assert m is not None, dev.summary()
    assert (int(m.group(1)), int(m.group(2)), int(m.group(5))) == (0, 0, steps)
    p50, p99 = (float(m.group(i)) for i in (3, 4))
    if steps:
        assert 0.0 <= p50 <= p99 == pytest.approx(1e3 * dev.step_percentiles()[1], abs=5e-4)
    else:
        assert math.isnan(p50) and math.isnan(p99)


def row(rmse_mm: float, late: float) -> dict:
    return {"layout": "composed", "plant": "serial", "rmse_m": rmse_mm * 1e-3, "late_fraction": late,
            "late_commands": 0, "commands": 100, "latency_p50_ms": 1.0, "latency_p99_ms": 2.0,
            "step_p50_ms": 1.0, "step_p99_ms": 2.0, "step_samples": 100, "io_faults": 0}


@pytest.mark.parametrize("rmse_mm, late, sim, ratio, loaded, verdict", [
    (0.5, 0.0, (0.4, 0.0), 1.25, False, "PASS"),
    (0.6, 0.0, (0.4, 0.0), 1.5, False, "MISS"),
    (0.5, 0.02, (0.4, 0.0), 1.25, True, "PASS (loaded)"),
    (0.6, 0.0, (0.4, 0.05), 1.5, True, "MISS (loaded)"),
    (0.5, 0.0, None, math.nan, False, "MISS"),  # (no simulated plant to compare with)
])
def test_judge_ratio_and_loaded(bench, rmse_mm, late, sim, ratio, loaded, verdict):
    r = row(rmse_mm, late)
    ref = None if sim is None else {**row(*sim), "plant": "sim"}
    bench.judge(r, ref)
    assert (math.isnan(r["ratio"]) if math.isnan(ratio) else r["ratio"] == pytest.approx(ratio))
    assert r["loaded"] is loaded
    assert f"sim {verdict} " in bench.fmt_row(r)


@pytest.mark.parametrize("argv", [["--duration", "0"], ["--duration", "nan"], ["--baseline", "-1"],
                                  ["--io-timeout", "0"], ["--layouts", "both"], ["--plants", "sim,ds1104"]])
def test_usage_errors_exit_2(bench, argv, capsys):
    with pytest.raises(SystemExit, match="^2$"):
        bench.main(argv)
    assert "--duration must be > 0 s" in capsys.readouterr().err


@pytest.mark.parametrize("lines, said", [
    (["[INFO] [1.0] [plant_node]: starting"], ""),
    (["[ERROR] [1.0] [plant_node]: device I/O fault at sample 166: timeout: the device took 123.7 ms"],
     "; the plant: device I/O fault at sample 166: timeout: the device took 123.7 ms"),
])
def test_a_run_that_stopped_on_an_io_fault_says_so(bench, tmp_path, lines, said):
    (tmp_path / "plant_node.log").write_text("\n".join(lines) + "\n")
    error = f"run incomplete: 166 of 600 measurements (logs: {tmp_path})"
    assert bench.io_fault_of(error) == said
    assert bench.io_fault_of("no measurement within 90 s") == ""
