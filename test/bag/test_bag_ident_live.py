"""Identification from a live recording: case ident over the ROS graph (``pneumatic run --case
ident --record``'s path, 12 s: the moves), then the fit from the bag alone. In lockstep (the
graph on simulated time, ``--lockstep``): the same nodes, recorder and bag, every sample
answered whatever the load, so it runs with the tests that share the machine."""
from __future__ import annotations

import pytest

from pneumatic_control.bag.reader import open_bag
from pneumatic_control.bag.segments import measurement_segments
from pneumatic_control.core.identify import identify
from pneumatic_control.core.scenarios import get_scenario

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.load_tolerant]


def test_live_ident_run_identifies_the_simulated_plant(tmp_path):
    from pneumatic_control.harness import run_graph

    sc = get_scenario("ident")
    res = run_graph("ident", sc.controller, duration=12.0, record_dir=tmp_path / "ident", lockstep=True)
    assert res.controller == "pid" and res.preset == "ident"
    segs = measurement_segments(open_bag(tmp_path / "ident"))
    assert segs.samples == 2400 and segs.gaps == 0  # the plant publishes every sample
    fit = identify(segs.data, sc.plant)
    truth = sc.plant  # plant_node simulates the case's plant
    for name, rel in (("mass", 0.10), ("viscous_friction", 0.05), ("coulomb_friction", 0.05),
                      ("sonic_conductance", 0.02), ("supply_pressure", 0.005)):
        e = fit.estimates[name]
        assert e.adopted and abs(e.value - getattr(truth, name)) <= rel * getattr(truth, name), (name, e.value)
