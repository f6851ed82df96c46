"""The flexible-joint SCARA of Kato, Fujii, Hayakawa (1991) as one emulated machine of two drives.

The mechanism (all angles and torques on the arm side of the gears, ``p = motor angle / N``)::

    arm (eq. 1):   M(q) q'' + h(q, q') = tau_s + tau_ext
                   M11 = m11 + 2 M12 cos q2,  M12(q) = m12 + M12 cos q2,  M22 = m12
                   h1  = -M12 sin q2 q2' (2 q1' + q2') + b1 q1'
                   h2  =  M12 sin q2 q1'^2 + b2 q2'
    spring:        tau_s,j = K_S,j (p_j - q_j) + D_S,j (p_j' - q_j')
    motor (eq. 2): J_m,j p_j'' = tau_m,j - B_m,j p_j' - tau_s,j
    drive (PD):    tau_m,j = limit(N_j K_v,j (K_pp,j N_j (u_j - p_j) - N_j p_j'))   (arm side)

``M12 = m2 l1 d2``, ``m11 = I1 + m1 d1^2 + I2 + m2 (l1^2 + d2^2)``, ``m12 = I2 + m2 d2^2``
(paper, below eq. 1; I1, I2 the links' inertias about their centres of mass, d1, d2 the centre
distances). ``u_j`` is the drive's position set-point (CSP target) linearly interpolated over the
SYNC period. The state is integrated with classic Runge-Kutta at the servo rate, the set-point
held per servo step.

Each drive is the paper's "PD servo": a position P loop (K_pp [1/s]) over a velocity P loop
(K_v [N m s/rad], motor side) with an ideal current loop, so that the motor's closed-loop
equation is linear in u as eq. 2 assumes (a velocity integral would add a state eq. 2 does not
have). ``ScaraMachine`` is general in the number of joints only through its interface
(``n_axes``, ``step_sync``); the mechanism here has two.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from drive_emulator.errors import EmulatorError

__all__ = ["ScaraJointParams", "ScaraArmParams", "ScaraPlant", "ScaraMechanism", "ScaraMachine",
           "ScaraPlantError", "load_scara_plant", "scara_plant_from_text", "DEFAULT_SCARA_PLANT"]


class ScaraPlantError(EmulatorError, ValueError):
    """A SCARA plant description that cannot be simulated; the message names the key."""


@dataclass(frozen=True, slots=True)
class ScaraArmParams:
    """The rigid arm (paper Fig. 1; lengths from the paper, the rest see docs/scara.md).

    | field | unit | default | meaning |
    |---|---|---|---|
    | link1_length_m | m | 0.435 | l1 (paper) |
    | link2_length_m | m | 0.265 | l2 (paper) |
    | link1_mass_kg | kg | 9.0 | m1, link 1 with the joint-2 drive on it |
    | link2_mass_kg | kg | 4.0 | m2, link 2 with the quill and a 1 kg tool |
    | link1_com_m | m | 0.22 | d1, joint 1 to the centre of mass of link 1 |
    | link2_com_m | m | 0.15 | d2, joint 2 to the centre of mass of link 2 |
    | link1_inertia_kgm2 | kg m^2 | 0.142 | I1 about its centre of mass (m1 l1^2 / 12) |
    | link2_inertia_kgm2 | kg m^2 | 0.0234 | I2 about its centre of mass (m2 l2^2 / 12) |
    | viscous1_nm_s_per_rad | N m s/rad | 1.5 | b1, joint-1 arm-side viscous friction |
    | viscous2_nm_s_per_rad | N m s/rad | 0.4 | b2, joint-2 arm-side viscous friction |
    """

    link1_length_m: float = 0.435
    link2_length_m: float = 0.265
    link1_mass_kg: float = 9.0
    link2_mass_kg: float = 4.0
    link1_com_m: float = 0.22
    link2_com_m: float = 0.15
    link1_inertia_kgm2: float = 0.142
    link2_inertia_kgm2: float = 0.0234
    viscous1_nm_s_per_rad: float = 1.5
    viscous2_nm_s_per_rad: float = 0.4

    @property
    def M12(self) -> float:
        return self.link2_mass_kg * self.link1_length_m * self.link2_com_m

    @property
    def m11(self) -> float:
        return (self.link1_inertia_kgm2 + self.link1_mass_kg * self.link1_com_m ** 2
                + self.link2_inertia_kgm2
                + self.link2_mass_kg * (self.link1_length_m ** 2 + self.link2_com_m ** 2))

    @property
    def m12(self) -> float:
        return self.link2_inertia_kgm2 + self.link2_mass_kg * self.link2_com_m ** 2


@dataclass(frozen=True, slots=True)
class ScaraJointParams:
    """One joint: its transmission, motor and drive (the drive's PD servo).

    | field | unit | meaning |
    |---|---|---|
    | node_id | - | CANopen node id of this joint's drive |
    | gear_ratio | - | N, motor turns per arm turn |
    | stiffness_nm_per_rad | N m/rad | K_S, arm side |
    | spring_damping_nm_s_per_rad | N m s/rad | D_S, arm side (not in the paper's model) |
    | rotor_inertia_kgm2 | kg m^2 | J_rotor, motor side (with the gear's input inertia) |
    | motor_viscous_nm_s_per_rad | N m s/rad | B_m, motor side |
    | motor_coulomb_nm | N m | motor-side Coulomb friction (0: the paper's model has none) |
    | peak_torque_nm | N m | motor-side torque limit |
    | kpp_per_s | 1/s | position loop gain |
    | kv_nm_s_per_rad | N m s/rad | velocity loop gain, motor side |
    | encoder_counts_per_rev | counts | motor encoder |
    | arm_encoder_counts_per_rev | counts | the arm-side scale (the paper's gap sensor) |
    """

    node_id: int = 1
    gear_ratio: float = 80.0
    stiffness_nm_per_rad: float = 1.2e4
    spring_damping_nm_s_per_rad: float = 3.0
    rotor_inertia_kgm2: float = 0.6e-4
    motor_viscous_nm_s_per_rad: float = 1.0e-4
    motor_coulomb_nm: float = 0.0
    peak_torque_nm: float = 3.8
    kpp_per_s: float = 40.0
    kv_nm_s_per_rad: float = 0.04
    encoder_counts_per_rev: int = 1 << 20
    arm_encoder_counts_per_rev: int = 1 << 23

    @property
    def jm_arm(self) -> float:
        """Motor inertia seen on the arm side [kg m^2]."""
        return self.rotor_inertia_kgm2 * self.gear_ratio ** 2

    @property
    def kp_arm(self) -> float:
        """PD servo's proportional gain on the arm side [N m/rad]."""
        return self.kv_nm_s_per_rad * self.kpp_per_s * self.gear_ratio ** 2

    @property
    def dm_arm(self) -> float:
        """Motor damping on the arm side, the servo's D action plus viscous friction [N m s/rad]."""
        return (self.kv_nm_s_per_rad + self.motor_viscous_nm_s_per_rad) * self.gear_ratio ** 2


def _default_joints() -> tuple[ScaraJointParams, ScaraJointParams]:
    j1 = ScaraJointParams()
    j2 = ScaraJointParams(node_id=2, gear_ratio=50.0, stiffness_nm_per_rad=2.0e3,
                          spring_damping_nm_s_per_rad=0.4, rotor_inertia_kgm2=0.2e-4,
                          motor_viscous_nm_s_per_rad=0.5e-4, peak_torque_nm=1.9,
                          kpp_per_s=40.0, kv_nm_s_per_rad=0.012)
    return j1, j2


@dataclass(frozen=True, slots=True)
class ScaraPlant:
    """The whole machine: ``[model] kind = "scara"``, ``[arm]``, ``[joint1]``, ``[joint2]``,
    ``[drive] servo_rate_hz``, ``[disturbance] seed``."""

    arm: ScaraArmParams = field(default_factory=ScaraArmParams)
    joints: tuple[ScaraJointParams, ...] = field(default_factory=_default_joints)
    servo_rate_hz: float = 4000.0
    seed: int = 1

    @property
    def node_ids(self) -> tuple[int, ...]:
        return tuple(j.node_id for j in self.joints)

    def validate(self) -> None:
        for f in fields(self.arm):
            v = getattr(self.arm, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ScaraPlantError(f"arm.{f.name}: must be a finite number >= 0 (got {v!r})")
        for name in ("link1_length_m", "link2_length_m", "link2_mass_kg", "link2_com_m"):
            if getattr(self.arm, name) <= 0:
                raise ScaraPlantError(f"arm.{name}: must be > 0")
        if self.arm.m11 <= 0 or self.arm.m12 <= 0:
            raise ScaraPlantError("arm: the inertias m11, m12 must be > 0")
        if len(self.joints) != 2:
            raise ScaraPlantError(f"a SCARA has 2 joints (got {len(self.joints)})")
        for k, j in enumerate(self.joints, 1):
            for f in fields(j):
                v = getattr(j, f.name)
                if not (isinstance(v, (int, float)) and math.isfinite(v)):
                    raise ScaraPlantError(f"joint{k}.{f.name}: must be a finite number (got {v!r})")
            if not (1 <= j.node_id <= 127 and isinstance(j.node_id, int)):
                raise ScaraPlantError(f"joint{k}.node_id: must be an integer 1..127")
            for name in ("gear_ratio", "stiffness_nm_per_rad", "rotor_inertia_kgm2",
                         "peak_torque_nm", "kpp_per_s", "kv_nm_s_per_rad",
                         "encoder_counts_per_rev", "arm_encoder_counts_per_rev"):
                if getattr(j, name) <= 0:
                    raise ScaraPlantError(f"joint{k}.{name}: must be > 0")
            for name in ("spring_damping_nm_s_per_rad", "motor_viscous_nm_s_per_rad",
                         "motor_coulomb_nm"):
                if getattr(j, name) < 0:
                    raise ScaraPlantError(f"joint{k}.{name}: must be >= 0")
        if len(set(self.node_ids)) != len(self.node_ids):
            raise ScaraPlantError(f"joint node ids must differ (got {self.node_ids})")
        if not (math.isfinite(self.servo_rate_hz) and 500.0 <= self.servo_rate_hz <= 64000.0):
            raise ScaraPlantError("drive.servo_rate_hz: must be 500..64000 Hz")

    # ---- the true parameters of the compensation's model (Table 1's unknowns) ----
    def true_parameters(self) -> dict[str, float]:
        a = self.arm
        return {"M12": a.M12, "m11": a.m11, "m12": a.m12,
                "b1": a.viscous1_nm_s_per_rad, "b2": a.viscous2_nm_s_per_rad,
                "KS1": self.joints[0].stiffness_nm_per_rad,
                "KS2": self.joints[1].stiffness_nm_per_rad}


DEFAULT_SCARA_PLANT = Path(__file__).with_name("scara_plant.toml")


def _section(data: dict, name: str, cls, base):
    sec = data.get(name, {})
    if not isinstance(sec, dict):
        raise ScaraPlantError(f"[{name}]: must be a table")
    known = {f.name: f.type for f in fields(cls)}
    kw: dict[str, Any] = {}
    for key, value in sec.items():
        if key not in known:
            raise ScaraPlantError(f"{name}.{key}: unknown key (known: {', '.join(known)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScaraPlantError(f"{name}.{key}: must be a number (got {value!r})")
        if key in ("node_id", "encoder_counts_per_rev", "arm_encoder_counts_per_rev"):
            if not isinstance(value, int):
                raise ScaraPlantError(f"{name}.{key}: must be an integer (got {value!r})")
        else:
            value = float(value)
        kw[key] = value
    return replace(base, **kw)


def scara_plant_from_text(text: str, source: str = "<text>") -> ScaraPlant:
    """Parse a SCARA plant TOML text; keys left out keep the defaults."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScaraPlantError(f"not valid TOML: {exc}") from None
    allowed = {"model", "arm", "joint1", "joint2", "drive", "disturbance"}
    for key in data:
        if key not in allowed:
            raise ScaraPlantError(f"[{key}]: unknown section (known: {', '.join(sorted(allowed))})")
    kind = data.get("model", {}).get("kind")
    if kind != "scara":
        raise ScaraPlantError(f"model.kind: must be \"scara\" for a SCARA plant (got {kind!r})")
    base = ScaraPlant()
    arm = _section(data, "arm", ScaraArmParams, base.arm)
    j1 = _section(data, "joint1", ScaraJointParams, base.joints[0])
    j2 = _section(data, "joint2", ScaraJointParams, base.joints[1])
    drive = data.get("drive", {})
    dist = data.get("disturbance", {})
    for sec, name, keys in ((drive, "drive", {"servo_rate_hz"}), (dist, "disturbance", {"seed"})):
        for key in sec:
            if key not in keys:
                raise ScaraPlantError(f"{name}.{key}: unknown key (known: {', '.join(keys)})")
    rate = drive.get("servo_rate_hz", base.servo_rate_hz)
    seed = dist.get("seed", base.seed)
    if isinstance(rate, bool) or not isinstance(rate, (int, float)):
        raise ScaraPlantError(f"drive.servo_rate_hz: must be a number (got {rate!r})")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ScaraPlantError(f"disturbance.seed: must be an integer (got {seed!r})")
    plant = ScaraPlant(arm=arm, joints=(j1, j2), servo_rate_hz=float(rate), seed=seed)
    plant.validate()
    return plant


def load_scara_plant(path: Path | None = None) -> ScaraPlant:
    """Read a SCARA plant file (default: drive_emulator/scara_plant.toml)."""
    p = Path(path) if path is not None else DEFAULT_SCARA_PLANT
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScaraPlantError(f"{p}: cannot read: {exc.strerror}") from None
    try:
        return scara_plant_from_text(text, str(p))
    except ScaraPlantError as exc:
        raise ScaraPlantError(f"{p}: {exc}") from None


def is_scara_plant_text(text: str) -> bool:
    """True when the TOML text declares ``[model] kind = "scara"``."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return False
    model = data.get("model", {})
    return isinstance(model, dict) and model.get("kind") == "scara"


class ScaraMechanism:
    """The coupled arm + springs + motors + the drives' PD laws; ``derivative`` and an RK4 ``step``.

    State (arm side): q1, q2 [rad], w1, w2 [rad/s] (arm), p1, p2 [rad], v1, v2 [rad/s] (motors).
    Inputs per step: the drives' set-points at the start and the end of the step (linear in
    between) [rad], and external arm torques [N m]. The PD law is evaluated inside the
    integrator (the drive's loops run far faster than the mechanism's modes, as eq. 2 assumes);
    with ``servo_enabled`` False the motor torques are 0 (a free mechanism).
    ``locked[j]`` holds arm joint j still (q_j' = 0, its arm equation removed).
    """

    def __init__(self, plant: ScaraPlant, locked: tuple[bool, bool] = (False, False),
                 servo_enabled: bool = True) -> None:
        a = plant.arm
        j1, j2 = plant.joints
        self.M12 = a.M12
        self.m11 = a.m11
        self.m12 = a.m12
        self.b1 = a.viscous1_nm_s_per_rad
        self.b2 = a.viscous2_nm_s_per_rad
        self.ks = (j1.stiffness_nm_per_rad, j2.stiffness_nm_per_rad)
        self.ds = (j1.spring_damping_nm_s_per_rad, j2.spring_damping_nm_s_per_rad)
        self.jm = (j1.jm_arm, j2.jm_arm)
        self.bm = (j1.motor_viscous_nm_s_per_rad * j1.gear_ratio ** 2,
                   j2.motor_viscous_nm_s_per_rad * j2.gear_ratio ** 2)
        self.coul = (j1.motor_coulomb_nm * j1.gear_ratio, j2.motor_coulomb_nm * j2.gear_ratio)
        self.kp = (j1.kp_arm, j2.kp_arm)
        self.kd = (j1.kv_nm_s_per_rad * j1.gear_ratio ** 2, j2.kv_nm_s_per_rad * j2.gear_ratio ** 2)
        self.tlim = (j1.peak_torque_nm * j1.gear_ratio, j2.peak_torque_nm * j2.gear_ratio)
        self.servo_enabled = servo_enabled
        self.locked = (bool(locked[0]), bool(locked[1]))
        self.x = [0.0] * 8
        self.saturated = [False, False]
        self.ext = [0.0, 0.0]

    def motor_torque(self, x, u1: float, u2: float) -> tuple[float, float]:
        """The drives' PD torques (arm side) [N m] at state ``x`` and set-points ``u``."""
        if not self.servo_enabled:
            return 0.0, 0.0
        t1 = self.kp[0] * (u1 - x[4]) - self.kd[0] * x[6]
        t2 = self.kp[1] * (u2 - x[5]) - self.kd[1] * x[7]
        if t1 > self.tlim[0] or t1 < -self.tlim[0]:
            self.saturated[0] = True
            t1 = self.tlim[0] if t1 > 0 else -self.tlim[0]
        if t2 > self.tlim[1] or t2 < -self.tlim[1]:
            self.saturated[1] = True
            t2 = self.tlim[1] if t2 > 0 else -self.tlim[1]
        return t1, t2

    def derivative(self, x, u1: float, u2: float):
        q1, q2, w1, w2, p1, p2, v1, v2 = x
        tm1, tm2 = self.motor_torque(x, u1, u2)
        te1, te2 = self.ext
        ts1 = self.ks[0] * (p1 - q1) + self.ds[0] * (v1 - w1)
        ts2 = self.ks[1] * (p2 - q2) + self.ds[1] * (v2 - w2)
        c2 = math.cos(q2)
        s2 = math.sin(q2)
        M12 = self.M12
        a11 = self.m11 + 2.0 * M12 * c2
        a12 = self.m12 + M12 * c2
        a22 = self.m12
        h1 = -M12 * s2 * w2 * (2.0 * w1 + w2) + self.b1 * w1
        h2 = M12 * s2 * w1 * w1 + self.b2 * w2
        r1 = ts1 + te1 - h1
        r2 = ts2 + te2 - h2
        l1, l2 = self.locked
        if l1 and l2:
            dw1 = dw2 = 0.0
        elif l1:
            dw1 = 0.0
            dw2 = r2 / a22
        elif l2:
            dw1 = r1 / a11
            dw2 = 0.0
        else:
            det = a11 * a22 - a12 * a12
            dw1 = (a22 * r1 - a12 * r2) / det
            dw2 = (a11 * r2 - a12 * r1) / det
        f1 = self.coul[0] * (1.0 if v1 > 0 else -1.0 if v1 < 0 else 0.0)
        f2 = self.coul[1] * (1.0 if v2 > 0 else -1.0 if v2 < 0 else 0.0)
        dv1 = (tm1 - self.bm[0] * v1 - ts1 - f1) / self.jm[0]
        dv2 = (tm2 - self.bm[1] * v2 - ts2 - f2) / self.jm[1]
        return (w1 if not l1 else 0.0, w2 if not l2 else 0.0, dw1, dw2, v1, v2, dv1, dv2)

    def step(self, dt: float, ua=(0.0, 0.0), ub=None) -> None:
        """One RK4 step of ``dt`` seconds, the set-points linear from ``ua`` to ``ub``."""
        if ub is None:
            ub = ua
        um1 = 0.5 * (ua[0] + ub[0])
        um2 = 0.5 * (ua[1] + ub[1])
        x = self.x
        d = self.derivative
        k1 = d(x, ua[0], ua[1])
        x2 = [x[i] + 0.5 * dt * k1[i] for i in range(8)]
        k2 = d(x2, um1, um2)
        x3 = [x[i] + 0.5 * dt * k2[i] for i in range(8)]
        k3 = d(x3, um1, um2)
        x4 = [x[i] + dt * k3[i] for i in range(8)]
        k4 = d(x4, ub[0], ub[1])
        h6 = dt / 6.0
        self.x = [x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(8)]

    def energy_j(self) -> float:
        """Kinetic + spring energy [J] (what the conservative part of the model conserves)."""
        q1, q2, w1, w2, p1, p2, v1, v2 = self.x
        c2 = math.cos(q2)
        a11 = self.m11 + 2.0 * self.M12 * c2
        a12 = self.m12 + self.M12 * c2
        kin = 0.5 * (a11 * w1 * w1 + 2.0 * a12 * w1 * w2 + self.m12 * w2 * w2)
        kin += 0.5 * (self.jm[0] * v1 * v1 + self.jm[1] * v2 * v2)
        spring = 0.5 * (self.ks[0] * (p1 - q1) ** 2 + self.ks[1] * (p2 - q2) ** 2)
        return kin + spring


class ScaraMachine:
    """The two drives and the mechanism, stepped together at the servo rate.

    ``step_sync(targets_rad, period_s)`` is one SYNC period: each drive's CSP set-point (arm side,
    rad) is interpolated linearly from the previous target to the new one over the period (the
    usual CSP interpolation), the servo steps run, and the motor angles are sampled at the end
    (quantised by each motor encoder). ``motor_counts`` / ``arm_counts`` give what a TPDO of
    0x6064 / of the arm-scale object carries.
    """

    def __init__(self, plant: ScaraPlant, initial_rad: tuple[float, float] = (0.0, 0.0),
                 servo_enabled: bool = True) -> None:
        plant.validate()
        self.plant = plant
        self.n_axes = len(plant.joints)
        self.mech = ScaraMechanism(plant, servo_enabled=servo_enabled)
        q1, q2 = initial_rad
        self.mech.x = [q1, q2, 0.0, 0.0, q1, q2, 0.0, 0.0]
        self.dt = 1.0 / plant.servo_rate_hz
        self._prev_target = (q1, q2)
        self.time_s = 0.0

    @property
    def saturated(self) -> list[bool]:
        return self.mech.saturated

    def reset_targets(self, targets_rad) -> None:
        self._prev_target = (float(targets_rad[0]), float(targets_rad[1]))

    def step_sync(self, targets_rad, period_s: float) -> None:
        """One SYNC period: the set-points move linearly from the previous targets to these."""
        n = max(1, int(round(period_s / self.dt)))
        dt = period_s / n
        u0 = self._prev_target
        u1 = (float(targets_rad[0]), float(targets_rad[1]))
        mech = self.mech
        ua = u0
        for k in range(1, n + 1):
            frac = k / n
            ub = (u0[0] + (u1[0] - u0[0]) * frac, u0[1] + (u1[1] - u0[1]) * frac)
            mech.step(dt, ua, ub)
            ua = ub
        self._prev_target = u1
        self.time_s += period_s

    def motor_rad(self) -> tuple[float, float]:
        """Motor angles on the arm side [rad], quantised by the motor encoders."""
        out = []
        for j, jp in enumerate(self.plant.joints):
            cpr = jp.encoder_counts_per_rev
            counts = math.floor(self.mech.x[4 + j] * jp.gear_ratio / (2 * math.pi) * cpr + 0.5)
            out.append(counts * 2 * math.pi / cpr / jp.gear_ratio)
        return tuple(out)

    def motor_counts(self) -> tuple[int, ...]:
        return tuple(math.floor(self.mech.x[4 + j] * jp.gear_ratio / (2 * math.pi)
                                * jp.encoder_counts_per_rev + 0.5)
                     for j, jp in enumerate(self.plant.joints))

    def arm_counts(self) -> tuple[int, ...]:
        return tuple(math.floor(self.mech.x[j] / (2 * math.pi) * jp.arm_encoder_counts_per_rev
                                + 0.5) for j, jp in enumerate(self.plant.joints))

    def arm_rad(self) -> tuple[float, float]:
        """Arm angles [rad] (true, unquantised: the emulator's truth)."""
        return (self.mech.x[0], self.mech.x[1])
