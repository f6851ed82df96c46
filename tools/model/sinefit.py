"""Least-squares amplitude and phase of a sinusoid of known frequency (Zhao et al. 2015, eqs. 12-15).

y(t) = A sin(w t + phi) = c1 sin(w t) + c2 cos(w t) with c1 = A cos(phi), c2 = A sin(phi);
stack Psi = [sin(w t_k), cos(w t_k)] and solve Psi c = Y in the least-squares sense (eq. 14);
A = sqrt(c1^2 + c2^2), phi = atan2(c2, c1) (eq. 15, with the quadrant kept).

An optional constant column absorbs a DC offset (a drift or a bias of the sensor) so that it
does not leak into c1, c2. With white noise of standard deviation sigma and N samples spanning
whole periods, c1 and c2 each have standard deviation sigma * sqrt(2 / N).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.model import IdentError

__all__ = ["SineFit", "fit_sine", "frequency_point", "coefficient_sigma"]


@dataclass(frozen=True, slots=True)
class SineFit:
    amplitude: float        # same unit as the signal
    phase_rad: float        # phase of A sin(w t + phi), in (-pi, pi]
    offset: float           # fitted constant (0 when not fitted)
    residual_rms: float     # rms of y - fit, same unit as the signal


def fit_sine(t_s: np.ndarray, y: np.ndarray, freq_hz: float, fit_offset: bool = True) -> SineFit:
    """Eqs. 13-15: amplitude and phase of ``y`` sampled at ``t_s`` at the known ``freq_hz``."""
    t = np.asarray(t_s, dtype=float)
    yy = np.asarray(y, dtype=float)
    if t.shape != yy.shape or t.ndim != 1:
        raise IdentError("time and signal must be 1-D arrays of the same length")
    ncol = 3 if fit_offset else 2
    if t.size < ncol:
        raise IdentError(f"need at least {ncol} samples for a sine fit, got {t.size}")
    if not (math.isfinite(freq_hz) and freq_hz > 0):
        raise IdentError(f"frequency must be > 0 Hz, got {freq_hz}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(yy))):
        raise IdentError("the trace holds non-finite samples")
    w = 2.0 * math.pi * freq_hz
    psi = np.empty((t.size, ncol))
    np.sin(w * t, out=psi[:, 0])
    np.cos(w * t, out=psi[:, 1])
    if fit_offset:
        psi[:, 2] = 1.0
    c, *_ = np.linalg.lstsq(psi, yy, rcond=None)
    resid = yy - psi @ c
    return SineFit(
        amplitude=float(math.hypot(c[0], c[1])),
        phase_rad=float(math.atan2(c[1], c[0])),
        offset=float(c[2]) if fit_offset else 0.0,
        residual_rms=float(math.sqrt(np.mean(resid * resid))),
    )


def frequency_point(t_s: np.ndarray, u: np.ndarray, y: np.ndarray, freq_hz: float) -> complex:
    """The measured frequency response y/u at ``freq_hz``: ratio of the two fitted phasors."""
    fu = fit_sine(t_s, u, freq_hz)
    fy = fit_sine(t_s, y, freq_hz)
    if fu.amplitude <= 0.0:
        raise IdentError(f"the excitation at {freq_hz} Hz has zero amplitude")
    return complex((fy.amplitude / fu.amplitude) * np.exp(1j * (fy.phase_rad - fu.phase_rad)))


def coefficient_sigma(noise_sigma: float, n_samples: int) -> float:
    """Standard deviation of c1 or c2 for white noise over whole periods: sigma sqrt(2/N)."""
    return noise_sigma * math.sqrt(2.0 / n_samples)
