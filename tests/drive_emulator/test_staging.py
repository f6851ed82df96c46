"""Parameter staging (0x3FFF), save (0x1010:01) / restart / load (0x1011:01) over SDO.

Expected values are the paper's Table 2 factory set (issue 3 parameter table) and the raw
units of that table (0.1 /s, 0.1 Hz, ...), worked out by hand.
"""

from __future__ import annotations

import json

import can
import pytest

from drive_emulator import DeviceConfigError, DriveEmulator
from drive_emulator.params import DriveParams
from protocol.errors import SdoAbortError
from protocol.od import DataType

from .rigs import sdo_rig

NODE = 9
U8, U16, U32 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32
STAGING = 0x3FFF
SAVE, LOAD = 0x65766173, 0x64616F6C

# raw writes of one new set and the engineering values they mean (raw * unit, by hand)
NEW_RAW = {0x3100: 800, 0x3101: 1200, 0x3102: 300, 0x3104: 80, 0x3110: 500}
NEW_FIELDS = {"pos_gain1_per_s": 80.0, "spd_gain1_hz": 120.0, "spd_int1_ms": 30.0,
              "trq_filt1_ms": 0.8, "vff_pct": 50.0}


@pytest.fixture
def rig():
    yield from sdo_rig(NODE, "staging")


def fields(p: DriveParams) -> dict[str, float]:
    return {name: getattr(p, name) for name in NEW_FIELDS}


def test_staged_writes_apply_together_at_one_step_boundary(rig):
    emulator, sdo, syncs = rig()
    old = fields(emulator.axis.params)
    seen: list[dict[str, float]] = []
    real_run = emulator.axis.run_steps

    def recording_run(n: int) -> None:       # the set the axis runs, at every call
        real_run(n)
        seen.append(fields(emulator.axis.params))
    emulator.axis.run_steps = recording_run

    sdo.write(STAGING, 1, 1, U8)
    counter = sdo.read(STAGING, 4, U16)
    for index, raw in NEW_RAW.items():      # cycles run between the single writes
        sdo.write(index, 0, raw, U16)
        syncs(3)
        assert sdo.read(index, 0, U16) == raw           # reads return the staged value
    assert sdo.read(STAGING, 4, U16) == counter         # nothing applied yet
    sdo.write(STAGING, 2, 1, U8)                        # commit
    assert sdo.read(STAGING, 4, U16) == counter + 1
    syncs(3)
    sdo.read(0x6041, 0, U16)                            # wait until the SYNCs are simulated
    assert seen and all(s in (old, NEW_FIELDS) for s in seen)
    switch = seen.index(NEW_FIELDS)
    assert all(s == old for s in seen[:switch]) and all(s == NEW_FIELDS for s in seen[switch:])
    assert switch == 3 * len(NEW_RAW)                   # held through all staged cycles
    assert emulator.axis.param_set == counter + 1


def test_without_staging_each_write_applies_at_the_next_cycle(rig):
    emulator, sdo, syncs = rig()
    counter = sdo.read(STAGING, 4, U16)
    sdo.write(0x3100, 0, 650, U16)
    assert emulator.axis.params.pos_gain1_per_s == 50.0          # no cycle simulated yet
    syncs(1)
    sdo.read(0x6041, 0, U16)
    assert emulator.axis.params.pos_gain1_per_s == pytest.approx(65.0)
    assert sdo.read(STAGING, 4, U16) == counter + 1


def test_discard_restores_the_active_values(rig):
    emulator, sdo, syncs = rig()
    sdo.write(STAGING, 1, 1, U8)
    sdo.write(0x3101, 0, 1500, U16)
    assert sdo.read(0x3101, 0, U16) == 1500
    sdo.write(STAGING, 3, 1, U8)                        # discard
    assert sdo.read(0x3101, 0, U16) == 750
    sdo.write(STAGING, 2, 1, U8)                        # commit of nothing changes nothing
    syncs(2)
    sdo.read(0x6041, 0, U16)
    assert emulator.axis.params.spd_gain1_hz == 75.0
    # switching staging off drops what is held, too
    sdo.write(0x3101, 0, 1400, U16)
    sdo.write(STAGING, 1, 0, U8)
    assert sdo.read(0x3101, 0, U16) == 750


def test_staging_commands_refuse_other_values_and_reads(rig):
    _, sdo, _ = rig()
    with pytest.raises(SdoAbortError) as info:
        sdo.write(STAGING, 2, 2, U8)
    assert info.value.code == 0x06090031
    with pytest.raises(SdoAbortError) as info:
        sdo.upload(STAGING, 2)
    assert info.value.code == 0x06010001
    with pytest.raises(SdoAbortError) as info:
        sdo.write(STAGING, 4, 5, U16)
    assert info.value.code == 0x06010002


def test_save_restart_load_round_trip(rig, tmp_path):
    path = tmp_path / "drive_params.json"
    emulator, sdo, syncs = rig(params_file=path)
    sdo.write(0x3100, 0, 700, U16)
    sdo.write(0x3004, 0, 250, U16)
    sdo.write(0x1010, 1, SAVE, U32)
    doc = json.loads(path.read_text())
    assert doc["parameters"]["0x3100"] == 700 and doc["parameters"]["0x3004"] == 250
    assert doc["parameters"]["0x3101"] == 750              # the untouched ones are saved too
    assert not list(tmp_path.glob(".*tmp"))                # no temp file left behind
    emulator.stop()

    restarted, sdo2, syncs2 = rig(params_file=path)        # "restart": a new device process
    assert sdo2.read(0x3100, 0, U16) == 700
    assert restarted.axis.params.pos_gain1_per_s == pytest.approx(70.0)
    assert restarted.axis.params.inertia_ratio_pct == pytest.approx(250.0)
    sdo2.write(0x1011, 1, LOAD, U32)                       # factory defaults, at once
    assert sdo2.read(0x3100, 0, U16) == 500
    assert sdo2.read(0x3004, 0, U16) == 100
    syncs2(1)
    sdo2.read(0x6041, 0, U16)
    assert restarted.axis.params == DriveParams()
    assert json.loads(path.read_text())["parameters"]["0x3100"] == 500   # defaults stored


def test_save_and_load_refuse_wrong_signature_and_missing_file(rig):
    _, sdo, _ = rig()
    for index, value in ((0x1010, SAVE), (0x1010, 0x12345678), (0x1011, 0x1)):
        with pytest.raises(SdoAbortError) as info:
            sdo.write(index, 1, value, U32)
        assert info.value.code == 0x08000020
    assert sdo.read(0x1010, 1, U32) == 1                   # saves on command


def test_bad_params_file_is_refused_at_start_with_the_key_named(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"format": "servotune-drive-params", "version": 1,
                                "parameters": {"0x3100": 5}}))
    bus = can.Bus(interface="virtual", channel="staging-bad-file")
    try:
        with pytest.raises(DeviceConfigError, match="0x3100"):
            DriveEmulator(bus, params_file=path)
        path.write_text("{not json")
        with pytest.raises(DeviceConfigError, match="JSON"):
            DriveEmulator(bus, params_file=path)
        path.write_text(json.dumps({"format": "servotune-drive-params",
                                    "parameters": {"0x3999": 5}}))
        with pytest.raises(DeviceConfigError, match="not a drive parameter"):
            DriveEmulator(bus, params_file=path)
    finally:
        bus.shutdown()


def test_notch_filters_stage_commit_save_restart_and_load(rig, tmp_path):
    """Pr2.01..2.06 (issue 13) go the way of every parameter: staged writes apply together,
    save stores them, a restart takes them, load restores "off" (5000 Hz)."""
    path = tmp_path / "drive_params.json"
    emulator, sdo, syncs = rig(params_file=path)
    sdo.write(STAGING, 1, 1, U8)
    for index, raw in ((0x3201, 310), (0x3202, 40), (0x3204, 620), (0x3206, 25)):
        sdo.write(index, 0, raw, U16)
    syncs(2)
    sdo.read(0x6041, 0, U16)
    assert emulator.axis.params.notch1_hz == 5000.0          # held until commit
    sdo.write(STAGING, 2, 1, U8)
    sdo.write(STAGING, 1, 0, U8)
    syncs(1)
    sdo.read(0x6041, 0, U16)
    p = emulator.axis.params
    assert (p.notch1_hz, p.notch1_width, p.notch2_hz, p.notch2_depth_pct) == (
        310.0, pytest.approx(0.40), 620.0, 25.0)
    sdo.write(0x1010, 1, SAVE, U32)
    saved = json.loads(path.read_text())["parameters"]
    assert (saved["0x3201"], saved["0x3202"], saved["0x3204"], saved["0x3206"]) == (310, 40, 620, 25)
    emulator.stop()

    restarted, sdo2, _ = rig(params_file=path)
    assert sdo2.read(0x3201, 0, U16) == 310 and restarted.axis.params.notch2_hz == 620.0
    sdo2.write(0x1011, 1, LOAD, U32)
    assert sdo2.read(0x3201, 0, U16) == 5000 and sdo2.read(0x3204, 0, U16) == 5000
