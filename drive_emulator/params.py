"""The drive's tunable parameters: engineering-unit record and the object-dictionary table.

Numbering follows Panasonic MINAS (0x3000 + class * 0x100 + number, e.g. Pr1.00 -> 0x3100);
defaults are the paper's factory set (seed 001, Table 2). On the bus every entry is UNSIGNED16,
subindex 0, read-write, in raw units; ``engineering = raw * scale``. The torque limit 0x6072 is a
CiA 402 object (per mille of rated torque) kept here so the axis sees one parameter record.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

#: velocity integral times at or above this are "integral off" (Panasonic: 1000 ms)
INTEGRAL_OFF_MS = 1000.0


@dataclass(frozen=True, slots=True)
class DriveParams:
    """One complete parameter set, engineering units (see PARAMETERS for raw units and ranges)."""

    stiffness: int = 10
    inertia_ratio_pct: float = 100.0
    pos_gain1_per_s: float = 50.0
    spd_gain1_hz: float = 75.0
    spd_int1_ms: float = 50.0
    trq_filt1_ms: float = 0.5
    pos_gain2_per_s: float = 30.0
    spd_gain2_hz: float = 50.0
    spd_int2_ms: float = 50.0
    trq_filt2_ms: float = 0.5
    vff_pct: float = 30.0
    tff_pct: float = 0.0
    gain_switching: int = 1
    pos_cmd_filter_ms: float = 0.0
    max_torque_pct: float = 300.0


@dataclass(frozen=True)
class ParamSpec:
    """One object-dictionary entry of a drive parameter (raw = bus integer)."""

    index: int
    name: str
    field: str
    unit_raw: str
    scale: float
    min_raw: int
    max_raw: int
    default_raw: int
    description: str
    subindex: int = 0
    data_type: str = "UNSIGNED16"
    access: str = "rw"

    def to_engineering(self, raw: int) -> float:
        return raw * self.scale

    def to_raw(self, value: float) -> int:
        return int(round(value / self.scale))


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec(0x3003, "stiffness level", "stiffness", "-", 1, 1, 20, 10,
              "Pr0.03 machine stiffness level; selects a gain set in the tuner's table"),
    ParamSpec(0x3004, "inertia ratio", "inertia_ratio_pct", "%", 1, 0, 10000, 100,
              "Pr0.04 load/rotor inertia ratio assumed by the drive; scales the velocity gain"),
    ParamSpec(0x3100, "position loop gain 1", "pos_gain1_per_s", "0.1 /s", 0.1, 10, 30000, 500,
              "Pr1.00 position loop proportional gain, set 1 (moving)"),
    ParamSpec(0x3101, "velocity loop gain 1", "spd_gain1_hz", "0.1 Hz", 0.1, 10, 32767, 750,
              "Pr1.01 velocity loop gain, set 1; Kv = 2 pi f J_motor (1 + ratio/100)"),
    ParamSpec(0x3102, "velocity integral time 1", "spd_int1_ms", "0.1 ms", 0.1, 10, 10000, 500,
              "Pr1.02 velocity loop integral time, set 1; 10000 (1000 ms) = integral off"),
    ParamSpec(0x3104, "torque filter 1", "trq_filt1_ms", "0.01 ms", 0.01, 0, 2500, 50,
              "Pr1.04 first-order torque command filter time constant, set 1"),
    ParamSpec(0x3105, "position loop gain 2", "pos_gain2_per_s", "0.1 /s", 0.1, 10, 30000, 300,
              "Pr1.05 position loop proportional gain, set 2 (standstill)"),
    ParamSpec(0x3106, "velocity loop gain 2", "spd_gain2_hz", "0.1 Hz", 0.1, 10, 32767, 500,
              "Pr1.06 velocity loop gain, set 2"),
    ParamSpec(0x3107, "velocity integral time 2", "spd_int2_ms", "0.1 ms", 0.1, 10, 10000, 500,
              "Pr1.07 velocity loop integral time, set 2; 10000 (1000 ms) = integral off"),
    ParamSpec(0x3109, "torque filter 2", "trq_filt2_ms", "0.01 ms", 0.01, 0, 2500, 50,
              "Pr1.09 torque command filter time constant, set 2"),
    ParamSpec(0x3110, "velocity feed-forward gain", "vff_pct", "0.1 %", 0.1, 0, 1000, 300,
              "Pr1.10 velocity feed-forward from the position command"),
    ParamSpec(0x3112, "torque feed-forward gain", "tff_pct", "0.1 %", 0.1, 0, 1000, 0,
              "Pr1.12 torque feed-forward from the commanded acceleration"),
    ParamSpec(0x3115, "gain switching", "gain_switching", "-", 1, 0, 1, 1,
              "Pr1.15 0 = always set 1, 1 = set 2 at standstill"),
    ParamSpec(0x3222, "position command filter", "pos_cmd_filter_ms", "0.1 ms", 0.1, 0, 10000, 0,
              "Pr2.22 first-order position command smoothing time constant"),
)

#: CiA 402 max torque, per mille of rated torque (the axis also clamps to the motor's peak)
MAX_TORQUE_SPEC = ParamSpec(0x6072, "max torque", "max_torque_pct", "0.1 %", 0.1, 0, 5000, 3000,
                            "0x6072 torque limit, per mille of rated torque")

_BY_INDEX = {spec.index: spec for spec in PARAMETERS + (MAX_TORQUE_SPEC,)}
_INT_FIELDS = {"stiffness", "gain_switching"}


class ParamError(ValueError):
    """A raw parameter value that is unknown or outside its range."""


def spec_for(index: int) -> ParamSpec:
    try:
        return _BY_INDEX[index]
    except KeyError:
        raise ParamError(f"0x{index:04X}: not a drive parameter") from None


def params_from_raw(raw: dict[int, int]) -> DriveParams:
    """Engineering record from raw bus values; missing indices keep the factory default."""
    kwargs: dict[str, float | int] = {}
    for index, value in raw.items():
        spec = spec_for(index)
        if not spec.min_raw <= value <= spec.max_raw:
            raise ParamError(f"0x{index:04X} {spec.name}: {value} outside "
                             f"{spec.min_raw}..{spec.max_raw}")
        kwargs[spec.field] = int(value) if spec.field in _INT_FIELDS else float(value * spec.scale)
    return DriveParams(**kwargs)


def validate_params(p: DriveParams) -> None:
    """Raise ParamError (naming the field) if a value lies outside its object's raw range."""
    for spec in PARAMETERS + (MAX_TORQUE_SPEC,):
        value = getattr(p, spec.field)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value:
            raise ParamError(f"{spec.field}: must be a number (got {value!r})")
        raw = value / spec.scale
        if not spec.min_raw - 1e-6 <= raw <= spec.max_raw + 1e-6:
            lo, hi = spec.min_raw * spec.scale, spec.max_raw * spec.scale
            raise ParamError(f"{spec.field}: {value!r} outside {lo:g}..{hi:g} "
                             f"(0x{spec.index:04X} {spec.name})")


def params_to_raw(p: DriveParams) -> dict[int, int]:
    """Raw bus values of every entry in PARAMETERS plus 0x6072."""
    return {spec.index: spec.to_raw(getattr(p, spec.field))
            for spec in PARAMETERS + (MAX_TORQUE_SPEC,)}


def factory_raw() -> dict[int, int]:
    return {spec.index: spec.default_raw for spec in PARAMETERS + (MAX_TORQUE_SPEC,)}


def field_names() -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(DriveParams))
