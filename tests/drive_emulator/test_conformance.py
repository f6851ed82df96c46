"""CiA 301/402 conformance of the emulated drive, with the independent ``canopen`` library as
the reader of its EDS and as its master (issue 14, items 8-13).

Every expectation comes from the standards (CiA 306 EDS keys, CiA 301 identity, EMCY and
store/restore rules, CiA 402 objects) or from the drive's own identity object, never from the
code under test.
"""

from __future__ import annotations

import configparser

import canopen
import pytest

from tools.cli import main

VENDOR_ID, PRODUCT_CODE, REVISION = 0xA5E, 0x400, 0x10000


def exported_eds(tmp_path, node: int) -> str:
    out = tmp_path / f"drive{node}.eds"
    assert main(["eds", "-o", str(out), "--node-id", str(node)]) == 0
    return str(out)


def ini_of(path: str) -> configparser.RawConfigParser:
    ini = configparser.RawConfigParser()
    ini.optionxform = str
    ini.read(path)
    return ini


# --- item 8: the EDS ---------------------------------------------------------------------------
def test_eds_device_info_matches_the_identity_object(tmp_path):
    ini = ini_of(exported_eds(tmp_path, 1))
    info = ini["DeviceInfo"]
    assert int(info["VendorNumber"], 0) == VENDOR_ID
    assert int(info["ProductNumber"], 0) == PRODUCT_CODE
    assert int(info["RevisionNumber"], 0) == REVISION
    assert info["ProductName"] == ini["1008"]["DefaultValue"]
    assert info["SimpleBootUpSlave"] == "1"           # the drive boots itself (CiA 306)
    assert "DeviceComissioning" not in ini            # a DCF section, not an EDS one


@pytest.mark.parametrize("node", [1, 5])
def test_eds_node_dependent_cob_ids_are_relative_and_canopen_resolves_them(tmp_path, node):
    path = exported_eds(tmp_path, node)
    ini = ini_of(path)
    relative = {"1014": "$NODEID+0x80", "1200sub1": "$NODEID+0x600",
                "1200sub2": "$NODEID+0x580", "1400sub1": "$NODEID+0x200",
                "1800sub1": "$NODEID+0x40000180"}
    for section, text in relative.items():
        assert ini[section]["DefaultValue"] == text, section
    od = canopen.import_od(path, node)
    assert od[0x1014].default == 0x80 + node
    assert od[0x1200][1].default == 0x600 + node
    assert od[0x1200][2].default == 0x580 + node
    assert od[0x1400][1].default == 0x200 + node
    assert od[0x1801][1].default == 0x40000280 + node
    assert od[0x1018][1].default == VENDOR_ID
    # the same file serves another node id
    other = canopen.import_od(path, 7)
    assert other[0x1200][1].default == 0x607


def test_eds_units_label_what_phys_returns(tmp_path):
    od = canopen.import_od(exported_eds(tmp_path, 1), 1)
    # raw 0x6064 is um; canopen's .phys = raw * Factor; so Unit must be the unit of raw*Factor
    for index, sub, unit in ((0x6064, 0, "mm"), (0x606C, 0, "mm/s"), (0x6083, 0, "mm/s^2"),
                             (0x6077, 0, "%"), (0x6092, 1, "mm"), (0x2F20, 2, "Hz")):
        var = od[index] if sub == 0 else od[index][sub]
        assert var.unit == unit, hex(index)
    for var in _variables(od):
        if var.factor != 1:
            assert var.unit not in ("um", "um/s", "um/s^2", "per mille", "mHz"), var.name


def test_eds_values_hold_no_equals_sign(tmp_path):
    with open(exported_eds(tmp_path, 1), encoding="ascii") as fh:
        for line in fh:
            key, sep, value = line.partition("=")
            assert "=" not in value, line


def _variables(od):
    for obj in od.values():
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            yield obj
        else:
            yield from obj.values()
