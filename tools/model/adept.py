"""The Extended Adept Cycle of Zhao, Wang, Mei (2015), section 5 and Table 4, sampled for a Delta robot.

The path (Fig. 5): from the pick point the travelling plate goes h up, ``stroke`` across along the
horizontal direction at the position angle alpha (the azimuth of the path in the base frame), and
h down to the place point. Each of the three segments is a 3-4-5 polynomial in time,
s(u) = D (10 u^3 - 15 u^4 + 6 u^5), u = t / T, which starts and ends at rest with zero
acceleration, so the plate stops at each corner and the motion is continuous in position,
velocity and acceleration. A 3-4-5 move's peak acceleration is (10 / sqrt 3) D / T^2, so each
segment's duration is the shortest one whose peak equals the limit the paper assumes: 100 m/s^2
horizontally, 50 m/s^2 vertically (section 5). With the defaults: 53.7 ms up, 131.6 ms across,
53.7 ms down.

Defaults and their sources:

    ==================  =======  =========  ===============================================
    name                unit     default    source
    ==================  =======  =========  ===============================================
    lift_m (h)          m        0.025      section 5: h = 25 mm
    stroke_m            m        0.300      the Adept cycle's 25 / 300 / 25 mm (the classic
                                            cycle has 305 mm; issue 17 states 300 mm)
    workspace radius    m        0.350      section 5: a_R = 350 mm; the paper's Fig. 5 is lost
                                            in the seed's text: a_R is read as the radius of
                                            the cylindrical workspace (section 5.2), and the
                                            path, centred on the z axis, stays inside it
    pick depth z0       m        -0.900     not in the paper: the middle of the depths where
                                            the whole cylinder of radius a_R is reachable with
                                            a well-conditioned Jacobian (cond <= 3.2 for
                                            z in [-1.0, -0.8] m); docs/delta.md has the table
    a_h_max             m/s^2    100        section 5
    a_v_max             m/s^2    50         section 5
    angles, weights     deg, -   0, 30; .5  Table 4
    period_s            s        0.002      2 ms, the servo rate of the paper's sampling
    ==================  =======  =========  ===============================================

The plate path is converted to the three link angles by the inverse kinematics
(``numerics.delta``), and to link velocities and accelerations by eqs. 6-7; the motor angles are
the link angles times the reduction ratio j (Table 2: 14).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from numerics.delta import (DeltaGeometry, KinematicsError, inverse_kinematics, jacobian,
                            jacobian_dot)
from tools.model import IdentError

__all__ = ["AdeptCycle", "AdeptSettings", "adept_cycle", "table4_cycles", "segment_duration_s",
           "PEAK_ACC_345", "WORKSPACE_RADIUS_M", "PICK_DEPTH_M"]

PEAK_ACC_345 = 10.0 / math.sqrt(3.0)   # max |s''| T^2 / D of the 3-4-5 polynomial (at u = 1/2 -+ 1/sqrt(12))
WORKSPACE_RADIUS_M = 0.350             # a_R (section 5)
PICK_DEPTH_M = -0.900                  # z of the pick and place points (not in the paper, see above)


@dataclass(frozen=True)
class AdeptSettings:
    """The cycle's shape; units in the names (see the module docstring for sources)."""

    lift_m: float = 0.025
    stroke_m: float = 0.300
    pick_depth_m: float = PICK_DEPTH_M
    horizontal_acc_mps2: float = 100.0
    vertical_acc_mps2: float = 50.0
    period_s: float = 0.002
    dwell_s: float = 0.0               # rest at the place point after the move (settling)
    reduction: float = 14.0            # j, Table 2

    def __post_init__(self) -> None:
        checks = {"lift_m": self.lift_m, "stroke_m": self.stroke_m,
                  "horizontal_acc_mps2": self.horizontal_acc_mps2,
                  "vertical_acc_mps2": self.vertical_acc_mps2, "period_s": self.period_s,
                  "reduction": self.reduction}
        for name, v in checks.items():
            if not (math.isfinite(v) and v > 0):
                raise IdentError(f"Adept cycle: {name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.dwell_s) and self.dwell_s >= 0):
            raise IdentError(f"Adept cycle: dwell_s must be >= 0 s, got {self.dwell_s!r}")
        if not (math.isfinite(self.pick_depth_m) and self.pick_depth_m < 0):
            raise IdentError("Adept cycle: pick_depth_m must be below the base (< 0 m)")


@dataclass(frozen=True)
class AdeptCycle:
    """One sampled Extended Adept Cycle: plate path [m], link and motor angles [rad]."""

    name: str
    angle_deg: float
    weight: float
    period_s: float
    t_s: np.ndarray                    # (n,)
    position_m: np.ndarray             # (n, 3) plate reference point O'
    velocity_mps: np.ndarray           # (n, 3)
    acceleration_mps2: np.ndarray      # (n, 3)
    link_angle_rad: np.ndarray         # (n, 3) proximal link angles theta_i
    link_velocity_radps: np.ndarray    # (n, 3)
    link_acceleration_radps2: np.ndarray  # (n, 3)
    reduction: float
    segments_s: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))

    @property
    def motor_angle_rad(self) -> np.ndarray:
        """Motor shaft angles j theta_i [rad], (n, 3)."""
        return self.reduction * self.link_angle_rad

    @property
    def samples(self) -> int:
        return int(self.t_s.shape[0])


def segment_duration_s(distance_m: float, max_acc_mps2: float) -> float:
    """The shortest 3-4-5 move over ``distance_m`` whose peak acceleration is ``max_acc_mps2``."""
    return math.sqrt(PEAK_ACC_345 * distance_m / max_acc_mps2)


def _poly345(t: np.ndarray, t0: float, duration: float, dist: float):
    u = np.clip((t - t0) / duration, 0.0, 1.0)
    inside = (t >= t0) & (t <= t0 + duration)
    s = dist * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5)
    v = np.where(inside, dist / duration * (30 * u ** 2 - 60 * u ** 3 + 30 * u ** 4), 0.0)
    a = np.where(inside, dist / duration ** 2 * (60 * u - 180 * u ** 2 + 120 * u ** 3), 0.0)
    return s, v, a


def adept_cycle(angle_deg: float = 0.0, weight: float = 1.0,
                settings: AdeptSettings | None = None,
                geometry: DeltaGeometry | None = None) -> AdeptCycle:
    """The cycle at the position angle ``angle_deg``, sampled every ``settings.period_s``.

    The samples run from t = 0 (at the pick point) to the end of the down segment plus the dwell,
    on the period grid (the last segment's end falls between two samples unless the durations
    are multiples of the period: the path is evaluated at the sample times, never stretched).
    """
    st = settings or AdeptSettings()
    geom = geometry or DeltaGeometry()
    if not (math.isfinite(angle_deg) and math.isfinite(weight) and weight >= 0):
        raise IdentError("Adept cycle: the position angle must be finite and the weight >= 0")
    t_up = segment_duration_s(st.lift_m, st.vertical_acc_mps2)
    t_across = segment_duration_s(st.stroke_m, st.horizontal_acc_mps2)
    t_end = 2 * t_up + t_across
    n = int(math.floor((t_end + st.dwell_s) / st.period_s + 1e-9)) + 1
    t = np.arange(n) * st.period_s
    if t[-1] < t_end:                   # end exactly at rest: one more sample past the path
        t = np.append(t, t[-1] + st.period_s)
    up_s, up_v, up_a = _poly345(t, 0.0, t_up, st.lift_m)
    dn_s, dn_v, dn_a = _poly345(t, t_up + t_across, t_up, st.lift_m)
    ac_s, ac_v, ac_a = _poly345(t, t_up, t_across, st.stroke_m)
    alpha = math.radians(angle_deg)
    direction = np.array([math.cos(alpha), math.sin(alpha), 0.0])
    start = -0.5 * st.stroke_m * direction + np.array([0.0, 0.0, st.pick_depth_m])
    pos = start + ac_s[:, None] * direction + (up_s - dn_s)[:, None] * np.array([0.0, 0.0, 1.0])
    vel = ac_v[:, None] * direction + (up_v - dn_v)[:, None] * np.array([0.0, 0.0, 1.0])
    acc = ac_a[:, None] * direction + (up_a - dn_a)[:, None] * np.array([0.0, 0.0, 1.0])
    try:
        theta = inverse_kinematics(geom, pos)
        jac = jacobian(geom, pos, theta)
        jdot = jacobian_dot(geom, pos, vel)
    except KinematicsError as exc:
        raise IdentError(f"Adept cycle at {angle_deg:g} deg: {exc}") from exc
    thd = np.einsum("nij,nj->ni", jac, vel)
    thdd = np.einsum("nij,nj->ni", jac, acc) + np.einsum("nij,nj->ni", jdot, vel)
    return AdeptCycle(f"adept_{angle_deg:g}deg", float(angle_deg), float(weight), st.period_s, t,
                      pos, vel, acc, theta, thd, thdd, st.reduction, (t_up, t_across, t_up))


def table4_cycles(settings: AdeptSettings | None = None,
                  geometry: DeltaGeometry | None = None) -> list[AdeptCycle]:
    """Table 4: the cycle at 0 and 30 deg, weight 0.5 each."""
    return [adept_cycle(0.0, 0.5, settings, geometry), adept_cycle(30.0, 0.5, settings, geometry)]
