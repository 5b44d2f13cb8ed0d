"""R1, R2, R3 of Eq. (10) against hand-derived values."""
from __future__ import annotations

import math

import numpy as np

from pneumatic_control.core.model import DesignModel, lumped_force
from pneumatic_sim import dynamics as dyn
from pneumatic_sim.params import PlantParams

Y, P1, P2 = 0.05, 1.5e6, 2.5e6


def test_paper_model_r_terms_kappa_p():
    p = PlantParams(model="paper", modulus="kappa_p")
    r1, r2, r3p, r3n = DesignModel.from_plant(p).r_terms(Y, P1, P2)
    v1, v2 = p.v01 + p.area_1 * Y, p.v02 - p.area_2 * Y
    b1, b2 = p.kappa * P1, p.kappa * P2
    a1, a2, m, g = p.area_1, p.area_2, p.mass, p.paper_flow_gain
    ps, pr = p.supply_pressure, p.exhaust_pressure
    np.testing.assert_allclose(r1, -(b1 * a1**2 / v1 + b2 * a2**2 / v2) / m)
    np.testing.assert_allclose(r2, -p.viscous_friction / m)
    np.testing.assert_allclose(r3p, (b1 * a1 / v1 * g * math.sqrt(ps - P1) + b2 * a2 / v2 * g * math.sqrt(P2 - pr)) / m)
    np.testing.assert_allclose(r3n, (b1 * a1 / v1 * g * math.sqrt(P1 - pr) + b2 * a2 / v2 * g * math.sqrt(ps - P2)) / m)


def test_paper_model_constant_modulus():
    p = PlantParams(model="paper", modulus="constant", beta_e=3e6)
    r1, *_ = DesignModel.from_plant(p).r_terms(Y, P1, P2)
    v1, v2 = p.v01 + p.area_1 * Y, p.v02 - p.area_2 * Y
    np.testing.assert_allclose(r1, -(3e6 * p.area_1**2 / v1 + 3e6 * p.area_2**2 / v2) / p.mass)


def test_gas_model_r3_is_the_plants_input_gain():
    """With no leakage, R3 u equals the plant's (A1 dp1/dt - A2 dp2/dt)/m from the valve at rest."""
    p = PlantParams(leakage_fraction=0.0)
    a = p.to_array()
    _, _, r3p, r3n = DesignModel.from_plant(p).r_terms(0.0, P1, P2)
    for u, r3 in ((4.0, r3p), (-4.0, r3n)):
        x = np.array([0.0, 0.0, P1, P2, u, 0.0])
        dx = np.zeros(6)
        dyn.dynamics(0.0, x, u, a, dx)
        np.testing.assert_allclose((p.area_1 * dx[2] - p.area_2 * dx[3]) / p.mass, r3 * u, rtol=1e-9)


def test_both_r3_branches_positive():
    for p in (PlantParams(), PlantParams(model="paper")):
        for y in (-0.2, 0.0, 0.2):
            _, _, r3p, r3n = DesignModel.from_plant(p).r_terms(y, P1, P2)
            assert r3p > 0 and r3n > 0


def test_lumped_force_eq1():
    p = PlantParams(model="paper")
    f = lumped_force(p.to_array(), P1, P2, 0.1, 2.0)
    np.testing.assert_allclose(f, P1 * p.area_1 - P2 * p.area_2 - p.mass * 2.0 - p.viscous_friction * 0.1)
