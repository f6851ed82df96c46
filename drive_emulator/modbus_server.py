"""Modbus TCP access to the emulated drive: the drive's own ObjectDictionary behind a register map.

``start_modbus_server(od, unit_id)`` serves ``od`` (the drive's dictionary itself, never a
copy) on 127.0.0.1:5020 by default, in a background thread with its own asyncio loop, with
pymodbus. Every register read is one ``ObjectDictionary.read_raw`` and every value written one
``write_raw``, so Modbus writes are validated exactly like SDO downloads (access, range, the
device's write hooks) and a 32-bit value is never torn: it is encoded and stored whole under the
dictionary's lock, whichever side writes.

Function codes: 3 (read holding), 4 (read input), 6 (write one register), 16 (write several),
23 (write then read). Any other function code is answered with exception 01.

Communication watchdog: holding register ``WATCHDOG_ADDRESS`` (500) holds a timeout in ms, 0 =
off (the power-on value). Modbus has no heartbeat, so this is how the drive notices a master
that died: when no request came within the timeout, ``on_watchdog`` runs once (for a
``DriveEmulator``: ``communication_lost``, the fault reaction of a heartbeat loss); the next
request re-arms it. The register is read and written alone (one register; anything else 02).
The silence is counted in watched time: a stall of the server's own thread (a busy machine)
does not count against the master, whose requests wait unread in the socket meanwhile
(``CommWatchdog``).

Exception codes (SDO abort -> Modbus exception, the table ``ABORT_TO_EXCEPTION``):

==========================================  ==============================================
cause                                       exception
==========================================  ==============================================
function code not served                    01 illegal function
unmapped register, a range that cuts a      02 illegal data address
32-bit value, unknown object (0x06020000,
0x06090011), write to a read-only object
(0x06010002), read of a write-only one
(0x06010001)
value out of range (0x06090030/31/32),      03 illegal data value
too big for the type, malformed request,
length (0x0607001x), 0x06040043
device state refusals (0x0800002x),         04 server device failure
general/hardware errors, anything else
unit id other than the drive's              0B gateway target failed to respond
==========================================  ==============================================

A write of several values (FC 16) checks every value's type and declared range first (03 before
anything is stored), then writes them in address order through ``write_raw`` and stops at the
first refusal by the device (a write hook); the values before it stay written. Use the staging
registers for an all-or-nothing parameter set.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Sequence
from contextlib import AbstractContextManager, nullcontext

from pymodbus.constants import ExcCodes
from pymodbus.datastore import ModbusServerContext
from pymodbus.exceptions import NoSuchIdException
from pymodbus.pdu import DecodePDU, ExceptionResponse, ModbusPDU
from pymodbus.pdu.register_message import (WriteSingleRegisterRequest,
                                           WriteSingleRegisterResponse)
from pymodbus.server import ModbusTcpServer

from protocol.errors import SdoAbortCode, SdoAbortError
from protocol.od import ObjectDictionary
from protocol.vendor import LOG_RECORD_SIZE
from protocol.vendor_modbus import (LOG_RECORD_WORDS, LOG_WINDOW_RECORDS, WATCHDOG_ADDRESS,
                                    MapValueError, RegisterDef, RegisterMap, Table,
                                    registers_from_bytes, registers_from_value,
                                    value_from_registers)

from drive_emulator.errors import EmulatorError

# pymodbus logs every refused frame at error level; without a handler configured by the
# application those lines would reach stderr through logging's last resort.
logging.getLogger("pymodbus").addHandler(logging.NullHandler())

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 5020
SERVED_FUNCTION_CODES = (3, 4, 6, 16, 23)


class ModbusServerError(EmulatorError):
    """Root of this module's exceptions; the message is one line a user can act on."""


class ModbusAddressError(ModbusServerError, ValueError):
    """A HOST:PORT text that cannot be used."""


class RegisterAccessError(ModbusServerError):
    """A register request the drive refuses; ``exception_code`` is the Modbus exception."""

    def __init__(self, exception_code: int, message: str) -> None:
        super().__init__(message)
        self.exception_code = int(exception_code)


# --- SDO abort code -> Modbus exception code (see the module docstring) ---------------------
ABORT_TO_EXCEPTION: dict[int, ExcCodes] = {
    SdoAbortCode.NO_OBJECT: ExcCodes.ILLEGAL_ADDRESS,             # 0x06020000
    SdoAbortCode.NO_SUBINDEX: ExcCodes.ILLEGAL_ADDRESS,           # 0x06090011
    SdoAbortCode.WRITE_READ_ONLY: ExcCodes.ILLEGAL_ADDRESS,       # 0x06010002
    SdoAbortCode.READ_WRITE_ONLY: ExcCodes.ILLEGAL_ADDRESS,       # 0x06010001
    SdoAbortCode.UNSUPPORTED_ACCESS: ExcCodes.ILLEGAL_ADDRESS,    # 0x06010000
    SdoAbortCode.VALUE_RANGE: ExcCodes.ILLEGAL_VALUE,             # 0x06090030
    SdoAbortCode.VALUE_TOO_HIGH: ExcCodes.ILLEGAL_VALUE,          # 0x06090031
    SdoAbortCode.VALUE_TOO_LOW: ExcCodes.ILLEGAL_VALUE,           # 0x06090032
    SdoAbortCode.LENGTH_MISMATCH: ExcCodes.ILLEGAL_VALUE,         # 0x06070010
    SdoAbortCode.LENGTH_TOO_HIGH: ExcCodes.ILLEGAL_VALUE,         # 0x06070012
    SdoAbortCode.LENGTH_TOO_LOW: ExcCodes.ILLEGAL_VALUE,          # 0x06070013
    SdoAbortCode.PARAMETER_INCOMPATIBLE: ExcCodes.ILLEGAL_VALUE,  # 0x06040043
    SdoAbortCode.CANNOT_STORE: ExcCodes.DEVICE_FAILURE,           # 0x08000020
    SdoAbortCode.CANNOT_STORE_LOCAL_CONTROL: ExcCodes.DEVICE_FAILURE,  # 0x08000021
    SdoAbortCode.CANNOT_STORE_DEVICE_STATE: ExcCodes.DEVICE_FAILURE,   # 0x08000022
    SdoAbortCode.GENERAL: ExcCodes.DEVICE_FAILURE,                # 0x08000000
    SdoAbortCode.HARDWARE_ERROR: ExcCodes.DEVICE_FAILURE,         # 0x06060000
}


def exception_for_abort(code: int) -> ExcCodes:
    """The Modbus exception answering an SDO abort code (04 for codes outside the table)."""
    return ABORT_TO_EXCEPTION.get(int(code), ExcCodes.DEVICE_FAILURE)


def parse_modbus_address(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` -> (host, port); ``":PORT"`` or ``"PORT"`` -> loopback. ``[::1]:5020``
    for IPv6. Port 0 means any free port. Bad text -> ModbusAddressError (one line)."""
    s = text.strip()
    host = DEFAULT_HOST
    if s.startswith("["):
        close = s.find("]")
        if close < 0 or not s[close + 1:].startswith(":"):
            raise ModbusAddressError(f"--modbus {text!r}: write [IPv6]:PORT, e.g. [::1]:5020")
        host, port_text = s[1:close], s[close + 2:]
    elif ":" in s:
        h, _, port_text = s.rpartition(":")
        host = h or DEFAULT_HOST
    else:
        port_text = s
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ModbusAddressError(
            f"--modbus {text!r}: the port must be a number 0..65535, e.g. 127.0.0.1:5020")
    return host, int(port_text)


# --- the communication watchdog ------------------------------------------------------------------
class CommWatchdog:
    """No request within ``timeout_ms`` (0 = off) -> ``on_expiry()`` once, until the next one.

    ``poll(now)`` is called every ``POLL_S``. The silence is counted in watched time: when a
    poll comes late (this process or its server thread did not run, on a busy machine), the
    time beyond one poll period is not counted (a poll up to one period late is jitter), because requests the master sent meanwhile
    still wait in the socket, unread, and the poll would otherwise blame the master for the
    server's own stall. A drive's firmware watchdog does not stall; a master that is really
    gone stays silent through timely polls and the watchdog fires after ``timeout_ms`` of them
    (later by the stalls, never earlier)."""

    POLL_S = 0.01   # the period the server polls at [s]

    def __init__(self, on_expiry=None) -> None:
        self.timeout_ms = 0
        self.on_expiry = on_expiry
        self.expiries = 0            # how often it fired (diagnosis and tests)
        self.stalled_s = 0.0         # the time not counted, summed (diagnosis and tests)
        self._last = time.monotonic()
        self._polled: float | None = None
        self._expired = False

    def feed(self) -> None:
        """A request came (any request, also one answered with an exception)."""
        self._last = time.monotonic()
        self._expired = False

    def poll(self, now: float) -> None:
        if self._polled is not None and now - self._polled > 2 * self.POLL_S:
            blind = now - self._polled - self.POLL_S   # late: the server did not run
            self._last = min(now, self._last + blind)
            self.stalled_s += blind
        self._polled = now
        if (self.timeout_ms and not self._expired
                and now - self._last > self.timeout_ms / 1000.0):
            self._expired = True
            self.expiries += 1
            if self.on_expiry is not None:
                self.on_expiry()


# --- the register view of an ObjectDictionary (no pymodbus in here) --------------------------
class DriveRegisters:
    """Reads and writes registers of ``REGISTER_MAP`` as reads and writes of ``od``.

    Every refusal raises :class:`RegisterAccessError` with the Modbus exception code.
    """

    def __init__(self, od: ObjectDictionary, regmap: RegisterMap | None = None,
                 lock: "AbstractContextManager | None" = None) -> None:
        self.od = od
        self.map = regmap if regmap is not None else RegisterMap()
        self._lock = lock if lock is not None else nullcontext()
        self.watchdog = CommWatchdog()

    def _span(self, table: Table, address: int, count: int) -> list[RegisterDef]:
        rows = self.map.span(table, address, count)
        if rows is None:
            raise RegisterAccessError(
                ExcCodes.ILLEGAL_ADDRESS,
                f"{table.value} registers {address}..{address + count - 1} are not whole "
                f"mapped values")
        return rows

    def read(self, table: Table, address: int, count: int) -> list[int]:
        """``count`` registers from ``address`` (whole values only)."""
        self.watchdog.feed()
        with self._lock:
            if table is Table.HOLDING and address == WATCHDOG_ADDRESS:
                self._watchdog_span(count)
                return [self.watchdog.timeout_ms]
            return self._read(table, address, count)

    def write(self, address: int, registers: Sequence[int]) -> None:
        """Write holding registers from ``address`` (whole values, address order)."""
        self.watchdog.feed()
        with self._lock:
            if address == WATCHDOG_ADDRESS:
                self._watchdog_span(len(registers))
                self.watchdog.timeout_ms = int(registers[0]) & 0xFFFF
                return
            self._write(address, registers)

    @staticmethod
    def _watchdog_span(count: int) -> None:
        if count != 1:
            raise RegisterAccessError(ExcCodes.ILLEGAL_ADDRESS,
                                      f"the watchdog register {WATCHDOG_ADDRESS} is one register")

    def _read(self, table: Table, address: int, count: int) -> list[int]:
        if count < 1:
            raise RegisterAccessError(ExcCodes.ILLEGAL_VALUE, "read count must be >= 1")
        first = self.map.at(table, address)
        if first is not None and first.is_log_window:
            return self._read_log_window(first, address, count)
        out: list[int] = []
        for row in self._span(table, address, count):
            if row.is_log_window:  # the window must start the request
                raise RegisterAccessError(ExcCodes.ILLEGAL_ADDRESS,
                                          "a log-window read must start at the window")
            out.extend(registers_from_value(row, self._read_value(row)))
        return out

    def _write(self, address: int, registers: Sequence[int]) -> None:
        # Checked in the order Modbus defines (address before value, both before execution),
        # for every value of the request before anything is stored.
        rows = self._span(Table.HOLDING, address, len(registers))
        entries = [self._call(row, lambda: self.od.check_writable(row.index, row.subindex))
                   for row in rows]
        pending: list[tuple[RegisterDef, bytes]] = []
        pos = 0
        for row, entry in zip(rows, entries):
            words = list(registers[pos:pos + row.words])
            pos += row.words
            try:
                value = value_from_registers(row, words)
            except MapValueError as exc:
                raise RegisterAccessError(ExcCodes.ILLEGAL_VALUE, str(exc)) from None
            if ((entry.min is not None and value < entry.min)
                    or (entry.max is not None and value > entry.max)
                    or (entry.allowed and value not in entry.allowed)):
                raise RegisterAccessError(ExcCodes.ILLEGAL_VALUE,
                                          f"{row.name}: {value} outside {entry.min}..{entry.max}")
            pending.append((row, value.to_bytes(_byte_size(row), "little", signed=value < 0)))
        # write_raw validates again and runs the device's hooks, exactly as for SDO
        for row, data in pending:
            self._call(row, lambda: self.od.write_raw(row.index, row.subindex, data))

    # -- helpers -------------------------------------------------------------------------
    def _call(self, row: RegisterDef, fn):
        try:
            return fn()
        except SdoAbortError as exc:
            raise RegisterAccessError(
                exception_for_abort(exc.code),
                f"{row.name} (0x{row.index:04X}:{row.subindex}): abort 0x{exc.code:08X} "
                f"{exc.meaning}") from None

    def _read_value(self, row: RegisterDef) -> int:
        data = self._call(row, lambda: self.od.read_raw(row.index, row.subindex))
        if len(data) != _byte_size(row):
            raise RegisterAccessError(
                ExcCodes.DEVICE_FAILURE,
                f"{row.name}: the dictionary holds {len(data)} bytes, the map says "
                f"{row.data_type.name}")
        return int.from_bytes(data, "little", signed=row.data_type.name.startswith("INTEGER"))

    def _read_log_window(self, row: RegisterDef, address: int, count: int) -> list[int]:
        k, rest = divmod(count - 1, LOG_RECORD_WORDS)
        if address != row.address or rest or not 1 <= k <= LOG_WINDOW_RECORDS:
            raise RegisterAccessError(
                ExcCodes.ILLEGAL_ADDRESS,
                f"the log window is read from register {row.address} with 1 + 20 k registers, "
                f"k = 1..{LOG_WINDOW_RECORDS}")
        seq_row = (row.index, 1)
        data = self._call(row, lambda: self.od.read_raw(row.index, row.subindex))
        n = min(k, len(data) // LOG_RECORD_SIZE)
        if n:
            # The read position is shared with SDO: set it to just after what this reply
            # carries (the DOMAIN read may have advanced it by more than a window holds).
            start = int.from_bytes(data[0:4], "little")
            after = (start + n) & 0xFFFFFFFF
            if self.od.get(seq_row) != after:
                self._call(row, lambda: self.od.write_raw(*seq_row, after.to_bytes(4, "little")))
        regs = [n] + registers_from_bytes(data[:n * LOG_RECORD_SIZE])
        return regs + [0] * (count - len(regs))


def _byte_size(row: RegisterDef) -> int:
    return 1 if row.data_type.name.endswith("8") else 2 if row.words == 1 else 4


# --- pymodbus glue -----------------------------------------------------------------------------
_TABLE_FOR_FC = {3: Table.HOLDING, 4: Table.INPUT, 23: Table.HOLDING}


class _DriveContext(ModbusServerContext):
    """pymodbus server context over one DriveRegisters at one unit id (no deprecated blocks)."""

    def __init__(self, registers: DriveRegisters, unit_id: int) -> None:
        # ModbusServerContext.__init__ is not called: it builds pymodbus's (deprecated) data
        # blocks, and this context answers from the dictionary instead.
        self.registers = registers
        self.unit_id = unit_id
        self.old_simulator = True  # pymodbus: use this object's async_getValues/setValues
        self.simdevices = []
        self._devices = {unit_id: None}
        self.device_failures = 0          # requests answered 04 after an unexpected exception
        self.last_exception: BaseException | None = None     # the last of them, for diagnosis

    def _failure(self, exc: BaseException) -> ExcCodes:
        self.device_failures += 1
        self.last_exception = exc
        return ExcCodes.DEVICE_FAILURE

    def _check_unit(self, device_id: int) -> None:
        if device_id != self.unit_id:
            raise NoSuchIdException(f"unit id {device_id} is not this drive ({self.unit_id})")

    async def async_getValues(self, device_id, func_code, address, count=1):
        self._check_unit(device_id)
        table = _TABLE_FOR_FC.get(func_code)
        if table is None:
            return ExcCodes.ILLEGAL_FUNCTION
        try:
            return self.registers.read(table, address, count)
        except RegisterAccessError as exc:
            return ExcCodes(exc.exception_code)
        except Exception as exc:  # noqa: BLE001 - never raise onto the bus
            return self._failure(exc)

    async def async_setValues(self, device_id, func_code, address, values):
        self._check_unit(device_id)
        if func_code not in (6, 16, 23):
            return ExcCodes.ILLEGAL_FUNCTION
        try:
            self.registers.write(address, list(values))
        except RegisterAccessError as exc:
            return ExcCodes(exc.exception_code)
        except Exception as exc:  # noqa: BLE001 - never raise onto the bus
            return self._failure(exc)
        return None

    def device_ids(self):
        return [self.unit_id]


class _WriteSingleRegister(WriteSingleRegisterRequest):
    """FC 6 whose normal response echoes the request (pymodbus reads the register back, which
    a write-only command register such as commit cannot answer)."""

    async def datastore_update(self, context, device_id):
        rc = await context.async_setValues(device_id, self.function_code, self.address,
                                           self.registers)
        if rc:
            return ExceptionResponse(self.function_code, rc)
        return WriteSingleRegisterResponse(address=self.address, registers=list(self.registers))


class _Refused(ModbusPDU):
    """A request answered with an exception without touching the drive."""

    def __init__(self, function_code: int, exception_code: int) -> None:
        super().__init__()
        self.function_code = function_code
        self._exception_code = exception_code

    async def datastore_update(self, context, device_id):
        return ExceptionResponse(self.function_code, self._exception_code)


class _DriveDecoder(DecodePDU):
    """Only the served function codes; others get 01, a malformed served request 03."""

    def __init__(self) -> None:
        super().__init__(True)
        table = {fc: DecodePDU.pdu_table[fc] for fc in (3, 4, 16, 23)}
        table[6] = (_WriteSingleRegister, WriteSingleRegisterResponse)
        self.pdu_table = table

    def decode(self, frame: bytes) -> ModbusPDU | None:
        if not frame:
            return None
        fc = frame[0]
        if fc not in self.pdu_table:
            return _Refused(fc & 0x7F, ExcCodes.ILLEGAL_FUNCTION)
        pdu = super().decode(frame)
        if pdu is None:
            return _Refused(fc, ExcCodes.ILLEGAL_VALUE)
        return pdu


class ModbusServerHandle:
    """A running server: ``host``, ``port`` (the bound one), ``unit_id``; ``stop()`` ends it."""

    def __init__(self, host: str, port: int, unit_id: int, thread: threading.Thread,
                 loop: asyncio.AbstractEventLoop, server: ModbusTcpServer) -> None:
        self.host = host
        self.port = port
        self.unit_id = unit_id
        self._thread = thread
        self._loop = loop
        self._server = server

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Close the listener and every connection, end the thread. Idempotent."""
        if self._thread.is_alive():
            try:
                asyncio.run_coroutine_threadsafe(self._server.shutdown(), self._loop)
            except RuntimeError:
                pass  # the loop has already closed
            self._thread.join(timeout=timeout_s)

    def __enter__(self) -> "ModbusServerHandle":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_modbus_server(od: ObjectDictionary, unit_id: int, host: str = DEFAULT_HOST,
                        port: int = DEFAULT_PORT, *,
                        lock: "AbstractContextManager | None" = None,
                        on_watchdog=None) -> ModbusServerHandle:
    """Serve ``od`` over Modbus TCP at ``host:port`` (port 0: any free port) as ``unit_id``.

    ``lock``: the device's own lock (re-entrant), held around every request so the device's
    read providers and write hooks run as they do for an SDO request handled by the device
    thread. For a ``DriveEmulator`` pass the lock its thread holds while handling frames and
    stepping the axis. ``on_watchdog``: called (in the server's thread) when the communication
    watchdog expires. Returns once the server listens; cannot listen -> ModbusServerError.
    """
    if not 0 <= int(unit_id) <= 255:
        raise ModbusServerError(f"Modbus unit id must be 0..255 (got {unit_id})")
    registers = DriveRegisters(od, lock=lock)
    registers.watchdog.on_expiry = on_watchdog
    ready = threading.Event()
    state: dict = {}

    async def main() -> None:
        server = ModbusTcpServer(_DriveContext(registers, int(unit_id)), address=(host, port))
        server.decoder = _DriveDecoder()
        state["server"] = server
        state["loop"] = asyncio.get_running_loop()
        if not await server.listen():
            state["error"] = ModbusServerError(
                f"cannot listen for Modbus TCP on {host}:{port}: the port is in use or the "
                f"address is not one of this machine's")
            ready.set()
            return
        state["port"] = server.transport.sockets[0].getsockname()[1]
        ready.set()
        watch = asyncio.ensure_future(watchdog())
        try:
            await server.serving
        finally:
            watch.cancel()
            server.close()

    async def watchdog() -> None:
        while True:
            await asyncio.sleep(CommWatchdog.POLL_S)
            try:
                registers.watchdog.poll(time.monotonic())
            except Exception as exc:  # noqa: BLE001 - the server must keep serving
                state["watchdog_error"] = exc

    def run() -> None:
        try:
            asyncio.run(main())
        except Exception as exc:  # noqa: BLE001 - reported to the caller below
            state.setdefault("error", ModbusServerError(f"Modbus server on {host}:{port} "
                                                        f"failed: {exc}"))
            ready.set()

    thread = threading.Thread(target=run, name=f"modbus-{host}:{port}", daemon=True)
    thread.start()
    ready.wait(timeout=10.0)
    if "error" in state:
        thread.join(timeout=2.0)
        raise state["error"]
    if "port" not in state:
        raise ModbusServerError(f"Modbus server on {host}:{port} did not start within 10 s")
    return ModbusServerHandle(host, state["port"], int(unit_id), thread, state["loop"],
                              state["server"])


def start_drive_modbus_server(drive, host: str = DEFAULT_HOST,
                              port: int = DEFAULT_PORT) -> ModbusServerHandle:
    """Serve a running ``drive_emulator.device.DriveEmulator``: its dictionary, unit id = its
    node id, requests serialised with its control loop by the lock its thread holds while it
    handles frames and steps the axis (``DriveEmulator._lock``; the device offers no public
    name for it yet)."""
    return start_modbus_server(drive.dictionary, drive.node_id, host, port, lock=drive._lock,
                               on_watchdog=lambda: drive.communication_lost(b"MB"))
