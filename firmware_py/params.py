"""The tuner's logical parameter set and the drive's parameter limits.

All values are in engineering units (see each field). The defaults of
``TunerParams`` are the paper's Table 2 factory set (Karakaya et al.);
the paper's torque filter "5" is read in 0.1 ms units, i.e. 0.5 ms.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from firmware_py.errors import ConfigError

PARAM_FIELDS = (
    "inertia_ratio_pct", "pos_gain1", "spd_gain1", "spd_int1", "trq_filt1",
    "pos_gain2", "spd_gain2", "spd_int2", "trq_filt2", "pos_cmd_filter", "stiffness",
    "notch1_hz", "notch1_width", "notch1_depth", "notch2_hz", "notch2_width", "notch2_depth",
)

#: a notch frequency at or above this is "off" (the emulated drive's convention, after MINAS)
NOTCH_OFF_HZ = 5000.0


@dataclass(slots=True)
class TunerParams:
    """One parameter set of the drive's gain groups, as the tuner sees it.

    | field              | unit | meaning                                           |
    |--------------------|------|---------------------------------------------------|
    | inertia_ratio_pct  | %    | load inertia / rotor inertia                      |
    | pos_gain1          | 1/s  | position loop gain, gain set 1                    |
    | spd_gain1          | Hz   | velocity loop gain, gain set 1                    |
    | spd_int1           | ms   | velocity integral time 1 (>= 1000 ms: integral off)|
    | trq_filt1          | ms   | torque command filter time constant 1             |
    | pos_gain2 .. trq_filt2 | as above | gain set 2 (standstill set, section 3.5)  |
    | pos_cmd_filter     | ms   | position command filter time constant             |
    | stiffness          | -    | stiffness level R, 1..20                          |
    | notch1_hz          | Hz   | notch 1 centre frequency; >= NOTCH_OFF_HZ = off   |
    | notch1_width       | -    | notch 1 -3 dB bandwidth / centre frequency (1/Q)  |
    | notch1_depth       | %    | notch 1 gain at the centre (0 full, 100 = none)   |
    | notch2_hz .. notch2_depth | as above | notch 2                            |

    The paper's tuner carries the notch fields unchanged (snapshot, rollback); a rule set
    that suppresses a resonance sets them.
    """

    inertia_ratio_pct: float = 100.0
    pos_gain1: float = 50.0
    spd_gain1: float = 75.0
    spd_int1: float = 50.0
    trq_filt1: float = 0.5
    pos_gain2: float = 30.0
    spd_gain2: float = 50.0
    spd_int2: float = 50.0
    trq_filt2: float = 0.5
    pos_cmd_filter: float = 0.0
    stiffness: int = 10
    notch1_hz: float = NOTCH_OFF_HZ
    notch1_width: float = 1.0
    notch1_depth: float = 0.0
    notch2_hz: float = NOTCH_OFF_HZ
    notch2_width: float = 1.0
    notch2_depth: float = 0.0

    def copy_from(self, other: "TunerParams") -> None:
        """Copy every field of ``other`` into self (allocates nothing; cycle-safe)."""
        self.inertia_ratio_pct = other.inertia_ratio_pct
        self.pos_gain1 = other.pos_gain1
        self.spd_gain1 = other.spd_gain1
        self.spd_int1 = other.spd_int1
        self.trq_filt1 = other.trq_filt1
        self.pos_gain2 = other.pos_gain2
        self.spd_gain2 = other.spd_gain2
        self.spd_int2 = other.spd_int2
        self.trq_filt2 = other.trq_filt2
        self.pos_cmd_filter = other.pos_cmd_filter
        self.stiffness = other.stiffness
        self.notch1_hz = other.notch1_hz
        self.notch1_width = other.notch1_width
        self.notch1_depth = other.notch1_depth
        self.notch2_hz = other.notch2_hz
        self.notch2_width = other.notch2_width
        self.notch2_depth = other.notch2_depth

    def equals(self, other: "TunerParams") -> bool:
        """Field-by-field equality without building tuples (cycle-safe)."""
        return (
            self.inertia_ratio_pct == other.inertia_ratio_pct
            and self.pos_gain1 == other.pos_gain1
            and self.spd_gain1 == other.spd_gain1
            and self.spd_int1 == other.spd_int1
            and self.trq_filt1 == other.trq_filt1
            and self.pos_gain2 == other.pos_gain2
            and self.spd_gain2 == other.spd_gain2
            and self.spd_int2 == other.spd_int2
            and self.trq_filt2 == other.trq_filt2
            and self.pos_cmd_filter == other.pos_cmd_filter
            and self.stiffness == other.stiffness
            and self.notch1_hz == other.notch1_hz
            and self.notch1_width == other.notch1_width
            and self.notch1_depth == other.notch1_depth
            and self.notch2_hz == other.notch2_hz
            and self.notch2_width == other.notch2_width
            and self.notch2_depth == other.notch2_depth
        )

    def copy(self) -> "TunerParams":
        """A new independent copy (allocates; outside the cycle)."""
        new = TunerParams()
        new.copy_from(self)
        return new

    def as_dict(self) -> dict[str, float | int]:
        """Field name -> value (allocates; outside the cycle)."""
        return {name: getattr(self, name) for name in PARAM_FIELDS}

    @classmethod
    def from_dict(cls, values: dict) -> "TunerParams":
        """Build from a mapping; unknown keys raise ConfigError, missing keys keep defaults."""
        unknown = set(values) - set(PARAM_FIELDS)
        if unknown:
            raise ConfigError(f"unknown tuner parameter(s): {', '.join(sorted(unknown))}")
        params = cls()
        for name, value in values.items():
            if name == "stiffness":
                if int(value) != value:
                    raise ConfigError(f"stiffness must be an integer level, got {value!r}")
                value = int(value)
            else:
                value = float(value)
            setattr(params, name, value)
        return params


@dataclass(frozen=True, slots=True)
class ParamLimits:
    """Clamp limits per parameter, engineering units (defaults: the emulated drive's
    object-dictionary limits). Gains 1 and 2 share the same limits."""

    inertia_ratio_pct_min: float = 0.0
    inertia_ratio_pct_max: float = 10000.0
    pos_gain_min: float = 1.0            # 1/s
    pos_gain_max: float = 3000.0
    spd_gain_min: float = 1.0            # Hz
    spd_gain_max: float = 3276.7
    spd_int_min: float = 1.0             # ms
    spd_int_max: float = 1000.0
    trq_filt_min: float = 0.0            # ms
    trq_filt_max: float = 25.0
    pos_cmd_filter_min: float = 0.0      # ms
    pos_cmd_filter_max: float = 1000.0
    stiffness_min: int = 1
    stiffness_max: int = 20

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name.endswith("_min"):
                base = f.name[:-4]
                lo, hi = getattr(self, f.name), getattr(self, base + "_max")
                if not (lo == lo and hi == hi) or lo > hi:
                    raise ConfigError(f"ParamLimits.{base}: min {lo} must not exceed max {hi}")
        if self.stiffness_min < 1:
            raise ConfigError("ParamLimits.stiffness_min must be >= 1")
        # the gain-2 ratios of eqs. 10-11 divide by the old gains 1
        if self.pos_gain_min <= 0.0 or self.spd_gain_min <= 0.0:
            raise ConfigError("ParamLimits.pos_gain_min and spd_gain_min must be > 0")

    def violations(self, p: TunerParams) -> list[str]:
        """Names of the fields of ``p`` that are non-finite or outside the limits (allocates)."""
        bounds = {
            "inertia_ratio_pct": (self.inertia_ratio_pct_min, self.inertia_ratio_pct_max),
            "pos_gain1": (self.pos_gain_min, self.pos_gain_max),
            "pos_gain2": (self.pos_gain_min, self.pos_gain_max),
            "spd_gain1": (self.spd_gain_min, self.spd_gain_max),
            "spd_gain2": (self.spd_gain_min, self.spd_gain_max),
            "spd_int1": (self.spd_int_min, self.spd_int_max),
            "spd_int2": (self.spd_int_min, self.spd_int_max),
            "trq_filt1": (self.trq_filt_min, self.trq_filt_max),
            "trq_filt2": (self.trq_filt_min, self.trq_filt_max),
            "pos_cmd_filter": (self.pos_cmd_filter_min, self.pos_cmd_filter_max),
            "stiffness": (self.stiffness_min, self.stiffness_max),
        }
        bad = []
        for name, (lo, hi) in bounds.items():
            v = getattr(p, name)
            if not (lo <= v <= hi):   # also false for NaN
                bad.append(name)
        return bad
