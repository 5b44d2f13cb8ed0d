"""Metric definitions (Eqs. 33-35, MEP) on signals with known values."""
from __future__ import annotations

import numpy as np
import pytest

from pneumatic_control.core.metrics import rmse_reduction_percent, tracking_metrics

TS = 0.005


def test_constant_error():
    n = 1000
    t = np.arange(n) * TS
    ref = np.full(n, 0.1)
    m = tracking_metrics(t, ref + 0.002, ref, np.zeros(n))
    np.testing.assert_allclose(m["mae_m"], 0.002)
    np.testing.assert_allclose(m["rmse_m"], 0.002)
    np.testing.assert_allclose(m["paper_rmse_m"], 0.0, atol=1e-15)  # Eq. 34: std of |e|
    np.testing.assert_allclose(m["itae_m_s"], TS * 0.002 * n * (n + 1) / 2)  # Eq. 35
    np.testing.assert_allclose(m["mep_percent"], 2.0)
    assert m["saturation_fraction"] == 0.0


def test_sine_error_rmse_and_eq34():
    n = 4000
    t = np.arange(n) * TS
    e = 0.001 * np.sin(2 * np.pi * 1.0 * t)  # whole periods
    ref = 0.2 * np.sin(2 * np.pi * 0.25 * t)
    m = tracking_metrics(t, ref + e, ref, np.full(n, 10.0))
    np.testing.assert_allclose(m["rmse_m"], 0.001 / np.sqrt(2), rtol=1e-6)
    np.testing.assert_allclose(m["mae_m"], 0.002 / np.pi, rtol=1e-4)
    np.testing.assert_allclose(m["paper_rmse_m"], np.sqrt(0.001**2 / 2 - (0.002 / np.pi) ** 2), rtol=1e-3)
    np.testing.assert_allclose(m["max_error_m"], 0.001, rtol=1e-6)
    assert m["saturation_fraction"] == 1.0


def test_paper_headline_reduction():
    np.testing.assert_allclose(rmse_reduction_percent(6.7, 1.54), 77.01, atol=0.01)


@pytest.mark.parametrize("args, match", [
    ((np.arange(3.0), np.zeros(2), np.zeros(3)), "same length"),
    ((np.arange(3.0), np.array([0, np.nan, 0]), np.zeros(3)), "finite"),
])
def test_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        tracking_metrics(*args)


def test_bad_baseline():
    with pytest.raises(ValueError, match="baseline"):
        rmse_reduction_percent(0.0, 1.0)
