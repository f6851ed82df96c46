"""The readable reference twin of firmware_py/scara_comp.py: the same maths over numpy arrays.

Allocating, vectorised over time, written from the equations in docs/scara.md rather than from
the block: the 8th-degree move (``move_reference``), the arm's inverse dynamics (``arm_torque``),
the ideal motor angle and motor reference (``ideal_motor_angle``, ``ideal_motor_reference``),
the regressors of eq. 6 (``regressors``) and the recursive estimator (``RlsReference``).
Tests compare the block against these.
"""

from __future__ import annotations

import numpy as np

__all__ = ["move_reference", "arm_torque", "arm_torque_regressor", "regressors",
           "ideal_motor_reference", "ideal_motor_angle", "RlsReference"]


def move_reference(t, start: float, end: float, T: float, T1: float) -> np.ndarray:
    """Rows q, q', q'', q''', q'''' of the move at the times ``t`` (shape (5, len(t))).

    The acceleration over [0, T1] is 140 V/T1 tau^3 (1-tau)^3; q follows by integration with
    numpy's polynomial class (not by the block's hand-expanded terms)."""
    t = np.asarray(t, dtype=float)
    V = (end - start) / (T - T1)
    P = np.polynomial.Polynomial
    tau = P([0.0, 1.0 / T1])
    acc = 140.0 * V / T1 * tau ** 3 * (1 - tau) ** 3
    vel = acc.integ()
    pos = vel.integ()
    polys = [pos, vel, acc, acc.deriv(1), acc.deriv(2)]
    out = np.zeros((5, t.size))
    d_acc = pos(T1)
    for k, poly in enumerate(polys):
        ramp = poly(t)
        mirror = poly(T - t) * (-1) ** (k + 1)
        if k == 0:
            mirror = (end - start) - poly(T - t)
        cruise = np.zeros_like(t)
        if k == 0:
            cruise = d_acc + V * (t - T1)
        elif k == 1:
            cruise = np.full_like(t, V)
        seg = np.where(t < T1, ramp, np.where(t > T - T1, mirror, cruise))
        if k == 0:
            seg = start + np.where(t <= 0, 0.0, np.where(t >= T, end - start, seg))
        else:
            seg = np.where((t <= 0) | (t >= T), 0.0, seg)
        out[k] = seg
    return out


def arm_torque(q, qd, qdd, M12, m11, m12, b1, b2) -> np.ndarray:
    """tau = M(q) q'' + h(q, q') of eq. 1; q, qd, qdd of shape (2, n)."""
    c2 = np.cos(q[1])
    s2 = np.sin(q[1])
    M = np.array([[m11 + 2 * M12 * c2, m12 + M12 * c2], [m12 + M12 * c2, np.full_like(c2, m12)]])
    h = np.array([-M12 * s2 * qd[1] * (2 * qd[0] + qd[1]) + b1 * qd[0],
                  M12 * s2 * qd[0] ** 2 + b2 * qd[1]])
    return np.einsum("ijn,jn->in", M, qdd) + h


def arm_torque_regressor(q, qd, qdd) -> tuple[np.ndarray, np.ndarray]:
    """Y1 (4, n) for (M12, m11, m12, b1) and Y2 (3, n) for (M12, m12, b2): tau_j = Y_j . X."""
    c2 = np.cos(q[1])
    s2 = np.sin(q[1])
    Y1 = np.array([c2 * (2 * qdd[0] + qdd[1]) - s2 * qd[1] * (2 * qd[0] + qd[1]),
                   qdd[0], qdd[1], qd[0]])
    Y2 = np.array([c2 * qdd[0] + s2 * qd[0] ** 2, qdd[0] + qdd[1], qd[1]])
    return Y1, Y2


def regressors(ref1: np.ndarray, ref2: np.ndarray, jm, dm, kp) -> tuple[np.ndarray, np.ndarray]:
    """f0 (2, n) and f (14, n) of eq. 6 from the two joints' reference rows (5, n) each.

    Y' and Y'' are the time derivatives of the torque regressors along q_d, from the chain
    rule written as jets: every signal is a truncated Taylor series in time (3 coefficients)."""
    def jet(row, k):
        # Taylor coefficients of q^(k) along time: (q^(k), q^(k+1), q^(k+2) / 2)
        return np.array([row[k], row[k + 1], row[k + 2] / 2.0])

    def mul(a, b):
        return np.array([a[0] * b[0], a[0] * b[1] + a[1] * b[0],
                         a[0] * b[2] + a[1] * b[1] + a[2] * b[0]])

    def cos_sin(a):
        c0, s0 = np.cos(a[0]), np.sin(a[0])
        c = np.array([c0, -s0 * a[1], -s0 * a[2] - 0.5 * c0 * a[1] ** 2])
        s = np.array([s0, c0 * a[1], c0 * a[2] - 0.5 * s0 * a[1] ** 2])
        return c, s

    q1, v1, a1 = jet(ref1, 0), jet(ref1, 1), jet(ref1, 2)
    q2, v2, a2 = jet(ref2, 0), jet(ref2, 1), jet(ref2, 2)
    c2, s2 = cos_sin(q2)
    Y1 = [mul(c2, 2 * a1 + a2) - mul(s2, mul(v2, 2 * v1 + v2)), a1, a2, v1]
    Y2 = [mul(c2, a1) + mul(s2, mul(v1, v1)), a1 + a2, v2]
    n = ref1.shape[1]
    f0 = np.array([ref1[0] + (dm[0] * ref1[1] + jm[0] * ref1[2]) / kp[0],
                   ref2[0] + (dm[1] * ref2[1] + jm[1] * ref2[2]) / kp[1]])
    f = np.zeros((14, n))
    for j, (Ys, base) in enumerate(((Y1, 0), (Y2, 8))):
        nj = len(Ys)
        for i, Y in enumerate(Ys):
            y0, y1, y2 = Y[0], Y[1], 2.0 * Y[2]
            f[base + i] = y0 + (dm[j] * y1 + jm[j] * y2) / kp[j]
            f[base + nj + i] = y0 / kp[j]
    return f0, f


def ideal_motor_angle(ref1, ref2, M12, m11, m12, b1, b2, KS1, KS2) -> np.ndarray:
    """p = q_d + tau(q_d) / K_S: the motor angles (arm side) for which the arm follows q_d."""
    q = np.array([ref1[0], ref2[0]])
    tau = arm_torque(q, np.array([ref1[1], ref2[1]]), np.array([ref1[2], ref2[2]]),
                     M12, m11, m12, b1, b2)
    return q + tau / np.array([[KS1], [KS2]])


def ideal_motor_reference(ref1, ref2, M12, m11, m12, b1, b2, KS1, KS2, jm, dm, kp,
                          dt: float) -> np.ndarray:
    """The exact inverse dynamics of the flexible system, u = p + (Jm p'' + Dm p' + tau)/Kp,
    with p'' and p' of p = q_d + tau/K_S taken by numpy.gradient (for plots, not for tests of
    round-off)."""
    p = ideal_motor_angle(ref1, ref2, M12, m11, m12, b1, b2, KS1, KS2)
    q = np.array([ref1[0], ref2[0]])
    tau = (p - q) * np.array([[KS1], [KS2]])
    dp = np.gradient(p, dt, axis=1)
    ddp = np.gradient(dp, dt, axis=1)
    jm = np.asarray(jm)[:, None]
    dm = np.asarray(dm)[:, None]
    kp = np.asarray(kp)[:, None]
    return p + (jm * ddp + dm * dp + tau) / kp


class RlsReference:
    """Plain RLS with forgetting over the 14 relative parameters (the estimator's maths)."""

    def __init__(self, catalogue, prior_rel: float, forgetting: float) -> None:
        self.cat = np.asarray(catalogue, dtype=float)
        self.theta = np.ones(self.cat.size)
        self.P = np.eye(self.cat.size) * prior_rel ** 2
        self.lam = forgetting

    def forget(self) -> None:
        self.P = self.P / self.lam

    def update(self, row_phys: np.ndarray, y: float, var: float) -> None:
        r = row_phys * self.cat
        Pr = self.P @ r
        g = Pr / (var + r @ Pr)
        self.theta = self.theta + g * (y - r @ self.theta)
        self.P = self.P - np.outer(g, Pr)

    @property
    def phi(self) -> np.ndarray:
        return self.cat * self.theta
