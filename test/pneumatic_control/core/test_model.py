"""R1, R2, R3 of Eq. (10) against hand-derived values."""
from __future__ import annotations

import math

import numpy as np

import pytest

from pneumatic_control.core.model import R3_MIN, SUPPLY_FLOOR, DesignModel, lumped_force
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


# --- pinned after mutation testing (bench/mutate.py) ----------------------------------------------
def test_lumped_force_eq1_gas_model_subtracts_the_ambient_force_on_the_rod_side():
    p = PlantParams()  # gas model: absolute pressures, the atmosphere pushes on A1 - A2
    f = lumped_force(p.to_array(), P1, P2, 0.1, 2.0)
    want = (P1 * p.area_1 - P2 * p.area_2 - p.ambient_pressure * (p.area_1 - p.area_2)
            - p.mass * 2.0 - p.viscous_friction * 0.1)
    np.testing.assert_allclose(f, want, rtol=1e-12)


def test_gas_model_bulk_modulus_is_kappa_p_whatever_the_modulus_setting():
    """The polytropic gas model's stiffness is kappa p per chamber; ``modulus`` is the paper
    model's option only."""
    for modulus in ("kappa_p", "constant"):
        p = PlantParams(modulus=modulus, beta_e=3e6)
        r1, *_ = DesignModel.from_plant(p).r_terms(Y, P1, P2)
        v1, v2 = dyn.chamber_volumes(Y, p.to_array())
        np.testing.assert_allclose(r1, -(p.kappa * P1 * p.area_1**2 / v1 + p.kappa * P2 * p.area_2**2 / v2) / p.mass,
                                   rtol=1e-12)


def test_paper_model_flow_near_the_exhaust_pressure_is_regularised_over_0_1_percent():
    """sqrt(p2 - pr) has an infinite slope at p2 = pr; the model uses sqrt_reg with a width of
    1e-3 ps there, and the plain square root well away from it. (Near the supply no chamber gets
    within 0.1 %: the model's supply is at least SUPPLY_FLOOR x the higher chamber pressure.)"""
    p = PlantParams(model="paper")
    m, ps, pr = DesignModel.from_plant(p), p.supply_pressure, p.exhaust_pressure
    v1, v2 = p.v01 + p.area_1 * Y, p.v02 - p.area_2 * Y
    p2 = pr + 5e-4 * ps  # chamber 2 within 0.05 % of supply above exhaust: inside the band
    b1, b2, g = p.kappa * P1, p.kappa * p2, p.paper_flow_gain
    r3p = m.r_terms(Y, P1, p2)[2]
    assert dyn.sqrt_reg(p2 - pr, 1e-3 * ps) < 0.75 * math.sqrt(p2 - pr)  # the band matters here
    want = (b1 * p.area_1 / v1 * g * dyn.sqrt_reg(ps - P1, 1e-3 * ps)
            + b2 * p.area_2 / v2 * g * dyn.sqrt_reg(p2 - pr, 1e-3 * ps)) / p.mass
    np.testing.assert_allclose(r3p, want, rtol=1e-12)


def test_r3_floor():
    """R3 is floored at R3_MIN = 1 m/s^3/V, so u = -N / R3 stays finite: a design model so heavy
    (1e4 kg) that chamber 1 filling from the supply and chamber 2 at exhaust give less."""
    from pneumatic_control.core.model import R3_MIN

    p = PlantParams(model="paper", mass=1.0e4)
    r3p = DesignModel.from_plant(p).r_terms(0.0, p.exhaust_pressure, p.exhaust_pressure)[2]
    assert r3p == R3_MIN == 1.0


def test_r1_lower_bound_by_hand():
    from pneumatic_control.core.model import r1_lower_bound

    p = PlantParams()
    ps, h = p.supply_pressure, p.half_stroke
    m = DesignModel.from_plant(p)
    for frac in (1.0, 0.9, 0.5):
        want = min(m.r_terms(y, ps, ps)[0] for y in (-frac * h, 0.0, frac * h))
        assert r1_lower_bound(p, stroke_fraction=frac) == want
    assert r1_lower_bound(p) == min(m.r_terms(y, ps, ps)[0] for y in (-h, h))
    assert r1_lower_bound(p, stroke_fraction=0.5) > r1_lower_bound(p)  # smaller range, milder
    import pytest

    with pytest.raises(TypeError):
        r1_lower_bound(p, 0.5)  # stroke_fraction is keyword-only


def test_design_model_is_frozen():
    import dataclasses

    import pytest

    m = DesignModel.from_plant(PlantParams())
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.params = PlantParams(mass=3.0)


@pytest.mark.parametrize("model", ["gas", "paper"])
def test_a_chamber_above_the_assumed_supply_raises_the_models_supply(model):
    """The model's supply is at least SUPPLY_FLOOR x the higher chamber pressure (the chamber is
    not clipped to an assumed supply it has already exceeded)."""
    p = PlantParams(model=model)  # supply 4.1 MPa absolute
    high = 4.5e6
    got = DesignModel.from_plant(p).r_terms(Y, P1, high)
    want = DesignModel.from_plant(p.replace(supply_pressure=SUPPLY_FLOOR * high)).r_terms(Y, P1, high)
    assert got == want
    assert got[3] > 100.0 * R3_MIN  # chamber 2 can still be filled: its fill edge is in R3-
