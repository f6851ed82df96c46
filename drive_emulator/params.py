"""The drive's tunable parameters as the axis sees them: one engineering-unit record.

The object-dictionary table (index, raw unit, range, factory value of every parameter) is part
of the family's manufacturer profile, ``protocol.vendor.PARAMETERS``: numbering after Panasonic
MINAS (0x3000 + class * 0x100 + number), every entry UNSIGNED16, sub-index 0, raw units,
``engineering = raw * scale``. The torque limit 0x6072 is a CiA 402 object (per mille of rated
torque) kept in the table so the axis sees one parameter record. This module converts between
the raw table and :class:`DriveParams`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from protocol.vendor import MAX_TORQUE_SPEC, PARAMETERS, ParamSpec

from drive_emulator.errors import EmulatorError

__all__ = ["DriveParams", "INTEGRAL_OFF_MS", "MAX_TORQUE_SPEC", "PARAMETERS", "ParamError",
           "ParamSpec", "factory_raw", "field_names", "params_from_raw", "params_to_raw",
           "spec_for", "validate_params"]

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
    # notch filters on the torque command (drive_emulator.notch); 5000 Hz = off
    notch1_hz: float = 5000.0
    notch1_width: float = 1.0
    notch1_depth_pct: float = 0.0
    notch2_hz: float = 5000.0
    notch2_width: float = 1.0
    notch2_depth_pct: float = 0.0


_BY_INDEX = {spec.index: spec for spec in PARAMETERS + (MAX_TORQUE_SPEC,)}
_INT_FIELDS = {"stiffness", "gain_switching"}


class ParamError(EmulatorError, ValueError):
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
