"""Kinematics of the Delta robot of Zhao, Wang, Mei (2015), section 2 (seed 000), pure numpy.

The geometry is shared by the emulated robot (``drive_emulator.delta``: the dynamics) and the
tools (the Cartesian cost of eq. 18 needs the forward kinematics, the trajectory needs the
inverse): a motion controller that streams a Delta robot in CSP must know its kinematics, so the
kinematics live here, beside ``linalg.expm``, and neither side imports the other.

Conventions (the paper's Fig. 2 and eqs. 1-2):

* Base frame O-xyz at the centre of the base, z up, y along O -> A2; the travelling plate hangs
  below the base (z < 0). Lengths in metres (``_m``), angles in radians.
* Chain i = 1, 2, 3 sits at the azimuth gamma_i = -pi/6 + 2 pi (i - 1) / 3 (-30, 90, 210 deg).
* Like every 3-RUU Delta, the plate only translates, so the plate radius b moves each distal
  link's plate end to the plate's reference point O': the model has a single offset e = a - b
  (Table 1's note), e_i = e (cos gamma_i, sin gamma_i, 0).
* The proximal link i has the unit vector u_i = (cos th_i cos g_i, cos th_i sin g_i, -sin th_i):
  th_i = 0 is horizontal and pointing outwards, th_i > 0 turns the arm downwards (eq. 2).
* The distal link's unit vector w_i = (r - e_i - l1 u_i) / l2 (eq. 4).

Position r of O' (eq. 1): r = e_i + l1 u_i + l2 w_i. The inverse position problem (eq. 3) is, per
chain, E_i sin th_i + F_i cos th_i + G_i = 0 with

    E_i = 2 l1 (r - e_i) . z,   F_i = -2 l1 (r - e_i) . (cos g_i x + sin g_i y),
    G_i = |r - e_i|^2 + l1^2 - l2^2,

solved here as th_i = phi_i + acos(-G_i / sqrt(E_i^2 + F_i^2)), phi_i = atan2(E_i, F_i), the
root with the elbow outwards (the paper's eq. 3 is the same root through tan(th / 2)). The
forward position problem is the intersection of the three spheres of radius l2 around the
elbows c_i = e_i + l1 u_i (the paper's eq. 16), the lower of the two points.

Velocity (eqs. 5-6): w_i . (r' - l1 th_i' du_i/dth) = 0, so th' = J r' with
J = J_th^-1 J_x, J_x = (w_1 w_2 w_3)^T, J_th = diag(l1 w_i . du_i/dth) (the paper writes
w_i . (v_i x u_i) for w_i . du_i/dth: the same number).
Acceleration (eq. 7): th'' = J r'' + J' r', with J' the time derivative of J along (r, r').
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["DeltaGeometry", "KinematicsError", "chain_azimuths_rad", "inverse_kinematics",
           "forward_kinematics", "elbow_positions", "jacobian", "jacobian_dot",
           "joint_velocity", "joint_acceleration", "arm_unit_vectors", "arm_unit_derivatives"]


class KinematicsError(ValueError):
    """A pose outside the workspace, or a geometry that cannot be assembled."""


@dataclass(frozen=True, slots=True)
class DeltaGeometry:
    """Table 1 of Zhao et al. (2015), in metres.

    =====================  =====  ========  ==============================================
    name                   unit   default   meaning (Table 1)
    =====================  =====  ========  ==============================================
    proximal_m             m      0.375     length of the proximal links l1
    distal_m               m      0.950     length of the distal links l2
    base_radius_m          m      0.175     equivalent radius of the base a (O to A_i)
    plate_radius_m         m      0.050     equivalent radius of the travelling plate b
    =====================  =====  ========  ==============================================
    """

    proximal_m: float = 0.375
    distal_m: float = 0.950
    base_radius_m: float = 0.175
    plate_radius_m: float = 0.050

    def __post_init__(self) -> None:
        values = (self.proximal_m, self.distal_m, self.base_radius_m, self.plate_radius_m)
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise KinematicsError("the Delta lengths l1, l2, a, b must be finite and > 0 m")
        if not self.base_radius_m > self.plate_radius_m:
            raise KinematicsError("the base radius a must exceed the plate radius b (e = a - b > 0)")
        if not self.distal_m > self.proximal_m:
            raise KinematicsError("the distal link l2 must be longer than the proximal link l1")

    @property
    def offset_m(self) -> float:
        """e = a - b, the offset of the kinematic model (Table 1's note)."""
        return self.base_radius_m - self.plate_radius_m

    def base_offsets(self) -> np.ndarray:
        """The three e_i as rows, shape (3, 3) [m]."""
        g = chain_azimuths_rad()
        return self.offset_m * np.stack([np.cos(g), np.sin(g), np.zeros(3)], axis=1)


def chain_azimuths_rad() -> np.ndarray:
    """gamma_i = -pi/6 + 2 pi (i - 1) / 3, i = 1, 2, 3 (eq. 1)."""
    return -math.pi / 6.0 + 2.0 * math.pi * np.arange(3) / 3.0


def _as_points(r: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(r, dtype=float)
    if a.shape[-1:] != (3,):
        raise KinematicsError(f"{name} must have 3 components in its last axis, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise KinematicsError(f"{name} must be finite")
    return a


def _mm(point_m: np.ndarray) -> str:
    """A point [m] as "(x, y, z) mm" for a message (plain floats: no numpy overflow warning)."""
    return "(" + ", ".join(f"{float(v) * 1e3:.1f}" for v in point_m) + ") mm"


def arm_unit_vectors(theta_rad: np.ndarray) -> np.ndarray:
    """u_i of eq. 2 for angles of shape (..., 3): shape (..., 3 chains, 3 components)."""
    th = _as_points(theta_rad, "theta_rad")
    g = chain_azimuths_rad()
    c = np.cos(th)
    return np.stack([c * np.cos(g), c * np.sin(g), -np.sin(th)], axis=-1)


def arm_unit_derivatives(theta_rad: np.ndarray) -> np.ndarray:
    """du_i/dth_i, shape (..., 3, 3); d2u/dth2 = -u."""
    th = _as_points(theta_rad, "theta_rad")
    g = chain_azimuths_rad()
    s = np.sin(th)
    return np.stack([-s * np.cos(g), -s * np.sin(g), -np.cos(th)], axis=-1)


def elbow_positions(geom: DeltaGeometry, theta_rad: np.ndarray) -> np.ndarray:
    """c_i = e_i + l1 u_i, the elbow shifted by the plate offset: shape (..., 3, 3) [m].

    The physical elbow B_i is c_i + b (cos g_i, sin g_i, 0); both move with the same velocity.
    """
    return geom.base_offsets() + geom.proximal_m * arm_unit_vectors(theta_rad)


def inverse_kinematics(geom: DeltaGeometry, r_m: np.ndarray) -> np.ndarray:
    """Plate positions (..., 3) [m] -> proximal link angles (..., 3) [rad], elbows outwards.

    A point no chain can reach raises ``KinematicsError`` naming it.
    """
    r = _as_points(r_m, "r_m")
    reach = geom.offset_m + geom.proximal_m + geom.distal_m  # |r| <= e + l1 + l2 on every chain
    far = np.max(np.abs(r), axis=-1) > reach
    if np.any(far):
        first = r.reshape(-1, 3)[int(np.argmax(far.reshape(-1)))]
        raise KinematicsError(f"plate position {_mm(first)} is outside the Delta robot's workspace "
                              f"(beyond its reach of {reach * 1e3:.0f} mm)")
    d = r[..., None, :] - geom.base_offsets()               # r - e_i, shape (..., 3, 3)
    g = chain_azimuths_rad()
    l1, l2 = geom.proximal_m, geom.distal_m
    e = 2.0 * l1 * d[..., 2]
    f = -2.0 * l1 * (d[..., 0] * np.cos(g) + d[..., 1] * np.sin(g))
    gg = np.sum(d * d, axis=-1) + l1 * l1 - l2 * l2
    rr = np.hypot(e, f)
    ratio = -gg / np.where(rr > 0, rr, 1.0)
    if np.any(rr <= 0) or np.any(np.abs(ratio) > 1.0):
        bad = np.argwhere(np.any((rr <= 0) | (np.abs(ratio) > 1.0), axis=-1).reshape(-1))
        first = r.reshape(-1, 3)[int(bad[0][0])]
        raise KinematicsError(f"plate position {_mm(first)} is outside the Delta robot's workspace")
    th = (np.arctan2(e, f) + np.arccos(ratio) + math.pi) % (2.0 * math.pi) - math.pi
    # the plate hangs below the elbows: the branch the forward kinematics takes, so that every
    # pose accepted here comes back from forward_kinematics (a point above the base would give
    # the arms pointing upwards, a pose the robot cannot reach from the lower one)
    c = elbow_positions(geom, th)
    n = np.cross(c[..., 1, :] - c[..., 0, :], c[..., 2, :] - c[..., 0, :])
    side = np.sum((r - c[..., 0, :]) * n, axis=-1) * np.sign(n[..., 2])
    if np.any(side >= 0):
        first = r.reshape(-1, 3)[int(np.argmax((side >= 0).reshape(-1)))]
        raise KinematicsError(f"plate position {_mm(first)} is not below the elbows: outside the "
                              "Delta robot's workspace")
    return th


def forward_kinematics(geom: DeltaGeometry, theta_rad: np.ndarray) -> np.ndarray:
    """Proximal link angles (..., 3) [rad] -> plate positions (..., 3) [m] (the lower
    intersection of the three spheres), refined by two Newton steps on |r - c_i| = l2."""
    c = elbow_positions(geom, theta_rad)                    # (..., 3, 3)
    c1, c2, c3 = c[..., 0, :], c[..., 1, :], c[..., 2, :]
    ex = c2 - c1
    dd = np.linalg.norm(ex, axis=-1)
    ex = ex / dd[..., None]
    t3 = c3 - c1
    i = np.sum(ex * t3, axis=-1)
    ey = t3 - i[..., None] * ex
    jn = np.linalg.norm(ey, axis=-1)
    if np.any(jn <= 1e-12):
        raise KinematicsError("the three elbows are collinear: no unique plate position")
    ey = ey / jn[..., None]
    ez = np.cross(ex, ey)
    j = np.sum(ey * t3, axis=-1)
    x = dd / 2.0                                            # equal radii: x = d / 2
    y = (i * i + j * j) / (2.0 * j) - i * x / j
    z2 = geom.distal_m ** 2 - x * x - y * y
    if np.any(z2 < 0):
        raise KinematicsError("the link angles cannot be assembled (the distal links do not meet)")
    base = c1 + x[..., None] * ex + y[..., None] * ey
    z = np.sqrt(z2)[..., None]
    sign = np.where(ez[..., 2:3] > 0, -1.0, 1.0)            # the point below the elbows
    r = base + sign * z * ez
    for _ in range(2):                                      # Newton on the three sphere equations
        d = r[..., None, :] - c
        res = 0.5 * (np.sum(d * d, axis=-1) - geom.distal_m ** 2)
        try:
            r = r - np.linalg.solve(d, res[..., None])[..., 0]
        except np.linalg.LinAlgError as exc:         # the plate in the elbows' plane
            raise KinematicsError("singular pose: the distal links lie in one plane") from exc
    return r


def _distal_units(geom: DeltaGeometry, r: np.ndarray, theta: np.ndarray) -> np.ndarray:
    return (r[..., None, :] - elbow_positions(geom, theta)) / geom.distal_m


def jacobian(geom: DeltaGeometry, r_m: np.ndarray, theta_rad: np.ndarray | None = None) -> np.ndarray:
    """J of eq. 6 (th' = J r'), shape (..., 3, 3) [rad/m]. theta_rad defaults to the inverse
    kinematics of r_m."""
    r = _as_points(r_m, "r_m")
    th = inverse_kinematics(geom, r) if theta_rad is None else _as_points(theta_rad, "theta_rad")
    w = _distal_units(geom, r, th)
    denom = geom.proximal_m * np.sum(w * arm_unit_derivatives(th), axis=-1)
    if np.any(np.abs(denom) < 1e-9):
        raise KinematicsError("singular pose: a distal link is perpendicular to its arm's motion")
    return w / denom[..., None]


def joint_velocity(geom: DeltaGeometry, r_m: np.ndarray, v_mps: np.ndarray) -> np.ndarray:
    """th' = J r' [rad/s] for plate velocities [m/s]."""
    return np.einsum("...ij,...j->...i", jacobian(geom, r_m), _as_points(v_mps, "v_mps"))


def jacobian_dot(geom: DeltaGeometry, r_m: np.ndarray, v_mps: np.ndarray) -> np.ndarray:
    """dJ/dt along the plate velocity v, shape (..., 3, 3) [rad/(m s)].

    Row i of J is w_i / (l1 w_i . u_i'); with w_i' = (v - l1 th_i' u_i') / l2 and u_i'' = -u_i,
    d/dt (w_i . u_i') = w_i' . u_i' - th_i' w_i . u_i.
    """
    r = _as_points(r_m, "r_m")
    v = _as_points(v_mps, "v_mps")
    th = inverse_kinematics(geom, r)
    u = arm_unit_vectors(th)
    du = arm_unit_derivatives(th)
    w = _distal_units(geom, r, th)
    l1, l2 = geom.proximal_m, geom.distal_m
    k = np.sum(w * du, axis=-1)                              # w_i . u_i'
    thd = np.sum(w * v[..., None, :], axis=-1) / (l1 * k)
    wd = (v[..., None, :] - l1 * thd[..., None] * du) / l2
    kd = np.sum(wd * du, axis=-1) - thd * np.sum(w * u, axis=-1)
    return wd / (l1 * k)[..., None] - w * (kd / (l1 * k * k))[..., None]


def joint_acceleration(geom: DeltaGeometry, r_m: np.ndarray, v_mps: np.ndarray,
                       a_mps2: np.ndarray) -> np.ndarray:
    """th'' = J r'' + J' r' [rad/s^2] (eq. 7)."""
    a = _as_points(a_mps2, "a_mps2")
    v = _as_points(v_mps, "v_mps")
    return (np.einsum("...ij,...j->...i", jacobian(geom, r_m), a)
            + np.einsum("...ij,...j->...i", jacobian_dot(geom, r_m, v), v))
