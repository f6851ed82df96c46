"""The emulated drive's object sets (--objects native|generic|vendor-b), over SDO with the
canopen-free SdoClient of protocol/ as the master: what each set shows, vendor-b's conversions,
and the software position limit 0x607D."""

from __future__ import annotations

import math

import pytest

from drive_emulator.device import DeviceConfigError, DriveEmulator
from drive_emulator.variants import GENERIC_HIDDEN, VENDOR_B
from protocol.canbus import CanPort
from protocol.errors import SdoAbortError
from protocol.od import DataType
from protocol.sdo import SdoClient

U8, U16, U32, I32 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32, \
    DataType.INTEGER32


@pytest.fixture
def sdo_to(emulated_drive):
    made = []

    def make(objects: str):
        drive = emulated_drive(f"objects-{objects}", timing="sync", objects=objects)
        port = CanPort(drive.bus())
        client = SdoClient(port, 1, timeout=1.0)
        made.append((client, port))
        return drive, client
    yield make
    for client, port in made:
        client.close()
        port.close()


def _abort(client, index, sub, dt) -> int:
    with pytest.raises(SdoAbortError) as exc:
        client.read(index, sub, dt)
    return exc.value.code


def test_native_shows_the_vendor_objects(sdo_to):
    _, c = sdo_to("native")
    assert c.read(0x2F10, 0, U8) >= 6 and c.read(0x3101, 0, U16) == 750
    assert _abort(c, 0x2111, 0, U32) == 0x06020000


def test_generic_hides_log_test_run_staging_and_trace_and_keeps_the_gains(sdo_to):
    drive, c = sdo_to("generic")
    for index in (0x2F10, 0x2E00, 0x3FFF, 0x2F30):
        assert index in GENERIC_HIDDEN
        assert _abort(c, index, 0, U8) == 0x06020000
    with pytest.raises(SdoAbortError) as exc:
        c.write(0x3FFF, 1, 1, U8)
    assert exc.value.code == 0x06020000
    assert c.read(0x3101, 0, U16) == 750 and c.read(0x6041, 0, U16) & 0x4F == 0x40
    assert drive.emulator.axis.log is not None      # the drive still logs inside


def test_vendor_b_gains_convert_to_the_native_loops_and_read_back_exactly(sdo_to):
    drive, c = sdo_to("vendor-b")
    od = drive.emulator.dictionary
    assert _abort(c, 0x3101, 0, U16) == 0x06020000
    by_native = {o.native: o for o in VENDOR_B}
    # factory values shown in vendor-b units: 75.0 Hz = 471.2 rad/s, 50.0 ms, 0.50 ms, 100 %
    assert c.read(by_native[0x3101].index, 0, U32) == round(75.0 * 2 * math.pi * 10)
    assert c.read(by_native[0x3102].index, 0, U32) == 5000
    assert c.read(by_native[0x3104].index, 0, U32) == 500
    assert c.read(by_native[0x3004].index, 0, U32) == 1000
    c.write(0x2111, 0, 2896, U32)                 # 289.6 rad/s = 46.09 Hz -> 461 (0.1 Hz)
    assert od.get(0x3101) == 461
    assert c.read(0x2111, 0, U32) == 2896         # what was written, not 461 converted back
    c.write(0x2112, 0, 8110, U32)                 # 81.10 ms -> 811 (0.1 ms)
    assert od.get(0x3102) == 811


def test_vendor_b_refuses_a_value_the_drive_cannot_take(sdo_to):
    drive, c = sdo_to("vendor-b")
    with pytest.raises(SdoAbortError) as exc:
        c.write(0x2102, 0, 200_000, U32)          # 20000 %: native range is 0..10000 %
    assert exc.value.code == 0x06090030
    assert drive.emulator.dictionary.get(0x3004) == 100


def test_unknown_object_set_is_refused(emulated_drive):
    with pytest.raises(DeviceConfigError, match="objects must be one of native, generic, "
                                                "vendor-b"):
        emulated_drive("objects-bad", objects="vendor-c")


def test_software_position_limit_clamps_a_pp_target(sdo_to):
    drive, c = sdo_to("generic")
    c.write(0x607D, 2, 20_000, I32)               # max 20 mm
    c.write(0x6060, 0, 1, DataType.INTEGER8)      # PP
    for cw in (0x06, 0x07, 0x0F):
        c.write(0x6040, 0, cw, U16)
    c.write(0x607A, 0, 100_000, I32)              # 100 mm asked
    c.write(0x6040, 0, 0x1F, U16)
    c.write(0x6040, 0, 0x0F, U16)
    port = CanPort(drive.bus())
    try:
        for _ in range(300):                      # 3 s of drive time
            port.send(0x080, b"")
        assert c.read(0x6062, 0, I32) == 20_000   # the demand stopped at the limit
    finally:
        port.close()
