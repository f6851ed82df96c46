"""Rigid-body dynamics of the Delta robot of Zhao, Wang, Mei (2015), section 2 (seed 000).

The kinematics (Table 1, eqs. 1-7) are in ``numerics.delta``, shared with the tools; this module
adds the masses and inertias of Table 2, the configuration-dependent mass matrix of eq. 19 that
each motor feels, and the inverse dynamics of eq. 9.

The paper's model assumptions (section 2): no friction or elasticity in the joints; each distal
link's own rotational inertia neglected and its mass lumped 2/3 at the elbow and 1/3 at the plate
(a slender rod's inertia about its end, m l^2 / 3, is what these two point masses give). With the
plate translating only, the kinetic energy is

    T = 1/2 m |r'|^2 + 1/2 I_A |th'|^2 = 1/2 th'^T (m J^-T J^-1 + I_A E_3) th',

    m   = m_platform + m_load + 3 (m_rod / 3)          equivalent plate mass
    I_A = I_arm + j^2 I_gear + (2/3) m_rod l1^2        equivalent proximal-link inertia

where m_rod is the mass of one chain's distal links (its parallelogram of two rods). The mass
matrix on the motor shafts (eq. 19) is I_L = (m J^-T J^-1 + I_A E_3) / j^2; the paper replaces
the rotor inertia J' of its drive model by J' + I_L(i, i) along the trajectory (Fig. 8).

Reading of eq. 19's inputs. The seed's text lost the layout of two formulas; the reading taken
here is the one consistent with the stated 1/3 - 2/3 lumping and with the I_A formula as printed
(2/3 m_rod l1^2): m_rod is per chain, so the plate gets 3 x m_rod / 3. The reducer's inertia
I_gear acts on the motor side (hence j^2 I_gear at the link). Table 2 gives no proximal-link mass
or centre of mass; the gravity torque (which does not enter eq. 19) takes the arm as a uniform
slender rod of length l1 with the inertia I_arm of Table 2: m_arm = 3 I_arm / l1^2, centre at
l1 / 2 (``arm_mass_radius_kgm``, overridable).

Parameters (``DeltaInertia``; Table 2 of the paper unless said otherwise):

    =====================  =======  =========  ===========================================
    name                   unit     default    meaning
    =====================  =======  =========  ===========================================
    platform_kg            kg       0.718      mass of the travelling plate m_platform
    payload_kg             kg       0.1        mass of the payload m_load
    distal_rods_kg         kg       0.773      mass of one chain's distal links m_rod
    arm_kgm2               kg m^2   422e-4     proximal link's own inertia I_arm
    gear_kgm2              kg m^2   6.25e-4    reducer inertia I_gear (motor side)
    reduction              -        14         reduction ratio j
    arm_mass_radius_kgm    kg m     None       m_A r_A of the arm alone; None: uniform rod
                                               (3 I_arm / l1^2 x l1 / 2)
    gravity_mps2           m/s^2    9.81       g (standard gravity; not in the paper)
    =====================  =======  =========  ===========================================

Units: SI throughout (m, kg, rad, N m at the proximal links unless a name says ``motor``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drive_emulator.errors import EmulatorError
from numerics.delta import (DeltaGeometry, KinematicsError, elbow_positions, forward_kinematics,
                            inverse_kinematics, jacobian, jacobian_dot, joint_acceleration,
                            joint_velocity)

__all__ = ["DeltaInertia", "DeltaRobot", "DeltaMechanism", "DeltaModelError", "ROTOR_INERTIA_KGM2"]

ROTOR_INERTIA_KGM2 = 10e-4      # J' of Table 3 (the Panasonic MDME202S1H), motor side


class DeltaModelError(EmulatorError, ValueError):
    """A Delta robot parameter out of range, or a pose outside the workspace."""


@dataclass(frozen=True, slots=True)
class DeltaInertia:
    """Table 2 of Zhao et al. (2015); see the module docstring for the table."""

    platform_kg: float = 0.718
    payload_kg: float = 0.1
    distal_rods_kg: float = 0.773
    arm_kgm2: float = 422e-4
    gear_kgm2: float = 6.25e-4
    reduction: float = 14.0
    arm_mass_radius_kgm: float | None = None
    gravity_mps2: float = 9.81

    def __post_init__(self) -> None:
        positive = {"platform_kg": self.platform_kg, "distal_rods_kg": self.distal_rods_kg,
                    "arm_kgm2": self.arm_kgm2, "reduction": self.reduction}
        non_negative = {"payload_kg": self.payload_kg, "gear_kgm2": self.gear_kgm2,
                        "gravity_mps2": self.gravity_mps2}
        if self.arm_mass_radius_kgm is not None:
            non_negative["arm_mass_radius_kgm"] = self.arm_mass_radius_kgm
        for name, v in positive.items():
            if not (math.isfinite(v) and v > 0):
                raise DeltaModelError(f"{name} must be finite and > 0, got {v!r}")
        for name, v in non_negative.items():
            if not (math.isfinite(v) and v >= 0):
                raise DeltaModelError(f"{name} must be finite and >= 0, got {v!r}")


class DeltaRobot:
    """The Delta robot's rigid-body model: geometry (Table 1) and inertias (Table 2).

    Coefficients are computed once here; every method takes arrays of poses, shape (..., 3).
    """

    def __init__(self, geometry: DeltaGeometry | None = None,
                 inertia: DeltaInertia | None = None) -> None:
        self.geometry = geometry or DeltaGeometry()
        self.inertia = inertia or DeltaInertia()
        p, l1 = self.inertia, self.geometry.proximal_m
        #: m: plate, payload and the plate-end third of each chain's distal links [kg]
        self.plate_mass_kg = p.platform_kg + p.payload_kg + 3.0 * p.distal_rods_kg / 3.0
        #: I_A about a proximal joint: arm, reducer seen through j, elbow-end two thirds [kg m^2]
        self.link_inertia_kgm2 = (p.arm_kgm2 + p.reduction ** 2 * p.gear_kgm2
                                  + 2.0 / 3.0 * p.distal_rods_kg * l1 * l1)
        arm_mr = (p.arm_mass_radius_kgm if p.arm_mass_radius_kgm is not None
                  else 3.0 * p.arm_kgm2 / (l1 * l1) * l1 / 2.0)
        #: m_A r_A: the arm's own mass-radius product plus the elbow-end lumped mass [kg m]
        self.link_mass_radius_kgm = arm_mr + 2.0 / 3.0 * p.distal_rods_kg * l1

    # ---- kinematics, with the emulator's error type ------------------------------------------
    def inverse_kinematics(self, r_m: np.ndarray) -> np.ndarray:
        try:
            return inverse_kinematics(self.geometry, r_m)
        except KinematicsError as exc:
            raise DeltaModelError(str(exc)) from exc

    # ---- eq. 19 -------------------------------------------------------------------------------
    def link_mass_matrix(self, r_m: np.ndarray) -> np.ndarray:
        """M(th) = m J^-T J^-1 + I_A E_3 at the proximal links [kg m^2], shape (..., 3, 3)."""
        jinv = np.linalg.inv(self._jacobian(r_m))
        m = self.plate_mass_kg * np.einsum("...ki,...kj->...ij", jinv, jinv)
        return m + self.link_inertia_kgm2 * np.eye(3)

    def motor_mass_matrix(self, r_m: np.ndarray) -> np.ndarray:
        """I_L = M / j^2 (eq. 19): the inertia on the motor shafts [kg m^2], shape (..., 3, 3)."""
        return self.link_mass_matrix(r_m) / self.inertia.reduction ** 2

    def motor_load_inertia(self, r_m: np.ndarray) -> np.ndarray:
        """I_L(i, i): the load inertia each motor feels at each pose [kg m^2], shape (..., 3)."""
        return np.diagonal(self.motor_mass_matrix(r_m), axis1=-2, axis2=-1).copy()

    def kinetic_energy(self, r_m: np.ndarray, v_mps: np.ndarray) -> np.ndarray:
        """1/2 th'^T M(th) th' [J] for plate positions and velocities."""
        thd = self._joint_velocity(r_m, v_mps)
        return 0.5 * np.einsum("...i,...ij,...j->...", thd, self.link_mass_matrix(r_m), thd)

    # ---- eq. 9 --------------------------------------------------------------------------------
    def inverse_dynamics(self, r_m: np.ndarray, v_mps: np.ndarray, a_mps2: np.ndarray) -> np.ndarray:
        """Link torques tau [N m] that move the plate along (r, r', r'') (eqs. 8-9).

        tau = I_A th'' + J^-T m (r'' + g z) - m_A r_A g cos th: the arms' inertia, the plate's
        inertia and weight carried through the virtual work, and the arms' own weight (th > 0
        turns an arm downwards, so gravity helps it: its torque enters with a minus sign).
        Divide by j for the motor torque of an ideal reducer.
        """
        g = self.inertia.gravity_mps2
        th = self.inverse_kinematics(r_m)
        thdd = joint_acceleration(self.geometry, r_m, v_mps, a_mps2)
        jinv_t = np.swapaxes(np.linalg.inv(self._jacobian(r_m)), -1, -2)
        force = self.plate_mass_kg * (np.asarray(a_mps2, dtype=float) + np.array([0.0, 0.0, g]))
        tau = self.link_inertia_kgm2 * thdd + np.einsum("...ij,...j->...i", jinv_t, force)
        return tau - self.link_mass_radius_kgm * g * np.cos(th)

    def forward_dynamics(self, theta_rad: np.ndarray, omega_radps: np.ndarray, tau_nm: np.ndarray,
                         rotor_inertia_kgm2: float = 0.0) -> np.ndarray:
        """Link accelerations th'' [rad/s^2] under the link torques tau [N m] (eq. 9 solved for th'').

        With r' = J^-1 th' and r'' = J^-1 (th'' - J' r'), eq. 9 becomes
        (M + j^2 J_rotor E_3) th'' = tau + m J^-T J^-1 J' r' - J^-T m g z + m_A r_A g cos th,
        the rotors (``rotor_inertia_kgm2`` each, motor side) turning rigidly with their links.
        """
        try:
            r = forward_kinematics(self.geometry, theta_rad)
            jinv = np.linalg.inv(jacobian(self.geometry, r, theta_rad))
        except KinematicsError as exc:
            raise DeltaModelError(str(exc)) from exc
        v = np.einsum("...ij,...j->...i", jinv, np.asarray(omega_radps, dtype=float))
        jinv_t = np.swapaxes(jinv, -1, -2)
        g = self.inertia.gravity_mps2
        m = self.plate_mass_kg
        mass = (m * np.einsum("...ki,...kj->...ij", jinv, jinv)
                + (self.link_inertia_kgm2 + self.inertia.reduction ** 2 * rotor_inertia_kgm2) * np.eye(3))
        jd_v = np.einsum("...ij,...j->...i", jacobian_dot(self.geometry, r, v), v)
        rhs = (np.asarray(tau_nm, dtype=float)
               + m * np.einsum("...ij,...j->...i", jinv_t, np.einsum("...ij,...j->...i", jinv, jd_v))
               - m * g * jinv_t[..., :, 2]
               + self.link_mass_radius_kgm * g * np.cos(theta_rad))
        return np.linalg.solve(mass, rhs[..., None])[..., 0]

    def potential_energy(self, theta_rad: np.ndarray) -> np.ndarray:
        """Gravity's potential [J], zero with the plate at z = 0 and the arms horizontal."""
        try:
            z = forward_kinematics(self.geometry, theta_rad)[..., 2]
        except KinematicsError as exc:
            raise DeltaModelError(str(exc)) from exc
        g = self.inertia.gravity_mps2
        return g * (self.plate_mass_kg * z
                    - self.link_mass_radius_kgm * np.sum(np.sin(theta_rad), axis=-1))

    def elbows_m(self, theta_rad: np.ndarray) -> np.ndarray:
        """The physical elbow points B_i = A_i + l1 u_i [m], shape (..., 3, 3)."""
        gam = -math.pi / 6.0 + 2.0 * math.pi * np.arange(3) / 3.0
        shift = self.geometry.plate_radius_m * np.stack([np.cos(gam), np.sin(gam), np.zeros(3)], 1)
        return elbow_positions(self.geometry, theta_rad) + shift

    def _jacobian(self, r_m: np.ndarray) -> np.ndarray:
        try:
            return jacobian(self.geometry, r_m)
        except KinematicsError as exc:
            raise DeltaModelError(str(exc)) from exc

    def _joint_velocity(self, r_m: np.ndarray, v_mps: np.ndarray) -> np.ndarray:
        try:
            return joint_velocity(self.geometry, r_m, v_mps)
        except KinematicsError as exc:
            raise DeltaModelError(str(exc)) from exc


class DeltaMechanism:
    """The rigid Delta robot with its three motors: N = 3 axes stepped together (RK4).

    State (link side of the reducers): th_1..3 [rad], w_1..3 [rad/s]. Input per step: the three
    link torques [N m] (j times the motor torques of ideal reducers), held over the step. The
    rotors turn rigidly with their links, j th_i; their inertia ``rotor_inertia_kgm2`` (Table 3's
    J' by default) adds j^2 J' to each link. What a machine of three drives needs: ``n_axes``,
    ``step``, the motor angles, and each motor's load inertia at the present pose (eq. 19).
    """

    n_axes = 3

    def __init__(self, robot: DeltaRobot | None = None,
                 rotor_inertia_kgm2: float = ROTOR_INERTIA_KGM2,
                 plate_m: tuple[float, float, float] = (0.0, 0.0, -0.9)) -> None:
        if not (math.isfinite(rotor_inertia_kgm2) and rotor_inertia_kgm2 >= 0):
            raise DeltaModelError(f"rotor_inertia_kgm2 must be finite and >= 0, got {rotor_inertia_kgm2!r}")
        self.robot = robot or DeltaRobot()
        self.rotor_inertia_kgm2 = float(rotor_inertia_kgm2)
        self.theta_rad = self.robot.inverse_kinematics(np.asarray(plate_m, dtype=float))
        self.omega_radps = np.zeros(3)
        self.time_s = 0.0

        robot = self.robot
        geom = robot.geometry
        gam = [-math.pi / 6.0 + 2.0 * math.pi * i / 3.0 for i in range(3)]
        self._cos_g = tuple(math.cos(g) for g in gam)
        self._sin_g = tuple(math.sin(g) for g in gam)
        self._e = geom.offset_m
        self._l1 = geom.proximal_m
        self._l2 = geom.distal_m
        self._m = robot.plate_mass_kg
        self._i_tot = robot.link_inertia_kgm2 + robot.inertia.reduction ** 2 * self.rotor_inertia_kgm2
        self._mr_g = robot.link_mass_radius_kgm * robot.inertia.gravity_mps2
        self._g = robot.inertia.gravity_mps2

    def derivative(self, th, w, tau) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(th', th'') for link angles, speeds and torques (3 floats each): eq. 9 in plain floats.

        The fast twin of ``DeltaRobot.forward_dynamics`` (tested to agree): with W the matrix of
        rows w_i, k_i = l1 w_i . u_i' and q_i = l1 th_i'^2 w_i . u_i + |r' - l1 th_i' u_i'|^2 / l2,
        the constraints give W r' = k th' and W r'' = k th'' - q, so with D = diag(k) and
        A = (W W^T)^-1: (I E + m D A D) th'' = tau + m D A q - m g D W^-T z + m_A r_A g cos th.
        """
        l1, l2, e = self._l1, self._l2, self._e
        cg, sg = self._cos_g, self._sin_g
        c = []
        u = []
        du = []
        for i in range(3):
            ct, st = math.cos(th[i]), math.sin(th[i])
            u.append((ct * cg[i], ct * sg[i], -st))
            du.append((-st * cg[i], -st * sg[i], -ct))
            c.append((e * cg[i] + l1 * ct * cg[i], e * sg[i] + l1 * ct * sg[i], -l1 * st))
        r = _trilaterate(c, l2)
        wv = [tuple((r[k] - c[i][k]) / l2 for k in range(3)) for i in range(3)]
        kk = [l1 * _dot(wv[i], du[i]) for i in range(3)]
        winv = _inv3(wv)                                       # W^-1 (columns: W^-T rows)
        rhs_v = [kk[i] * w[i] for i in range(3)]
        rd = [_dot(winv[k], rhs_v) for k in range(3)]          # r' = W^-1 k th'
        q = []
        for i in range(3):
            rel = [rd[k] - l1 * w[i] * du[i][k] for k in range(3)]
            q.append(l1 * w[i] * w[i] * _dot(wv[i], u[i]) + _dot(rel, rel) / l2)
        # A = W^-T W^-1, (A)_ij = sum_k winv[k][i] winv[k][j]
        a = [[sum(winv[k][i] * winv[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
        m = self._m
        mat = [[m * kk[i] * a[i][j] * kk[j] + (self._i_tot if i == j else 0.0) for j in range(3)]
               for i in range(3)]
        b = []
        for i in range(3):
            aq = a[i][0] * q[0] + a[i][1] * q[1] + a[i][2] * q[2]
            b.append(tau[i] + m * kk[i] * aq - m * self._g * kk[i] * winv[2][i]
                     + self._mr_g * math.cos(th[i]))
        minv = _inv3(mat)
        return tuple(w), tuple(_dot(minv[i], b) for i in range(3))

    def step(self, dt_s: float, tau_nm) -> None:
        """One classic Runge-Kutta step of ``dt_s`` with the link torques held."""
        tau = tuple(float(t) for t in tau_nm)
        th = tuple(float(t) for t in self.theta_rad)
        w = tuple(float(t) for t in self.omega_radps)
        d = self.derivative
        h = 0.5 * dt_s
        k1t, k1w = d(th, w, tau)
        k2t, k2w = d([th[i] + h * k1t[i] for i in range(3)], [w[i] + h * k1w[i] for i in range(3)], tau)
        k3t, k3w = d([th[i] + h * k2t[i] for i in range(3)], [w[i] + h * k2w[i] for i in range(3)], tau)
        k4t, k4w = d([th[i] + dt_s * k3t[i] for i in range(3)], [w[i] + dt_s * k3w[i] for i in range(3)],
                     tau)
        s6 = dt_s / 6.0
        self.theta_rad = np.array([th[i] + s6 * (k1t[i] + 2 * k2t[i] + 2 * k3t[i] + k4t[i])
                                   for i in range(3)])
        self.omega_radps = np.array([w[i] + s6 * (k1w[i] + 2 * k2w[i] + 2 * k3w[i] + k4w[i])
                                     for i in range(3)])
        self.time_s += dt_s

    def motor_rad(self) -> np.ndarray:
        """Motor shaft angles j th_i [rad]."""
        return self.robot.inertia.reduction * self.theta_rad

    def plate_m(self) -> np.ndarray:
        """The plate's position [m] (forward kinematics of the present link angles)."""
        return forward_kinematics(self.robot.geometry, self.theta_rad)

    def motor_load_inertia(self) -> np.ndarray:
        """I_L(i, i) at the present pose [kg m^2] (eq. 19; the rotor not included)."""
        return self.robot.motor_load_inertia(self.plate_m())

    def energy_j(self) -> float:
        """Kinetic (links, plate, rotors) plus gravity's potential energy [J]."""
        r = self.plate_m()
        v = np.linalg.solve(jacobian(self.robot.geometry, r, self.theta_rad), self.omega_radps)
        rotors = 0.5 * self.robot.inertia.reduction ** 2 * self.rotor_inertia_kgm2 * float(
            self.omega_radps @ self.omega_radps)
        return (float(self.robot.kinetic_energy(r, v)) + rotors
                + float(self.robot.potential_energy(self.theta_rad)))


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _inv3(m) -> list[list[float]]:
    """Inverse of a 3 x 3 matrix (rows) by its adjugate."""
    (a, b, c), (d, e, f), (g, h, i) = m
    co = (e * i - f * h, f * g - d * i, d * h - e * g)
    det = a * co[0] + b * co[1] + c * co[2]
    if det == 0.0 or not math.isfinite(det):
        raise DeltaModelError("singular pose: the Delta robot's constraint matrix is not invertible")
    r = 1.0 / det
    return [[co[0] * r, (c * h - b * i) * r, (b * f - c * e) * r],
            [co[1] * r, (a * i - c * g) * r, (c * d - a * f) * r],
            [co[2] * r, (b * g - a * h) * r, (a * e - b * d) * r]]


def _trilaterate(c, radius: float) -> tuple[float, float, float]:
    """The lower point at ``radius`` from the three points c (the forward position, eq. 16)."""
    ex = [c[1][k] - c[0][k] for k in range(3)]
    dd = math.sqrt(_dot(ex, ex))
    ex = [v / dd for v in ex]
    t3 = [c[2][k] - c[0][k] for k in range(3)]
    i = _dot(ex, t3)
    ey = [t3[k] - i * ex[k] for k in range(3)]
    jn = math.sqrt(_dot(ey, ey))
    if jn <= 1e-12:
        raise DeltaModelError("the three elbows are collinear: no unique plate position")
    ey = [v / jn for v in ey]
    ez = [ex[1] * ey[2] - ex[2] * ey[1], ex[2] * ey[0] - ex[0] * ey[2], ex[0] * ey[1] - ex[1] * ey[0]]
    j = _dot(ey, t3)
    x = dd / 2.0
    y = (i * i + j * j) / (2.0 * j) - i * x / j
    z2 = radius * radius - x * x - y * y
    if z2 < 0:
        raise DeltaModelError("the link angles cannot be assembled (the distal links do not meet)")
    z = math.sqrt(z2) * (-1.0 if ez[2] > 0 else 1.0)
    return tuple(c[0][k] + x * ex[k] + y * ey[k] + z * ez[k] for k in range(3))
