"""ModbusLink against the real emulated drive (realtime timing), cross-checked with CANopen.

The same drive is reached both ways at once: a parameter set applied over Modbus is what SDO
reads, and the log records read over Modbus are byte for byte the records read over SDO.
"""

from __future__ import annotations

import time
import uuid

import can
import pytest

from drive_emulator.device import DriveEmulator
from drive_emulator.modbus_server import start_drive_modbus_server
from tools.links.base import state_name
from tools.links.canopen import CanopenLink
from tools.links.modbus import ModbusLink
from tools.profiles.profile import DriveProfile

NODE = 2


@pytest.fixture
def links():
    channel = f"link-modbus-{uuid.uuid4().hex}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel)
    drive = DriveEmulator(drive_bus, NODE, timing="realtime", seed=1).start()
    handle = start_drive_modbus_server(drive, "127.0.0.1", 0)
    profile = DriveProfile.default()
    modbus = ModbusLink("127.0.0.1", handle.port, NODE, profile, retries=0)
    canopen = CanopenLink(master_bus, NODE, profile, interface_desc="virtual")
    try:
        yield drive, modbus, canopen
    finally:
        modbus.close()
        canopen.close()
        handle.stop()
        drive.stop()
        master_bus.shutdown()
        drive_bus.shutdown()


def test_identity_over_modbus_equals_identity_over_canopen(links):
    drive, modbus, canopen = links
    a, b = modbus.connect(), canopen.identify()
    assert (a.vendor_id, a.product_code, a.revision, a.serial) == (
        b.vendor_id, b.product_code, b.revision, b.serial)


def test_apply_over_modbus_is_what_canopen_reads_and_counts_one_set(links):
    drive, modbus, canopen = links
    modbus.connect()
    before = canopen.param_set_counter()
    values = {"pos_gain1": 612, "spd_gain1": 834, "spd_int1": 420, "trq_filt1": 63}
    counter = modbus.apply_raw(values)
    profile = modbus.profile
    assert {n: canopen.read_raw(profile.params[n]) for n in values} == values
    time.sleep(0.05)  # the set is taken at the next servo-cycle boundary
    assert counter in (before + 1, (before + 1) & 0xFFFF)
    assert canopen.param_set_counter() == counter


def test_refused_apply_over_modbus_leaves_the_active_set(links):
    drive, modbus, canopen = links
    modbus.connect()
    with pytest.raises(Exception, match="exception 03"):
        modbus.apply_raw({"pos_gain1": 612, "spd_gain1": 40000})
    assert canopen.read_raw(modbus.profile.params["pos_gain1"]) == 500


def test_test_run_over_modbus_logs_records_identical_to_the_sdo_read(links):
    drive, modbus, canopen = links
    modbus.connect()
    modbus.enable()
    assert state_name(modbus.statusword()) == "OPERATION ENABLED"
    modbus.start_program("constant")
    modbus.advance(1.3)
    # The drive keeps logging in real time: the SDO read of the bounds falls between two
    # Modbus reads, so its newest record lies between theirs.
    oldest, newest = modbus.log_bounds()
    sdo_oldest, sdo_newest = canopen.log_bounds()
    later_oldest, later_newest = modbus.log_bounds()
    assert oldest == sdo_oldest == later_oldest
    assert newest <= sdo_newest <= later_newest
    assert newest - oldest + 1 >= 10
    over_modbus = modbus.read_log(oldest, newest - oldest + 1)
    over_sdo = canopen.read_log(oldest, newest - oldest + 1)
    assert list(over_modbus["seq"]) == list(range(oldest, newest + 1))
    assert over_modbus.tobytes() == over_sdo.tobytes()
    assert float(abs(over_modbus["act_vel"]).max()) > 10.0  # the axis moved
    modbus.disable()
    assert state_name(modbus.statusword()) == "READY TO SWITCH ON"
