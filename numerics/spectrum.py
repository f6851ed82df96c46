"""Spectral and RMS figures of a uniformly sampled signal, pure numpy (the fast look's numerics).

Used by ``tools.links.base.FastLook`` on the servo-band samples a drive captured; the numbers
are what a tuner's rules read (the firmware takes them as plain numbers). Units follow the
input: a signal in mm/s gives an RMS in mm/s; frequencies are Hz for a rate in Hz.

- ``rms(x)``: sqrt(mean(x^2)), the mean included.
- ``dominant_frequency_hz(x, rate_hz, min_hz)``: the strongest spectral line of the mean-removed
  signal above ``min_hz``: Hann window, real FFT, the largest bin at or above ``min_hz`` and below
  Nyquist, refined by a parabola through the logarithms of that bin and its two neighbours
  (exact for a Gaussian peak, within about 1 % of a bin for the Hann window's main lobe). 0.0 when
  the signal has no energy there (a constant, or too short a record).
- ``highpass_rms(x, rate_hz, cutoff_hz)``: the RMS of x after a second-order Butterworth
  high-pass at ``cutoff_hz`` (bilinear, prewarped), run from the first sample (x - x[0] enters a
  filter at rest, so a constant gives exactly 0 and there is no start transient).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["dominant_frequency_hz", "highpass_rms", "rms"]


def rms(x) -> float:
    """Root mean square of ``x`` (0.0 for an empty signal)."""
    a = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(a * a))) if a.size else 0.0


def dominant_frequency_hz(x, rate_hz: float, min_hz: float = 5.0) -> float:
    """The frequency [Hz] of the strongest line of ``x`` (sampled at ``rate_hz``) above
    ``min_hz``; 0.0 when there is none (see the module docstring)."""
    a = np.asarray(x, dtype=float)
    n = a.size
    if not rate_hz > 0:
        raise ValueError(f"rate must be > 0 Hz (got {rate_hz})")
    if n < 8:
        return 0.0
    spectrum = np.abs(np.fft.rfft((a - a.mean()) * np.hanning(n)))
    df = rate_hz / n
    lo = max(1, int(math.ceil(min_hz / df)))
    hi = spectrum.size - 1                   # exclude the Nyquist bin (no neighbour above)
    if lo >= hi:
        return 0.0
    k = lo + int(np.argmax(spectrum[lo:hi]))
    peak = spectrum[k]
    if not peak > 1e-12 * max(1.0, float(np.max(np.abs(a)))) * n:
        return 0.0
    left, right = spectrum[k - 1], spectrum[k + 1]
    delta = 0.0
    if left > 0.0 and right > 0.0:
        la, lb, lc = math.log(left), math.log(peak), math.log(right)
        denom = la - 2.0 * lb + lc
        if denom < 0.0:
            delta = 0.5 * (la - lc) / denom
            delta = max(-0.5, min(0.5, delta))
    return float((k + delta) * df)


def highpass_rms(x, rate_hz: float, cutoff_hz: float) -> float:
    """RMS of ``x`` after a 2nd-order Butterworth high-pass at ``cutoff_hz`` [Hz]."""
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return 0.0
    if not 0.0 < cutoff_hz < 0.5 * rate_hz:
        raise ValueError(f"cut-off {cutoff_hz} Hz must lie between 0 and half the rate "
                         f"{rate_hz / 2:g} Hz")
    k = math.tan(math.pi * cutoff_hz / rate_hz)      # prewarped, per unit of 2 fs
    q = math.sqrt(2.0)
    norm = 1.0 / (1.0 + q * k + k * k)
    b0, b1, b2 = norm, -2.0 * norm, norm
    a1, a2 = 2.0 * (k * k - 1.0) * norm, (1.0 - q * k + k * k) * norm
    u = a - a[0]
    y = np.empty_like(u)
    s1 = s2 = 0.0
    for i, xi in enumerate(u.tolist()):               # direct form II transposed
        yi = b0 * xi + s1
        s1 = b1 * xi - a1 * yi + s2
        s2 = b2 * xi - a2 * yi
        y[i] = yi
    return rms(y)
