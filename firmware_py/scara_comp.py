"""Adaptive nonlinear compensation for a flexible-joint SCARA (Kato, Fujii, Hayakawa 1991).

The block runs once per SYNC period in front of two drives in CSP mode. Per move it generates
the arm reference q_d (the paper's 8th-degree polynomial in time, ``traj_point``), computes the
feed-forward motor reference of eq. 6

    u_j = f_j0(q_d) + sum_i phi_ji f_ji(q_d)       j = 1, 2;  n1 = 8, n2 = 6

and, when ``estimate`` is set, updates the phi's recursively from the measured motor angles
and the reference arm angles (eqs. 7-9). All angles are arm-side [rad] (motor angle / gear).

The model (``docs/scara.md`` derives it): with the drive's PD servo (arm-side gains Kp, Dm and
motor inertia Jm, known to the drive's designer) and the joint spring K_S,j,

    p_j  = q_j + tau_j / K_S,j                            motor angle from eqs. 1 and 3
    u_j  = p_j + (Jm_j p_j'' + Dm_j p_j' + tau_j) / Kp_j  eq. 2 solved for u
    tau  = M(q) q'' + h(q, q') = sum_X X Y_X(q, q', q'')  linear in X = M12, m11, m12, b1, b2

so phi_1 = (M12/K_S1, m11/K_S1, m12/K_S1, b1/K_S1, M12, m11, m12, b1) with regressors
Y + (Dm/Kp) Y' + (Jm/Kp) Y'' (the first four) and Y/Kp (the last four); phi_2 = (M12/K_S2,
m12/K_S2, b2/K_S2, M12, m12, b2); f_j0 = q_j + (Dm_j q_j' + Jm_j q_j'') / Kp_j. Y' and Y'' need
q_d up to its 4th derivative, which is why the reference is an 8th-degree polynomial.

Estimation (eq. 8 in its recursive least-squares form: the gain matrix Gamma is the RLS
covariance P, which makes the step invariant to the regressors' scales). The generalised
motor-angle error of joint j is the applied reference minus the reference the model needs for
the *measured* motor motion, divided through by the servo gain:

    tau_j  = Kp_j (u_j - p_j) - Jm_j p_j'' - Dm_j p_j'     the spring torque, from eq. 2 and p
    q      = p - tau / K_S                                 the arm angle, from eq. 3
    eps_j  = (tau_j - sum_i phi_i g_ji(p, tau)) / Kp_j     eq. 1 along q, to first order in tau/K_S

g_ji are the torque regressors of eq. 1 at q = p - tau/K_S, expanded to first order in the
deflection tau/K_S: the products phi = X/K_S appear with derivatives of tau, the plain X with
those of p (docs/scara.md writes g out). The derivatives up to the 4th come from 5-point central
differences of the last five samples, so the equation is formed two cycles late. The paper
evaluates its regressors along q_d; along the measured motion the equation holds whatever the
current phi's are (with wrong phi's the arm leaves q_d and f(q_d) would bias the estimate).

The penalty terms of eq. 9 are pseudo-measurements of the constraints with a small variance (the
paper's "very large" lambda): per joint phi_(X/KS) - c_j phi_X = 0 with c_j = 1/K_S,j the
consensus of the previous estimates (Delta J1), and M12, m12 equal in both joints (Delta J2, J3).
The phi's are estimated relative to their catalogue values and clamped to [rel_min, rel_max].
Updates run during a move and ``settle_s`` after it (where the regressors are zero nothing is
learnt and the forgetting would wind the covariance up).

States (``ScaraState``)::

    IDLE --execute rising--> HOLD --move rising--> MOVE --end of move--> HOLD
    any --problem--> ERROR --execute falls--> IDLE;  HOLD/MOVE --execute falls--> IDLE

Handshake: ``busy`` while running; ``done`` pulses for one cycle at the end of a move;
``error``/``error_id`` stay until ``execute`` falls. On the rising edge of ``execute`` the
reference starts at the measured motor angles.

Error ids (``ScaraError``):
    NONE              no error.
    NONFINITE_INPUT   a measured angle or a move input was NaN or infinite.
    INVALID_MOVE      move_time_s <= 0, accel_time_s <= 0 or > move_time_s / 2, a move
                      longer than ``max_move_time_s``, or a move requested while one runs.
    FOLLOWING_ERROR   a motor angle left the reference by more than ``max_following_error_rad``.
    DIVERGED          the estimator's state became non-finite (it is reset to the catalogue).
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from firmware_py.errors import ConfigError

__all__ = ["ScaraCompConfig", "ScaraCompIn", "ScaraCompOut", "ScaraState", "ScaraError",
           "ScaraCompensator", "traj_point", "scara_regressors", "PHI_NAMES", "N_PHI",
           "phi_from_physical"]

# phi index: joint 1 = 0..7, joint 2 = 8..13
PHI_NAMES = ("M12/KS1", "m11/KS1", "m12/KS1", "b1/KS1", "M12_1", "m11_1", "m12_1", "b1_1",
             "M12/KS2", "m12/KS2", "b2/KS2", "M12_2", "m12_2", "b2_2")
N_PHI = 14
_PSI_STEP = 0.05       # largest change of a physical parameter per Gauss-Newton step (relative)
N1 = 8
N2 = 6


def phi_from_physical(M12: float, m11: float, m12: float, b1: float, b2: float,
                      KS1: float, KS2: float) -> tuple[float, ...]:
    """The 14 phi's (PHI_NAMES order) of physical parameters (Table 1's products)."""
    return (M12 / KS1, m11 / KS1, m12 / KS1, b1 / KS1, M12, m11, m12, b1,
            M12 / KS2, m12 / KS2, b2 / KS2, M12, m12, b2)


class ScaraState(IntEnum):
    IDLE = 0
    HOLD = 10
    MOVE = 20
    ERROR = 99


class ScaraError(IntEnum):
    NONE = 0
    NONFINITE_INPUT = 1
    INVALID_MOVE = 2
    FOLLOWING_ERROR = 3
    DIVERGED = 4


def traj_point(t: float, start: float, end: float, move_time_s: float, accel_time_s: float,
               out, base: int = 0) -> None:
    """The arm reference at time ``t`` of a move: out[base..base+4] = q, q', q'', q''', q''''.

    Acceleration a(t) = 140 V / T1 * tau^3 (1 - tau)^3 (tau = t / T1) over [0, T1], constant
    velocity V, and the mirror image over [T - T1, T]: q is of degree 8 in t, and q'' ... q''''
    are zero at both ends of each phase (4th derivative continuous). V = (end - start)/(T - T1).
    """
    T = move_time_s
    T1 = accel_time_s
    V = (end - start) / (T - T1)
    if t <= 0.0:
        out[base] = start
        out[base + 1] = out[base + 2] = out[base + 3] = out[base + 4] = 0.0
        return
    if t >= T:
        out[base] = end
        out[base + 1] = out[base + 2] = out[base + 3] = out[base + 4] = 0.0
        return
    mirror = t > T - T1
    if t < T1 or mirror:
        tau = (T - t if mirror else t) / T1
        tau2 = tau * tau
        tau3 = tau2 * tau
        om = 1.0 - tau
        A = 140.0 * V / T1
        x = V * T1 * 140.0 * tau3 * tau2 * (1.0 / 20.0 - tau / 10.0 + tau2 / 14.0
                                             - tau3 / 56.0)
        v = V * 140.0 * tau2 * tau2 * (0.25 - 0.6 * tau + 0.5 * tau2 - tau3 / 7.0)
        a = A * tau3 * om * om * om
        j = A / T1 * 3.0 * tau2 * om * om * (1.0 - 2.0 * tau)
        s = A / (T1 * T1) * 6.0 * tau * om * (1.0 - 5.0 * tau + 5.0 * tau2)
        if mirror:
            out[base] = end - x
            out[base + 1] = v
            out[base + 2] = -a
            out[base + 3] = j
            out[base + 4] = -s
        else:
            out[base] = start + x
            out[base + 1] = v
            out[base + 2] = a
            out[base + 3] = j
            out[base + 4] = s
        return
    out[base] = start + V * T1 * 0.5 + V * (t - T1)
    out[base + 1] = V
    out[base + 2] = out[base + 3] = out[base + 4] = 0.0


def scara_regressors(qd, jm1: float, dm1: float, kp1: float, jm2: float, dm2: float, kp2: float,
                     f, y) -> None:
    """Regressors of eq. 6 at one time.

    ``qd``: 10 values, joint 1's q, q', q'', q''', q'''' then joint 2's. Writes ``f`` (16 values:
    f_10, f_20, then the 14 f_ji in PHI_NAMES order) and ``y`` (7 values: the torque regressors
    Y1_M12, Y1_m11, Y1_m12, Y1_b1, Y2_M12, Y2_m12, Y2_b2, used by the estimator).
    """
    x1, v1, a1, j1, s1 = qd[0], qd[1], qd[2], qd[3], qd[4]
    x2, v2, a2, j2, s2 = qd[5], qd[6], qd[7], qd[8], qd[9]
    C = math.cos(x2)
    S = math.sin(x2)
    C1 = -S * v2
    S1 = C * v2
    C2 = -C * v2 * v2 - S * a2
    S2 = -S * v2 * v2 + C * a2
    # Y1_M12 = C (2 a1 + a2) - S (2 v1 v2 + v2^2)
    A0 = 2.0 * a1 + a2
    A1 = 2.0 * j1 + j2
    A2 = 2.0 * s1 + s2
    B0 = 2.0 * v1 * v2 + v2 * v2
    B1 = 2.0 * a1 * v2 + 2.0 * v1 * a2 + 2.0 * v2 * a2
    B2 = 2.0 * j1 * v2 + 4.0 * a1 * a2 + 2.0 * v1 * j2 + 2.0 * a2 * a2 + 2.0 * v2 * j2
    y1M = C * A0 - S * B0
    y1M_1 = C1 * A0 + C * A1 - S1 * B0 - S * B1
    y1M_2 = C2 * A0 + 2.0 * C1 * A1 + C * A2 - S2 * B0 - 2.0 * S1 * B1 - S * B2
    # Y2_M12 = C a1 + S v1^2
    D0 = v1 * v1
    D1 = 2.0 * v1 * a1
    D2 = 2.0 * a1 * a1 + 2.0 * v1 * j1
    y2M = C * a1 + S * D0
    y2M_1 = C1 * a1 + C * j1 + S1 * D0 + S * D1
    y2M_2 = C2 * a1 + 2.0 * C1 * j1 + C * s1 + S2 * D0 + 2.0 * S1 * D1 + S * D2
    c1d = dm1 / kp1
    c1j = jm1 / kp1
    c2d = dm2 / kp2
    c2j = jm2 / kp2
    f[0] = x1 + c1d * v1 + c1j * a1
    f[1] = x2 + c2d * v2 + c2j * a2
    # joint 1: X/KS1 for X = M12, m11 (Y = a1), m12 (Y = a2), b1 (Y = v1)
    f[2] = y1M + c1d * y1M_1 + c1j * y1M_2
    f[3] = a1 + c1d * j1 + c1j * s1
    f[4] = a2 + c1d * j2 + c1j * s2
    f[5] = v1 + c1d * a1 + c1j * j1
    inv1 = 1.0 / kp1
    f[6] = y1M * inv1
    f[7] = a1 * inv1
    f[8] = a2 * inv1
    f[9] = v1 * inv1
    # joint 2: X/KS2 for X = M12, m12 (Y = a1 + a2), b2 (Y = v2)
    f[10] = y2M + c2d * y2M_1 + c2j * y2M_2
    f[11] = (a1 + a2) + c2d * (j1 + j2) + c2j * (s1 + s2)
    f[12] = v2 + c2d * a2 + c2j * j2
    inv2 = 1.0 / kp2
    f[13] = y2M * inv2
    f[14] = (a1 + a2) * inv2
    f[15] = v2 * inv2
    y[0] = y1M
    y[1] = a1
    y[2] = a2
    y[3] = v1
    y[4] = y2M
    y[5] = a1 + a2
    y[6] = v2


def _finite(x: float) -> bool:
    return x - x == 0.0


def _solve_spd7(A, b, L) -> bool:
    """Solve A x = b in place (x into b) for a symmetric positive definite 7x7 A by Cholesky
    into the preallocated L; False when A is not positive definite."""
    n = 7
    for i in range(n):
        for j in range(i + 1):
            acc = A[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                if not (acc > 0.0):
                    return False
                L[i, i] = math.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= L[i, k] * b[k]
        b[i] = acc / L[i, i]
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for k in range(i + 1, n):
            acc -= L[k, i] * b[k]
        b[i] = acc / L[i, i]
    return True


@dataclass(frozen=True, slots=True)
class ScaraCompConfig:
    """Construction-time settings.

    | field | unit | meaning |
    |---|---|---|
    | period_s | s | SYNC period (paper: 2 ms) |
    | jm_arm_kgm2 | kg m^2 | per joint: motor inertia, arm side (known servo data) |
    | dm_arm_nm_s_per_rad | N m s/rad | per joint: servo D gain + motor viscous, arm side |
    | kp_arm_nm_per_rad | N m/rad | per joint: servo P gain, arm side |
    | phi_catalogue | - | the 14 phi's from catalogue values (start, and the scale) |
    | forgetting | - | RLS forgetting factor per update (memory ~ 1/(1-f) updates) |
    | prior_rel | - | prior std of each phi relative to its catalogue value |
    | noise_rad | rad | assumed std of the generalised errors (model mismatch, noise) |
    | constraint_rel | - | std of the constraint pseudo-measurements (1/sqrt(lambda)) |
    | rel_min, rel_max | - | clamp of each phi relative to its catalogue value |
    | lead_cycles | - | set-point lead (1: the drive interpolates over one period) |
    | settle_s | s | estimation continues this long after a move |
    | gain_boost | - | factor on the covariance at a rising ``reset_gain`` (the refinement) |
    | filter_hz | Hz | corner of the low-pass applied alike to both sides of the equations |
    | max_following_error_rad | rad | |p - q_d| beyond this is FOLLOWING_ERROR |
    | max_move_time_s | s | longest move accepted |
    """

    period_s: float = 0.002
    jm_arm_kgm2: tuple[float, float] = (0.384, 0.05)
    dm_arm_nm_s_per_rad: tuple[float, float] = (256.64, 30.125)
    kp_arm_nm_per_rad: tuple[float, float] = (10240.0, 1200.0)
    phi_catalogue: tuple[float, ...] = field(default_factory=lambda: phi_from_physical(
        0.2, 1.2, 0.09, 1.0, 0.3, 1.0e4, 1.6e3))
    forgetting: float = 0.9995
    prior_rel: float = 0.5
    noise_rad: float = 5e-5
    constraint_rel: float = 1e-3
    rel_min: float = 0.05
    rel_max: float = 20.0
    lead_cycles: int = 1
    settle_s: float = 0.3
    gain_boost: float = 4.0
    filter_hz: float = 10.0
    max_following_error_rad: float = 0.2
    max_move_time_s: float = 60.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ConfigError(f"period_s must be > 0 s, got {self.period_s}")
        for name in ("jm_arm_kgm2", "dm_arm_nm_s_per_rad", "kp_arm_nm_per_rad"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(x) and x > 0 for x in v):
                raise ConfigError(f"{name} must be two finite values > 0, got {v}")
        if len(self.phi_catalogue) != N_PHI or not all(
                math.isfinite(x) and x > 0 for x in self.phi_catalogue):
            raise ConfigError(f"phi_catalogue must be {N_PHI} finite values > 0")
        if not (self.filter_hz < 0.25 / self.period_s):
            raise ConfigError(f"filter_hz must be below a quarter of the SYNC rate")
        if not (math.isfinite(self.gain_boost) and self.gain_boost >= 1.0):
            raise ConfigError(f"gain_boost must be >= 1, got {self.gain_boost}")
        if not (0.9 < self.forgetting <= 1.0):
            raise ConfigError(f"forgetting must be in (0.9, 1], got {self.forgetting}")
        for name in ("prior_rel", "noise_rad", "constraint_rel", "max_following_error_rad",
                     "max_move_time_s", "settle_s", "filter_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be finite and > 0, got {v}")
        if not (0 < self.rel_min < 1.0 < self.rel_max):
            raise ConfigError("need 0 < rel_min < 1 < rel_max")
        if self.lead_cycles not in (0, 1, 2):
            raise ConfigError(f"lead_cycles must be 0, 1 or 2, got {self.lead_cycles}")


@dataclass(slots=True)
class ScaraCompIn:
    """VAR_INPUT: measured motor angles (arm side) [rad]; a move: targets [rad], times [s]."""

    execute: bool = False
    estimate: bool = False
    move: bool = False
    reset_gain: bool = False
    act1_rad: float = 0.0
    act2_rad: float = 0.0
    target1_rad: float = 0.0
    target2_rad: float = 0.0
    move_time_s: float = 0.4
    accel_time_s: float = 0.165


@dataclass(slots=True)
class ScaraCompOut:
    """VAR_OUTPUT: set-points u [rad] for the drives, the reference q_d now (qd*) and at the
    set-point's time t_{k+lead} (ref*) [rad], the generalised errors [rad]."""

    busy: bool = False
    done: bool = False
    error: bool = False
    error_id: ScaraError = ScaraError.NONE
    in_motion: bool = False
    u1_rad: float = 0.0
    u2_rad: float = 0.0
    qd1_rad: float = 0.0
    qd2_rad: float = 0.0
    ref1_rad: float = 0.0
    ref2_rad: float = 0.0
    eps1: float = 0.0
    eps2: float = 0.0
    updates: int = 0
    saturated: bool = False



class ScaraCompensator:
    """The fixed-memory block: write ``inp``, call ``cycle()``, read ``out`` and ``phi``."""

    def __init__(self, config: ScaraCompConfig) -> None:
        self.config = config
        self.inp = ScaraCompIn()
        self.out = ScaraCompOut()
        c = config
        self._state = ScaraState.IDLE
        self._prev_execute = False
        self._prev_move = False
        self._prev_reset = False
        self._T = c.period_s
        self._cat = np.array(c.phi_catalogue, dtype=float)
        self.phi = np.array(c.phi_catalogue, dtype=float)      # physical phi (read-only out)
        self._theta = np.ones(N_PHI)                             # phi / catalogue
        self._P = np.zeros((N_PHI, N_PHI))
        self._tmp = np.zeros((N_PHI, N_PHI))
        # the data's information about theta (no prior, no constraints), for identifiability
        self.info = np.zeros((N_PHI, N_PHI))
        # the constrained estimate: psi (7 physical parameters relative to the catalogue)
        self._psi = np.ones(7)
        self._psi_prior = np.ones(7)
        self._phi_c = np.ones(N_PHI)
        self._J = np.zeros((N_PHI, 7))
        self._WJ = np.zeros((N_PHI, 7))
        self._W = np.zeros((7, 7))
        self._L = np.zeros((7, 7))
        self._g7 = np.zeros(7)
        self._e = np.zeros(N_PHI)
        # a weak pull to the catalogue: the prior's information (1 / prior_rel^2)
        self._mu = 1.0 / (config.prior_rel ** 2)
        self._r = np.zeros(N_PHI)
        self._Pr = np.zeros(N_PHI)
        self._reset_covariance(1.0)
        # move
        self._start = array("d", [0.0, 0.0])
        self._end = array("d", [0.0, 0.0])
        self._mt = 0.4
        self._at = 0.165
        self._t = 0.0
        self._qd = array("d", [0.0] * 10)
        # the slots computed for t_{k+lead} ... t_k: f (16), q_d (2), u (2)
        self._nslot = c.lead_cycles + 1
        self._f = array("d", [0.0] * 16)
        self._q0 = [array("d", [0.0] * 2) for _ in range(self._nslot)]
        self._u = [array("d", [0.0] * 2) for _ in range(self._nslot)]
        self._head = 0
        # the last five samples, newest first: p1, p2 (measured), u1, u2 (applied at t_k)
        self._ph = array("d", [0.0] * 20)
        self._np = 0
        self._settle_n = int(math.ceil(c.settle_s / c.period_s))
        self._active = 0
        self._g = array("d", [0.0] * 30)      # the two equations: y1, y2, row 1, row 2
        self._fs1 = array("d", [0.0] * 30)    # the low-pass's two stages
        self._fs2 = array("d", [0.0] * 30)
        self._fa = math.exp(-2.0 * math.pi * c.filter_hz * c.period_s)
        self._ydummy = array("d", [0.0] * 7)
        self._ks = array("d", [0.0, 0.0])
        self._servo = (c.jm_arm_kgm2[0], c.dm_arm_nm_s_per_rad[0], c.kp_arm_nm_per_rad[0],
                       c.jm_arm_kgm2[1], c.dm_arm_nm_s_per_rad[1], c.kp_arm_nm_per_rad[1])
        self._r_data = c.noise_rad * c.noise_rad
        self._r_con = c.constraint_rel * c.constraint_rel
        self._inv_f = 1.0 / c.forgetting

    @property
    def state(self) -> ScaraState:
        return self._state

    def _reset_covariance(self, scale: float) -> None:
        self._P.fill(0.0)
        v = (self.config.prior_rel * scale) ** 2
        for i in range(N_PHI):
            self._P[i, i] = v

    # ---------------------------------------------------------------- state machine
    def cycle(self) -> None:
        i = self.inp
        o = self.out
        rising = i.execute and not self._prev_execute
        self._prev_execute = i.execute
        move_rise = i.move and not self._prev_move
        self._prev_move = i.move
        reset_rise = i.reset_gain and not self._prev_reset
        self._prev_reset = i.reset_gain
        o.done = False
        if not i.execute:
            if self._state != ScaraState.IDLE:
                self._enter_idle()
            return
        if self._state == ScaraState.ERROR:
            return
        if not (_finite(i.act1_rad) and _finite(i.act2_rad)):
            self._fail(ScaraError.NONFINITE_INPUT)
            return
        if self._state == ScaraState.IDLE:
            if not rising:
                return
            self._begin()
        if reset_rise:
            # "larger Gamma's" for the refinement: the covariance scaled up, its shape (what the
            # data already told) kept
            self._P *= self.config.gain_boost
        if move_rise:
            if not self._start_move():
                return
        self._run()

    def _enter_idle(self) -> None:
        o = self.out
        o.busy = False
        o.done = False
        o.error = False
        o.error_id = ScaraError.NONE
        o.in_motion = False
        self._state = ScaraState.IDLE

    def _fail(self, error_id: ScaraError) -> None:
        o = self.out
        o.busy = False
        o.done = False
        o.error = True
        o.error_id = error_id
        o.in_motion = False
        self._state = ScaraState.ERROR

    def _begin(self) -> None:
        i = self.inp
        self._start[0] = self._end[0] = i.act1_rad
        self._start[1] = self._end[1] = i.act2_rad
        self._t = 0.0
        self._mt = 1.0
        self._at = 0.25
        self._np = 0
        self._active = 0
        for s in range(self._nslot):
            self._u[s][0] = i.act1_rad
            self._u[s][1] = i.act2_rad
            self._q0[s][0] = i.act1_rad
            self._q0[s][1] = i.act2_rad
        self._state = ScaraState.HOLD
        self.out.busy = True
        self.out.error = False
        self.out.error_id = ScaraError.NONE

    def _start_move(self) -> bool:
        i = self.inp
        c = self.config
        if not (_finite(i.target1_rad) and _finite(i.target2_rad) and _finite(i.move_time_s)
                and _finite(i.accel_time_s)):
            self._fail(ScaraError.NONFINITE_INPUT)
            return False
        if self._state == ScaraState.MOVE or not (
                0.0 < i.move_time_s <= c.max_move_time_s and 0.0 < i.accel_time_s
                and 2.0 * i.accel_time_s <= i.move_time_s):
            self._fail(ScaraError.INVALID_MOVE)
            return False
        self._start[0] = self._end[0]
        self._start[1] = self._end[1]
        self._end[0] = i.target1_rad
        self._end[1] = i.target2_rad
        self._mt = i.move_time_s
        self._at = i.accel_time_s
        # the move's time axis starts now (t_k): the set-point computed now is for t_{k+lead}
        self._t = 0.0
        self._state = ScaraState.MOVE
        return True

    def _run(self) -> None:
        i = self.inp
        o = self.out
        c = self.config
        T = self._T
        # the set-point the drives reach now (t_k) was computed lead cycles ago
        now = (self._head - (c.lead_cycles - 1)) % self._nslot
        h = (self._head + 1) % self._nslot
        ph = self._ph
        for k in range(19, 3, -1):
            ph[k] = ph[k - 4]
        ph[0] = i.act1_rad
        ph[1] = i.act2_rad
        ph[2] = self._u[now][0] if c.lead_cycles else ph[2]
        ph[3] = self._u[now][1] if c.lead_cycles else ph[3]
        o.qd1_rad = self._q0[now][0] if c.lead_cycles else o.qd1_rad
        o.qd2_rad = self._q0[now][1] if c.lead_cycles else o.qd2_rad
        if self._np < 5:
            self._np += 1
        # the reference and regressors at t_{k+lead} into the oldest slot
        self._head = h
        moving = self._state == ScaraState.MOVE
        tl = self._t + T * c.lead_cycles
        qd = self._qd
        traj_point(tl, self._start[0], self._end[0], self._mt, self._at, qd, 0)
        traj_point(tl, self._start[1], self._end[1], self._mt, self._at, qd, 5)
        f = self._f
        s = self._servo
        scara_regressors(qd, s[0], s[1], s[2], s[3], s[4], s[5], f, self._ydummy)
        self._q0[h][0] = qd[0]
        self._q0[h][1] = qd[5]
        phi = self.phi
        u1 = f[0]
        for k in range(N1):
            u1 += phi[k] * f[2 + k]
        u2 = f[1]
        for k in range(N2):
            u2 += phi[N1 + k] * f[2 + N1 + k]
        self._u[h][0] = u1
        self._u[h][1] = u2
        o.u1_rad = u1
        o.u2_rad = u2
        o.ref1_rad = qd[0]
        o.ref2_rad = qd[5]
        if c.lead_cycles == 0:
            ph[2] = u1
            ph[3] = u2
            o.qd1_rad = qd[0]
            o.qd2_rad = qd[5]
        if abs(i.act1_rad - o.qd1_rad) > c.max_following_error_rad or \
                abs(i.act2_rad - o.qd2_rad) > c.max_following_error_rad:
            self._fail(ScaraError.FOLLOWING_ERROR)
            return
        if moving:
            self._active = self._settle_n + 2
        elif self._active > 0:
            self._active -= 1
        if i.estimate and self._np >= 5:
            if not self._estimate(self._active > 0):
                self._reset_covariance(1.0)
                self._theta.fill(1.0)
                self._psi.fill(1.0)
                self._phi_c.fill(1.0)
                self.info.fill(0.0)
                np.multiply(self._cat, self._theta, out=self.phi)
                self._fail(ScaraError.DIVERGED)
                return
        o.in_motion = moving
        if moving:
            self._t += T
            if self._t >= self._mt + T * c.lead_cycles:
                self._state = ScaraState.HOLD
                o.done = True
                o.in_motion = False

    # ---------------------------------------------------------------- estimator
    def _update(self, y_meas: float, rvar: float) -> None:
        """One RLS measurement update with the row in self._r (theta units)."""
        P = self._P
        r = self._r
        Pr = self._Pr
        np.dot(P, r, out=Pr)
        rpr = float(np.dot(r, Pr))
        if not (rpr >= 0.0):
            # P lost its positive definiteness (round-off after very informative rows):
            # start the covariance again from the prior, keep the estimate
            self._reset_covariance(1.0)
            np.dot(P, r, out=Pr)
            rpr = float(np.dot(r, Pr))
        den = rvar + rpr
        err = y_meas - float(np.dot(r, self._theta))
        g = err / den
        self._theta += Pr * g
        np.outer(Pr, Pr, out=self._tmp)
        self._tmp *= 1.0 / den
        P -= self._tmp
        # keep P symmetric (the rank-one downdate drifts in round-off)
        np.add(P, P.T, out=self._tmp)
        np.multiply(self._tmp, 0.5, out=P)

    def _data_row(self, g, base: int, y_meas: float) -> float:
        r = self._r
        cat = self._cat
        phi = self.phi
        pred = 0.0
        for k in range(N_PHI):
            v = g[base + k]
            r[k] = v * cat[k]
            pred += phi[k] * v
        np.outer(r, r, out=self._tmp)
        self._tmp *= 1.0 / self._r_data
        self.info += self._tmp
        self._update(y_meas, self._r_data)
        return y_meas - pred

    def _project(self) -> None:
        """The constraints of eq. 9 with lambda -> infinity (the limit of the penalty method):
        the phi's nearest the data's estimate, in the data's information metric, among those of
        the form of Table 1. psi = (M12, m11, m12, b1, b2, 1/KS1, 1/KS2) relative to the
        catalogue; two Gauss-Newton steps per update from the previous psi, each limited to a
        relative change of _PSI_STEP per parameter (a trust region)."""
        psi = self._psi
        J = self._J
        th = self._phi_c
        W = self._W
        e = self._e
        info = self.info
        mu = self._mu
        for _ in range(2):
            m_, i_, k_, b1_, b2_, c1_, c2_ = psi[0], psi[1], psi[2], psi[3], psi[4], psi[5], psi[6]
            th[0] = m_ * c1_
            th[1] = i_ * c1_
            th[2] = k_ * c1_
            th[3] = b1_ * c1_
            th[4] = m_
            th[5] = i_
            th[6] = k_
            th[7] = b1_
            th[8] = m_ * c2_
            th[9] = k_ * c2_
            th[10] = b2_ * c2_
            th[11] = m_
            th[12] = k_
            th[13] = b2_
            J.fill(0.0)
            J[0, 0] = c1_
            J[0, 5] = m_
            J[1, 1] = c1_
            J[1, 5] = i_
            J[2, 2] = c1_
            J[2, 5] = k_
            J[3, 3] = c1_
            J[3, 5] = b1_
            J[4, 0] = 1.0
            J[5, 1] = 1.0
            J[6, 2] = 1.0
            J[7, 3] = 1.0
            J[8, 0] = c2_
            J[8, 6] = m_
            J[9, 2] = c2_
            J[9, 6] = k_
            J[10, 4] = c2_
            J[10, 6] = b2_
            J[11, 0] = 1.0
            J[12, 2] = 1.0
            J[13, 4] = 1.0
            np.subtract(th, self._theta, out=e)
            np.dot(info, J, out=self._WJ)
            np.dot(J.T, self._WJ, out=W)
            np.dot(self._WJ.T, e, out=self._g7)
            for k in range(7):
                W[k, k] += mu
                self._g7[k] += mu * (psi[k] - self._psi_prior[k])
            if not _solve_spd7(W, self._g7, self._L):
                return
            # a trust region: no parameter moves more than _PSI_STEP (relative) per step, so
            # that a direction the data barely see cannot throw the products far
            big = 0.0
            for k in range(7):
                a = abs(self._g7[k])
                if a > big:
                    big = a
            scale = 1.0 if big <= _PSI_STEP else _PSI_STEP / big
            for k in range(7):
                psi[k] = psi[k] - scale * self._g7[k]
            self._clamp_psi()
        # th holds phi(psi) of the last step's start: refresh with the final psi
        m_, i_, k_, b1_, b2_, c1_, c2_ = psi[0], psi[1], psi[2], psi[3], psi[4], psi[5], psi[6]
        th[0] = m_ * c1_
        th[1] = i_ * c1_
        th[2] = k_ * c1_
        th[3] = b1_ * c1_
        th[4] = th[11] = m_
        th[5] = i_
        th[6] = th[12] = k_
        th[7] = b1_
        th[8] = m_ * c2_
        th[9] = k_ * c2_
        th[10] = b2_ * c2_
        th[13] = b2_

    def _clamp_psi(self) -> bool:
        """Bound psi to [rel_min, rel_max] (NaN becomes rel_max); True when a bound was hit."""
        c = self.config
        th = self._psi
        sat = False
        for k in range(7):
            v = th[k]
            if not (v >= c.rel_min):
                th[k] = c.rel_min if v == v else c.rel_max
                sat = True
            elif v > c.rel_max:
                th[k] = c.rel_max
                sat = True
        return sat

    def _estimate(self, learn: bool) -> bool:
        c = self.config
        o = self.out
        T = self._T
        ph = self._ph
        s = self._servo
        g = self._g
        # 5-point central differences at t_{k-2}: samples k .. k-4 at ph[0 + 4 m] etc.
        i1 = 1.0 / (12.0 * T)
        i2 = 1.0 / (12.0 * T * T)
        i3 = 1.0 / (2.0 * T * T * T)
        i4 = 1.0 / (T * T * T * T)
        # joint 1 motor (index 0), joint 2 motor (1), set-points (2, 3)
        x = ph
        p1 = x[8]
        p2 = x[9]
        p1d = (-x[0] + 8.0 * x[4] - 8.0 * x[12] + x[16]) * i1
        p2d = (-x[1] + 8.0 * x[5] - 8.0 * x[13] + x[17]) * i1
        p1dd = (-x[0] + 16.0 * x[4] - 30.0 * x[8] + 16.0 * x[12] - x[16]) * i2
        p2dd = (-x[1] + 16.0 * x[5] - 30.0 * x[9] + 16.0 * x[13] - x[17]) * i2
        p1d3 = (x[0] - 2.0 * x[4] + 2.0 * x[12] - x[16]) * i3
        p2d3 = (x[1] - 2.0 * x[5] + 2.0 * x[13] - x[17]) * i3
        p1d4 = (x[0] - 4.0 * x[4] + 6.0 * x[8] - 4.0 * x[12] + x[16]) * i4
        p2d4 = (x[1] - 4.0 * x[5] + 6.0 * x[9] - 4.0 * x[13] + x[17]) * i4
        u1 = x[10]
        u2 = x[11]
        u1d = (-x[2] + 8.0 * x[6] - 8.0 * x[14] + x[18]) * i1
        u2d = (-x[3] + 8.0 * x[7] - 8.0 * x[15] + x[19]) * i1
        u1dd = (-x[2] + 16.0 * x[6] - 30.0 * x[10] + 16.0 * x[14] - x[18]) * i2
        u2dd = (-x[3] + 16.0 * x[7] - 30.0 * x[11] + 16.0 * x[15] - x[19]) * i2
        jm1, dm1, kp1, jm2, dm2, kp2 = s
        t1 = kp1 * (u1 - p1) - jm1 * p1dd - dm1 * p1d
        t2 = kp2 * (u2 - p2) - jm2 * p2dd - dm2 * p2d
        t1d = kp1 * (u1d - p1d) - jm1 * p1d3 - dm1 * p1dd
        t2d = kp2 * (u2d - p2d) - jm2 * p2d3 - dm2 * p2dd
        t1dd = kp1 * (u1dd - p1dd) - jm1 * p1d4 - dm1 * p1d3
        t2dd = kp2 * (u2dd - p2dd) - jm2 * p2d4 - dm2 * p2d3
        C = math.cos(p2)
        S = math.sin(p2)
        A = 2.0 * p1dd + p2dd
        B = p2d * (2.0 * p1d + p2d)
        for k in range(30):
            g[k] = 0.0
        g[0] = t1 / kp1
        g[1] = t2 / kp2
        w = 1.0 / kp1
        g[2] = (-2.0 * C * t1dd + 2.0 * S * p2d * t1d) * w
        g[3] = -t1dd * w
        g[5] = -t1d * w
        g[6] = (C * A - S * B) * w
        g[7] = p1dd * w
        g[8] = p2dd * w
        g[9] = p1d * w
        g[10] = (S * A * t2 - C * t2dd + C * B * t2
                + S * ((2.0 * p1d + p2d) * t2d + p2d * t2d)) * w
        g[11] = -t2dd * w
        w = 1.0 / kp2
        g[16 + 0] = (-C * t1dd - 2.0 * S * p1d * t1d) * w
        g[16 + 2] = -t1dd * w
        g[16 + 8] = (S * p1dd * t2 - C * p1d * p1d * t2) * w
        g[16 + 9] = -t2dd * w
        g[16 + 10] = -t2d * w
        g[16 + 11] = (C * p1dd + S * p1d * p1d) * w
        g[16 + 12] = (p1dd + p2dd) * w
        g[16 + 13] = p2d * w
        # the same low-pass on both sides of both equations
        a = self._fa
        b = 1.0 - a
        f1 = self._fs1
        f2 = self._fs2
        for k in range(30):
            f1[k] = a * f1[k] + b * g[k]
            f2[k] = a * f2[k] + b * f1[k]
        if not learn:
            return True
        self._P *= self._inv_f
        self.info *= self.config.forgetting
        o.eps1 = self._data_row(f2, 2, f2[0])
        o.eps2 = self._data_row(f2, 16, f2[1])
        # the data's own estimate is left unbounded (clamping it would make the RLS inconsistent
        # with its covariance); the bounds apply to the constrained estimate psi
        if not _finite(float(self._theta.sum())):
            return False
        self._project()
        sat = self._clamp_psi()
        th = self._phi_c
        if not (_finite(float(self._P.trace())) and _finite(float(th.sum()))):
            return False
        o.saturated = sat
        np.multiply(self._cat, th, out=self.phi)
        o.updates += 1
        return True
