"""ModbusLink (the session's Modbus transport) against the Modbus server on a drive-like dictionary.

The drive side is the documented staging/log/CiA 402 behaviour of
tests/drive_emulator/test_modbus_fixtures.FakeDrive; the emulator itself is in
test_link_modbus_emulator.py.
"""

from __future__ import annotations

import dataclasses

import pytest

from tests.drive_emulator.test_modbus_fixtures import NODE, FakeDrive, drive_like_od, served
from tools.links.base import ApplyError, DriveLost, LinkError, LogOverrun
from tools.links.modbus import ModbusLink
from tools.profiles.profile import DriveProfile


@pytest.fixture
def profile():
    return DriveProfile.default()


@pytest.fixture
def drive(profile):
    od = drive_like_od()
    fake = FakeDrive(od)
    with served(od, lock=fake.lock) as handle:
        link = ModbusLink("127.0.0.1", handle.port, NODE, profile, timeout_s=1.0, retries=0)
        fake.handle, fake.link = handle, link
        link.connect()
        try:
            yield fake
        finally:
            link.close()


def test_connect_reads_the_identity_registers(drive):
    ident = drive.link.identify()
    assert (ident.vendor_id, ident.product_code, ident.revision, ident.serial) == (
        0x0A5E, 0x0400, 0x00010000, NODE)


def test_read_raw_gives_every_profile_parameter_from_the_dictionary(drive, profile):
    for name, pm in profile.params.items():
        assert drive.link.read_raw(pm) == drive.od.get(pm.index), name


def test_apply_raw_commits_the_set_once_and_returns_the_counter(drive, profile):
    counter = drive.link.apply_raw({"pos_gain1": 612, "spd_gain1": 834, "stiffness": 12})
    assert drive.commits == 1 and counter == drive.counter == 1
    assert drive.active[0x3100] == 612 and drive.active[0x3101] == 834
    assert drive.active[0x3003] == 12
    assert drive.od.get((0x3FFF, 1)) == 0  # staging switched off again


def test_apply_raw_refused_value_discards_the_set_and_raises_apply_error(drive, profile):
    with pytest.raises(ApplyError) as info:
        drive.link.apply_raw({"pos_gain1": 612, "spd_gain1": 40000})
    assert "exception 03" in str(info.value) and "velocity loop gain 1" in str(info.value)
    assert drive.commits == 0
    assert drive.od.get(0x3100) == 500 and drive.active[0x3100] == 500  # rolled back
    assert drive.od.get((0x3FFF, 1)) == 0


def test_apply_raw_read_back_mismatch_raises_apply_error(drive):
    def keep_old(value):  # a drive that silently ends up with another value
        if value == 0:
            drive.od.set(0x3100, 499)
    drive.od.on_write((0x3FFF, 1), keep_old)
    with pytest.raises(ApplyError, match="read-back of position loop gain 1 gave 499"):
        drive.link.apply_raw({"pos_gain1": 612})


def test_log_bounds_and_read_log_are_lossless_over_many_window_reads(drive):
    drive.append_records(23)
    oldest, newest = drive.link.log_bounds()
    assert (oldest, newest) == (0, 22)
    got = drive.link.read_log(3, 100)
    assert list(got["seq"]) == list(range(3, 23))
    assert got.tobytes() == drive.log.read_bytes(3, 20)
    assert drive.link.read_log(23, 10).size == 0


def test_log_bounds_of_an_empty_log_give_newest_below_oldest(drive):
    oldest, newest = drive.link.log_bounds()
    assert newest < oldest and newest + 1 == 0 and drive.link.newest_seq() == -1


def test_read_log_stops_at_max_count(drive):
    drive.append_records(23)
    got = drive.link.read_log(0, 8)
    assert list(got["seq"]) == list(range(8))
    assert drive.read_seq == 8


def test_read_log_with_a_small_drive_chunk_still_reads_everything(drive):
    drive.append_records(11)
    drive.link.set_log_chunk(2)
    assert drive.od.get((0x2F10, 5)) == 2
    assert list(drive.link.read_log(0, 50)["seq"]) == list(range(11))


def test_read_log_of_overwritten_records_raises_log_overrun(profile):
    od = drive_like_od()
    fake = FakeDrive(od, log_capacity=10)
    with served(od, lock=fake.lock) as handle:
        link = ModbusLink("127.0.0.1", handle.port, NODE, profile, retries=0)
        link.connect()
        fake.append_records(25)
        # the position write is refused with exception 03 (below the oldest record held),
        # which the link reports as the overrun it is
        with pytest.raises(LogOverrun, match="log record 2 was overwritten"):
            link.read_log(2, 5)
        link.close()


def test_enable_walks_to_operation_enabled_and_disable_returns(drive):
    drive.link.enable()
    assert drive.od.get(0x6040) == 0x000F and drive.link.statusword() == 0x0227
    drive.link.disable()
    assert drive.od.get(0x6040) == 0x0006


def test_enable_from_fault_resets_first(drive):
    drive.od.set(0x6041, 0x0208)  # FAULT
    drive.link.enable()
    assert drive.link.statusword() == 0x0227


def test_start_program_writes_program_and_mode_minus_one(drive):
    drive.link.start_program("variable")
    assert drive.od.get((0x2E00, 1)) == 2 and drive.od.get(0x6060) == -1


def test_start_program_unknown_name_raises_link_error(drive):
    with pytest.raises(LinkError, match="no test-run program 'zigzag'"):
        drive.link.start_program("zigzag")


def test_check_alive_after_the_server_stops_raises_drive_lost(drive):
    drive.link.check_alive()
    drive.handle.stop()
    with pytest.raises(DriveLost, match="no answer from unit 3"):
        drive.link.advance(0.01)


def test_lockstep_drive_is_refused_because_modbus_has_no_sync(profile):
    with pytest.raises(LinkError, match="no SYNC"):
        ModbusLink("127.0.0.1", 5020, 1, profile, lockstep=True)


def test_connect_to_a_port_without_server_raises_link_error(profile):
    od = drive_like_od()
    with served(od) as handle:
        port = handle.port
    link = ModbusLink("127.0.0.1", port, 1, profile, timeout_s=0.5, retries=0)
    with pytest.raises(LinkError, match="cannot connect to unit 1 at 127.0.0.1"):
        link.connect()
    link.close()


def test_connect_with_the_wrong_unit_id_raises_link_error(profile):
    od = drive_like_od()
    with served(od) as handle:
        link = ModbusLink("127.0.0.1", handle.port, NODE + 1, profile, retries=0)
        with pytest.raises(LinkError, match="exception 0B"):
            link.connect()
        link.close()


def test_profile_object_missing_from_the_register_map_raises_link_error(profile):
    params = dict(profile.params)
    params["pos_gain1"] = dataclasses.replace(params["pos_gain1"], index=0x3199)
    other = dataclasses.replace(profile, params=params)
    with pytest.raises(LinkError, match="no holding register for parameter pos_gain1"):
        ModbusLink("127.0.0.1", 5020, 1, other)


def test_profile_type_other_than_the_drive_raises_link_error(profile):
    params = dict(profile.params)
    params["stiffness"] = dataclasses.replace(params["stiffness"], type="UNSIGNED32")
    other = dataclasses.replace(profile, params=params)
    with pytest.raises(LinkError, match="stiffness is UNSIGNED16 on the drive but UNSIGNED32"):
        ModbusLink("127.0.0.1", 5020, 1, other)

