"""The Modbus TCP server against pymodbus's client: every register, every exception code.

Expected register contents are computed here with ``struct`` from the dictionary's values
(big-endian registers, high word first), independently of the server's own conversion.
"""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from pymodbus.client import ModbusTcpClient

from drive_emulator.log import LOG_RECORD_SIZE
from drive_emulator.modbus_server import (ModbusAddressError, ModbusServerError,
                                          exception_for_abort, parse_modbus_address,
                                          start_modbus_server)
from protocol.errors import SdoAbortCode, SdoAbortError
from protocol.od import DataType
from protocol.vendor_modbus import (LOG_WINDOW_ADDRESS, REGISTER_MAP, RegisterMap, Table,
                                    register_map_csv, register_map_markdown)

from .test_modbus_fixtures import NODE, FakeDrive, client_for, drive_like_od, raw_request, served

DOCS = Path(__file__).resolve().parents[2] / "docs"
_FMT = {DataType.UNSIGNED8: ">H", DataType.INTEGER8: ">h", DataType.UNSIGNED16: ">H",
        DataType.INTEGER16: ">h", DataType.UNSIGNED32: ">I", DataType.INTEGER32: ">i"}
_LE = {DataType.UNSIGNED8: "<B", DataType.INTEGER8: "<b", DataType.UNSIGNED16: "<H",
       DataType.INTEGER16: "<h", DataType.UNSIGNED32: "<I", DataType.INTEGER32: "<i"}


def regs_of(data_type: DataType, value: int) -> list[int]:
    b = struct.pack(_FMT[data_type], value)
    return list(struct.unpack(">" + "H" * (len(b) // 2), b))


@pytest.fixture
def drive():
    od = drive_like_od()
    fake = FakeDrive(od)
    with served(od, lock=fake.lock) as handle:
        with client_for(handle) as client:
            fake.handle, fake.client = handle, client
            yield fake


def code_of(response) -> int:
    assert response.isError(), response
    return response.exception_code


# --- parse_modbus_address ---------------------------------------------------------------------
@pytest.mark.parametrize("text, expected", [
    ("127.0.0.1:5020", ("127.0.0.1", 5020)),
    ("0.0.0.0:502", ("0.0.0.0", 502)),
    (":1502", ("127.0.0.1", 1502)),
    ("1502", ("127.0.0.1", 1502)),
    ("[::1]:5020", ("::1", 5020)),
    ("localhost:0", ("localhost", 0)),
])
def test_parse_modbus_address_valid_text_gives_host_and_port(text, expected):
    assert parse_modbus_address(text) == expected


@pytest.mark.parametrize("text", ["127.0.0.1:", "127.0.0.1:port", "host:70000", "[::1]5020",
                                  "127.0.0.1:-1", ""])
def test_parse_modbus_address_bad_text_raises_one_line_error(text):
    with pytest.raises(ModbusAddressError) as info:
        parse_modbus_address(text)
    assert "\n" not in str(info.value) and "port" in str(info.value).lower() or "IPv6" in str(
        info.value)


# --- every register read ------------------------------------------------------------------------
def _set_distinct_values(fake: FakeDrive) -> None:
    od = fake.od
    fake.append_records(20)
    fake.read_seq = 7
    od.set(0x6041, 0x0627)
    od.set(0x6061, -1)
    od.set(0x6064, -1234567)
    od.set(0x606C, 0x01020304)
    od.set(0x6077, -321)
    od.set(0x6074, 1234)
    od.set(0x60F4, -70000)
    od.set(0x603F, 0x8611)
    od.set(0x6060, -1)
    od.set((0x2E00, 2), 0x12345678)
    od.set((0x2E00, 7), 0x00010002)
    fake.counter = 0x0102


def test_every_readable_register_reads_the_dictionary_value(drive):
    _set_distinct_values(drive)
    checked = 0
    for row in REGISTER_MAP:
        if row.access == "wo" or row.is_log_window:
            continue
        read = (drive.client.read_holding_registers if row.table is Table.HOLDING
                else drive.client.read_input_registers)
        response = read(row.address, count=row.words, device_id=NODE)
        assert not response.isError(), row.name
        expected = regs_of(row.data_type, drive.od.get((row.index, row.subindex)))
        assert response.registers == expected, row.name
        checked += 1
    assert checked == len([r for r in REGISTER_MAP if r.access != "wo"]) - 1


def test_read_parameter_block_returns_all_fifteen_parameters_in_one_request(drive):
    rows = RegisterMap().span(Table.HOLDING, 0, 15)
    response = drive.client.read_holding_registers(0, count=15, device_id=NODE)
    assert response.registers == [drive.od.get(r.index) for r in rows]


def test_read_live_signal_block_returns_statusword_to_error_code(drive):
    _set_distinct_values(drive)
    response = drive.client.read_input_registers(0, count=16, device_id=NODE)
    od = drive.od
    expected = (regs_of(DataType.UNSIGNED16, 0x0627) + regs_of(DataType.INTEGER8, -1)
                + regs_of(DataType.INTEGER32, -1234567) + regs_of(DataType.INTEGER32, 0x01020304)
                + regs_of(DataType.INTEGER16, -321) + regs_of(DataType.INTEGER16, 1234)
                + regs_of(DataType.INTEGER32, -70000) + [0x0102]
                + regs_of(DataType.UNSIGNED32, od.get((0x2F10, 3)))
                + regs_of(DataType.UNSIGNED32, od.get((0x2F10, 4))) + [0x8611])
    assert response.registers == expected
    assert response.registers[11:15] == [0, 19, 0, 0]  # newest 19, oldest 0


# --- every register written -----------------------------------------------------------------------
def _test_value(fake: FakeDrive, row) -> int:
    """A value inside the entry's range that differs from the current one."""
    if (row.index, row.subindex) == (0x2F10, 1):
        return 9
    entry = fake.od.entry((row.index, row.subindex))
    bits = {DataType.UNSIGNED8: 8, DataType.INTEGER8: 8, DataType.UNSIGNED16: 16,
            DataType.INTEGER16: 16, DataType.UNSIGNED32: 32, DataType.INTEGER32: 32}
    n = bits[row.data_type]
    signed = row.data_type.name.startswith("INTEGER")
    lo = entry.min if entry.min is not None else (-(1 << (n - 1)) if signed else 0)
    hi = entry.max if entry.max is not None else ((1 << (n - 1)) - 1 if signed else (1 << n) - 1)
    value = lo + (hi - lo) * 2 // 3
    return hi if value == fake.od.get((row.index, row.subindex)) else value


def test_every_rw_holding_register_written_lands_in_the_dictionary(drive):
    drive.append_records(20)
    written = 0
    for row in REGISTER_MAP:
        if row.table is not Table.HOLDING or row.access != "rw":
            continue
        value = _test_value(drive, row)
        regs = regs_of(row.data_type, value)
        if row.words == 1:
            response = drive.client.write_register(row.address, regs[0], device_id=NODE)
        else:
            response = drive.client.write_registers(row.address, regs, device_id=NODE)
        assert not response.isError(), row.name
        assert drive.od.get((row.index, row.subindex)) == value, row.name
        # the SDO view of the same object: the bytes an SDO upload would carry
        assert drive.od.read_raw(row.index, row.subindex) == struct.pack(_LE[row.data_type],
                                                                         value), row.name
        if (row.index, row.subindex) == (0x3FFF, 1):  # leave staging off for the rest
            drive.client.write_register(row.address, 0, device_id=NODE)
        written += 1
    assert written == len([r for r in REGISTER_MAP
                           if r.table is Table.HOLDING and r.access == "rw"])


def test_write_modes_of_operation_minus_one_as_0xffff_stores_minus_one(drive):
    assert not drive.client.write_register(201, 0xFFFF, device_id=NODE).isError()
    assert drive.od.get(0x6060) == -1
    assert drive.client.read_holding_registers(201, count=1, device_id=NODE).registers == [0xFFFF]


def test_staged_parameter_commit_register_makes_the_set_active(drive):
    c = drive.client
    assert not c.write_register(100, 1, device_id=NODE).isError()
    assert not c.write_registers(2, [600, 800], device_id=NODE).isError()
    assert drive.active[0x3100] == 500  # held
    response = c.write_register(101, 1, device_id=NODE)
    assert not response.isError() and response.registers == [1]
    assert drive.active[0x3100] == 600 and drive.active[0x3101] == 800
    assert drive.commits == 1
    assert c.read_input_registers(10, count=1, device_id=NODE).registers == [1]
    assert c.read_holding_registers(103, count=1, device_id=NODE).registers == [1]


def test_staged_parameter_discard_register_restores_the_active_values(drive):
    c = drive.client
    c.write_register(100, 1, device_id=NODE)
    c.write_register(2, 650, device_id=NODE)
    assert c.read_holding_registers(2, count=1, device_id=NODE).registers == [650]
    assert not c.write_register(102, 1, device_id=NODE).isError()
    assert c.read_holding_registers(2, count=1, device_id=NODE).registers == [500]
    assert drive.commits == 0


def test_controlword_register_walks_the_cia402_states(drive):
    c = drive.client
    for cw, sw in ((0x0006, 0x0221), (0x0007, 0x0223), (0x000F, 0x0227)):
        c.write_register(200, cw, device_id=NODE)
        assert c.read_input_registers(0, count=1, device_id=NODE).registers == [sw]


def test_fc23_writes_then_reads_in_one_request(drive):
    response = drive.client.readwrite_registers(read_address=0, read_count=4, write_address=2,
                                                values=[612], device_id=NODE)
    assert response.registers == [10, 100, 612, 750]
    assert drive.od.get(0x3100) == 612


# --- log window ---------------------------------------------------------------------------------
def _window(client, k: int = 6):
    response = client.read_input_registers(LOG_WINDOW_ADDRESS, count=1 + 20 * k, device_id=NODE)
    assert not response.isError(), response
    n = response.registers[0]
    data = b"".join(r.to_bytes(2, "big") for r in response.registers[1:1 + 20 * n])
    return n, data, response.registers


def test_log_window_returns_records_from_read_seq_byte_for_byte(drive):
    drive.append_records(15)
    drive.client.write_registers(300, [0, 2], device_id=NODE)
    n, data, regs = _window(drive.client)
    assert n == 6
    assert data == drive.log.read_bytes(2, 6)
    assert drive.read_seq == 8  # advanced by exactly what the reply carries


def test_log_window_reads_every_record_once_until_empty(drive):
    drive.append_records(15)
    drive.client.write_registers(300, [0, 0], device_id=NODE)
    got = b""
    counts = []
    while True:
        n, data, regs = _window(drive.client, k=4)
        counts.append(n)
        got += data
        if n == 0:
            break
    assert counts == [4, 4, 4, 3, 0]
    assert got == drive.log.read_bytes(0, 15)
    seqs = [int.from_bytes(got[i:i + 4], "little") for i in range(0, len(got), LOG_RECORD_SIZE)]
    assert seqs == list(range(15))


def test_log_window_short_reply_pads_with_zero_registers(drive):
    drive.append_records(1)
    n, data, regs = _window(drive.client, k=3)
    assert n == 1 and len(regs) == 61 and regs[21:] == [0] * 40


def test_log_window_respects_a_smaller_max_per_read(drive):
    drive.append_records(10)
    drive.client.write_register(302, 2, device_id=NODE)
    n, data, regs = _window(drive.client, k=6)
    assert n == 2 and data == drive.log.read_bytes(0, 2)


# --- exception codes ------------------------------------------------------------------------------
@pytest.mark.parametrize("call", [
    lambda c: c.read_coils(0, count=1, device_id=NODE),
    lambda c: c.read_discrete_inputs(0, count=1, device_id=NODE),
    lambda c: c.write_coil(0, True, device_id=NODE),
    lambda c: c.write_coils(0, [True, False], device_id=NODE),
    lambda c: c.diag_read_diagnostic_register(device_id=NODE),
    lambda c: c.report_device_id(device_id=NODE),
    lambda c: c.mask_write_register(address=2, and_mask=0xFFFF, or_mask=0, device_id=NODE),
])
def test_function_code_not_served_answers_exception_01(drive, call):
    assert code_of(call(drive.client)) == 1
    assert drive.od.get(0x3100) == 500


@pytest.mark.parametrize("call", [
    lambda c: c.read_holding_registers(50, count=1, device_id=NODE),        # unmapped
    lambda c: c.read_holding_registers(15, count=10, device_id=NODE),       # 21.. is a gap
    lambda c: c.read_holding_registers(204, count=1, device_id=NODE),       # second word only
    lambda c: c.read_holding_registers(203, count=1, device_id=NODE),       # first word only
    lambda c: c.read_holding_registers(101, count=1, device_id=NODE),       # write-only commit
    lambda c: c.read_input_registers(16, count=1, device_id=NODE),          # unmapped input
    lambda c: c.read_input_registers(LOG_WINDOW_ADDRESS, count=20, device_id=NODE),
    lambda c: c.read_input_registers(LOG_WINDOW_ADDRESS + 1, count=20, device_id=NODE),
    lambda c: c.read_input_registers(LOG_WINDOW_ADDRESS, count=125, device_id=NODE),
    lambda c: c.write_register(103, 5, device_id=NODE),                     # read-only counter
    lambda c: c.write_registers(400, [0, 1], device_id=NODE),               # read-only identity
    lambda c: c.write_register(203, 1, device_id=NODE),                     # half a 32-bit value
    lambda c: c.write_registers(204, [1, 2], device_id=NODE),               # cuts two values
    lambda c: c.write_register(60, 1, device_id=NODE),                      # unmapped
])
def test_bad_address_answers_exception_02(drive, call):
    assert code_of(call(drive.client)) == 2


@pytest.mark.parametrize("address, value", [
    (2, 30001),        # 0x3100 above its max 30000 (0x06090031)
    (2, 9),            # below its min 10 (0x06090032)
    (0, 21),           # stiffness 1..20
    (100, 2),          # stage mode 0..1
    (202, 300),        # UNSIGNED8 cannot hold 300
    (201, 200),        # INTEGER8 cannot hold 200 (0x00C8)
    (201, 0xFF00),     # -256 as a register
])
def test_value_out_of_range_answers_exception_03_and_keeps_the_value(drive, address, value):
    row = RegisterMap().at(Table.HOLDING, address)
    before = drive.od.get((row.index, row.subindex))
    assert code_of(drive.client.write_register(address, value, device_id=NODE)) == 3
    assert drive.od.get((row.index, row.subindex)) == before


def test_fc16_with_one_bad_value_stores_nothing(drive):
    assert code_of(drive.client.write_registers(2, [600, 40000], device_id=NODE)) == 3
    assert drive.od.get(0x3100) == 500 and drive.od.get(0x3101) == 750


def test_fc16_over_a_read_only_value_answers_02_before_any_range_check(drive):
    # 102 discard (wo, only 1 allowed) then 103 the read-only counter: 02 wins, nothing stored
    assert code_of(drive.client.write_registers(102, [5, 1], device_id=NODE)) == 2
    assert code_of(drive.client.write_registers(102, [1, 1], device_id=NODE)) == 2


def test_log_read_seq_outside_the_log_answers_exception_03(drive):
    drive.append_records(5)
    assert code_of(drive.client.write_registers(300, [0, 6], device_id=NODE)) == 3


def test_device_state_refusal_answers_exception_04(drive):
    def refuse(value):
        if value == 0x000F:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE_DEVICE_STATE, 0x6040, 0)
    drive.od.on_write(0x6040, refuse)
    assert code_of(drive.client.write_register(200, 0x000F, device_id=NODE)) == 4
    assert not drive.client.write_register(200, 0x0006, device_id=NODE).isError()


def test_log_window_over_overwritten_records_answers_exception_04():
    od = drive_like_od()
    fake = FakeDrive(od, log_capacity=10)
    with served(od, lock=fake.lock) as handle, client_for(handle) as client:
        fake.append_records(5)
        client.write_registers(300, [0, 1], device_id=NODE)
        fake.append_records(10)  # record 1 is overwritten now
        assert code_of(client.read_input_registers(LOG_WINDOW_ADDRESS, count=21,
                                                   device_id=NODE)) == 4


def test_hook_raising_an_unexpected_error_answers_exception_04(drive):
    def broken(value):
        raise RuntimeError("bug in a hook")
    drive.od.on_write((0x2E00, 6), broken)
    assert code_of(drive.client.write_register(211, 10, device_id=NODE)) == 4
    assert drive.handle.running
    assert drive.client.read_holding_registers(2, count=1, device_id=NODE).registers == [500]


def test_other_unit_id_answers_exception_0b(drive):
    assert code_of(drive.client.read_holding_registers(2, count=1, device_id=NODE + 1)) == 0x0B


@pytest.mark.parametrize("code, expected", [
    (0x06090030, 3), (0x06090031, 3), (0x06090032, 3), (0x06020000, 2), (0x06090011, 2),
    (0x06010002, 2), (0x06010001, 2), (0x08000020, 4), (0x08000021, 4), (0x08000022, 4),
    (0x08000000, 4), (0x12345678, 4),
])
def test_exception_for_abort_follows_the_documented_table(code, expected):
    assert exception_for_abort(code) == expected


# --- server life cycle --------------------------------------------------------------------------
def test_server_binds_loopback_by_default_and_reports_its_port():
    od = drive_like_od()
    with served(od) as handle:
        assert handle.host == "127.0.0.1" and handle.port > 0 and handle.unit_id == NODE


def test_second_server_on_a_used_port_raises_one_line_error():
    od = drive_like_od()
    with served(od) as handle:
        with pytest.raises(ModbusServerError) as info:
            start_modbus_server(od, NODE, "127.0.0.1", handle.port)
        assert str(handle.port) in str(info.value) and "\n" not in str(info.value)


def test_stop_closes_the_port_and_is_idempotent():
    od = drive_like_od()
    handle = start_modbus_server(od, NODE, "127.0.0.1", 0)
    handle.stop()
    handle.stop()
    assert not handle.running
    client = ModbusTcpClient("127.0.0.1", port=handle.port, timeout=0.5, retries=0)
    assert not client.connect()
    client.close()


def test_unit_id_outside_0_255_is_refused():
    with pytest.raises(ModbusServerError):
        start_modbus_server(drive_like_od(), 300, "127.0.0.1", 0)


# --- the register map documents -------------------------------------------------------------------
def test_docs_csv_equals_the_generated_register_map():
    assert (DOCS / "modbus_register_map.csv").read_text(encoding="utf-8") == register_map_csv()


def test_docs_modbus_page_holds_the_generated_register_table():
    assert register_map_markdown() in (DOCS / "modbus.md").read_text(encoding="utf-8")


def test_register_map_csv_has_one_line_per_row_plus_header():
    lines = register_map_csv().splitlines()
    assert len(lines) == len(REGISTER_MAP) + 1
    assert lines[1].startswith("holding,0,1,0x3003,0,UNSIGNED16,rw,")


def test_raw_fc3_request_gets_the_byte_exact_response(drive):
    # MBAP tid 0x0102, pid 0, length 6, unit 3 | FC 3, address 2, count 2
    reply = raw_request(drive.handle.port, bytes.fromhex("0102 0000 0006 03 03 0002 0002"))
    # 0x3100 = 500 (0x01F4), 0x3101 = 750 (0x02EE)
    assert reply == bytes.fromhex("0102 0000 0007 03 03 04 01F4 02EE")
