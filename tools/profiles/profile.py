"""Drive profiles: the map from the tuner's logical parameters to a drive's object dictionary.

A profile is a TOML file (see ``tools/profiles/emulated_drive.toml``, the default). Each logical
parameter names an object (index, subindex), a scale (engineering value = raw value * scale), a
CANopen data type and a unit. Targeting another drive means writing a profile, not changing code.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from tools.errors import ToolsError

# The tuner's logical parameters (firmware_py.params.TunerParams fields), in report order.
# The notch filters and the velocity feed-forward are optional: a drive without them (or an
# older profile) leaves their entries out, and the session then neither reads nor writes them
# (the tuner keeps its defaults); a notch is mapped whole or not at all.
LOGICAL_PARAMS = (
    "inertia_ratio_pct",
    "pos_gain1",
    "spd_gain1",
    "spd_int1",
    "trq_filt1",
    "pos_gain2",
    "spd_gain2",
    "spd_int2",
    "trq_filt2",
    "pos_cmd_filter",
    "stiffness",
    "notch1_hz",
    "notch1_width",
    "notch1_depth",
    "notch2_hz",
    "notch2_width",
    "notch2_depth",
    "vel_ff_pct",       # velocity feed-forward gain [%] (0x3110 on the emulated drive)
)

#: the optional ones, a notch's three entries together
NOTCH_PARAMS = (("notch1_hz", "notch1_width", "notch1_depth"),
                ("notch2_hz", "notch2_width", "notch2_depth"))
OPTIONAL_PARAMS = tuple(name for group in NOTCH_PARAMS for name in group) + ("vel_ff_pct",)

_TYPES = {
    "UNSIGNED8": (0, 0xFF),
    "UNSIGNED16": (0, 0xFFFF),
    "UNSIGNED32": (0, 0xFFFF_FFFF),
    "INTEGER8": (-0x80, 0x7F),
    "INTEGER16": (-0x8000, 0x7FFF),
    "INTEGER32": (-0x8000_0000, 0x7FFF_FFFF),
}


class ProfileError(ToolsError, ValueError):
    """A profile file that cannot be used; the message names the file and the key."""


@dataclass(frozen=True, slots=True)
class ParamMap:
    """Where one logical parameter lives on the drive."""

    name: str
    index: int
    subindex: int
    scale: float  # engineering unit per raw unit
    type: str  # CANopen data type name (UNSIGNED16, ...)
    unit: str

    def to_raw(self, value: float) -> int:
        """Engineering value -> raw integer (rounded to the nearest raw step)."""
        raw = int(round(value / self.scale))
        lo, hi = _TYPES[self.type]
        return min(max(raw, lo), hi)

    def to_eng(self, raw: int) -> float:
        """Raw integer -> engineering value."""
        return raw * self.scale

    @property
    def size(self) -> int:
        """Size of the raw value on the bus [bytes]."""
        return {8: 1, 16: 2, 32: 4}[int("".join(c for c in self.type if c.isdigit()))]

    @property
    def signed(self) -> bool:
        return self.type.startswith("INTEGER")


@dataclass(frozen=True)
class DriveProfile:
    """A whole profile: parameters, staging, log and test-run objects, tuner overrides."""

    name: str
    path: str
    rated_torque_nm: float
    params: dict[str, ParamMap]
    staging: dict[str, int]
    log: dict[str, int]
    test_run: dict
    tuner: dict = field(default_factory=dict)
    master: "object | None" = None   # tools.profiles.master.MasterPath when [motion] is given

    @classmethod
    def default(cls) -> "DriveProfile":
        ref = resources.files("tools.profiles").joinpath("emulated_drive.toml")
        with resources.as_file(ref) as p:
            return cls.load(p)

    @classmethod
    def load(cls, path: str | Path) -> "DriveProfile":
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ProfileError(f"{path}: no such profile file") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ProfileError(f"{path}: not a valid TOML file ({exc})") from None
        return cls.from_dict(data, str(path))

    @classmethod
    def from_dict(cls, data: dict, origin: str = "<profile>") -> "DriveProfile":
        def need(table: dict, key: str, where: str, kind=int):
            if key not in table:
                raise ProfileError(f"{origin}: missing key {where}.{key}")
            value = table[key]
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if not isinstance(value, kind) or isinstance(value, bool):
                raise ProfileError(
                    f"{origin}: {where}.{key} must be {kind.__name__} (got {value!r})")
            return value

        drive = data.get("drive", {})
        raw_params = data.get("params")
        if not isinstance(raw_params, dict):
            raise ProfileError(f"{origin}: missing table [params]")
        params: dict[str, ParamMap] = {}
        for group in NOTCH_PARAMS:
            given = [name for name in group if name in raw_params]
            if given and len(given) != len(group):
                missing = next(name for name in group if name not in raw_params)
                raise ProfileError(f"{origin}: missing parameter params.{missing} (a notch "
                                   f"is mapped with all of {', '.join(group)} or none)")
        for name in LOGICAL_PARAMS:
            if name not in raw_params:
                if name in OPTIONAL_PARAMS:
                    continue
                raise ProfileError(f"{origin}: missing parameter params.{name}")
            entry = raw_params[name]
            where = f"params.{name}"
            type_name = need(entry, "type", where, str)
            if type_name not in _TYPES:
                raise ProfileError(
                    f"{origin}: {where}.type must be one of {', '.join(_TYPES)} (got {type_name!r})")
            scale = need(entry, "scale", where, float)
            if not scale > 0:
                raise ProfileError(f"{origin}: {where}.scale must be > 0 (got {scale})")
            index = need(entry, "index", where)
            sub = need(entry, "subindex", where)
            if not (0 <= index <= 0xFFFF and 0 <= sub <= 0xFF):
                raise ProfileError(f"{origin}: {where} index/subindex out of range")
            params[name] = ParamMap(
                name, index, sub, scale, type_name, str(entry.get("unit", "")))
        unknown = set(raw_params) - set(LOGICAL_PARAMS)
        if unknown:
            raise ProfileError(
                f"{origin}: unknown parameter params.{sorted(unknown)[0]} "
                f"(known: {', '.join(LOGICAL_PARAMS)})")
        master = "motion" in data       # the master-side data path (issue 15)
        staging: dict[str, int] = {}
        if not master or "staging" in data:
            staging = {k: need(data.get("staging", {}), k, "staging") for k in (
                "index", "stage_subindex", "commit_subindex", "discard_subindex",
                "counter_subindex")}
        log: dict[str, int] = {}
        test_run: dict = {}
        if not master:
            log = {k: need(data.get("log", {}), k, "log") for k in (
                "index", "read_seq_subindex", "records_subindex", "newest_subindex",
                "oldest_subindex", "max_per_read_subindex", "period_subindex")}
            test_run = dict(data.get("test_run", {}))
            need(test_run, "index", "test_run")
            need(test_run, "program_subindex", "test_run")
            need(test_run, "mode_of_operation", "test_run")
            programs = test_run.get("programs", {})
            if not isinstance(programs, dict) or not programs:
                raise ProfileError(f"{origin}: test_run.programs must name at least one program")
        tuner = dict(data.get("tuner", {}))
        master_path = None
        if master:
            from tools.profiles.master import MasterPath

            master_path = MasterPath.from_dict(data, origin, has_staging=bool(staging))
        return cls(
            name=str(drive.get("name", origin)),
            path=origin,
            rated_torque_nm=float(drive.get("rated_torque_nm", 1.0)),
            params=params,
            staging=staging,
            log=log,
            test_run=test_run,
            tuner=tuner,
            master=master_path,
        )

    @property
    def data_path(self) -> str:
        """"drive_log": the drive logs and runs the programs (0x2F10, 0x2E00); "master": the
        session moves the axis and samples it itself through standard objects (``master``)."""
        return "master" if self.master is not None else "drive_log"
