"""EDS export (CiA 306 electronic data sheet, INI text) of any object dictionary.

Standard keys per object: ParameterName, ObjectType, DataType, AccessType,
DefaultValue, PDOMapping, LowLimit, HighLimit (records: SubNumber). Unit, Factor
(= the entry's scale) and Description are written too: they are not CiA 306 keys,
but the ``canopen`` library and several tools read them. Unsigned values are written
in hex, signed ones in decimal, REAL32 as Python floats, DOMAIN defaults as hex
digits, VISIBLE_STRING defaults as text.

What a master checks against the device comes from the dictionary itself: [DeviceInfo]
VendorNumber/ProductNumber/RevisionNumber from 0x1018:01..03 and ProductName from 0x1008
(a master that checks the identity at boot would reject a file that disagrees). The
predefined, node-dependent COB-IDs (0x1014, 0x1200:01/02, 0x1400..0x1403:01,
0x1800..0x1803:01) are written ``$NODEID+0x...`` (CiA 306), so one file serves every node
id. No value holds ``=`` or ``;``: several EDS readers split a line at every ``=`` and take
``;`` for a comment. An EDS has no [DeviceComissioning] section: that belongs in a DCF.
"""

from __future__ import annotations

import datetime as _dt
import os

from protocol.errors import SdoAbortError
from protocol.fileio import atomic_write_text
from protocol.od import Access, DataType, ObjectDictionary, ObjectType, OdEntry

_SIGNED = {DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32}
_MANDATORY = (0x1000, 0x1001, 0x1018)


def _clean(text: str) -> str:
    """One INI value: no newlines, no ';' (an inline comment for many readers), no '='
    (a key/value separator for some)."""
    return " ".join(str(text).split()).replace(";", ",").replace(" = ", ": ").replace("=", ":")


# --- predefined connection set (CiA 301): object -> COB-ID base of node 0 -------------------
def _node_bases() -> dict[tuple[int, int], int]:
    bases = {(0x1014, 0): 0x080, (0x1200, 1): 0x600, (0x1200, 2): 0x580}
    for k in range(4):
        bases[(0x1400 + k, 1)] = 0x200 + 0x100 * k
        bases[(0x1800 + k, 1)] = 0x180 + 0x100 * k
    return bases


_NODE_BASES = _node_bases()


def _default_text(e: OdEntry, node_id: int | None) -> str:
    """DefaultValue: ``$NODEID+0x...`` for a predefined COB-ID that holds ``node_id``."""
    base = _NODE_BASES.get((e.index, e.subindex))
    value = e.default
    if base is not None and node_id is not None and isinstance(value, int) \
            and (value & 0x7FF) == base + node_id:
        return f"$NODEID+0x{value - node_id:X}"
    return format_value(e.data_type, value)


def format_value(data_type: DataType, value: object) -> str:
    data_type = DataType(data_type)
    if data_type is DataType.DOMAIN:
        return bytes(value).hex().upper()
    if data_type is DataType.VISIBLE_STRING:
        return _clean(value)
    if data_type is DataType.REAL32:
        return repr(float(value))
    if data_type is DataType.BOOLEAN:
        return "1" if value else "0"
    if data_type in _SIGNED:
        return str(int(value))
    return f"0x{int(value):X}"


def _entry_lines(section: str, e: OdEntry, node_id: int | None = None) -> list[str]:
    lines = [f"[{section}]",
             f"ParameterName={_clean(e.name)}",
             "ObjectType=0x7",
             f"DataType=0x{int(e.data_type):04X}",
             f"AccessType={e.access.value}",
             f"DefaultValue={_default_text(e, node_id)}",
             f"PDOMapping={1 if e.pdo_mappable else 0}"]
    if e.min is not None:
        lines.append(f"LowLimit={format_value(e.data_type, e.min)}")
    if e.max is not None:
        lines.append(f"HighLimit={format_value(e.data_type, e.max)}")
    if e.unit:
        lines.append(f"Unit={_clean(e.unit)}")
    if e.scale != 1.0:
        lines.append(f"Factor={e.scale!r}")
    description = e.description
    if e.allowed:
        description = (description + " " if description else "") + \
            "Allowed values: " + ", ".join(str(v) for v in e.allowed)
    if description:
        lines.append(f"Description={_clean(description)}")
    return lines + [""]


def _object_list(title: str, indices: list[int]) -> list[str]:
    lines = [f"[{title}]", f"SupportedObjects={len(indices)}"]
    lines += [f"{k}=0x{index:04X}" for k, index in enumerate(indices, start=1)]
    return lines + [""]


def _od_value(od: ObjectDictionary, key: tuple[int, int], fallback: object) -> object:
    try:
        return od.entry(key).default
    except SdoAbortError:
        return fallback


def _node_id_of(od: ObjectDictionary) -> int | None:
    """The node id the dictionary was built for, from its SDO server COB-ID (0x1200:01)."""
    cobid = _od_value(od, (0x1200, 1), None)
    if isinstance(cobid, int) and 1 <= (cobid & 0x7FF) - 0x600 <= 127:
        return (cobid & 0x7FF) - 0x600
    return None


def export_eds(od: ObjectDictionary, *, node_id: int | None = None,
               vendor_name: str = "servotune", product_name: str = "servotune device",
               vendor_number: int | None = None, product_number: int | None = None,
               revision_number: int | None = None,
               file_name: str = "servotune.eds", description: str = "",
               baudrates_kbit: tuple[int, ...] = (125, 250, 500, 1000),
               created: _dt.datetime | None = None) -> str:
    """The EDS text of ``od``, built for ``node_id`` (default: the node of its 0x1200:01).

    The identity numbers default to 0x1018:01..03 (0 without them); ProductName is 0x1008
    when the dictionary has it, else ``product_name``."""
    when = created or _dt.datetime.now(_dt.timezone.utc)
    objects = od.objects()
    indices = [o.index for o in objects]
    node_id = _node_id_of(od) if node_id is None else int(node_id)
    vendor_number = int(_od_value(od, (0x1018, 1), 0) if vendor_number is None else vendor_number)
    product_number = int(_od_value(od, (0x1018, 2), 0) if product_number is None
                         else product_number)
    revision_number = int(_od_value(od, (0x1018, 3), 0) if revision_number is None
                          else revision_number)
    product_name = str(_od_value(od, (0x1008, 0), product_name))
    n_rx = sum(1 for i in indices if 0x1400 <= i <= 0x15FF)
    n_tx = sum(1 for i in indices if 0x1800 <= i <= 0x19FF)
    stamp_time = when.strftime("%I:%M%p")
    stamp_date = when.strftime("%m-%d-%Y")
    lines = [
        "[FileInfo]", f"FileName={_clean(file_name)}", "FileVersion=1", "FileRevision=0",
        "EDSVersion=4.0", f"Description={_clean(description)}",
        f"CreationTime={stamp_time}", f"CreationDate={stamp_date}", "CreatedBy=servotune",
        f"ModificationTime={stamp_time}", f"ModificationDate={stamp_date}", "ModifiedBy=servotune", "",
        "[DeviceInfo]", f"VendorName={_clean(vendor_name)}", f"VendorNumber=0x{vendor_number:X}",
        f"ProductName={_clean(product_name)}", f"ProductNumber=0x{product_number:X}",
        f"RevisionNumber=0x{revision_number:X}", "OrderCode=",
    ]
    for rate in (10, 20, 50, 125, 250, 500, 800, 1000):
        lines.append(f"BaudRate_{rate}={1 if rate in baudrates_kbit else 0}")
    lines += ["SimpleBootUpMaster=0", "SimpleBootUpSlave=1", "Granularity=8",
              "DynamicChannelsSupported=0", "GroupMessaging=0",
              f"NrOfRXPDO={n_rx}", f"NrOfTXPDO={n_tx}", "LSS_Supported=0", ""]
    lines += ["[DummyUsage]"] + [f"Dummy{i:04d}=0" for i in range(1, 8)] + [""]
    lines += ["[Comments]", "Lines=0", ""]
    mandatory = [i for i in indices if i in _MANDATORY]
    optional = [i for i in indices if i not in _MANDATORY and not 0x2000 <= i <= 0x5FFF]
    manufacturer = [i for i in indices if 0x2000 <= i <= 0x5FFF]
    lines += _object_list("MandatoryObjects", mandatory)
    lines += _object_list("OptionalObjects", optional)
    lines += _object_list("ManufacturerObjects", manufacturer)
    for obj in objects:
        subs = od.subentries(obj.index)
        if obj.object_type is ObjectType.VAR:
            lines += _entry_lines(f"{obj.index:04X}", subs[0], node_id)
            continue
        lines += [f"[{obj.index:04X}]", f"ParameterName={_clean(obj.name)}",
                  f"ObjectType=0x{int(obj.object_type):X}", f"SubNumber={len(subs)}", ""]
        for e in subs:
            lines += _entry_lines(f"{obj.index:04X}sub{e.subindex:X}", e, node_id)
    return "\n".join(lines)


def write_eds(path: str | os.PathLike, od: ObjectDictionary, **kwargs) -> None:
    """Write :func:`export_eds` text to ``path`` atomically (temporary file + rename)."""
    atomic_write_text(path, export_eds(od, **kwargs) + "\n", encoding="ascii",
                      errors="replace", newline="\r\n")


__all__ = ["export_eds", "write_eds", "format_value", "Access"]
