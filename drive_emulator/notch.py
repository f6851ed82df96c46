"""The drive's notch (band-stop) filters on the torque command: coefficients and reference.

A notch as vendors' drives have it (Panasonic MINAS Pr2.01..2.06, Yaskawa Pn409..Pn40C): a
second-order band-stop between the torque command filter and the current loop, computed at
the servo rate. The continuous prototype, with w0 = 2 pi f0, width w = the -3 dB bandwidth of
the full notch divided by f0 (= 1/Q) and depth d = gain at the centre (0 = full notch,
1 = pass-through)::

    H(s) = (s^2 + d w w0 s + w0^2) / (s^2 + w w0 s + w0^2)

is discretised by the bilinear transform with prewarping at w0 (s = K (1 - z^-1) / (1 + z^-1),
K = w0 / tan(w0 T / 2)), so the discrete filter has exactly depth d at exactly f0 and unit gain
at DC and at the Nyquist frequency. The loop runs it in direct form II transposed.

| parameter | unit | range (raw) | meaning |
|---|---|---|---|
| frequency | Hz | 50..5000 | centre; 5000 (``NOTCH_OFF_HZ``) = off, as MINAS |
| width | - | 0.05..5.00 | bandwidth / centre frequency = 1/Q |
| depth | % | 0..100 | gain at the centre; 100 = pass-through |

A notch is pass-through (and the loop skips it, so "off" is bit-identical to no filter) when
its frequency is ``NOTCH_OFF_HZ``, when the depth is 100 %, or when the frequency is at or
above half the servo rate: a sampled loop cannot shape a band it cannot represent.
"""

from __future__ import annotations

import math

from protocol.vendor import NOTCH_OFF_HZ

__all__ = ["NOTCH_OFF_HZ", "NotchCoefficients", "notch_active", "notch_coefficients",
           "notch_response_continuous", "notch_response_discrete", "notch_steady_state"]

#: (b0, b1, b2, a1, a2) of y[k] = b0 x[k] + b1 x[k-1] + b2 x[k-2] - a1 y[k-1] - a2 y[k-2]
NotchCoefficients = tuple[float, float, float, float, float]


def notch_active(freq_hz: float, depth_pct: float, rate_hz: float) -> bool:
    """True when the notch shapes anything (see the module docstring for "off")."""
    return freq_hz < NOTCH_OFF_HZ and depth_pct < 100.0 and freq_hz < 0.5 * rate_hz


def notch_coefficients(freq_hz: float, width: float, depth_pct: float,
                       rate_hz: float) -> NotchCoefficients | None:
    """Biquad coefficients of the notch at servo rate ``rate_hz``; None when it is off."""
    if not notch_active(freq_hz, depth_pct, rate_hz):
        return None
    if not (freq_hz > 0.0 and width > 0.0 and 0.0 <= depth_pct <= 100.0 and rate_hz > 0.0):
        raise ValueError(f"notch: need frequency > 0 Hz, width > 0, depth 0..100 % "
                         f"(got {freq_hz!r} Hz, {width!r}, {depth_pct!r} %)")
    w0 = 2.0 * math.pi * freq_hz
    k = w0 / math.tan(w0 / (2.0 * rate_hz))
    bw = width * w0
    d = depth_pct / 100.0
    k2, w02 = k * k, w0 * w0
    m0 = k2 + bw * k + w02
    return ((k2 + d * bw * k + w02) / m0, 2.0 * (w02 - k2) / m0, (k2 - d * bw * k + w02) / m0,
            2.0 * (w02 - k2) / m0, (k2 - bw * k + w02) / m0)


def notch_steady_state(c: NotchCoefficients, x: float) -> tuple[float, float]:
    """The direct-form-II-transposed state (s1, s2) of a constant input ``x`` held forever
    (output = x: the notch has unit DC gain), so that a notch switched on, or changed, while
    a torque is commanded starts without a jump."""
    b0, b1, b2, a1, a2 = c
    s2 = (b2 - a2) * x
    return (b1 - a1) * x + s2, s2


def notch_response_continuous(f_hz: float, freq_hz: float, width: float,
                              depth_pct: float) -> complex:
    """H(j 2 pi f) of the continuous prototype (the analytic reference)."""
    s = 2j * math.pi * f_hz
    w0 = 2.0 * math.pi * freq_hz
    d = depth_pct / 100.0
    return (s * s + d * width * w0 * s + w0 * w0) / (s * s + width * w0 * s + w0 * w0)


def notch_response_discrete(c: NotchCoefficients, f_hz: float, rate_hz: float) -> complex:
    """H(e^{j 2 pi f / rate}) of the biquad ``c``."""
    wt = 2.0 * math.pi * f_hz / rate_hz
    z1 = complex(math.cos(wt), -math.sin(wt))
    b0, b1, b2, a1, a2 = c
    return (b0 + b1 * z1 + b2 * z1 * z1) / (1.0 + a1 * z1 + a2 * z1 * z1)
