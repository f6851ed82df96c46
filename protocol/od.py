"""The object dictionary as data (CiA 301 section 7.4).

Values are stored raw (as transmitted); ``unit`` and ``scale`` are metadata
for tools and EDS export only: ``physical = raw * scale`` in ``unit``. The
dictionary never applies the scale itself.

Thread safety: one re-entrant lock makes every validate-and-store and every
read-and-encode atomic, so a device thread and an SDO thread never tear a
value. ``on_read`` providers and ``on_write`` hooks are called *outside* that
lock, so a provider may take the device's own lock without deadlocking
against a device thread that is calling :meth:`ObjectDictionary.set`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import struct
import threading
from dataclasses import dataclass
from enum import Enum, IntEnum
from types import SimpleNamespace
from typing import Callable, Iterator

import construct as cs

from protocol.errors import FrameError, SdoAbortCode, SdoAbortError


class DataType(IntEnum):
    """CiA 301 data type codes (the index of the type's definition object)."""

    BOOLEAN = 0x01
    INTEGER8 = 0x02
    INTEGER16 = 0x03
    INTEGER32 = 0x04
    UNSIGNED8 = 0x05
    UNSIGNED16 = 0x06
    UNSIGNED32 = 0x07
    REAL32 = 0x08
    VISIBLE_STRING = 0x09
    DOMAIN = 0x0F


class Access(Enum):
    RO = "ro"
    WO = "wo"
    RW = "rw"
    CONST = "const"


class ObjectType(IntEnum):
    """CiA 301 object codes (EDS ``ObjectType``)."""

    VAR = 7
    ARRAY = 8
    RECORD = 9


# --- data type codecs -----------------------------------------------------------
_FIXED_FORMATS: dict[DataType, cs.Construct] = {
    DataType.BOOLEAN: cs.Int8ul,
    DataType.INTEGER8: cs.Int8sl,
    DataType.INTEGER16: cs.Int16sl,
    DataType.INTEGER32: cs.Int32sl,
    DataType.UNSIGNED8: cs.Int8ul,
    DataType.UNSIGNED16: cs.Int16ul,
    DataType.UNSIGNED32: cs.Int32ul,
    DataType.REAL32: cs.Float32l,
}

# the same codecs without construct's per-call overhead (microseconds on every SDO request):
# a FormatField packs and unpacks with exactly its format string
_FIXED_STRUCTS: dict[DataType, struct.Struct] = {
    dt: struct.Struct(fmt.fmtstr) for dt, fmt in _FIXED_FORMATS.items()}

# the members as namespace attributes for the per-request code: in CPython 3.11 reading an Enum
# member through its class (DataType.REAL32) costs about 0.15 us
_DT = SimpleNamespace(**DataType.__members__)
_ACCESS = SimpleNamespace(**Access.__members__)

_INTEGER_LIMITS: dict[DataType, tuple[int, int]] = {
    DataType.INTEGER8: (-(2**7), 2**7 - 1),
    DataType.INTEGER16: (-(2**15), 2**15 - 1),
    DataType.INTEGER32: (-(2**31), 2**31 - 1),
    DataType.UNSIGNED8: (0, 2**8 - 1),
    DataType.UNSIGNED16: (0, 2**16 - 1),
    DataType.UNSIGNED32: (0, 2**32 - 1),
}

_REAL32_MAX = 3.4028234663852886e38


def _data_type(code: int) -> DataType:
    """``code`` as a DataType (ValueError when unknown); a DataType is returned as it is,
    without an Enum call (a microsecond on every SDO request)."""
    return code if type(code) is DataType else DataType(code)


def type_size(data_type: DataType) -> int | None:
    """Encoded size in bytes, or None for the variable-length types."""
    fmt = _FIXED_STRUCTS.get(_data_type(data_type))
    return None if fmt is None else fmt.size


def is_integer_type(data_type: DataType) -> bool:
    return DataType(data_type) in _INTEGER_LIMITS


def normalise(data_type: DataType, value: object) -> object:
    """Plain Python numbers from numpy (or other ``numbers``) scalars: int for the integer
    types, float for REAL32, bool for BOOLEAN; other values are returned unchanged."""
    kind = type(value)
    if kind is bool or kind is int and data_type in _INTEGER_LIMITS:   # the common case, no ABC
        return value
    if isinstance(value, bool):
        return value
    if data_type is _DT.REAL32 and isinstance(value, numbers.Real):
        return float(value)
    if data_type in _INTEGER_LIMITS and isinstance(value, numbers.Integral):
        return int(value)
    if data_type is _DT.BOOLEAN and type(value).__name__ == "bool_":   # numpy.bool_
        return bool(value)
    return value


def encode_value(data_type: DataType, value: object) -> bytes:
    """Encode a Python value as CANopen bytes. A value the type cannot hold -> FrameError."""
    data_type = _data_type(data_type)
    value = normalise(data_type, value)
    if data_type is _DT.VISIBLE_STRING:
        if isinstance(value, (bytes, bytearray)):
            return bytes(value)
        if not isinstance(value, str):
            raise FrameError(f"VISIBLE_STRING needs str, got {type(value).__name__}")
        try:
            return value.encode("latin-1")
        except UnicodeEncodeError:
            raise FrameError(f"VISIBLE_STRING cannot hold {value!r}") from None
    if data_type is _DT.DOMAIN:
        if not isinstance(value, (bytes, bytearray, memoryview)):
            raise FrameError(f"DOMAIN needs bytes, got {type(value).__name__}")
        return bytes(value)
    if data_type is _DT.BOOLEAN:
        if value not in (0, 1, True, False):
            raise FrameError(f"BOOLEAN needs 0/1/True/False, got {value!r}")
        return bytes([1 if value else 0])
    if data_type is _DT.REAL32:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise FrameError(f"REAL32 needs a number, got {type(value).__name__}")
        if math.isfinite(value) and abs(value) > _REAL32_MAX:
            raise FrameError(f"REAL32 cannot hold {value!r}")
        return _FIXED_STRUCTS[data_type].pack(float(value))
    if isinstance(value, bool) or not isinstance(value, int):
        raise FrameError(f"{data_type.name} needs an int, got {value!r}")
    lo, hi = _INTEGER_LIMITS[data_type]
    if not lo <= value <= hi:
        raise FrameError(f"{data_type.name} cannot hold {value}")
    return _FIXED_STRUCTS[data_type].pack(value)


def decode_value(data_type: DataType, data: bytes) -> object:
    """Decode CANopen bytes; a length that does not match a fixed type -> FrameError."""
    data_type = _data_type(data_type)
    raw = bytes(data)
    if data_type is _DT.VISIBLE_STRING:
        return raw.decode("latin-1")
    if data_type is _DT.DOMAIN:
        return raw
    fmt = _FIXED_STRUCTS[data_type]
    if len(raw) != fmt.size:
        raise FrameError(f"{data_type.name} needs {fmt.size} bytes, got {len(raw)}")
    value = fmt.unpack(raw)[0]
    if data_type is _DT.BOOLEAN:
        if value > 1:
            raise FrameError(f"BOOLEAN byte must be 0 or 1, got {value}")
        return bool(value)
    return value


# --- entries -------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class OdEntry:
    """One sub-object. ``default``/``min``/``max`` are raw values; ``scale`` and ``unit``
    describe the physical meaning (``physical = raw * scale`` in ``unit``), metadata only.
    ``allowed``: when not empty, the only raw values a write may store (others abort 0x06090030).
    """

    index: int
    subindex: int
    name: str
    data_type: DataType
    access: Access
    default: object
    min: object = None
    max: object = None
    unit: str = ""
    scale: float = 1.0
    pdo_mappable: bool = False
    description: str = ""
    allowed: tuple = ()

    @property
    def readable(self) -> bool:
        return self.access is not _ACCESS.WO

    @property
    def writable(self) -> bool:
        return self.access in (_ACCESS.RW, _ACCESS.WO)

    @property
    def size_bits(self) -> int | None:
        size = type_size(self.data_type)
        return None if size is None else 8 * size


@dataclass(frozen=True, slots=True)
class OdObject:
    """An index: its name and object code (VAR, ARRAY, RECORD)."""

    index: int
    name: str
    object_type: ObjectType


Key = "tuple[int, int] | str"


class ObjectDictionary:
    """Entries keyed by (index, subindex), reachable by name too.

    Names: a VAR is found by its own name; a sub-entry of a record or array by
    ``"<record name>.<entry name>"`` (and by its own name when no other entry
    has taken it).
    """

    def __init__(self) -> None:
        self._entries: dict[tuple[int, int], OdEntry] = {}
        self._objects: dict[int, OdObject] = {}
        self._values: dict[tuple[int, int], object] = {}
        self._names: dict[str, tuple[int, int]] = {}
        self._readers: dict[tuple[int, int], Callable[[], object]] = {}
        self._writers: dict[tuple[int, int], list[Callable[[object], None]]] = {}
        self._hidden: set[int] = set()
        # per entry, precomputed when it is added (entries are frozen and never replaced):
        # (readable, encode) for read_raw, so an SDO upload or a TPDO looks its entry up once
        self._read_paths: dict[tuple[int, int], tuple[bool, Callable[[object], bytes]]] = {}
        # and the entry when writable (else None) with its decode-and-check for write_raw
        self._write_paths: dict[tuple[int, int], tuple[OdEntry | None, Callable[[bytes], object]]] = {}
        self._lock = threading.RLock()

    # --- building --------------------------------------------------------------
    def add(self, entry: OdEntry) -> None:
        """Add a VAR object (sub-index 0)."""
        if entry.subindex != 0:
            raise ValueError(f"a VAR lives at sub-index 0, got {entry.subindex} (use add_record)")
        self._add_object(OdObject(entry.index, entry.name, ObjectType.VAR))
        self._add_entry(entry, entry.name)

    def add_record(self, index: int, name: str, entries: list[OdEntry],
                   object_type: ObjectType = ObjectType.RECORD) -> None:
        """Add a RECORD (or ARRAY) with sub0 "Highest sub-index supported".

        When ``entries`` has no sub0, one is created (UNSIGNED8, ro, value = highest
        sub-index). A given sub0 (e.g. the writable count of a PDO mapping) is kept.
        """
        if not entries:
            raise ValueError(f"record 0x{index:04X} needs at least one entry")
        for e in entries:
            if e.index != index:
                raise ValueError(f"entry {e.name!r} has index 0x{e.index:04X}, record is 0x{index:04X}")
        subs = sorted(entries, key=lambda e: e.subindex)
        if subs[0].subindex != 0:
            highest = subs[-1].subindex
            subs.insert(0, OdEntry(index, 0, "Highest sub-index supported", DataType.UNSIGNED8,
                                   Access.RO, highest))
        self._add_object(OdObject(index, name, ObjectType(object_type)))
        for e in subs:
            self._add_entry(e, f"{name}.{e.name}")

    def _add_object(self, obj: OdObject) -> None:
        if not 0 < obj.index <= 0xFFFF:
            raise ValueError(f"index must be 0x0001..0xFFFF, got 0x{obj.index:X}")
        if obj.index in self._objects:
            raise ValueError(f"index 0x{obj.index:04X} already exists")
        self._objects[obj.index] = obj
        if obj.name not in self._names and obj.object_type is ObjectType.VAR:
            self._names[obj.name] = (obj.index, 0)

    def _add_entry(self, entry: OdEntry, dotted: str) -> None:
        key = (entry.index, entry.subindex)
        if not 0 <= entry.subindex <= 0xFF:
            raise ValueError(f"sub-index must be 0..255, got {entry.subindex}")
        if key in self._entries:
            raise ValueError(f"0x{key[0]:04X}:{key[1]:02X} already exists")
        entry = dataclasses.replace(entry, data_type=DataType(entry.data_type),
                                    allowed=tuple(entry.allowed))
        self._check_value(entry, entry.default, for_default=True)
        if entry.data_type is DataType.REAL32:
            try:
                encode_value(DataType.REAL32, entry.default)
            except FrameError:
                raise ValueError(f"default {entry.default!r} does not fit REAL32 at "
                                 f"0x{key[0]:04X}:{key[1]:02X}") from None
        self._entries[key] = entry
        self._values[key] = entry.default
        self._read_paths[key] = (entry.readable, self._encoder(entry))
        self._write_paths[key] = (entry if entry.writable else None, self._decoder(entry))
        self._names.setdefault(dotted, key)
        self._names.setdefault(entry.name, key)

    # --- lookup ----------------------------------------------------------------
    def _key(self, key) -> tuple[int, int]:
        if isinstance(key, str):
            found = self._names.get(key)
            if found is None:
                raise SdoAbortError(SdoAbortCode.NO_OBJECT, detail=f"no object named {key!r}")
            return found
        if isinstance(key, int):
            key = (key, 0)
        index, sub = key
        if (index, sub) not in self._entries:
            if index not in self._objects:
                raise SdoAbortError(SdoAbortCode.NO_OBJECT, index, sub)
            raise SdoAbortError(SdoAbortCode.NO_SUBINDEX, index, sub)
        return (index, sub)

    def entry(self, key) -> OdEntry:
        """The entry for ``(index, sub)`` or a name; unknown -> SdoAbortError 0x06020000/0x06090011."""
        return self._entries[self._key(key)]

    def object(self, index: int) -> OdObject:
        obj = self._objects.get(index)
        if obj is None:
            raise SdoAbortError(SdoAbortCode.NO_OBJECT, index, 0)
        return obj

    def objects(self) -> list[OdObject]:
        return [self._objects[i] for i in sorted(self._objects)]

    def subentries(self, index: int) -> list[OdEntry]:
        self.object(index)
        return sorted((e for (i, _), e in self._entries.items() if i == index),
                      key=lambda e: e.subindex)

    def __contains__(self, key) -> bool:
        try:
            self._key(key)
        except SdoAbortError:
            return False
        return True

    def __iter__(self) -> Iterator[OdEntry]:
        return iter([self._entries[k] for k in sorted(self._entries)])

    def __len__(self) -> int:
        return len(self._entries)

    def hide(self, index: int) -> None:
        """Make object ``index`` unreachable from the bus (SDO, PDO: abort 0x06020000) while
        the device application keeps using it through get/set (a drive variant that does not
        show an object it still has inside)."""
        self.object(index)
        self._hidden.add(index)

    def hidden(self, index: int) -> bool:
        return index in self._hidden

    def _remote(self, index: int, sub: int) -> None:
        if index in self._hidden:
            raise SdoAbortError(SdoAbortCode.NO_OBJECT, index, sub)

    # --- hooks -----------------------------------------------------------------
    def on_read(self, key, fn: Callable[[], object]) -> None:
        """Make ``fn()`` the live value of an entry (read by read_raw, get and PDOs)."""
        self._readers[self._key(key)] = fn

    def on_write(self, key, fn: Callable[[object], None]) -> None:
        """Call ``fn(value)`` on every remote write (SDO/PDO) after validation, before storing.

        ``fn`` may raise SdoAbortError to refuse (e.g. 0x08000022). Several hooks run in
        the order they were added. Local :meth:`set` calls do not run hooks.
        """
        self._writers.setdefault(self._key(key), []).append(fn)

    # --- typed access ----------------------------------------------------------
    def encode(self, entry: OdEntry, value: object) -> bytes:
        try:
            return encode_value(entry.data_type, value)
        except FrameError as exc:
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, entry.index, entry.subindex, str(exc)) from None

    def _encoder(self, entry: OdEntry) -> Callable[[object], bytes]:
        """``encode`` for one entry. For the integer types a plain int in range is packed
        directly (what encode_value does for it, without its type dispatch); any other value
        (bool, numpy scalar, out of range) takes :meth:`encode`, with its checks and aborts."""
        general = functools.partial(self.encode, entry)
        limits = _INTEGER_LIMITS.get(entry.data_type)
        if limits is None:
            return general
        lo, hi = limits
        pack = _FIXED_STRUCTS[entry.data_type].pack

        def encode_int(value: object) -> bytes:
            if type(value) is int and lo <= value <= hi:
                return pack(value)
            return general(value)

        return encode_int

    def _decoder(self, entry: OdEntry) -> Callable[[bytes], object]:
        """Decode and check (type, range, allowed values) the bytes of a remote write to one
        entry. For the integer types the bytes of the right length are unpacked directly (an
        unpacked value is always within its type) and a value that passes min, max and the
        allowed values is returned; any other case takes :meth:`decode` and
        :meth:`_check_value`, which raise their aborts."""
        def general(data: bytes) -> object:
            value = self.decode(entry, data)
            self._check_value(entry, value)
            return value

        if entry.data_type not in _INTEGER_LIMITS:
            return general
        fmt = _FIXED_STRUCTS[entry.data_type]
        size, unpack = fmt.size, fmt.unpack
        lo, hi, allowed = entry.min, entry.max, entry.allowed

        def decode_int(data: bytes) -> object:
            if len(data) == size:
                value = unpack(data)[0]
                if (hi is None or value <= hi) and (lo is None or value >= lo) and (
                        not allowed or value in allowed):
                    return value
            return general(data)

        return decode_int

    def decode(self, entry: OdEntry, data: bytes) -> object:
        """Decode bytes for ``entry``; wrong length -> 0x06070012/13, bad BOOLEAN -> 0x06090030."""
        size = type_size(entry.data_type)
        if size is not None and len(data) != size:
            code = SdoAbortCode.LENGTH_TOO_HIGH if len(data) > size else SdoAbortCode.LENGTH_TOO_LOW
            raise SdoAbortError(code, entry.index, entry.subindex,
                                f"{entry.data_type.name} is {size} bytes, got {len(data)}")
        try:
            return decode_value(entry.data_type, data)
        except FrameError as exc:
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, entry.index, entry.subindex, str(exc)) from None

    def _check_value(self, entry: OdEntry, value: object, *, for_default: bool = False) -> None:
        dt = entry.data_type
        where = (entry.index, entry.subindex)
        if dt is _DT.VISIBLE_STRING:
            ok = isinstance(value, str)
        elif dt is _DT.DOMAIN:
            ok = isinstance(value, (bytes, bytearray))
        elif dt is _DT.BOOLEAN:
            ok = isinstance(value, bool) or value in (0, 1)
        elif dt is _DT.REAL32:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        else:
            ok = isinstance(value, int) and not isinstance(value, bool)
            if ok:
                lo, hi = _INTEGER_LIMITS[dt]
                if value > hi:
                    raise SdoAbortError(SdoAbortCode.VALUE_TOO_HIGH, *where, f"{dt.name} max is {hi}")
                if value < lo:
                    raise SdoAbortError(SdoAbortCode.VALUE_TOO_LOW, *where, f"{dt.name} min is {lo}")
        if not ok:
            if for_default:
                raise ValueError(f"default {value!r} does not fit {dt.name} at 0x{where[0]:04X}:{where[1]:02X}")
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, *where, f"{value!r} is not a {dt.name}")
        if dt is _DT.REAL32 and isinstance(value, float) and math.isnan(value) and (
                entry.min is not None or entry.max is not None):
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, *where, "NaN outside every range")
        if entry.max is not None and value > entry.max:
            raise SdoAbortError(SdoAbortCode.VALUE_TOO_HIGH, *where, f"max is {entry.max}")
        if entry.min is not None and value < entry.min:
            raise SdoAbortError(SdoAbortCode.VALUE_TOO_LOW, *where, f"min is {entry.min}")
        if entry.allowed and value not in entry.allowed:
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, *where, f"allowed values are {entry.allowed}")

    def get(self, key) -> object:
        """The typed value (a live provider's value when one is registered)."""
        k = self._key(key)
        reader = self._readers.get(k)
        if reader is not None:
            return reader()
        with self._lock:
            return self._values[k]

    def set(self, key, value) -> None:
        """Local write by the device application: validates type and range, ignores access,
        runs no on_write hook. Raises SdoAbortError when the value does not fit."""
        k = self._key(key)
        entry = self._entries[k]
        value = normalise(entry.data_type, value)
        if entry.data_type is DataType.BOOLEAN and not isinstance(value, bool) and value in (0, 1):
            value = bool(value)
        if entry.data_type is DataType.REAL32 and isinstance(value, (int, float)) and not isinstance(value, bool):
            # store what the bus will carry: the value rounded to float32 (too big -> 0x06090030)
            value = decode_value(DataType.REAL32, self.encode(entry, value))
        if entry.data_type is DataType.DOMAIN and isinstance(value, bytearray):
            value = bytes(value)
        self._check_value(entry, value)
        with self._lock:
            self._values[k] = value

    # --- raw access (SDO / PDO) ------------------------------------------------
    def read_raw(self, index: int, sub: int) -> bytes:
        """Encoded value for an SDO upload or a TPDO; write-only -> 0x06010001."""
        k = (index, sub)
        if self._hidden:
            self._remote(index, sub)
        path = self._read_paths.get(k)
        if path is None:
            self._key(k)   # raises the abort for the missing object or sub-index
            path = self._read_paths[k]
        readable, encode = path
        if not readable:
            raise SdoAbortError(SdoAbortCode.READ_WRITE_ONLY, index, sub)
        reader = self._readers.get(k)
        if reader is not None:
            return encode(reader())
        # no lock: every writer replaces a value with one dict store and stored values are
        # immutable, and one dict read is atomic (the GIL; a per-dict lock without it), so
        # this sees the old value or the new one, never a mix
        return encode(self._values[k])

    def check_writable(self, index: int, sub: int) -> OdEntry:
        """The entry when a remote write is allowed; RO/CONST -> 0x06010002."""
        self._remote(index, sub)
        path = self._write_paths.get((index, sub))
        if path is None:
            self._key((index, sub))   # raises the abort for the missing object or sub-index
            path = self._write_paths[(index, sub)]
        entry = path[0]
        if entry is None:
            raise SdoAbortError(SdoAbortCode.WRITE_READ_ONLY, index, sub)
        return entry

    def write_raw(self, index: int, sub: int, data: bytes) -> None:
        """Remote write (SDO download, RPDO): access, length, range, hooks, then store."""
        k = (index, sub)
        path = self._write_paths.get(k)
        if path is None:
            self._key(k)   # raises the abort for the missing object or sub-index
            path = self._write_paths[k]
        entry, decode = path
        if entry is None:
            raise SdoAbortError(SdoAbortCode.WRITE_READ_ONLY, index, sub)
        value = decode(bytes(data))
        for hook in self._writers.get(k, ()):
            hook(value)
        with self._lock:
            self._values[k] = value
