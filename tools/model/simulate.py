"""Fast simulation of an identified drive model under the PD + acceleration feed-forward controller.

The plant is the fitted velocity transfer function omega / vel_cmd = (b1 s + b0) / (s^3 + a2 s^2 +
a1 s + a0) of the section-3 drive, plus the integrator to position. Its s^3 and s^2 coefficients
are the rotor-inertia terms (J' L and J' (R + Kpi Kii), see docs/identification.md), so a load
inertia I_L on the shaft multiplies them by rho = (J' + I_L) / J' (the paper's "replace J' with
J' + I_L at all discrete points", eq. 19). The rotor inertia J' comes from the datasheet.

The loop is sampled like a CANopen motion controller: the actual position is sampled at each
SYNC, the controller computes the velocity command with the same law as
``firmware_py.pdff.PdffController`` (error rate = set-point velocity minus the backward
difference of the measured position, output limit),
and the command is applied ``io_delay_cycles`` periods later (1: the RPDO takes effect at the
next SYNC) and held until the next one. The plant is discretised exactly (zero-order hold,
matrix exponential) once per distinct inertia ratio, so the simulation is exact for the model,
at the controller period, with no small integration step. A varying inertia is quantised to
relative steps of ``inertia_quantum`` (0.5 % by default).

Cost (Zhao et al. eq. 18): E = sum_i w_i mean_k e_ik^2 over the trajectories (joint-space following
error [rad^2]; the Delta robot's forward kinematics come with a later issue).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from numerics.linalg import expm
from tools.model import IdentError

__all__ = ["PlantModel", "Gains", "Trajectory", "SimResult", "StepMetrics", "move_345", "stroke",
           "step_trajectory", "simulate", "tracking_cost", "step_metrics", "discretize",
           "closed_loop_poles"]


@dataclass(frozen=True)
class PlantModel:
    """omega / vel_cmd = num / den (highest power first, den monic, len(den) == 4, len(num) <= 3)."""

    num: tuple[float, ...]
    den: tuple[float, ...]
    rotor_inertia_kgm2: float = 10e-4

    def __post_init__(self) -> None:
        if len(self.den) != 4 or self.den[0] != 1.0 or not 1 <= len(self.num) <= 3:
            raise IdentError("the simulator takes a monic third-order denominator and a numerator "
                             "of degree <= 2")
        if not all(math.isfinite(v) for v in self.num + self.den):
            raise IdentError("the plant coefficients must be finite")
        if not self.rotor_inertia_kgm2 > 0:
            raise IdentError("the rotor inertia must be > 0 kg m^2")


@dataclass(frozen=True, slots=True)
class Gains:
    kp_per_s: float
    kd: float
    kaff_s: float


@dataclass(frozen=True)
class Trajectory:
    """Commanded position [rad], velocity [rad/s] and acceleration [rad/s^2] per controller period."""

    name: str
    period_s: float
    pos_rad: np.ndarray
    vel_radps: np.ndarray
    acc_radps2: np.ndarray
    load_inertia_kgm2: np.ndarray | None = None   # per sample, or None for no load
    weight: float = 1.0

    def __post_init__(self) -> None:
        if (self.pos_rad.shape != self.acc_radps2.shape or self.pos_rad.shape != self.vel_radps.shape
                or self.pos_rad.ndim != 1):
            raise IdentError(f"trajectory {self.name}: position, velocity and acceleration differ "
                             "in length")
        if self.load_inertia_kgm2 is not None and self.load_inertia_kgm2.shape != self.pos_rad.shape:
            raise IdentError(f"trajectory {self.name}: inertia profile differs in length")
        if not (self.weight >= 0 and math.isfinite(self.weight)):
            raise IdentError(f"trajectory {self.name}: weight must be >= 0")


def move_345(name: str, distance_rad: float, duration_s: float, period_s: float = 0.001,
             dwell_s: float = 0.05, lead_s: float = 0.005, weight: float = 1.0,
             load_inertia_kgm2: tuple[float, float] | None = None) -> Trajectory:
    """A 3-4-5 polynomial point-to-point move s = D (10 u^3 - 15 u^4 + 6 u^5), u = t / T.

    ``load_inertia_kgm2`` (start, middle) makes the load inertia vary as start + (middle - start)
    sin(pi u) along the move, the shape of the paper's Fig. 8 between two workspace points.
    """
    if not (duration_s > 0 and period_s > 0):
        raise IdentError("move duration and period must be > 0 s")
    n_lead = int(round(lead_s / period_s))
    n_move = int(round(duration_s / period_s))
    n_dwell = int(round(dwell_s / period_s))
    t = np.arange(n_lead + n_move + n_dwell + 1) * period_s - n_lead * period_s
    u = np.clip(t / duration_s, 0.0, 1.0)
    pos = distance_rad * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5)
    vel = distance_rad / duration_s * (30 * u ** 2 - 60 * u ** 3 + 30 * u ** 4)
    acc = distance_rad / duration_s ** 2 * (60 * u - 180 * u ** 2 + 120 * u ** 3)
    acc[(t < 0) | (t > duration_s)] = 0.0
    inertia = None
    if load_inertia_kgm2 is not None:
        j0, j1 = load_inertia_kgm2
        inertia = j0 + (j1 - j0) * np.sin(np.pi * u)
    return Trajectory(name, period_s, pos, vel, acc, inertia, weight)


def stroke(length_mm: float = 10_000.0, lead_mm_per_rev: float = 20.0, peak_mm_per_s: float = 600.0,
           period_s: float = 0.001, weight: float = 1.0) -> Trajectory:
    """The 10,000 mm stroke (Karakaya et al.'s test axis) as a 3-4-5 move through a screw of given lead.

    The duration follows from the peak speed: a 3-4-5 move peaks at 1.875 D / T.
    """
    distance_rad = length_mm / lead_mm_per_rev * 2.0 * math.pi
    duration_s = 1.875 * length_mm / peak_mm_per_s
    return move_345(f"stroke_{length_mm:g}mm", distance_rad, duration_s, period_s, dwell_s=0.1,
                    weight=weight)


def step_trajectory(amplitude_rad: float = 0.1, duration_s: float = 0.3, period_s: float = 0.001,
                    delay_s: float = 0.005) -> Trajectory:
    """A position step of ``amplitude_rad`` after ``delay_s`` (set-point velocity and
    acceleration 0: a jump has none)."""
    n = int(round(duration_s / period_s)) + 1
    k0 = int(round(delay_s / period_s))
    pos = np.zeros(n)
    pos[k0:] = amplitude_rad
    return Trajectory("step", period_s, pos, np.zeros(n), np.zeros(n))


# ---- discretisation ---------------------------------------------------------------------------

def _continuous(plant: PlantModel, rho: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Controllable canonical form with a position state: z = [int x1, x1, x2, x3]."""
    _, a2, a1, a0 = plant.den
    nb = list(plant.num)[::-1] + [0.0] * (3 - len(plant.num))   # b0, b1, b2
    a = np.zeros((4, 4))
    b = np.zeros(4)
    a[0, 1] = 1.0
    a[1, 2] = 1.0
    a[2, 3] = 1.0
    a[3, 1] = -a0 / rho
    a[3, 2] = -a1 / rho
    a[3, 3] = -a2
    b[3] = 1.0 / rho
    c_pos = np.array([nb[0], nb[1], nb[2], 0.0])
    c_vel = np.array([0.0, nb[0], nb[1], nb[2]])
    return a, b, c_pos, c_vel


def discretize(plant: PlantModel, period_s: float, rho: float = 1.0):
    """(Ad, Gd, c_pos, c_vel): exact zero-order-hold discretisation at ``period_s``."""
    a, b, c_pos, c_vel = _continuous(plant, rho)
    m = np.zeros((5, 5))
    m[:4, :4] = a * period_s
    m[:4, 4] = b * period_s
    e = expm(m)
    return e[:4, :4], e[:4, 4], c_pos, c_vel


def closed_loop_poles(plant: PlantModel, gains: Gains, period_s: float, io_delay_cycles: int = 1,
                      rho: float = 1.0) -> np.ndarray:
    """Eigenvalues of the linear closed loop (no output limit) at a constant inertia ratio."""
    if io_delay_cycles not in (0, 1):
        raise IdentError("io_delay_cycles must be 0 or 1")
    ad, gd, cp, _ = discretize(plant, period_s, rho)
    kp, kd = gains.kp_per_s, gains.kd / period_s
    # state: plant z (4), previous error e_{k-1}, and the pending command when delayed
    n = 5 + io_delay_cycles
    m = np.zeros((n, n))
    m[:4, :4] = ad
    # with the set-points at 0: u_k = -kp y_k - kd (y_k - y_{k-1}), y = cp z;
    # the extra state holds -y_{k-1} (the same form as a derivative of e = -y)
    urow = np.zeros(n)
    urow[:4] = -(kp + kd) * cp
    urow[4] = -kd
    if io_delay_cycles == 0:
        m[:4, :] += np.outer(gd, urow)
    else:
        m[:4, 5] = gd                       # the command computed one cycle earlier acts now
        m[5, :] = urow
    m[4, :4] = -cp                          # e_k becomes next cycle's e_{k-1}
    return np.linalg.eigvals(m)


# ---- simulation -------------------------------------------------------------------------------

@dataclass(frozen=True)
class SimResult:
    t_s: np.ndarray
    cmd_pos_rad: np.ndarray
    act_pos_rad: np.ndarray
    vel_cmd_radps: np.ndarray
    error_rad: np.ndarray
    saturated_cycles: int

    @property
    def mse_rad2(self) -> float:
        return float(np.mean(self.error_rad ** 2))


def _tables(plant: PlantModel, traj: Trajectory, quantum: float):
    if traj.load_inertia_kgm2 is None:
        ad, gd, cp, _ = discretize(plant, traj.period_s, 1.0)
        return [tuple(ad.ravel()) + tuple(gd)], None, cp
    rho = 1.0 + np.asarray(traj.load_inertia_kgm2, float) / plant.rotor_inertia_kgm2
    if np.any(rho <= 0) or not np.all(np.isfinite(rho)):
        raise IdentError(f"trajectory {traj.name}: load inertia must be finite and > -J'")
    q = np.round(np.log(rho) / math.log1p(quantum)).astype(int)
    keys, idx = np.unique(q, return_inverse=True)
    tabs = []
    cp = None
    for key in keys:
        ad, gd, cp, _ = discretize(plant, traj.period_s, float((1.0 + quantum) ** key))
        tabs.append(tuple(ad.ravel()) + tuple(gd))
    return tabs, idx.tolist(), cp


def simulate(plant: PlantModel, gains: Gains, traj: Trajectory, vel_limit_radps: float = 300.0,
             io_delay_cycles: int = 1, inertia_quantum: float = 0.005) -> SimResult:
    """Run the closed loop along ``traj``; the axis starts at rest at position 0."""
    if io_delay_cycles not in (0, 1):
        raise IdentError("io_delay_cycles must be 0 or 1")
    tabs, idx, cp = _tables(plant, traj, inertia_quantum)
    c0, c1, c2, c3 = (float(v) for v in cp)
    kp, kd, kaff = gains.kp_per_s, gains.kd / traj.period_s, gains.kaff_s
    lim = float(vel_limit_radps)
    pos = traj.pos_rad.tolist()
    vel = (traj.vel_radps * traj.period_s).tolist()     # set-point motion per cycle [rad]
    acc = traj.acc_radps2.tolist()
    n = len(pos)
    act = [0.0] * n
    ucmd = [0.0] * n
    z0 = z1 = z2 = z3 = 0.0
    pending = 0.0
    sat = 0
    (a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23, a30, a31, a32, a33,
     g0, g1, g2, g3) = tabs[0]
    jprev = 0
    y_prev = c0 * z0 + c1 * z1 + c2 * z2 + c3 * z3
    for k in range(n):
        if idx is not None:
            j = idx[k]
            if j != jprev:
                (a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23, a30, a31, a32, a33,
                 g0, g1, g2, g3) = tabs[j]
                jprev = j
        y = c0 * z0 + c1 * z1 + c2 * z2 + c3 * z3
        act[k] = y
        e = pos[k] - y
        u = kp * e + kd * (vel[k] - (y - y_prev)) + kaff * acc[k]
        y_prev = y
        if u > lim:
            u = lim
            sat += 1
        elif u < -lim:
            u = -lim
            sat += 1
        ucmd[k] = u
        if io_delay_cycles:
            applied, pending = pending, u
        else:
            applied = u
        z0, z1, z2, z3 = (a00 * z0 + a01 * z1 + a02 * z2 + a03 * z3 + g0 * applied,
                          a10 * z0 + a11 * z1 + a12 * z2 + a13 * z3 + g1 * applied,
                          a20 * z0 + a21 * z1 + a22 * z2 + a23 * z3 + g2 * applied,
                          a30 * z0 + a31 * z1 + a32 * z2 + a33 * z3 + g3 * applied)
        if not (-1e12 < z0 < 1e12):      # diverged (unstable loop): stop, cost is infinite
            act[k:] = [math.nan] * (n - k)
            break
    act_a = np.asarray(act)
    cmd_a = traj.pos_rad
    return SimResult(t_s=np.arange(n) * traj.period_s, cmd_pos_rad=cmd_a, act_pos_rad=act_a,
                     vel_cmd_radps=np.asarray(ucmd), error_rad=cmd_a - act_a, saturated_cycles=sat)


def tracking_cost(plant: PlantModel, gains: Gains, trajectories: list[Trajectory],
                  vel_limit_radps: float = 300.0, io_delay_cycles: int = 1) -> float:
    """Zhao et al. eq. 18: sum of weight * mean-square following error [rad^2]; inf if it diverged."""
    total = 0.0
    for traj in trajectories:
        r = simulate(plant, gains, traj, vel_limit_radps, io_delay_cycles)
        mse = r.mse_rad2
        if not math.isfinite(mse):
            return math.inf
        total += traj.weight * mse
    return total


@dataclass(frozen=True, slots=True)
class StepMetrics:
    settling_ms: float       # last exit from the +-2 % band, from the step instant
    overshoot_pct: float     # peak beyond the target, % of the step
    rise_ms: float           # 10 % -> 90 %


def step_metrics(result: SimResult, amplitude_rad: float, step_index: int,
                 band: float = 0.02) -> StepMetrics:
    """Settling time (2 %), overshoot and rise time of a step response."""
    y = result.act_pos_rad[step_index:]
    t = result.t_s[step_index:] - result.t_s[step_index]
    if not np.all(np.isfinite(y)):
        return StepMetrics(math.inf, math.inf, math.inf)
    err = np.abs(y - amplitude_rad) > band * abs(amplitude_rad)
    if err[-1]:
        settling = math.inf
    else:
        outside = np.nonzero(err)[0]
        settling = float(t[outside[-1] + 1]) if outside.size else 0.0
    overshoot = max(0.0, float(np.max(y) - amplitude_rad) / amplitude_rad * 100.0)
    above10 = np.nonzero(y >= 0.1 * amplitude_rad)[0]
    above90 = np.nonzero(y >= 0.9 * amplitude_rad)[0]
    rise = float(t[above90[0]] - t[above10[0]]) if above10.size and above90.size else math.inf
    return StepMetrics(settling * 1e3, overshoot, rise * 1e3)
