"""A drive-like object dictionary for the Modbus tests, and tests that the register map fits it.

``drive_like_od()`` builds, from ``drive_emulator.params.PARAMETERS`` and the object list of the
emulated drive (staging 0x3FFF, log 0x2F10, test run 0x2E00, identity 0x1018 and the CiA 402
objects), a dictionary with the same indices, types, access and ranges as the drive's.
``FakeDrive`` gives it the drive's documented behaviour in a few lines (staging held until
commit, a log read by sequence number, the CiA 402 state walk), so the Modbus server and link
can be tested without the full emulator. Other test modules import from here.
"""

from __future__ import annotations

import contextlib
import socket
import threading

from pymodbus.client import ModbusTcpClient

from drive_emulator.log import LOG_RECORD_SIZE, LogBuffer, LogRangeError
from drive_emulator.modbus_server import start_modbus_server
from drive_emulator.params import MAX_TORQUE_SPEC, PARAMETERS
from protocol.errors import SdoAbortCode, SdoAbortError
from protocol.od import Access, DataType, ObjectDictionary, OdEntry
from protocol.vendor_modbus import REGISTER_MAP, RegisterMap, Table

U8, I8, U16, I16, U32, I32 = (DataType.UNSIGNED8, DataType.INTEGER8, DataType.UNSIGNED16,
                              DataType.INTEGER16, DataType.UNSIGNED32, DataType.INTEGER32)
RO, RW, WO = Access.RO, Access.RW, Access.WO
NODE = 3


def _e(index, sub, name, dt, access, default, lo=None, hi=None):
    return OdEntry(index, sub, name, dt, access, default, lo, hi)


def drive_like_od(node_id: int = NODE) -> ObjectDictionary:
    od = ObjectDictionary()
    for spec in PARAMETERS + (MAX_TORQUE_SPEC,):
        od.add(_e(spec.index, 0, spec.name, U16, RW, spec.default_raw, spec.min_raw,
                  spec.max_raw))
    od.add_record(0x3FFF, "Parameter staging", [
        _e(0x3FFF, 1, "Stage mode", U8, RW, 0, 0, 1),
        _e(0x3FFF, 2, "Commit", U8, WO, 1, 1, 1),
        _e(0x3FFF, 3, "Discard", U8, WO, 1, 1, 1),
        _e(0x3FFF, 4, "Active parameter set", U16, RO, 0),
    ])
    od.add(_e(0x603F, 0, "Error code", U16, RO, 0))
    od.add(_e(0x6040, 0, "Controlword", U16, RW, 0))
    od.add(_e(0x6041, 0, "Statusword", U16, RO, 0x0240))
    od.add(_e(0x6060, 0, "Modes of operation", I8, RW, 0))
    od.add(_e(0x6061, 0, "Modes of operation display", I8, RO, 0))
    od.add(_e(0x6064, 0, "Position actual value", I32, RO, 0))
    od.add(_e(0x606C, 0, "Velocity actual value", I32, RO, 0))
    od.add(_e(0x6074, 0, "Torque demand", I16, RO, 0))
    od.add(_e(0x6077, 0, "Torque actual value", I16, RO, 0))
    od.add(_e(0x60F4, 0, "Following error actual value", I32, RO, 0))
    od.add_record(0x2E00, "Test run", [
        _e(0x2E00, 1, "Program", U8, RW, 1, 1, 3),
        _e(0x2E00, 2, "Stroke", U32, RW, 10000, 1),
        _e(0x2E00, 3, "Speed 1", U32, RW, 400, 1),
        _e(0x2E00, 4, "Speed 2", U32, RW, 600, 1),
        _e(0x2E00, 5, "Acceleration", U32, RW, 1600, 1),
        _e(0x2E00, 6, "Dwell", U16, RW, 500),
        _e(0x2E00, 7, "Step size", U32, RW, 100, 1),
    ])
    od.add_record(0x2F10, "Log", [
        _e(0x2F10, 1, "Log read seq", U32, RW, 0),
        _e(0x2F10, 2, "Log records", DataType.DOMAIN, RO, b""),
        _e(0x2F10, 3, "Newest seq", U32, RO, 0),
        _e(0x2F10, 4, "Oldest seq", U32, RO, 0),
        _e(0x2F10, 5, "Max records per read", U16, RW, 100, 1, 200),
        _e(0x2F10, 6, "Log period", U16, RW, 100, 1, 1000),
    ])
    od.add_record(0x1018, "Identity object", [
        _e(0x1018, 1, "Vendor-ID", U32, RO, 0x00000A5E),
        _e(0x1018, 2, "Product code", U32, RO, 0x00000400),
        _e(0x1018, 3, "Revision number", U32, RO, 0x00010000),
        _e(0x1018, 4, "Serial number", U32, RO, node_id),
    ])
    return od


PARAM_INDICES = tuple(spec.index for spec in PARAMETERS + (MAX_TORQUE_SPEC,))
# CiA 402 (controlword command -> statusword), the walk a master does
_CW_TO_SW = {0x0006: 0x0221, 0x0007: 0x0223, 0x000F: 0x0227, 0x0000: 0x0240}


class FakeDrive:
    """The emulated drive's documented dictionary behaviour, small.

    Staging: with 0x3FFF:1 = 1 parameter writes are held (reads show them), commit makes them
    active and counts a parameter set, discard (or staging off) restores the active values.
    Log: 0x2F10:2 returns up to 0x2F10:5 records from 0x2F10:1 and advances it; setting
    0x2F10:1 outside the log aborts 0x06090032/31; overwritten records abort 0x08000020.
    ``lock`` is the device lock its hooks run under (pass it to start_modbus_server).
    """

    def __init__(self, od: ObjectDictionary, log_capacity: int = 1000) -> None:
        self.od = od
        self.log = LogBuffer(log_capacity)
        self.lock = threading.RLock()
        self.active = {i: od.get(i) for i in PARAM_INDICES}
        self.staging = False
        self.counter = 0
        self.read_seq = 0
        self.commits = 0
        od.on_read((0x3FFF, 4), lambda: self.counter & 0xFFFF)
        od.on_read((0x2F10, 1), lambda: self.read_seq)
        od.on_read((0x2F10, 2), self._records)
        od.on_read((0x2F10, 3), lambda: self.log.newest_seq & 0xFFFFFFFF)
        od.on_read((0x2F10, 4), lambda: self.log.oldest_seq & 0xFFFFFFFF)
        od.on_write((0x2F10, 1), self._set_read_seq)
        od.on_write((0x3FFF, 1), self._stage_mode)
        od.on_write((0x3FFF, 2), self._commit)
        od.on_write((0x3FFF, 3), lambda v: self._discard())
        od.on_write(0x6040, self._controlword)
        for index in PARAM_INDICES:
            od.on_write(index, lambda v, i=index: self._param(i, v))

    # -- staging ------------------------------------------------------------------------
    def _param(self, index: int, value: int) -> None:
        with self.lock:
            if not self.staging:
                self.active[index] = value
                self.counter += 1

    def _stage_mode(self, value: int) -> None:
        with self.lock:
            if not value:
                self._discard()
            self.staging = bool(value)

    def _commit(self, value: int) -> None:
        with self.lock:
            self.active = {i: self.od.get(i) for i in PARAM_INDICES}
            self.counter += 1
            self.commits += 1

    def _discard(self) -> None:
        with self.lock:
            for index, value in self.active.items():
                self.od.set(index, value)

    # -- log ------------------------------------------------------------------------------
    def append_records(self, n: int) -> None:
        with self.lock:
            for _ in range(n):
                k = self.log.newest_seq + 1
                self.log.append(100 * k, 0.5 * k, 0.25 * k, -1.5 * k, 2.0 * k, 0.125 * k,
                                -0.75 * k, 0.001 * k, 0x0627, self.counter)

    def _set_read_seq(self, value: int) -> None:
        with self.lock:
            oldest = max(0, self.log.oldest_seq)
            if value < oldest:
                raise SdoAbortError(SdoAbortCode.VALUE_TOO_LOW, 0x2F10, 1)
            if value > self.log.newest_seq + 1:
                raise SdoAbortError(SdoAbortCode.VALUE_TOO_HIGH, 0x2F10, 1)
            self.read_seq = value

    def _records(self) -> bytes:
        with self.lock:
            try:
                data = self.log.read_bytes(self.read_seq, self.od.get((0x2F10, 5)))
            except LogRangeError as exc:
                raise SdoAbortError(SdoAbortCode.CANNOT_STORE, 0x2F10, 2, str(exc)) from None
            self.read_seq += len(data) // LOG_RECORD_SIZE
            return data

    # -- CiA 402 --------------------------------------------------------------------------
    def _controlword(self, cw: int) -> None:
        with self.lock:
            if cw & 0x0080:
                self.od.set(0x6041, 0x0240)
            elif cw in _CW_TO_SW:
                self.od.set(0x6041, _CW_TO_SW[cw])


@contextlib.contextmanager
def served(od: ObjectDictionary, unit_id: int = NODE, lock=None):
    """A Modbus server on a free loopback port for ``od``; yields the handle."""
    handle = start_modbus_server(od, unit_id, "127.0.0.1", 0, lock=lock)
    try:
        yield handle
    finally:
        handle.stop()


@contextlib.contextmanager
def client_for(handle, timeout_s: float = 2.0):
    client = ModbusTcpClient("127.0.0.1", port=handle.port, timeout=timeout_s, retries=0)
    assert client.connect()
    try:
        yield client
    finally:
        client.close()


def raw_request(port: int, frame: bytes, timeout_s: float = 2.0) -> bytes:
    """Send one frame on a fresh connection and return what comes back (up to 260 bytes)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as s:
        s.sendall(frame)
        return s.recv(260)


# --- tests of the map against this dictionary ------------------------------------------------
_ACCESS = {"ro": (Access.RO, Access.CONST), "rw": (Access.RW,), "wo": (Access.WO,)}


def check_map_fits(od: ObjectDictionary) -> None:
    """Every row names an entry of ``od`` with the row's type and access."""
    for row in REGISTER_MAP:
        entry = od.entry((row.index, row.subindex))
        assert entry.data_type is row.data_type, row.name
        assert entry.access in _ACCESS[row.access], row.name


def test_register_map_rows_match_the_drive_like_dictionary_types_and_access():
    check_map_fits(drive_like_od())


def test_register_map_lists_every_tuning_parameter_as_one_rw_holding_register():
    regmap = RegisterMap()
    for spec in PARAMETERS + (MAX_TORQUE_SPEC,):
        row = regmap.find(Table.HOLDING, spec.index, 0)
        assert row is not None and row.words == 1 and row.access == "rw", spec.name


def test_register_map_parameters_are_one_contiguous_block_from_address_0():
    addresses = [RegisterMap().find(Table.HOLDING, s.index, 0).address
                 for s in PARAMETERS + (MAX_TORQUE_SPEC,)]
    assert sorted(addresses) == list(range(len(PARAMETERS) + 1))
    # the notch filters (issue 13) follow 0x6072 (address 14): the addresses a Modbus client
    # knew before them stay where they were
    old = [s for s in PARAMETERS if not 0x3201 <= s.index <= 0x3206] + [MAX_TORQUE_SPEC]
    assert [RegisterMap().find(Table.HOLDING, s.index, 0).address for s in old] == \
        list(range(15))


def test_fake_drive_discard_restores_the_active_parameter():
    od = drive_like_od()
    drive = FakeDrive(od)
    od.write_raw(0x3FFF, 1, b"\x01")
    od.write_raw(0x3100, 0, (700).to_bytes(2, "little"))
    assert od.get(0x3100) == 700
    od.write_raw(0x3FFF, 3, b"\x01")
    assert od.get(0x3100) == 500 and drive.counter == 0
