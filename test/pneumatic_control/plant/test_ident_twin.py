"""Identification through the Modbus driver path: case ident's PID excitation run through
ModbusPlant against the lockstep Modbus twin (raw registers, ADC counts, the wrapping counter),
identified, and compared with the offline identification of the same plant
(bench/bench_ident_twin.py prints the same comparison as a figure)."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from pneumatic_control.core.identify import IDENTIFIED_UNITS
from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.plant.excitation import run_excitation
from pneumatic_sim.plant import Plant

REPO = Path(__file__).resolve().parents[3]
#: Largest difference of each identified parameter, twin vs offline, %.
TOLERANCE_PERCENT = 5.0


def _bench():
    spec = importlib.util.spec_from_file_location("bench_ident_twin", REPO / "bench" / "bench_ident_twin.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("bench_ident_twin", mod)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def bench():
    return _bench()


@pytest.fixture(scope="module")
def fits(bench):
    twin, facts = bench.through_twin(0)
    return twin, bench.offline(0), facts


def test_the_excitation_through_the_driver_is_the_offline_run(fits) -> None:
    twin, ref, facts = fits
    n = get_scenario("ident").n_samples
    assert facts["samples"] == n and facts["reads"] >= n and facts["writes"] >= n, facts
    assert twin.accepted and ref.accepted, (twin.refused, ref.refused)


def test_each_identified_parameter_within_5_percent_of_offline(bench, fits) -> None:
    twin, ref, _ = fits
    diffs = bench.differences(twin, ref)
    # every parameter the offline fit adopts is compared (the twin's fit adopts the same ones)
    adopted = {n for n, e in ref.estimates.items() if e.adopted}
    assert set(diffs) == adopted and {"mass", "sonic_conductance", "supply_pressure"} <= adopted, diffs
    bad = {n: d for n, d in diffs.items() if d[2] > TOLERANCE_PERCENT}
    assert not bad, {n: f"{d[2]:.2f} % ({d[0]:.6g} vs {d[1]:.6g} {IDENTIFIED_UNITS[n]})" for n, d in bad.items()}


def test_run_excitation_on_the_simulated_plant_itself() -> None:
    """The same loop on the plant object (no driver): the PID tracks the ident reference."""
    sc = get_scenario("ident").with_duration(3.0)
    data = run_excitation(Plant(sc.plant, seed=0), sc)
    ref = np.array([sc.reference.sample(k * sc.dt).position for k in range(sc.n_samples)])
    assert len(data) == sc.n_samples and np.max(np.abs(data.voltage)) > 1.0
    assert np.sqrt(np.mean((data.position - ref) ** 2)) < 0.05  # (the conservative PID: cm, not mm)


def test_run_excitation_refuses_a_bsmc_case() -> None:
    with pytest.raises(ValueError, match=r"runs the PID of an identification case; 1 uses bsmc"):
        run_excitation(Plant(get_scenario("1").plant), "1")
