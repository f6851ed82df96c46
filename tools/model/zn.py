"""Ziegler-Nichols baseline on the identified model (the classic closed-loop rule).

The ultimate gain Ku and period Tu are found on the model itself: the proportional-only
position loop L(z) = Kp G(z) z^-d (G the zero-order-hold discretisation of position / velocity
command at the controller period, d the I/O delay in cycles) has a phase of -180 degrees at
w_u; Ku = 1 / |G(e^{j w_u T}) e^{-j w_u T d}|, Tu = 2 pi / w_u. That is exactly the gain at which
a P-only loop would oscillate steadily, without running the oscillation experiment.

The classic PD rule (Ziegler & Nichols 1942): Kp = 0.8 Ku, Td = Tu / 8, so Kd = Kp Td. The rule
has no feed-forward term, so Kaff = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.model import IdentError
from tools.model.simulate import Gains, PlantModel, discretize

__all__ = ["Ultimate", "ultimate_gain", "zn_pd"]


@dataclass(frozen=True, slots=True)
class Ultimate:
    ku_per_s: float
    tu_s: float
    w_u_radps: float


def _open_loop(plant: PlantModel, period_s: float, io_delay_cycles: int, w: np.ndarray) -> np.ndarray:
    ad, gd, cp, _ = discretize(plant, period_s)
    z = np.exp(1j * w * period_s)
    out = np.empty(w.shape, dtype=complex)
    eye = np.eye(4)
    for i, zi in enumerate(z):
        out[i] = cp @ np.linalg.solve(zi * eye - ad, gd) * zi ** (-io_delay_cycles)
    return out


def ultimate_gain(plant: PlantModel, period_s: float, io_delay_cycles: int = 1,
                  derivative: bool = False) -> Ultimate:
    """Ku and Tu of the proportional position loop (phase crossover by bisection).

    ``derivative`` True: the ultimate gain of the derivative-only loop Kd (1 - z^-1) / T G(z)
    instead (Ku is then the dimensionless Kd at which that loop oscillates).
    """
    w_nyq = math.pi / period_s

    def loop(wv: np.ndarray) -> np.ndarray:
        g = _open_loop(plant, period_s, io_delay_cycles, wv)
        if derivative:
            g = g * (1.0 - np.exp(-1j * wv * period_s)) / period_s
        return g

    w = np.logspace(0, math.log10(0.999 * w_nyq), 400)
    ph = np.unwrap(np.angle(loop(w)))
    # the P loop starts at -90 degrees (integrator), the D loop at 0; find the first -180 crossing
    below = np.nonzero(ph <= -math.pi)[0]
    if below.size == 0 or below[0] == 0:
        raise IdentError("the model's loop never reaches -180 degrees below the Nyquist "
                         "frequency: no ultimate gain")
    lo, hi = w[below[0] - 1], w[below[0]]
    w0, ph0 = lo, ph[below[0] - 1]      # a point above -180 degrees, phase known unwrapped
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        pm = np.unwrap(np.angle(loop(np.array([w0, mid]))))
        if ph0 + (pm[1] - pm[0]) > -math.pi:
            lo = mid
        else:
            hi = mid
    wu = 0.5 * (lo + hi)
    g = loop(np.array([wu]))[0]
    return Ultimate(ku_per_s=float(1.0 / abs(g)), tu_s=float(2 * math.pi / wu), w_u_radps=float(wu))


def zn_pd(u: Ultimate) -> Gains:
    """Classic Ziegler-Nichols PD: Kp = 0.8 Ku, Kd = Kp Tu / 8, no feed-forward."""
    kp = 0.8 * u.ku_per_s
    return Gains(kp_per_s=kp, kd=kp * u.tu_s / 8.0, kaff_s=0.0)
