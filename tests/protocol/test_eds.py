"""EDS export (CiA 306): sections worked out by hand, structure read back with configparser,
atomic writing, and `servotune eds -o FILE`."""

import configparser
import os
import sys

import canopen
import pytest

from protocol import eds as eds_mod
from protocol.eds import export_eds, write_eds
from protocol.sample import sample_dictionary
from tools.cli import main
from tools.commands.eds import dictionary

from .helpers import sample_od


def section(text: str, name: str) -> list[str]:
    lines = text.splitlines()
    start = lines.index(f"[{name}]")
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("[")), len(lines))
    return [line for line in lines[start:end] if line]


def test_var_section_signed_with_limits():
    assert section(export_eds(sample_od()), "2004") == [
        "[2004]", "ParameterName=Offset", "ObjectType=0x7", "DataType=0x0003", "AccessType=rw",
        "DefaultValue=0", "PDOMapping=0", "LowLimit=-1000", "HighLimit=1000"]


def test_unsigned_hex_string_domain_and_real_values():
    text = export_eds(sample_od())
    assert "DefaultValue=0x20192" in section(text, "1000")
    assert "AccessType=const" in section(text, "1008")
    assert "DefaultValue=servotune emu" in section(text, "1008")
    assert section(text, "2002")[5:] == ["DefaultValue=1.5", "PDOMapping=0", "LowLimit=0.0",
                                         "HighLimit=100.0"]
    assert "AccessType=wo" in section(text, "2001")
    assert "DataType=0x000F" in section(text, "2000")


def test_record_sections_with_sub0_unit_factor_and_allowed_values():
    text = export_eds(sample_od())
    assert section(text, "2010") == ["[2010]", "ParameterName=Limits", "ObjectType=0x9", "SubNumber=3"]
    assert section(text, "2010sub0")[1:6] == [
        "ParameterName=Highest sub-index supported", "ObjectType=0x7", "DataType=0x0005",
        "AccessType=ro", "DefaultValue=0x2"]
    sub1 = section(text, "2010sub1")
    assert "HighLimit=0x1F4" in sub1 and "Unit=mA" in sub1 and "Factor=10.0" in sub1
    assert "PDOMapping=1" in section(text, "2010sub2")
    assert "Description=Allowed values: 1, 3, 8" in section(text, "2006")


def test_object_lists_cover_every_object_once():
    od = sample_dictionary(3)
    ini = configparser.RawConfigParser()
    ini.optionxform = str
    ini.read_string(export_eds(od, node_id=3))
    listed = []
    for name in ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects"):
        n = int(ini[name]["SupportedObjects"])
        listed += [int(ini[name][str(k)], 16) for k in range(1, n + 1)]
    assert sorted(listed) == [o.index for o in od.objects()]
    assert [int(ini["MandatoryObjects"][str(k)], 16) for k in (1, 2, 3)] == [0x1000, 0x1001, 0x1018]
    assert "DeviceComissioning" not in ini        # a DCF section, not an EDS one
    assert ini["DeviceInfo"]["NrOfRXPDO"] == "4" and ini["DeviceInfo"]["NrOfTXPDO"] == "4"
    assert ini["1A01"]["SubNumber"] == "9"


def test_write_eds_replaces_file_and_leaves_old_one_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "d.eds"
    path.write_text("old")
    write_eds(path, sample_od())
    assert path.read_text().startswith("[FileInfo]")

    def broken_replace(src, dst):
        raise OSError("disk full")
    monkeypatch.setattr(eds_mod.os, "replace", broken_replace)
    with pytest.raises(OSError):
        write_eds(path, sample_dictionary())
    assert "servotune emu" in path.read_text()
    assert os.listdir(tmp_path) == ["d.eds"]


def test_sample_dictionary_default_pdos_are_valid_and_mapped():
    od = sample_dictionary(4)
    assert od.get((0x1800, 1)) == 0x40000184      # valid, no RTR, predefined COB-ID
    assert od.get((0x1A01, 0)) == 2


def test_cli_eds_writes_a_file_canopen_loads(tmp_path):
    out = tmp_path / "drive.eds"
    assert main(["eds", "-o", str(out), "--node-id", "2"]) == 0
    theirs = canopen.import_od(str(out), 2)
    ours, _ = dictionary(2)
    assert theirs[0x6040].data_type == canopen.objectdictionary.UNSIGNED16
    for e in ours:
        obj = theirs[e.index]
        var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[e.subindex]
        assert (var.data_type, var.access_type) == (int(e.data_type), e.access.value)


def test_cli_eds_declares_the_notch_filters_with_their_ranges(tmp_path):
    out = tmp_path / "drive.eds"
    assert main(["eds", "-o", str(out)]) == 0
    theirs = canopen.import_od(str(out), 1)
    # Pr2.01..2.06 (issue 13): frequency 50..5000 Hz (5000 = off), width 5..500 x 0.01,
    # depth 0..100 %
    for index, lo, hi, default in ((0x3201, 50, 5000, 5000), (0x3202, 5, 500, 100),
                                   (0x3203, 0, 100, 0), (0x3204, 50, 5000, 5000),
                                   (0x3205, 5, 500, 100), (0x3206, 0, 100, 0)):
        var = theirs[index]
        assert (var.min, var.max, var.default, var.access_type) == (lo, hi, default, "rw")
        assert var.data_type == canopen.objectdictionary.UNSIGNED16


def test_cli_eds_falls_back_to_sample_dictionary_without_emulator(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "drive_emulator", None)
    out = tmp_path / "sample.eds"
    assert main(["eds", "-o", str(out)]) == 0
    assert "sample dictionary" in capsys.readouterr().err
    assert "servotune sample drive" in out.read_text()


@pytest.mark.parametrize("argv_tail", [["--node-id", "128"], ["--node-id", "0"]])
def test_cli_eds_bad_node_id_exits_2(tmp_path, argv_tail, capsys):
    assert main(["eds", "-o", str(tmp_path / "x.eds")] + argv_tail) == 2
    assert "node id" in capsys.readouterr().err


def test_cli_eds_missing_folder_exits_2(tmp_path, capsys):
    assert main(["eds", "-o", str(tmp_path / "no" / "x.eds")] + []) == 2
    assert "no such folder" in capsys.readouterr().err
