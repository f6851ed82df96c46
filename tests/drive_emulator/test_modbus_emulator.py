"""The Modbus server on the real emulated drive (DriveEmulator, realtime timing, virtual bus).

One dictionary, two ways in: what Modbus writes an SDO upload reads byte for byte and the other
way round; bad frames on the Modbus socket do not stop the drive's control loop.
"""

from __future__ import annotations

import contextlib
import random
import socket
import struct
import time
import uuid

import can
import pytest

from drive_emulator.device import DriveEmulator
from drive_emulator.dictionary import build_dictionary
from drive_emulator.modbus_server import start_drive_modbus_server
from protocol.canbus import CanPort
from protocol.od import DataType
from protocol.sdo import SdoClient
from protocol.vendor_modbus import REGISTER_MAP

from .test_modbus_fixtures import check_map_fits, client_for
from .test_modbus_robustness import _bad_frames

NODE = 1


@contextlib.contextmanager
def _emulator(timing: str):
    channel = f"modbus-emu-{uuid.uuid4().hex}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel)
    drive = DriveEmulator(drive_bus, NODE, timing=timing, seed=1).start()
    handle = start_drive_modbus_server(drive, "127.0.0.1", 0)
    port = CanPort(master_bus)
    drive.sdo = SdoClient(port, NODE, timeout=1.0)
    drive.handle = handle
    try:
        with client_for(handle) as client:
            drive.client = client
            yield drive
    finally:
        handle.stop()
        port.close()
        drive.stop()
        master_bus.shutdown()
        drive_bus.shutdown()


@pytest.fixture
def emulator():
    with _emulator("realtime") as drive:
        yield drive


@pytest.fixture
def still_emulator():
    """Sync timing and no SYNC: drive time stands still, so measured values (the torque carries
    sensor noise even with the power stage off) do not change between two reads."""
    with _emulator("sync") as drive:
        yield drive


def test_register_map_fits_the_emulated_drives_dictionary():
    check_map_fits(build_dictionary(NODE))


def test_every_map_row_exists_in_the_emulated_drive():
    od = build_dictionary(NODE)
    assert all((row.index, row.subindex) in od for row in REGISTER_MAP)


def test_modbus_parameter_write_reads_back_over_sdo_byte_for_byte(emulator):
    assert not emulator.client.write_register(2, 0x0263, device_id=NODE).isError()  # 611
    assert emulator.sdo.upload(0x3100, 0) == bytes.fromhex("63 02")


def test_sdo_parameter_write_reads_back_over_modbus(emulator):
    emulator.sdo.write(0x3101, 0, 0x0345, DataType.UNSIGNED16)
    response = emulator.client.read_holding_registers(3, count=1, device_id=NODE)
    assert response.registers == [0x0345]


def test_sdo_32_bit_write_reads_back_over_modbus_high_word_first(emulator):
    emulator.sdo.write(0x2E00, 2, 0x00BC614E, DataType.UNSIGNED32)  # 12345678 mm
    response = emulator.client.read_holding_registers(203, count=2, device_id=NODE)
    assert response.registers == [0x00BC, 0x614E]


def test_modbus_identity_matches_the_sdo_identity(emulator):
    regs = emulator.client.read_holding_registers(400, count=8, device_id=NODE).registers
    words = struct.pack(">8H", *regs)
    for k, sub in enumerate((1, 2, 3, 4)):
        assert words[4 * k:4 * k + 4] == emulator.sdo.upload(0x1018, sub)[::-1]


def test_out_of_range_parameter_refused_like_sdo(emulator):
    response = emulator.client.write_register(2, 30001, device_id=NODE)
    assert response.isError() and response.exception_code == 3
    assert emulator.sdo.read(0x3100, 0, DataType.UNSIGNED16) == 500


def test_unsupported_mode_refused_by_the_drive_hook_answers_03(emulator):
    response = emulator.client.write_register(201, 5, device_id=NODE)
    assert response.isError() and response.exception_code == 3


def test_write_to_the_read_only_parameter_set_counter_answers_02(emulator):
    response = emulator.client.write_register(103, 1, device_id=NODE)
    assert response.isError() and response.exception_code == 2


def test_bad_frames_do_not_stop_the_drives_control_loop(emulator):
    t0 = emulator.sim_time_s
    frames = _bad_frames(random.Random(5), 200)
    for i in range(0, len(frames), 5):
        with socket.create_connection(("127.0.0.1", emulator.handle.port), timeout=2) as s:
            for frame in frames[i:i + 5]:
                s.sendall(frame)
    time.sleep(0.2)
    assert emulator.running and emulator.sim_time_s > t0
    assert emulator.client.read_holding_registers(2, count=1, device_id=NODE).registers == [500]
    assert emulator.sdo.read(0x3100, 0, DataType.UNSIGNED16) == 500


def test_drive_server_answers_as_the_node_id_on_loopback(emulator):
    assert emulator.handle.unit_id == NODE and emulator.handle.host == "127.0.0.1"
    response = emulator.client.read_holding_registers(406, count=2, device_id=NODE)
    assert response.registers == [0, NODE]  # serial number = node id


def test_every_readable_register_equals_the_sdo_upload_of_its_object(still_emulator):
    emulator = still_emulator
    for row in REGISTER_MAP:
        if row.access == "wo" or row.is_log_window:
            continue
        read = (emulator.client.read_holding_registers if row.table.value == "holding"
                else emulator.client.read_input_registers)
        regs = read(row.address, count=row.words, device_id=NODE).registers
        sdo = emulator.sdo.upload(row.index, row.subindex)
        signed = row.data_type.name.startswith("INTEGER")
        wire = b"".join(r.to_bytes(2, "big") for r in regs)
        assert int.from_bytes(wire, "big", signed=signed) == int.from_bytes(
            sdo, "little", signed=signed), row.name
