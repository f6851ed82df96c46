"""DriveLink over Modbus TCP (pymodbus's client): the same tuning session, a second way in.

Register addresses come from ``protocol.vendor_modbus`` (the drive's documented map), looked
up by the objects the drive profile names, so a profile change (another index) follows here as
it does over CANopen. What the session needs, over registers:

- parameters: one holding register each, read and written as the profile's raw values;
- transactional apply: stage mode (1) -> the parameter writes -> commit -> stage mode (0), read
  back; a refused write -> discard, stage mode 0, ApplyError (the drive keeps its active set);
- the log, losslessly by sequence number: write the read position once, then read the log
  window (up to 6 records per request) until the wanted count or an empty reply;
- CiA 402: controlword 0x6040, modes of operation 0x6060, test-run program 0x2E00:1, the
  statusword from the input registers;
- liveness: a cheap register read (the statusword); no answer -> DriveLost;
- the drive's communication watchdog (holding register WATCHDOG_ADDRESS, ms, 0 = off): Modbus
  has no heartbeat, so a session arms it and the drive stops the axis when the requests stop.

Modbus has no SYNC and no heartbeat: ``advance()`` sleeps, in slices of at most
ADVANCE_SLICE_S (and of at most 1/WATCHDOG_FEEDS of the watchdog timeout this link armed),
each ended by a statusword read that keeps the watchdog fed, which suits a
drive in realtime timing. A drive in sync (lockstep) timing cannot be advanced over Modbus, so ``lockstep=True``
is refused. There is no NMT either: the drive's CiA 402 machine is walked with the controlword
alone (the emulator accepts it in PRE-OPERATIONAL, as it does for SDO).
"""

from __future__ import annotations

import threading
import time

import numpy as np
from pymodbus.client import ModbusTcpClient
from pymodbus.exceptions import ModbusException

from protocol.vendor import LOG_EMPTY_SEQ, decode_records
from protocol.vendor_modbus import (LOG_RECORD_WORDS, LOG_WINDOW_ADDRESS, LOG_WINDOW_RECORDS,
                                    WATCHDOG_ADDRESS, RegisterDef, RegisterMap, Table,
                                    bytes_from_registers, registers_from_value,
                                    value_from_registers)
from tools import interrupt
from tools.links.base import ApplyError, DriveLink, DriveLost, Identity, LinkError, LogOverrun
from tools.profiles.profile import DriveProfile, ParamMap

_EMPTY_LOG = LOG_EMPTY_SEQ  # newest/oldest seq of an empty log (0x2F10:03/04)
ADVANCE_SLICE_S = 0.25      # longest wall time advance() goes without a request [s]
# requests advance() makes at least per watchdog timeout when the link armed one: a slice is
# at most a quarter of the timeout, so a request may come three slices late before the drive
# stops the axis (a margin in proportion to the timeout, not a fixed time a busy machine eats)
WATCHDOG_FEEDS = 4

_EXCEPTION_NAMES = {
    1: "illegal function", 2: "illegal data address", 3: "illegal data value",
    4: "server device failure", 6: "server busy", 0x0A: "gateway path unavailable",
    0x0B: "gateway target failed to respond",
}


class RegisterRefused(LinkError):
    """The drive answered a register request with a Modbus exception (``exception_code``)."""

    def __init__(self, message: str, exception_code: int) -> None:
        super().__init__(message)
        self.exception_code = exception_code


class ModbusLink(DriveLink):
    """A drive reached over Modbus TCP at ``host:port`` as unit ``unit_id``."""

    def __init__(
        self,
        host: str,
        port: int,
        unit_id: int,
        profile: DriveProfile,
        *,
        timeout_s: float = 1.0,
        retries: int = 1,
        lockstep: bool = False,
        regmap: RegisterMap | None = None,
    ) -> None:
        self.description = f"unit {unit_id} at {host}:{port} (Modbus TCP)"
        if lockstep:
            raise LinkError(
                f"{self.description}: Modbus has no SYNC, so a lockstep (sync timing) drive "
                f"cannot be advanced over Modbus; run the drive in realtime timing")
        if not 0 <= unit_id <= 255:
            raise LinkError(f"Modbus unit id must be 0..255 (got {unit_id})")
        self.host, self.port, self.unit_id = host, int(port), int(unit_id)
        self.profile = profile
        self.map = regmap if regmap is not None else RegisterMap()
        self._client = ModbusTcpClient(host, port=int(port), timeout=timeout_s, retries=retries)
        self._lock = threading.Lock()  # the pymodbus client serves one request at a time
        self._closed = False
        self._watchdog_ms = 0          # the timeout this link armed (0: off)
        self._resolve()

    # -- the profile's objects as registers --------------------------------------------------
    def _row(self, table: Table, index: int, sub: int, what: str) -> RegisterDef:
        row = self.map.find(table, index, sub)
        if row is None:
            raise LinkError(
                f"{self.description}: the Modbus register map has no {table.value} register "
                f"for {what} (object 0x{index:04X}:{sub}) named by profile {self.profile.path}")
        return row

    def _resolve(self) -> None:
        H, IR = Table.HOLDING, Table.INPUT
        self._params: dict[str, RegisterDef] = {}
        for name, pm in self.profile.params.items():
            row = self._row(H, pm.index, pm.subindex, f"parameter {name}")
            if row.data_type.name != pm.type:
                raise LinkError(
                    f"{self.description}: parameter {name} is {row.data_type.name} on the "
                    f"drive but {pm.type} in profile {self.profile.path}")
            self._params[name] = row
        st, lg, tr = self.profile.staging, self.profile.log, self.profile.test_run
        self._stage = self._row(H, st["index"], st["stage_subindex"], "stage mode")
        self._commit = self._row(H, st["index"], st["commit_subindex"], "commit")
        self._discard = self._row(H, st["index"], st["discard_subindex"], "discard")
        self._counter = self._row(IR, st["index"], st["counter_subindex"], "parameter-set counter")
        self._read_seq = self._row(H, lg["index"], lg["read_seq_subindex"], "log read seq")
        self._max_per_read = self._row(H, lg["index"], lg["max_per_read_subindex"],
                                       "log max per read")
        self._newest = self._row(IR, lg["index"], lg["newest_subindex"], "log newest seq")
        self._oldest = self._row(IR, lg["index"], lg["oldest_subindex"], "log oldest seq")
        self._window = self._row(IR, lg["index"], lg["records_subindex"], "log records")
        if self._window.address != LOG_WINDOW_ADDRESS:
            raise LinkError(f"{self.description}: log window at an unexpected address")
        self._program = self._row(H, tr["index"], tr["program_subindex"], "test-run program")
        self._mode = self._row(H, 0x6060, 0, "modes of operation")
        self._controlword = self._row(H, 0x6040, 0, "controlword")
        self._statusword = self._row(IR, 0x6041, 0, "statusword")
        self._identity = [self._row(H, 0x1018, sub, "identity") for sub in (1, 2, 3, 4)]

    # -- register I/O ------------------------------------------------------------------------
    def _call(self, what: str, fn):
        with self._lock:
            if self._closed:
                raise LinkError(f"{self.description}: the link is closed")
            try:
                response = fn()
            except ModbusException as exc:
                raise DriveLost(f"no answer from {self.description} ({what}: {exc})") from None
        if response.isError():
            code = int(getattr(response, "exception_code", 0))
            raise RegisterRefused(
                f"{self.description} refused {what}: exception {code:02X} "
                f"({_EXCEPTION_NAMES.get(code, 'unknown')})", code)
        return response

    def _read_regs(self, table: Table, address: int, count: int, what: str) -> list[int]:
        read = (self._client.read_holding_registers if table is Table.HOLDING
                else self._client.read_input_registers)
        response = self._call(what, lambda: read(address, count=count, device_id=self.unit_id))
        regs = list(response.registers)
        if len(regs) != count:
            raise LinkError(f"{self.description}: {what} returned {len(regs)} registers, "
                            f"expected {count}")
        return regs

    def _read(self, row: RegisterDef) -> int:
        what = f"reading {row.name} ({row.table.value} register {row.address})"
        return value_from_registers(row, self._read_regs(row.table, row.address, row.words,
                                                         what))

    def _write(self, row: RegisterDef, value: int) -> None:
        regs = registers_from_value(row, value)
        what = f"writing {value} to {row.name} (holding register {row.address})"
        if row.words == 1:
            self._call(what, lambda: self._client.write_register(
                row.address, regs[0], device_id=self.unit_id))
        else:
            self._call(what, lambda: self._client.write_registers(
                row.address, regs, device_id=self.unit_id))

    # -- connection --------------------------------------------------------------------------
    def connect(self) -> Identity:
        """Open the TCP connection and read the drive's identity. Raises LinkError."""
        with self._lock:
            ok = self._client.connect()
        if not ok:
            raise LinkError(
                f"cannot connect to {self.description}: check that the drive (or "
                f"`servotune emulate --modbus {self.host}:{self.port}`) is running there")
        try:
            return self.identify()
        except DriveLost:
            raise LinkError(f"no answer from {self.description}: check the unit id") from None

    def identify(self) -> Identity:
        vendor, product, revision, serial = (self._read(row) for row in self._identity)
        return Identity(vendor, product, revision, serial, "")

    def check_alive(self) -> None:
        self._read(self._statusword)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._client.close()

    # -- parameters --------------------------------------------------------------------------
    def read_raw(self, pm: ParamMap) -> int:
        row = self._params.get(pm.name)
        if row is None or (row.index, row.subindex) != (pm.index, pm.subindex):
            row = self._row(Table.HOLDING, pm.index, pm.subindex, f"parameter {pm.name}")
        return self._read(row)

    def param_set_counter(self) -> int:
        return self._read(self._counter)

    def apply_raw(self, values: dict[str, int]) -> int:
        try:
            rows = [(self._params[name], int(raw)) for name, raw in values.items()]
        except KeyError as exc:
            raise ApplyError(f"{self.description}: unknown parameter {exc.args[0]!r}") from None
        try:
            self._write(self._stage, 1)
            for row, raw in rows:
                self._write(row, raw)
            self._write(self._commit, 1)
            self._write(self._stage, 0)
        except RegisterRefused as exc:
            try:
                self._write(self._discard, 1)
                self._write(self._stage, 0)
            except LinkError:
                pass
            raise ApplyError(str(exc)) from None
        for row, raw in rows:
            got = self._read(row)
            if got != raw:
                raise ApplyError(f"{self.description}: read-back of {row.name} gave {got}, "
                                 f"wrote {raw}")
        return self.param_set_counter()

    # -- log ---------------------------------------------------------------------------------
    def set_log_chunk(self, count: int) -> None:
        """Records per SDO DOMAIN read (0x2F10:5); a Modbus window read carries at most 6."""
        self._write(self._max_per_read, count)

    def log_bounds(self) -> tuple[int, int]:
        """(oldest, newest); an empty log (the drive shows 0xFFFFFFFF) gives (0, -1)."""
        regs = self._read_regs(Table.INPUT, self._newest.address, 4, "reading the log bounds")
        newest = (regs[0] << 16) | regs[1]
        oldest = (regs[2] << 16) | regs[3]
        if _EMPTY_LOG in (newest, oldest):
            return 0, -1
        return oldest, newest

    def newest_seq(self) -> int:
        """The newest record's sequence number, -1 while the log is empty."""
        newest = self._read(self._newest)
        return -1 if newest == _EMPTY_LOG else newest

    def read_log(self, from_seq: int, max_count: int) -> np.ndarray:
        """Up to ``max_count`` records from ``from_seq``: one position write, then window reads
        until ``max_count`` records or an empty reply."""
        try:
            self._write(self._read_seq, int(from_seq))
        except RegisterRefused as exc:
            if exc.exception_code == 0x03:          # below the oldest record held
                raise LogOverrun(f"{self.description}: log record {from_seq} was overwritten "
                                 "before it was read") from None
            raise
        chunks: list[bytes] = []
        remaining = int(max_count)
        while remaining > 0:
            k = min(LOG_WINDOW_RECORDS, remaining)
            try:
                regs = self._read_regs(Table.INPUT, LOG_WINDOW_ADDRESS,
                                       1 + k * LOG_RECORD_WORDS, "reading the log window")
            except RegisterRefused as exc:
                if exc.exception_code == 0x04:      # the read position was overwritten
                    raise LogOverrun(f"{self.description}: log records were overwritten "
                                     "before they were read") from None
                raise
            n = regs[0]
            if n == 0:
                break
            if n > k:
                raise LinkError(f"{self.description}: the log window claims {n} records in a "
                                f"{k}-record read")
            chunks.append(bytes_from_registers(regs[1:1 + n * LOG_RECORD_WORDS]))
            remaining -= n
        return decode_records(b"".join(chunks))

    # -- CiA 402 -----------------------------------------------------------------------------
    def statusword(self) -> int:
        return self._read(self._statusword)

    def write_controlword(self, value: int) -> None:
        self._write(self._controlword, value)

    def start_program(self, program: str) -> None:
        tr = self.profile.test_run
        self._write(self._program, self.program_number(program))
        self._write(self._mode, int(tr["mode_of_operation"]))

    # -- the communication watchdog ----------------------------------------------------------
    def set_watchdog_ms(self, timeout_ms: int) -> None:
        """Arm (1..65535 ms) or clear (0) the drive's Modbus communication watchdog."""
        self._call(f"writing {timeout_ms} to the watchdog (holding register {WATCHDOG_ADDRESS})",
                   lambda: self._client.write_register(WATCHDOG_ADDRESS, int(timeout_ms),
                                                       device_id=self.unit_id))
        self._watchdog_ms = int(timeout_ms)

    def read_watchdog_ms(self) -> int:
        return self._read_regs(Table.HOLDING, WATCHDOG_ADDRESS, 1, "reading the watchdog")[0]

    # -- time --------------------------------------------------------------------------------
    def advance(self, seconds: float) -> None:
        """Sleep (the drive runs on its own clock) in slices of at most ADVANCE_SLICE_S and of at
        most 1/WATCHDOG_FEEDS of the watchdog timeout armed through this link, each ended by a
        statusword read: the drive still answers, and its watchdog is fed."""
        end = time.monotonic() + max(0.0, seconds)
        slice_s = ADVANCE_SLICE_S
        if self._watchdog_ms:
            slice_s = min(slice_s, self._watchdog_ms / 1000.0 / WATCHDOG_FEEDS)
        while True:
            interrupt.sleep(min(slice_s, max(0.0, end - time.monotonic())))
            self.check_alive()
            if time.monotonic() >= end:
                return
