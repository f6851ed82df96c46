"""numerics.spectrum against signals whose answers are known by construction."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from numerics.spectrum import dominant_frequency_hz, highpass_rms, rms

RATE = 2000.0


def sine(f_hz: float, n: int, amp: float = 1.0, phase: float = 0.3) -> np.ndarray:
    return amp * np.sin(2 * math.pi * f_hz * np.arange(n) / RATE + phase)


def test_rms_of_a_sine_is_amplitude_over_root_two_and_includes_the_mean():
    assert rms(sine(100.0, 2000, 3.0)) == pytest.approx(3.0 / math.sqrt(2), rel=1e-9)
    assert rms(np.full(10, -2.0)) == 2.0
    assert rms([]) == 0.0


@settings(max_examples=60)
@given(f=st.floats(20.0, 900.0), phase=st.floats(0.0, 6.28))
def test_dominant_frequency_of_a_sine_between_bins_is_found_within_a_tenth_of_a_bin(f, phase):
    n = 2000                                     # 1 s: bins 1 Hz apart
    assert dominant_frequency_hz(sine(f, n, phase=phase), RATE) == pytest.approx(f, abs=0.1)


def test_dominant_frequency_ignores_a_stronger_line_below_the_floor_and_noise_and_a_mean():
    rng = np.random.default_rng(7)
    n = 2000
    x = 50.0 + sine(2.0, n, 20.0) + sine(313.4, n, 1.0) + rng.normal(0, 0.2, n)
    assert dominant_frequency_hz(x, RATE, min_hz=5.0) == pytest.approx(313.4, abs=0.15)
    assert dominant_frequency_hz(x, RATE, min_hz=0.5) == pytest.approx(2.0, abs=0.2)


def test_dominant_frequency_of_nothing_is_zero():
    assert dominant_frequency_hz(np.full(1000, 3.0), RATE) == 0.0
    assert dominant_frequency_hz(np.zeros(4), RATE) == 0.0
    with pytest.raises(ValueError):
        dominant_frequency_hz(np.zeros(100), 0.0)


@pytest.mark.parametrize("f", [5.0, 20.0, 40.0, 80.0, 300.0])
def test_highpass_rms_of_a_sine_is_the_butterworth_gain_at_its_prewarped_frequency(f):
    fc, n, amp = 40.0, 32000, 2.0
    # analogue 2nd-order Butterworth |H| = (w/wc)^2 / sqrt(1 + (w/wc)^4) at the frequency the
    # bilinear transform maps f to: tan(pi f / fs) / tan(pi fc / fs)
    r = math.tan(math.pi * f / RATE) / math.tan(math.pi * fc / RATE)
    gain = r * r / math.sqrt(1 + r ** 4)
    x = sine(f, n, amp, phase=0.0)
    got = highpass_rms(x, RATE, fc)
    # the start transient (the filter at rest meets the sine's slope) fades within a few
    # periods of fc; 16 s of samples make its energy a small part of the mean even where the
    # steady gain is 0.016 (5 Hz)
    assert got == pytest.approx(amp / math.sqrt(2) * gain, rel=0.02)


def test_highpass_rms_of_a_constant_or_a_ramp_is_zero_or_tiny_and_bad_cutoff_is_refused():
    assert highpass_rms(np.full(500, 7.0), RATE, 40.0) == 0.0
    ramp = np.linspace(0.0, 10.0, 4000)          # a torque ramp's slow part: no ripple
    assert highpass_rms(ramp, RATE, 40.0) < 1e-3
    with pytest.raises(ValueError):
        highpass_rms(ramp, RATE, 1000.0)
