from __future__ import annotations

import numpy as np
import pytest

from pneumatic_sim.errors import PlantError
from pneumatic_sim.params import PlantParams, plant_preset
from pneumatic_sim.plant import Plant, noise_stream


def test_reset_is_rest_at_initial_position():
    p = Plant(plant_preset("paper-experiment").replace(initial_position=0.1))
    m = p.reset()
    assert p.t == 0.0 and p.truth.velocity == 0.0
    np.testing.assert_allclose(m.position, 0.1, atol=0.127e-3 / 2)


def test_encoder_quantisation_and_noise_stream():
    p = Plant(PlantParams(), seed=7)
    n = noise_stream(7, 5000)
    ms = [p.measurement] + [p.step(1.0, 0.005) for _ in range(4999)]
    res = p.params.encoder_resolution
    for k in (10, 100, 4999):
        assert abs(ms[k].position / res - round(ms[k].position / res)) < 1e-9
    truth_p1 = p.truth.pressure_1
    np.testing.assert_allclose(ms[-1].pressure_1 - truth_p1, p.params.pressure_noise_std * n[4999, 0])


def test_deterministic_for_seed():
    a, b = Plant(PlantParams(), seed=1), Plant(PlantParams(), seed=1)
    for k in range(50):
        assert a.step(2.0, 0.005) == b.step(2.0, 0.005)


def test_applied_voltage_is_saturated():
    p = Plant(PlantParams())
    assert p.step(25.0, 0.005).applied_voltage == 10.0


@pytest.mark.parametrize("u, dt, match", [(float("nan"), 0.005, "finite"), (1.0, 0.0, "dt must be"),
                                          (1.0, -1.0, "dt must be")])
def test_step_errors(u, dt, match):
    with pytest.raises(PlantError, match=match):
        Plant(PlantParams()).step(u, dt)


def test_reset_rejects_outside_stroke():
    with pytest.raises(PlantError, match="within"):
        Plant(PlantParams()).reset(y0=0.3)
