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
    ((np.arange(3.0), np.zeros(2), np.zeros(3)), "same length"),     # y shorter than t
    ((np.arange(2.0), np.zeros(3), np.zeros(3)), "same length"),     # t shorter than y
    ((np.arange(4.0), np.zeros(3), np.zeros(3)), "same length"),     # t longer than y and r
    ((np.arange(3.0), np.zeros(3), np.zeros(2)), "same length"),     # r shorter
    ((np.arange(3.0), np.zeros(3), np.zeros(4)), "same length"),     # r longer
    ((np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2))), "1-D"),  # 2-D
    ((np.zeros(()), np.zeros(()), np.zeros(())), "1-D"),              # 0-D
    ((np.arange(1.0), np.zeros(1), np.zeros(1)), "length >= 2"),      # one sample
    ((np.arange(3.0), np.array([0, np.nan, 0]), np.zeros(3)), "finite"),
])
def test_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        tracking_metrics(*args)


def test_two_samples_are_enough():
    m = tracking_metrics(np.array([0.0, TS]), np.array([0.101, 0.103]), np.array([0.1, 0.1]))
    np.testing.assert_allclose(m["mae_m"], 0.002)
    assert np.isnan(m["saturation_fraction"])  # no voltage given


@pytest.mark.parametrize("n_u", [2, 4])
def test_voltage_of_another_length(n_u):
    with pytest.raises(ValueError, match="voltage must have the same length"):
        tracking_metrics(np.arange(3.0), np.zeros(3), np.zeros(3), np.zeros(n_u))


def test_saturation_counts_the_limit_itself_and_uses_u_max():
    """|u| >= u_max (1 - 1e-9) counts as saturated: a clamped command is exactly u_max; the
    default valve range is +-10 V."""
    t, y = np.arange(4.0) * TS, np.zeros(4)
    u = np.array([10.0, -10.0 * (1.0 - 1e-9), 9.99, 0.0])
    assert tracking_metrics(t, y, y, u)["saturation_fraction"] == 0.5
    assert tracking_metrics(t, y, y, u, u_max=9.99)["saturation_fraction"] == 0.75
    with pytest.raises(TypeError):
        tracking_metrics(t, y, y, u, 9.99)  # u_max is keyword-only


def test_mep_of_a_zero_reference_is_nan():
    """MEP = 100 max|e| / max|z1d| is undefined for a reference that stays at 0."""
    t = np.arange(3.0) * TS
    assert np.isnan(tracking_metrics(t, np.full(3, 0.001), np.zeros(3))["mep_percent"])


@pytest.mark.parametrize("baseline", [0.0, -1.0, float("nan")])
def test_bad_baseline(baseline):
    with pytest.raises(ValueError, match="baseline"):
        rmse_reduction_percent(baseline, 1.0)


def test_reduction_for_a_small_baseline():
    """Any baseline > 0 m works, RMSEs are well below 1 m."""
    np.testing.assert_allclose(rmse_reduction_percent(0.5e-3, 0.1e-3), 80.0)
