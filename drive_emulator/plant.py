"""The emulated axis's physical truth: motor, screw, two-mass load, disturbances, sensors.

Every parameter is a frozen dataclass field with its SI unit (or mm for the linear axis) in its
name. ``Plant`` bundles them and reads/writes the plant TOML file::

    [motor]        rated_torque_nm, peak_torque_nm, rotor_inertia_kgm2, current_loop_bandwidth_hz
    [transmission] lead_mm
    [load]         inertia_ratio_pct, resonance_hz, damping_ratio, coulomb_friction_nm,
                   viscous_friction_nm_s_per_rad
    [disturbance]  bump_positions_mm, bump_torque_pct, bump_width_mm, cogging_pct,
                   cogging_cycles_per_rev, noise_pct, seed
    [sensor]       encoder_counts_per_rev, velocity_filter_hz, torque_noise_pct
    [drive]        servo_rate_hz, overspeed_rpm
    [model]        kind: "cascade" (default: ServoAxis on the sections above) or "zhao"
    [zhao]         the drive_emulator.zhao.ZhaoParams fields, noise_radps, load_inertia_kgm2,
                   lead_mm (used by kind "zhao" only)

Keys left out take the default plant's values; unknown keys, wrong types and impossible values
raise ``PlantError`` with one line naming the key. A file without [model] is a cascade plant.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drive_emulator.errors import EmulatorError
from drive_emulator.zhao import ZhaoParams


class PlantError(EmulatorError, ValueError):
    """A plant description that cannot be simulated; the message names the key."""


@dataclass(frozen=True, slots=True)
class MotorParams:
    """400 W AC servo motor (paper seed 001: 1.27 N m rated, 3000 rpm).

    | field | unit | default | meaning |
    |---|---|---|---|
    | rated_torque_nm | N m | 1.27 | 100 % torque |
    | peak_torque_nm | N m | 3.82 | hard torque limit of the power stage |
    | rotor_inertia_kgm2 | kg m^2 | 2.6e-5 | J_motor |
    | current_loop_bandwidth_hz | Hz | 2000 | first-order lag of the torque loop |
    """

    rated_torque_nm: float = 1.27
    peak_torque_nm: float = 3.82
    rotor_inertia_kgm2: float = 2.6e-5
    current_loop_bandwidth_hz: float = 2000.0


@dataclass(frozen=True, slots=True)
class TransmissionParams:
    """Ball screw: ``lead_mm`` of linear travel per motor revolution (20 mm: 400 mm/s = 1200 rpm)."""

    lead_mm: float = 20.0


@dataclass(frozen=True, slots=True)
class LoadParams:
    """Two-mass load behind a torsional spring-damper (seed 002's flexible joint).

    | field | unit | default | meaning |
    |---|---|---|---|
    | inertia_ratio_pct | % | 90 | true load inertia / rotor inertia, referred to the motor |
    | resonance_hz | Hz | 175 | free two-mass resonance sqrt(K (1/J_m + 1/J_l)) / 2 pi; 0 = rigid |
    | damping_ratio | - | 0.05 | damping ratio of that mode (spring damper c = 2 zeta sqrt(K J_red)) |
    | coulomb_friction_nm | N m | 0.003 | load-side dry friction |
    | viscous_friction_nm_s_per_rad | N m s/rad | 1e-5 | load-side viscous friction (motor speed) |
    | softening_torque_nm | N m | 0.05 | spring torque above which the incremental stiffness halves (a preloaded ball nut lifting off); 0 = linear spring |
    """

    inertia_ratio_pct: float = 90.0
    resonance_hz: float = 175.0
    damping_ratio: float = 0.05
    coulomb_friction_nm: float = 0.003
    viscous_friction_nm_s_per_rad: float = 1.0e-5
    softening_torque_nm: float = 0.05


@dataclass(frozen=True, slots=True)
class DisturbanceParams:
    """Position-dependent friction bumps, cogging ripple and random load torque.

    | field | unit | default | meaning |
    |---|---|---|---|
    | bump_positions_mm | mm | 1000, 2000, 5000, 9500 | centres of extra friction (paper's spikes) |
    | bump_torque_pct | % rated | 10 | peak extra friction at a bump centre |
    | bump_width_mm | mm | 40 | full width of a raised-cosine bump |
    | cogging_pct | % rated | 0.3 | amplitude of the sinusoidal cogging torque |
    | cogging_cycles_per_rev | 1/rev | 24 | cogging periods per motor revolution (8 poles, 12 slots) |
    | noise_pct | % rated | 0.8 | standard deviation of white load torque per servo step |
    | seed | - | 1 | seed of the noise generator |
    """

    bump_positions_mm: tuple[float, ...] = (1000.0, 2000.0, 5000.0, 9500.0)
    bump_torque_pct: float = 10.0
    bump_width_mm: float = 40.0
    cogging_pct: float = 0.3
    cogging_cycles_per_rev: int = 24
    noise_pct: float = 0.8
    seed: int = 1


@dataclass(frozen=True, slots=True)
class SensorParams:
    """Motor encoder and the drive's measurement chain.

    | field | unit | default | meaning |
    |---|---|---|---|
    | encoder_counts_per_rev | counts | 1048576 | quantisation of the motor angle (2^20) |
    | velocity_filter_hz | Hz | 1000 | first-order velocity detection filter on count differences |
    | torque_noise_pct | % rated | 0.3 | white noise on the measured (current-based) torque |
    """

    encoder_counts_per_rev: int = 1048576
    velocity_filter_hz: float = 1000.0
    torque_noise_pct: float = 0.3


@dataclass(frozen=True, slots=True)
class DriveHwParams:
    """Drive hardware.

    | field | unit | default | meaning |
    |---|---|---|---|
    | servo_rate_hz | Hz | 2000 | control (and simulation) rate |
    | overspeed_rpm | rpm | 6000 | over-speed trip level (0x8400) |
    | computation_delay_cycles | cycles | 1 | torque computed in one cycle is applied in the next (0 or 1) |
    """

    servo_rate_hz: float = 2000.0
    overspeed_rpm: float = 6000.0
    computation_delay_cycles: int = 1


MODEL_KINDS = ("cascade", "zhao")


@dataclass(frozen=True, slots=True)
class ModelParams:
    """Which simulation stands behind the drive.

    | field | unit | default | meaning |
    |---|---|---|---|
    | kind | - | "cascade" | "cascade": the 400 W cascade (ServoAxis, sections motor..drive); "zhao": the velocity-mode drive of seed 000 section 3 (ZhaoAxis, section zhao) |
    """

    kind: str = "cascade"


_Z = ZhaoParams()


@dataclass(frozen=True, slots=True)
class ZhaoPlantParams:
    """The "zhao" drive (drive_emulator.zhao, Table 3 defaults) plus its bus-side facts.

    The first eleven fields are those of ``ZhaoParams`` (same names, units and defaults; see
    drive_emulator/zhao.py). Added here:

    | field | unit | default | meaning |
    |---|---|---|---|
    | noise_radps | rad/s | 0.05 | standard deviation of the measured-velocity noise |
    | load_inertia_kgm2 | kg m^2 | 0 | load inertia on the shaft (adds to J') |
    | lead_mm | mm | 20 | screw lead: linear travel per motor revolution (bus units, 0x6092) |
    """

    current_gain_kpi: float = _Z.current_gain_kpi
    torque_constant_nm_per_a: float = _Z.torque_constant_nm_per_a
    current_feedback_v_per_a: float = _Z.current_feedback_v_per_a
    stator_resistance_ohm: float = _Z.stator_resistance_ohm
    stator_inductance_h: float = _Z.stator_inductance_h
    back_emf_v_s_per_rad: float = _Z.back_emf_v_s_per_rad
    rotor_inertia_kgm2: float = _Z.rotor_inertia_kgm2
    speed_feedback_v_s_per_rad: float = _Z.speed_feedback_v_s_per_rad
    speed_gain_kpv: float = _Z.speed_gain_kpv
    speed_integral_kiv: float = _Z.speed_integral_kiv
    command_v_per_radps: float = _Z.command_v_per_radps
    noise_radps: float = 0.05
    load_inertia_kgm2: float = 0.0
    lead_mm: float = 20.0

    @property
    def params(self) -> ZhaoParams:
        """The model's physical parameters as ``ZhaoParams``."""
        return ZhaoParams(**{f.name: getattr(self, f.name)
                             for f in dataclasses.fields(ZhaoParams)})


_ZHAO_MODEL_FIELDS = tuple(f.name for f in dataclasses.fields(ZhaoParams))
assert _ZHAO_MODEL_FIELDS == tuple(f.name for f in dataclasses.fields(ZhaoPlantParams))[:11]

_SECTIONS: dict[str, type] = {
    "motor": MotorParams,
    "transmission": TransmissionParams,
    "load": LoadParams,
    "disturbance": DisturbanceParams,
    "sensor": SensorParams,
    "drive": DriveHwParams,
    "model": ModelParams,
    "zhao": ZhaoPlantParams,
}


@dataclass(frozen=True)
class Plant:
    """The whole physical truth of one emulated axis."""

    motor: MotorParams = field(default_factory=MotorParams)
    transmission: TransmissionParams = field(default_factory=TransmissionParams)
    load: LoadParams = field(default_factory=LoadParams)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    sensor: SensorParams = field(default_factory=SensorParams)
    drive: DriveHwParams = field(default_factory=DriveHwParams)
    model: ModelParams = field(default_factory=ModelParams)
    zhao: ZhaoPlantParams = field(default_factory=ZhaoPlantParams)

    def __post_init__(self) -> None:
        _validate(self)

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def default(cls) -> "Plant":
        return cls()

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Plant":
        """Build from a nested dict (TOML layout); missing keys take the defaults."""
        if not isinstance(d, dict):
            raise PlantError("plant: must be a table of sections")
        sections: dict[str, Any] = {}
        for name, value in d.items():
            if name not in _SECTIONS:
                raise PlantError(f"{name}: unknown section (known: {', '.join(_SECTIONS)})")
            if not isinstance(value, dict):
                raise PlantError(f"{name}: must be a table")
            sections[name] = _build_section(name, _SECTIONS[name], value)
        return cls(**sections)

    @classmethod
    def from_toml(cls, path: str | Path) -> "Plant":
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise PlantError(f"{p}: cannot read plant file ({exc.strerror})") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise PlantError(f"{p}: not valid TOML ({exc})") from None
        return cls.from_dict(data)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for name in _SECTIONS:
            sec = getattr(self, name)
            out[name] = {f.name: getattr(sec, f.name) for f in dataclasses.fields(sec)}
        return out

    def to_toml(self) -> str:
        lines: list[str] = []
        for name, values in self.to_dict().items():
            if lines:
                lines.append("")
            lines.append(f"[{name}]")
            for key, value in values.items():
                lines.append(f"{key} = {_toml_value(value)}")
        return "\n".join(lines) + "\n"

    # ---- derived quantities (used by the axis and by tests) -------------------------------
    @property
    def load_inertia_kgm2(self) -> float:
        return self.motor.rotor_inertia_kgm2 * self.load.inertia_ratio_pct / 100.0

    @property
    def total_inertia_kgm2(self) -> float:
        return self.motor.rotor_inertia_kgm2 + self.load_inertia_kgm2

    @property
    def rigid(self) -> bool:
        return self.load.resonance_hz == 0.0 or self.load.inertia_ratio_pct == 0.0

    @property
    def spring_nm_per_rad(self) -> float:
        """K from the free two-mass resonance: w_r^2 = K (1/J_m + 1/J_l); 0 when rigid."""
        if self.rigid:
            return 0.0
        jm, jl = self.motor.rotor_inertia_kgm2, self.load_inertia_kgm2
        wr = 2.0 * math.pi * self.load.resonance_hz
        return wr * wr * jm * jl / (jm + jl)

    @property
    def spring_damping_nm_s_per_rad(self) -> float:
        if self.rigid:
            return 0.0
        jm, jl = self.motor.rotor_inertia_kgm2, self.load_inertia_kgm2
        j_red = jm * jl / (jm + jl)
        return 2.0 * self.load.damping_ratio * math.sqrt(self.spring_nm_per_rad * j_red)

    @property
    def rad_per_mm(self) -> float:
        return 2.0 * math.pi / self.transmission.lead_mm

    @property
    def is_zhao(self) -> bool:
        return self.model.kind == "zhao"

    @property
    def bus_lead_mm(self) -> float:
        """The screw lead that converts the bus units (um, um/s) to motor angle: the zhao
        section's lead_mm for kind zhao, transmission.lead_mm for the cascade."""
        return self.zhao.lead_mm if self.is_zhao else self.transmission.lead_mm


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def _build_section(name: str, cls: type, values: dict[str, Any]) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in values.items():
        if key not in fields:
            raise PlantError(f"{name}.{key}: unknown key (known: {', '.join(fields)})")
        kwargs[key] = _coerce(f"{name}.{key}", getattr(cls(), key), value)
    return cls(**kwargs)


def _coerce(where: str, default: Any, value: Any) -> Any:
    """Check a TOML value against the type of the field's default."""
    if isinstance(default, str):
        if not isinstance(value, str):
            raise PlantError(f"{where}: must be a string (got {value!r})")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise PlantError(f"{where}: must be a list of numbers (got {value!r})")
        return tuple(_coerce(where, 0.0, v) for v in value)
    if isinstance(value, bool):
        raise PlantError(f"{where}: must be a number (got {value!r})")
    if isinstance(default, int):
        if not isinstance(value, int):
            raise PlantError(f"{where}: must be an integer (got {value!r})")
        return value
    if isinstance(default, float):
        if not isinstance(value, (int, float)):
            raise PlantError(f"{where}: must be a number (got {value!r})")
        v = float(value)
        if not math.isfinite(v):
            raise PlantError(f"{where}: must be finite (got {value!r})")
        return v
    raise PlantError(f"{where}: unsupported value {value!r}")


def _check(where: str, ok: bool, rule: str, got: Any) -> None:
    if not ok:
        shown = f"{got:g}" if isinstance(got, float) else repr(got)
        raise PlantError(f"{where}: {rule} (got {shown})")


def _validate_model(p: Plant) -> None:
    kind = p.model.kind
    if not isinstance(kind, str) or kind not in MODEL_KINDS:
        raise PlantError(f"model.kind: must be one of {', '.join(repr(k) for k in MODEL_KINDS)} "
                         f"(got {kind!r})")
    z = p.zhao
    for f in dataclasses.fields(z):
        v = getattr(z, f.name)
        where = f"zhao.{f.name}"
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise PlantError(f"{where}: must be a finite number (got {v!r})")
        if f.name in ("speed_integral_kiv", "noise_radps", "load_inertia_kgm2"):
            _check(where, v >= 0, "must be >= 0", v)
        else:
            _check(where, v > 0, "must be > 0", v)


def _validate(p: Plant) -> None:
    _validate_model(p)
    m, t, ld, d, s, dr = p.motor, p.transmission, p.load, p.disturbance, p.sensor, p.drive
    for sec_name, sec in (("motor", m), ("transmission", t), ("load", ld), ("disturbance", d),
                          ("sensor", s), ("drive", dr)):
        for f in dataclasses.fields(sec):
            v = getattr(sec, f.name)
            where = f"{sec_name}.{f.name}"
            if isinstance(v, tuple):
                for x in v:
                    _check(where, isinstance(x, (int, float)) and not isinstance(x, bool)
                           and math.isfinite(x), "must be a list of finite numbers", v)
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise PlantError(f"{where}: must be a finite number (got {v!r})")
            elif isinstance(f.default, int) and not isinstance(v, int):
                raise PlantError(f"{where}: must be an integer (got {v!r})")
    _check("motor.rated_torque_nm", m.rated_torque_nm > 0, "must be > 0", m.rated_torque_nm)
    _check("motor.peak_torque_nm", m.peak_torque_nm >= m.rated_torque_nm,
           "must be >= motor.rated_torque_nm", m.peak_torque_nm)
    _check("motor.rotor_inertia_kgm2", m.rotor_inertia_kgm2 > 0, "must be > 0",
           m.rotor_inertia_kgm2)
    _check("motor.current_loop_bandwidth_hz", m.current_loop_bandwidth_hz > 0, "must be > 0",
           m.current_loop_bandwidth_hz)
    _check("transmission.lead_mm", t.lead_mm > 0, "must be > 0", t.lead_mm)
    _check("load.inertia_ratio_pct", ld.inertia_ratio_pct >= 0, "must be >= 0",
           ld.inertia_ratio_pct)
    _check("load.inertia_ratio_pct", ld.inertia_ratio_pct <= 10000, "must be <= 10000",
           ld.inertia_ratio_pct)
    _check("drive.servo_rate_hz", 100.0 <= dr.servo_rate_hz <= 100000.0,
           "must be within 100..100000", dr.servo_rate_hz)
    _check("load.resonance_hz", ld.resonance_hz >= 0, "must be >= 0 (0 = rigid)",
           ld.resonance_hz)
    _check("load.resonance_hz", ld.resonance_hz <= dr.servo_rate_hz / 3.0,
           f"must be <= drive.servo_rate_hz / 3 = {dr.servo_rate_hz / 3.0:g}", ld.resonance_hz)
    _check("load.damping_ratio", 0.0 <= ld.damping_ratio < 1.0, "must be within 0..1",
           ld.damping_ratio)
    _check("load.coulomb_friction_nm", ld.coulomb_friction_nm >= 0, "must be >= 0",
           ld.coulomb_friction_nm)
    _check("load.viscous_friction_nm_s_per_rad", ld.viscous_friction_nm_s_per_rad >= 0,
           "must be >= 0", ld.viscous_friction_nm_s_per_rad)
    _check("load.softening_torque_nm", ld.softening_torque_nm >= 0, "must be >= 0 (0 = linear)",
           ld.softening_torque_nm)
    _check("disturbance.bump_torque_pct", d.bump_torque_pct >= 0, "must be >= 0",
           d.bump_torque_pct)
    _check("disturbance.bump_width_mm", d.bump_width_mm > 0, "must be > 0", d.bump_width_mm)
    _check("disturbance.cogging_pct", d.cogging_pct >= 0, "must be >= 0", d.cogging_pct)
    _check("disturbance.cogging_cycles_per_rev", d.cogging_cycles_per_rev >= 1, "must be >= 1",
           d.cogging_cycles_per_rev)
    _check("disturbance.noise_pct", d.noise_pct >= 0, "must be >= 0", d.noise_pct)
    _check("disturbance.seed", d.seed >= 0, "must be >= 0", d.seed)
    _check("sensor.encoder_counts_per_rev", s.encoder_counts_per_rev >= 16, "must be >= 16",
           s.encoder_counts_per_rev)
    _check("sensor.velocity_filter_hz", s.velocity_filter_hz > 0, "must be > 0",
           s.velocity_filter_hz)
    _check("sensor.torque_noise_pct", s.torque_noise_pct >= 0, "must be >= 0",
           s.torque_noise_pct)
    _check("drive.computation_delay_cycles", dr.computation_delay_cycles in (0, 1),
           "must be 0 or 1", dr.computation_delay_cycles)
    _check("drive.overspeed_rpm", dr.overspeed_rpm > 0, "must be > 0", dr.overspeed_rpm)
