from __future__ import annotations

import math

import numpy as np
import pytest

from pneumatic_sim.errors import PlantError
from pneumatic_sim.params import ARRAY_FIELDS, IDX, P_ATM, PlantParams, plant_preset


def test_table1_geometry():
    p = plant_preset("paper-sim")
    np.testing.assert_allclose(p.area_1, math.pi * 0.02**2)
    np.testing.assert_allclose(p.area_2, math.pi * (0.02**2 - 0.0125**2))
    assert p.mass == 2.2 and p.viscous_friction == 50.0
    # Table 1 geometry gives an area ratio of 1.64 (READING_NOTES), not Table 4's 2.5
    np.testing.assert_allclose(p.area_1 / p.area_2, 1.641, rtol=1e-3)


def test_table4_area_ratio_and_mass():
    p = plant_preset("paper-experiment")
    np.testing.assert_allclose(p.area_1 / p.area_2, 2.5, rtol=1e-12)
    assert p.mass == 1.6 and p.valve_natural_frequency == 80.0 and p.stroke == 0.5


def test_encoder_resolution():
    p = PlantParams()
    np.testing.assert_allclose(p.encoder_resolution, 0.127e-3)
    np.testing.assert_allclose(p.replace(encoder_quadrature=True).encoder_resolution, 0.03175e-3)


def test_mid_stroke_volumes():
    p = PlantParams()
    np.testing.assert_allclose(p.v01, p.dead_volume_1 + p.area_1 * 0.25)
    np.testing.assert_allclose(p.v02, p.dead_volume_2 + p.area_2 * 0.25)


def test_packed_array_layout():
    p = PlantParams(mass=3.0)
    a = p.to_array()
    assert a.shape == (len(ARRAY_FIELDS),)
    assert a[IDX["mass"]] == 3.0
    np.testing.assert_allclose(a[IDX["_area_1"]], p.area_1)
    assert a[IDX["model"]] == 0.0 and PlantParams(model="paper").to_array()[IDX["model"]] == 1.0


@pytest.mark.parametrize("changes, match", [
    ({"model": "hydraulic"}, "unknown plant model"),
    ({"modulus": "x"}, "unknown modulus"),
    ({"mass": float("nan")}, "mass must be finite"),
    ({"mass": -1.0}, "mass must be > 0"),
    ({"rod_diameter": 0.05}, "rod_diameter must be smaller"),
    ({"supply_pressure": P_ATM}, "supply_pressure must exceed"),
    ({"initial_position": 0.3}, "outside the stroke"),
    ({"critical_pressure_ratio": 0.9995}, "critical_pressure_ratio"),
    ({"coulomb_friction": -1.0}, "coulomb_friction must be >= 0"),
])
def test_validation(changes, match):
    with pytest.raises(PlantError, match=match):
        PlantParams(**changes)


def test_replace_unknown_field():
    with pytest.raises(PlantError, match="unknown plant parameter"):
        PlantParams().replace(massss=1.0)


def test_unknown_preset():
    with pytest.raises(PlantError, match="unknown plant preset"):
        plant_preset("nope")
