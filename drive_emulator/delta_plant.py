"""The emulated Delta robot's plant: mechanism, drives, position-loop gains and nodes, and its file.

A plant file is TOML with ``[model] kind = "delta"``; every section and key is optional (left out:
the default, which is the paper's value or the reason given in ``DeltaPlant``'s table)::

    [model]      kind = "delta"
    [geometry]   proximal_m, distal_m, base_radius_m, plate_radius_m             (Table 1)
    [inertia]    platform_kg, payload_kg, distal_rods_kg, arm_kgm2, gear_kgm2,
                 reduction, arm_mass_radius_kgm, gravity_mps2                    (Table 2)
    [drive]      the ZhaoParams fields (Table 3 and the velocity PI), servo_rate_hz
    [position_loop]  kp_per_s, kd, kaff_s, vel_limit_radps                       (CSP law)
    [joint1] [joint2] [joint3]  node_id, encoder_counts_per_rev, arm_encoder_counts_per_rev

``drive_emulator/delta_plant.toml`` is the default plant written out, with the sources.
A joint's gear ratio is the robot's reduction (``[inertia] reduction``), not a joint key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from drive_emulator.delta import DeltaInertia, DeltaModelError, DeltaRobot
from drive_emulator.zhao import ZhaoModelError, ZhaoParams
from numerics.delta import DeltaGeometry, KinematicsError

__all__ = ["DeltaPlant", "DeltaJoint", "DELTA_SERVO_RATE_HZ", "DEFAULT_DELTA_PLANT",
           "delta_plant_from_text", "load_delta_plant", "is_delta_plant_text"]

DELTA_SERVO_RATE_HZ = 8000.0        # as the single zhao axis (ZHAO_SERVO_RATE_HZ)
DEFAULT_DELTA_PLANT = Path(__file__).with_name("delta_plant.toml")


@dataclass(frozen=True, slots=True)
class DeltaJoint:
    """One axis's drive as a multi-node machine reads it (issue 16's ``plant.joints[j]``).

    ``gear_ratio`` is the robot's reduction j (Table 2) and must equal it; the encoders count
    motor turns (0x6064) and, for the external scale of ``arm_counts``, link turns.
    """

    node_id: int = 1
    gear_ratio: float = 14.0
    encoder_counts_per_rev: int = 1 << 20
    arm_encoder_counts_per_rev: int = 1 << 23


def _default_delta_joints() -> tuple[DeltaJoint, DeltaJoint, DeltaJoint]:
    return (DeltaJoint(node_id=1), DeltaJoint(node_id=2), DeltaJoint(node_id=3))


@dataclass(frozen=True)
class DeltaPlant:
    """The emulated Delta robot: mechanism, drives, position-loop gains and node ids.

    =====================  =====  ==========  ==============================================
    field                  unit   default     meaning
    =====================  =====  ==========  ==============================================
    robot                  -      Tables 1-2  ``DeltaRobot``
    drive                  -      Table 3     ``ZhaoParams`` of the three amplifiers
    joints                 -      nodes 1-3   ``DeltaJoint`` per axis (node id, encoders)
    kp_per_s               1/s    15          CSP position gain Kp: not in the paper (its 5
                                              is in the NI controller's units); a quarter of
                                              the loaded velocity loop's ~10 Hz ring, the
                                              usual position-below-velocity rule
    kd                     -      0           CSP error-rate gain Kd
    kaff_s                 s      0           CSP acceleration feed-forward Kaff
    vel_limit_radps        rad/s  300         motor-side velocity command limit
    servo_rate_hz          Hz     8000        integration and position-loop rate
    =====================  =====  ==========  ==============================================
    """

    robot: DeltaRobot = field(default_factory=DeltaRobot)
    drive: ZhaoParams = field(default_factory=ZhaoParams)
    joints: tuple[DeltaJoint, ...] = field(default_factory=_default_delta_joints)
    kp_per_s: float = 15.0
    kd: float = 0.0
    kaff_s: float = 0.0
    vel_limit_radps: float = 300.0
    servo_rate_hz: float = DELTA_SERVO_RATE_HZ

    @property
    def node_ids(self) -> tuple[int, ...]:
        return tuple(j.node_id for j in self.joints)

    def validate(self) -> None:
        if len(self.joints) != 3:
            raise DeltaModelError(f"a Delta robot has 3 axes, the plant lists {len(self.joints)}")
        ids = self.node_ids
        if len(set(ids)) != 3 or not all(isinstance(i, int) and 1 <= i <= 127 for i in ids):
            raise DeltaModelError(f"the three node ids must be distinct, 1..127: {ids}")
        for j in self.joints:
            if j.gear_ratio != self.robot.inertia.reduction:
                raise DeltaModelError(f"node {j.node_id}: gear_ratio {j.gear_ratio} differs from the "
                                      f"robot's reduction {self.robot.inertia.reduction}")
            if not (isinstance(j.encoder_counts_per_rev, int) and j.encoder_counts_per_rev >= 16
                    and isinstance(j.arm_encoder_counts_per_rev, int)
                    and j.arm_encoder_counts_per_rev >= 16):
                raise DeltaModelError(f"node {j.node_id}: encoder counts per turn must be integers >= 16")
        for name in ("kp_per_s", "kd", "kaff_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise DeltaModelError(f"{name} must be finite and >= 0, got {v!r}")
        for name in ("vel_limit_radps", "servo_rate_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise DeltaModelError(f"{name} must be finite and > 0, got {v!r}")


def _section(data: dict, name: str, cls, base, integers: tuple[str, ...] = ()) -> Any:
    sec = data.get(name, {})
    if not isinstance(sec, dict):
        raise DeltaModelError(f"[{name}]: must be a table")
    known = [f.name for f in fields(cls)]
    kw: dict[str, Any] = {}
    for key, value in sec.items():
        if key not in known:
            raise DeltaModelError(f"{name}.{key}: unknown key (known: {', '.join(known)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise DeltaModelError(f"{name}.{key}: must be a number (got {value!r})")
        if key in integers:
            if not isinstance(value, int):
                raise DeltaModelError(f"{name}.{key}: must be an integer (got {value!r})")
        else:
            value = float(value)
        kw[key] = value
    try:
        return replace(base, **kw)
    except (KinematicsError, ZhaoModelError) as exc:
        raise DeltaModelError(f"[{name}]: {exc}") from None


def delta_plant_from_text(text: str, source: str = "<text>") -> DeltaPlant:
    """Parse a Delta plant TOML text (module docstring); keys left out keep the defaults."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DeltaModelError(f"{source}: not TOML: {exc}") from None
    allowed = ("model", "geometry", "inertia", "drive", "position_loop", "joint1", "joint2", "joint3")
    for key in data:
        if key not in allowed:
            raise DeltaModelError(f"{source}: [{key}]: unknown section (known: {', '.join(allowed)})")
    model = data.get("model", {})
    if not isinstance(model, dict) or model.get("kind") != "delta" or set(model) != {"kind"}:
        raise DeltaModelError(f"{source}: model.kind must be \"delta\" for a Delta plant "
                              f"(and the only key of [model]), got {model!r}")
    base = DeltaPlant()
    geometry = _section(data, "geometry", DeltaGeometry, base.robot.geometry)
    inertia = _section(data, "inertia", DeltaInertia, base.robot.inertia)
    drive_sec = dict(data.get("drive", {})) if isinstance(data.get("drive", {}), dict) else None
    if drive_sec is None:
        raise DeltaModelError("[drive]: must be a table")
    rate = drive_sec.pop("servo_rate_hz", base.servo_rate_hz)
    if isinstance(rate, bool) or not isinstance(rate, (int, float)):
        raise DeltaModelError(f"drive.servo_rate_hz: must be a number (got {rate!r})")
    drive = _section({"drive": drive_sec}, "drive", ZhaoParams, base.drive)
    loop = data.get("position_loop", {})
    if not isinstance(loop, dict):
        raise DeltaModelError("[position_loop]: must be a table")
    loop_keys = ("kp_per_s", "kd", "kaff_s", "vel_limit_radps")
    gains: dict[str, float] = {}
    for key, value in loop.items():
        if key not in loop_keys:
            raise DeltaModelError(f"position_loop.{key}: unknown key (known: {', '.join(loop_keys)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise DeltaModelError(f"position_loop.{key}: must be a number (got {value!r})")
        gains[key] = float(value)
    integers = ("node_id", "encoder_counts_per_rev", "arm_encoder_counts_per_rev")
    joints = []
    for k, default in enumerate(base.joints):
        name = f"joint{k + 1}"
        sec = data.get(name, {})
        if isinstance(sec, dict) and "gear_ratio" in sec:
            raise DeltaModelError(f"{name}.gear_ratio: set the robot's [inertia] reduction instead")
        joints.append(replace(_section(data, name, DeltaJoint, default, integers),
                              gear_ratio=inertia.reduction))
    plant = DeltaPlant(robot=DeltaRobot(geometry, inertia), drive=drive, joints=tuple(joints),
                       servo_rate_hz=float(rate), **gains)
    plant.validate()
    return plant


def load_delta_plant(path: Path | str | None = None) -> DeltaPlant:
    """Read a Delta plant file (default: drive_emulator/delta_plant.toml)."""
    p = Path(path) if path is not None else DEFAULT_DELTA_PLANT
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise DeltaModelError(f"{p}: cannot read: {exc.strerror}") from None
    return delta_plant_from_text(text, str(p))


def is_delta_plant_text(text: str) -> bool:
    """True when the TOML text declares ``[model] kind = "delta"``."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return False
    model = data.get("model", {})
    return isinstance(model, dict) and model.get("kind") == "delta"
