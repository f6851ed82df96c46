"""Eqs. 12-15 least-squares amplitude and phase."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tools.model import IdentError
from tools.model.sinefit import coefficient_sigma, fit_sine, frequency_point


@settings(max_examples=50, deadline=None)
@given(st.floats(0.01, 100.0), st.floats(-3.1, 3.1), st.floats(0.5, 200.0), st.floats(-5, 5))
def test_fit_noise_free_sinusoid_is_exact(amp, phase, freq, offset):
    rate = 20.0 * freq
    t = np.arange(400) / rate
    y = amp * np.sin(2 * math.pi * freq * t + phase) + offset
    r = fit_sine(t, y, freq)
    assert r.amplitude == pytest.approx(amp, rel=1e-9)
    assert math.remainder(r.phase_rad - phase, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert r.offset == pytest.approx(offset, abs=1e-9 * max(1.0, amp))


def test_fit_phase_quadrants_are_kept():
    t = np.arange(200) / 1000.0
    for phase in (2.5, -2.5, -0.3):
        y = np.sin(2 * math.pi * 10 * t + phase)
        assert fit_sine(t, y, 10.0).phase_rad == pytest.approx(phase, abs=1e-9)


def test_fit_with_white_noise_within_five_sigma_of_the_coefficient_spread():
    rng = np.random.default_rng(42)
    sigma, n, amp = 0.2, 4000, 2.0
    t = np.arange(n) / 2000.0                       # 20 whole periods of 10 Hz
    tol = 5 * coefficient_sigma(sigma, n)           # 5 sigma of c1, c2: 0.016
    for phase in (0.0, 1.0, -2.0):
        y = amp * np.sin(2 * math.pi * 10 * t + phase) + sigma * rng.standard_normal(n)
        r = fit_sine(t, y, 10.0)
        assert abs(r.amplitude - amp) < tol
        assert abs(math.remainder(r.phase_rad - phase, 2 * math.pi)) < tol / amp
        assert r.residual_rms == pytest.approx(sigma, rel=0.05)


def test_frequency_point_is_ratio_of_phasors():
    t = np.arange(1000) / 2000.0
    u = 3.0 * np.sin(2 * math.pi * 4 * t + 0.2)
    y = 1.5 * np.sin(2 * math.pi * 4 * t + 0.2 - 0.7)
    h = frequency_point(t, u, y, 4.0)
    assert h == pytest.approx(0.5 * np.exp(-0.7j), rel=1e-9)


def test_fit_too_few_samples_raises():
    with pytest.raises(IdentError, match="at least 3"):
        fit_sine(np.array([0.0, 1.0]), np.array([0.0, 1.0]), 1.0)


def test_fit_nan_in_trace_raises():
    with pytest.raises(IdentError, match="non-finite"):
        fit_sine(np.arange(5.0), np.array([0, 1, math.nan, 1, 0.0]), 1.0)
