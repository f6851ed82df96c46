"""The master-side data path of a drive profile (issue 15): motion, sampling, apply, units, limits.

A profile with a ``[motion]`` table describes a drive that has no log and no test-run programs
of its own (any CiA 402 drive): the session moves the axis itself (profile position moves with
the set-point handshake), samples it through SYNC-driven TPDOs and builds the 100 ms records
itself (``tools.links.cia402``). The tables, every value with its unit in the key's name:

``[motion]``    ``mode`` ("pp"), the paper's programs: ``stroke_mm``, ``speed1_mm_s``,
                ``speed2_mm_s``, ``accel_mm_s2``, ``dwell_ms``, ``step_mm``
``[sampling]``  ``sync_period_ms`` (1..10), ``record_ms`` (a multiple of it), ``tpdo``: a list
                of ``{number, objects}`` (CiA 402 objects mapped to TPDO ``number``, type 1)
``[units]``     engineering unit per drive unit: ``position_mm``, ``velocity_mm_s``,
                ``acceleration_mm_s2``, ``torque_pct``; ``lead_mm`` (travel per motor
                revolution; omitted: from the feed constant 0x6092)
``[apply]``     ``method``: "staging" (the profile's [staging] object) or "standstill" (stop,
                power stage off, write, read back every value, enable again); ``store``
                (write 0x1010 "save" after a session; false by default)
``[limits]``    ``max_torque_pct`` (0x6072 during tuning), ``travel_min_mm`` /
                ``travel_max_mm`` (software position limits 0x607D during tuning, relative to
                where the axis stands at the start); restored after the session
``[drive]``     ``rotor_inertia_kgm2``: the motor's rotor inertia (datasheet), for the torque
                a ramp commands (the 100 ms record's cmd_trq, as the drive's own log has it)
"""

from __future__ import annotations

from dataclasses import dataclass

from tools.profiles.profile import ProfileError

# CiA 402 objects the sampling may map: (data type, bits, what the record takes from it).
SAMPLE_OBJECTS = {
    0x6041: ("UNSIGNED16", 16, "statusword"),
    0x6062: ("INTEGER32", 32, "demand position"),
    0x6064: ("INTEGER32", 32, "actual position"),
    0x606B: ("INTEGER32", 32, "demand velocity"),
    0x606C: ("INTEGER32", 32, "actual velocity"),
    0x6074: ("INTEGER16", 16, "torque demand"),
    0x6077: ("INTEGER16", 16, "actual torque"),
}
REQUIRED_SAMPLES = (0x6041, 0x6064, 0x606C, 0x6077, 0x6062, 0x606B)
MOTION_MODES = ("pp",)
APPLY_METHODS = ("staging", "standstill")


@dataclass(frozen=True, slots=True)
class Motion:
    mode: str = "pp"
    stroke_mm: float = 10000.0
    speed1_mm_s: float = 400.0
    speed2_mm_s: float = 600.0
    accel_mm_s2: float = 1600.0
    dwell_ms: float = 500.0
    step_mm: float = 100.0


@dataclass(frozen=True, slots=True)
class Sampling:
    sync_period_ms: int = 10
    record_ms: int = 100
    tpdo: tuple[tuple[int, tuple[int, ...]], ...] = ()

    @property
    def syncs_per_record(self) -> int:
        return self.record_ms // self.sync_period_ms


@dataclass(frozen=True, slots=True)
class Units:
    position_mm: float = 0.001
    velocity_mm_s: float = 0.001
    acceleration_mm_s2: float = 0.001
    torque_pct: float = 0.1
    lead_mm: float | None = None


@dataclass(frozen=True, slots=True)
class Limits:
    max_torque_pct: float | None = None
    travel_min_mm: float | None = None
    travel_max_mm: float | None = None


@dataclass(frozen=True, slots=True)
class MasterPath:
    motion: Motion
    sampling: Sampling
    units: Units
    limits: Limits
    apply_method: str
    store: bool
    rotor_inertia_kgm2: float

    @classmethod
    def from_dict(cls, data: dict, origin: str, *, has_staging: bool) -> "MasterPath":
        def table(name: str) -> dict:
            t = data.get(name, {})
            if not isinstance(t, dict):
                raise ProfileError(f"{origin}: [{name}] must be a table")
            return t

        def number(t: dict, where: str, key: str, default, *, positive=True, optional=False):
            if key not in t:
                if default is None and not optional:
                    raise ProfileError(f"{origin}: missing key {where}.{key}")
                return default
            v = t[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ProfileError(f"{origin}: {where}.{key} must be a number (got {v!r})")
            if positive and not v > 0:
                raise ProfileError(f"{origin}: {where}.{key} must be > 0 (got {v!r})")
            return float(v)

        def known(t: dict, where: str, keys) -> None:
            extra = sorted(set(t) - set(keys))
            if extra:
                raise ProfileError(f"{origin}: unknown key {where}.{extra[0]} (known: "
                                   f"{', '.join(keys)})")

        m = table("motion")
        known(m, "motion", Motion.__slots__)
        mode = m.get("mode", "pp")
        if mode not in MOTION_MODES:
            raise ProfileError(f"{origin}: motion.mode must be one of {', '.join(MOTION_MODES)} "
                               f"(got {mode!r})")
        d = Motion()
        motion = Motion(mode, *(number(m, "motion", k, getattr(d, k)) for k in (
            "stroke_mm", "speed1_mm_s", "speed2_mm_s", "accel_mm_s2")),
            number(m, "motion", "dwell_ms", d.dwell_ms, positive=False),
            number(m, "motion", "step_mm", d.step_mm))

        s = table("sampling")
        known(s, "sampling", ("sync_period_ms", "record_ms", "tpdo"))
        period = s.get("sync_period_ms", 10)
        record = s.get("record_ms", 100)
        if not (isinstance(period, int) and 1 <= period <= 10):
            raise ProfileError(f"{origin}: sampling.sync_period_ms must be an integer 1..10 "
                               f"(got {period!r})")
        if not (isinstance(record, int) and record >= period and record % period == 0):
            raise ProfileError(f"{origin}: sampling.record_ms must be a multiple of "
                               f"sampling.sync_period_ms (got {record!r})")
        tpdos = []
        seen: set[int] = set()
        for i, entry in enumerate(s.get("tpdo", [])):
            where = f"sampling.tpdo[{i}]"
            if not isinstance(entry, dict) or "number" not in entry or "objects" not in entry:
                raise ProfileError(f"{origin}: {where} must be {{ number, objects }}")
            n, objs = entry["number"], entry["objects"]
            if not (isinstance(n, int) and 1 <= n <= 512):
                raise ProfileError(f"{origin}: {where}.number must be 1..512 (got {n!r})")
            bits = 0
            for o in objs:
                if o not in SAMPLE_OBJECTS:
                    raise ProfileError(
                        f"{origin}: {where}.objects: 0x{o:04X} cannot be sampled (known: "
                        f"{', '.join(f'0x{k:04X}' for k in SAMPLE_OBJECTS)})")
                if o in seen:
                    raise ProfileError(f"{origin}: {where}.objects: 0x{o:04X} mapped twice")
                seen.add(o)
                bits += SAMPLE_OBJECTS[o][1]
            if bits > 64:
                raise ProfileError(f"{origin}: {where} maps {bits} bits, a PDO holds 64")
            tpdos.append((n, tuple(objs)))
        missing = [o for o in REQUIRED_SAMPLES if o not in seen]
        if missing:
            raise ProfileError(f"{origin}: sampling.tpdo must map 0x{missing[0]:04X} "
                               f"({SAMPLE_OBJECTS[missing[0]][2]})")
        sampling = Sampling(period, record, tuple(tpdos))

        u = table("units")
        known(u, "units", Units.__slots__)
        du = Units()
        units = Units(*(number(u, "units", k, getattr(du, k)) for k in (
            "position_mm", "velocity_mm_s", "acceleration_mm_s2", "torque_pct")),
            number(u, "units", "lead_mm", None, optional=True))

        lim = table("limits")
        known(lim, "limits", Limits.__slots__)
        limits = Limits(number(lim, "limits", "max_torque_pct", None, optional=True),
                        number(lim, "limits", "travel_min_mm", None, positive=False,
                               optional=True),
                        number(lim, "limits", "travel_max_mm", None, positive=False,
                               optional=True))
        if (limits.travel_min_mm is None) != (limits.travel_max_mm is None):
            raise ProfileError(f"{origin}: limits.travel_min_mm and limits.travel_max_mm go "
                               "together")

        a = table("apply")
        known(a, "apply", ("method", "store"))
        method = a.get("method", "staging" if has_staging else "standstill")
        if method not in APPLY_METHODS:
            raise ProfileError(f"{origin}: apply.method must be one of "
                               f"{', '.join(APPLY_METHODS)} (got {method!r})")
        if method == "staging" and not has_staging:
            raise ProfileError(f"{origin}: apply.method = \"staging\" needs a [staging] table")
        store = a.get("store", False)
        if not isinstance(store, bool):
            raise ProfileError(f"{origin}: apply.store must be true or false (got {store!r})")
        inertia = number(data.get("drive", {}), "drive", "rotor_inertia_kgm2", None)
        return cls(motion, sampling, units, limits, method, store, inertia)

    def program_names(self) -> tuple[str, ...]:
        return ("constant", "variable", "steps")
