"""Object sets of the emulated drive: ``native``, ``generic`` and ``vendor-b`` (issue 15).

The same drive (physics, loops, CiA 402) shown through three object dictionaries, so the tools
can be proven on drives that are not ours:

=========  ==================================================================================
native     every object: the 100 ms log 0x2F10, the test-run programs 0x2E00, the staging
           object 0x3FFF, the trace 0x2F30, the gains 0x3003..0x3222 (protocol.vendor)
generic    a plain CiA 402 drive: 0x2F10, 0x2E00, 0x3FFF, the trace 0x2F30 and the capture
           0x2F31 are hidden (abort 0x06020000 over SDO and PDO); the standard objects and the
           gains remain
vendor-b   generic, and the gains move to 0x2100.. with a second maker's units and scales
           (table ``VENDOR_B``): inertia ratio in 0.1 %, position gains in 0.01 1/s, velocity
           gains in 0.1 rad/s, integral times in ms x 100, filters in us, notch frequencies in
           0.1 Hz, UNSIGNED32
=========  ==================================================================================

Hidden objects stay inside (the drive application uses them); only the bus cannot reach them.
A vendor-b object converts to the native parameter at write (rounded to the native raw step,
range-checked by the parameter store, refused with its abort code) and reads back what was
written while the native value it stands for is unchanged, else the native value converted:
a drive with its own resolution in front of the same loops.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

from protocol.errors import SdoAbortError
from protocol.od import Access, DataType, ObjectDictionary, OdEntry
from protocol.vendor import (CAPTURE_INDEX, MAX_TORQUE_SPEC, PARAMETERS, LOG_INDEX, STAGING_INDEX,
                             TEST_RUN_INDEX, TRACE_INDEX)

from drive_emulator.errors import EmulatorError

__all__ = ["OBJECT_SETS", "GENERIC_HIDDEN", "VENDOR_B", "VendorBObject", "apply_object_set"]

OBJECT_SETS = ("native", "generic", "vendor-b")
GENERIC_HIDDEN = (LOG_INDEX, TEST_RUN_INDEX, STAGING_INDEX, TRACE_INDEX, CAPTURE_INDEX)


@dataclass(frozen=True, slots=True)
class VendorBObject:
    """One vendor-b gain object: ``engineering = raw * scale`` in the native parameter's
    engineering unit (``native`` names the native object it stands for)."""

    index: int
    native: int
    name: str
    unit: str
    scale: float


_RAD = 2.0 * math.pi
VENDOR_B = (
    VendorBObject(0x2101, 0x3003, "rigidity level", "-", 1.0),
    VendorBObject(0x2102, 0x3004, "load inertia ratio", "0.1 %", 0.1),
    VendorBObject(0x2110, 0x3100, "position gain A", "0.01 /s", 0.01),
    VendorBObject(0x2111, 0x3101, "speed gain A", "0.1 rad/s", 0.1 / _RAD),
    VendorBObject(0x2112, 0x3102, "speed integral A", "0.01 ms", 0.01),
    VendorBObject(0x2113, 0x3104, "torque filter A", "us", 0.001),
    VendorBObject(0x2120, 0x3105, "position gain B", "0.01 /s", 0.01),
    VendorBObject(0x2121, 0x3106, "speed gain B", "0.1 rad/s", 0.1 / _RAD),
    VendorBObject(0x2122, 0x3107, "speed integral B", "0.01 ms", 0.01),
    VendorBObject(0x2123, 0x3109, "torque filter B", "us", 0.001),
    VendorBObject(0x2130, 0x3222, "command filter", "us", 0.001),
    VendorBObject(0x2140, 0x3110, "speed feed-forward", "0.01 %", 0.01),
    VendorBObject(0x2141, 0x3112, "torque feed-forward", "0.01 %", 0.01),
    VendorBObject(0x2150, 0x3201, "notch 1 frequency", "0.1 Hz", 0.1),
    VendorBObject(0x2151, 0x3202, "notch 1 width", "0.001", 0.001),
    VendorBObject(0x2152, 0x3203, "notch 1 depth", "0.1 %", 0.1),
    VendorBObject(0x2153, 0x3204, "notch 2 frequency", "0.1 Hz", 0.1),
    VendorBObject(0x2154, 0x3205, "notch 2 width", "0.001", 0.001),
    VendorBObject(0x2155, 0x3206, "notch 2 depth", "0.1 %", 0.1),
)
_NATIVE_SCALE = {spec.index: spec.scale for spec in PARAMETERS + (MAX_TORQUE_SPEC,)}


class ObjectSetError(EmulatorError, ValueError):
    """An unknown object set name."""


def apply_object_set(od: ObjectDictionary, name: str, lock: threading.RLock,
                     write_param) -> None:
    """Show ``od`` as object set ``name`` (after the hooks are installed). ``write_param(index,
    raw)`` is the native parameter write (the parameter store's hook)."""
    if name not in OBJECT_SETS:
        raise ObjectSetError(f"object set must be one of {', '.join(OBJECT_SETS)} (got {name!r})")
    if name == "native":
        return
    for index in GENERIC_HIDDEN:
        od.hide(index)
    if name == "vendor-b":
        for spec in PARAMETERS:
            od.hide(spec.index)
        for obj in VENDOR_B:
            _add_vendor_b(od, obj, lock, write_param)


def _add_vendor_b(od: ObjectDictionary, obj: VendorBObject, lock: threading.RLock,
                  write_param) -> None:
    ratio = obj.scale / _NATIVE_SCALE[obj.native]     # native raw per vendor-b raw
    native_now = lambda: int(od.get(obj.native))        # noqa: E731
    od.add(OdEntry(obj.index, 0, obj.name, DataType.UNSIGNED32, Access.RW,
                   int(round(native_now() / ratio)), unit=obj.unit, scale=obj.scale,
                   description=f"vendor-b: {obj.unit}; stands for 0x{obj.native:04X}"))
    written: list[int | None] = [None]

    def to_native(raw: int) -> int:
        return int(round(raw * ratio))

    def read() -> int:
        w = written[0]
        now = native_now()
        if w is not None and to_native(w) == now:
            return w
        return int(round(now / ratio))

    def write(raw: int) -> None:
        with lock:
            try:
                write_param(obj.native, to_native(int(raw)))
            except SdoAbortError as exc:     # the abort names the object the master wrote
                raise SdoAbortError(exc.code, obj.index, 0, exc.detail) from None
            written[0] = int(raw)

    od.on_read(obj.index, read)
    od.on_write(obj.index, write)
