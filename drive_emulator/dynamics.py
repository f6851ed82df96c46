"""Exact zero-order-hold discretisation of the motor + two-mass load (pure numpy, no clock).

State x = [theta_m, omega_m, delta, omega_l] (rad, rad/s, rad, rad/s), delta = theta_m - theta_l
(the spring twist), inputs u = [T_motor, T_load] (N m, applied to the motor and the load side).

    d theta_m = omega_m
    J_m d omega_m = T_motor - K delta - c (omega_m - omega_l)
    d delta   = omega_m - omega_l
    J_l d omega_l = K delta + c (omega_m - omega_l) - b omega_l + T_load

A rigid plant (K = 0 by configuration) is one inertia J_m + J_l with omega_l = omega_m and
delta = 0. With the inputs held over a step the update x+ = Ad x + Bd u is exact, so a 600 Hz mode
at a 2 kHz step rate keeps its frequency and its energy (the matrix exponential, not Euler).
"""

from __future__ import annotations

import numpy as np

from numerics.linalg import expm

__all__ = ["continuous_matrices", "discretise", "expm"]


def continuous_matrices(jm: float, jl: float, k: float, c: float, b: float,
                        rigid: bool) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the continuous model above."""
    a = np.zeros((4, 4))
    bm = np.zeros((4, 2))
    a[0, 1] = 1.0
    if rigid:
        j = jm + jl
        a[1, 1] = -b / j
        a[3, 1] = -b / j
        bm[1, 0] = bm[1, 1] = 1.0 / j
        bm[3, 0] = bm[3, 1] = 1.0 / j
        return a, bm
    a[1, 1] = -c / jm
    a[1, 2] = -k / jm
    a[1, 3] = c / jm
    a[2, 1] = 1.0
    a[2, 3] = -1.0
    a[3, 1] = c / jl
    a[3, 2] = k / jl
    a[3, 3] = -(c + b) / jl
    bm[1, 0] = 1.0 / jm
    bm[3, 1] = 1.0 / jl
    return a, bm


def discretise(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH (Ad, Bd) through the exponential of the augmented matrix [[A, B], [0, 0]]."""
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a * dt
    aug[:n, n:] = b * dt
    e = expm(aug)
    return e[:n, :n], e[:n, n:]
