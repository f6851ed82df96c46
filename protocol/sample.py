"""A small sample CiA 402 device dictionary (for EDS export before a real device exists, and
for tests and examples): communication objects, the CiA 402 objects, four RPDOs and TPDOs
with typical CSV/CSP default mappings."""

from __future__ import annotations

from protocol.cia402 import add_cia402_objects
from protocol.cobid import check_node_id, emcy_cobid
from protocol.od import Access, DataType, ObjectDictionary, ObjectType, OdEntry
from protocol.pdo import add_pdo_objects, set_default_mapping

U8, U16, U32 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32


def sample_dictionary(node_id: int = 1) -> ObjectDictionary:
    node_id = check_node_id(node_id)
    od = ObjectDictionary()
    od.add(OdEntry(0x1000, 0, "Device type", U32, Access.RO, 0x00020192,
                   description="CiA 402 drive (0x0192), servo (0x0002)"))
    od.add(OdEntry(0x1001, 0, "Error register", U8, Access.RO, 0, pdo_mappable=True))
    od.add(OdEntry(0x1008, 0, "Manufacturer device name", DataType.VISIBLE_STRING, Access.CONST,
                   "servotune sample drive"))
    od.add(OdEntry(0x1014, 0, "COB-ID EMCY", U32, Access.RO, emcy_cobid(node_id)))
    od.add_record(0x1016, "Consumer heartbeat time", [
        OdEntry(0x1016, s, f"Consumer heartbeat time {s}", U32, Access.RW, 0) for s in (1, 2)],
        object_type=ObjectType.ARRAY)
    od.add(OdEntry(0x1017, 0, "Producer heartbeat time", U16, Access.RW, 0, unit="ms"))
    od.add_record(0x1018, "Identity object", [
        OdEntry(0x1018, 1, "Vendor-ID", U32, Access.RO, 0),
        OdEntry(0x1018, 2, "Product code", U32, Access.RO, 0),
        OdEntry(0x1018, 3, "Revision number", U32, Access.RO, 0),
        OdEntry(0x1018, 4, "Serial number", U32, Access.RO, 0),
    ])
    add_cia402_objects(od)
    add_pdo_objects(od, node_id)
    set_default_mapping(od, "rpdo", 1, [(0x6040, 0, 16), (0x6060, 0, 8)], trans_type=255)
    set_default_mapping(od, "rpdo", 2, [(0x60FF, 0, 32)], trans_type=1)
    set_default_mapping(od, "rpdo", 3, [(0x607A, 0, 32)], trans_type=1)
    set_default_mapping(od, "tpdo", 1, [(0x6041, 0, 16), (0x6061, 0, 8)], trans_type=255,
                        inhibit_100us=100, event_timer_ms=100)
    set_default_mapping(od, "tpdo", 2, [(0x6064, 0, 32), (0x606C, 0, 32)], trans_type=1)
    set_default_mapping(od, "tpdo", 3, [(0x6077, 0, 16), (0x60F4, 0, 32)], trans_type=1)
    return od
