"""The Modbus register map of the drive family: one declarative table, docs generated from it.

Part of the manufacturer profile (``protocol.vendor``): every register is a view of one
object-dictionary entry (index, subindex) of those objects. A drive serves it (the emulator's
``drive_emulator.modbus_server`` reads and writes its ObjectDictionary through these rows, so
Modbus and SDO share one parameter store and one validation) and a master reads it
(``tools.links.modbus``). Only the table and the register encoding are here, no transport.

Conventions (documented in docs/modbus.md, the CSV is ``docs/modbus_register_map.csv``):

- Addresses are PDU addresses, counted from 0 (mbpoll ``-0``; Modicon "40001" is address 0).
- A register holds 16 bits, high byte first (Modbus). A 32-bit value takes two registers, high
  word first (big-endian word order, "ABCD"; mbpoll ``-B``).
- 8- and 16-bit signed objects are two's complement in one register (INTEGER8 sign-extended).
- Every request covers whole values: a read or write that starts or ends inside a 32-bit value,
  or touches an unmapped address, gets exception 02.
- The log window (input registers from ``LOG_WINDOW_ADDRESS``) is register 0 = number of records
  returned, then ``LOG_WINDOW_RECORDS`` records of 20 registers; each record's 40 bytes are the
  register bytes in wire order (register j = bytes 2j, 2j+1 of ``protocol.vendor.LOG_RECORD``).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from enum import Enum

from protocol.errors import ProtocolError
from protocol.od import DataType
from protocol.vendor import (LOG_INDEX, LOG_RECORD_SIZE, MAX_TORQUE_SPEC, NOTCH_INDICES,
                             PARAMETERS, STAGING_INDEX, TEST_RUN_INDEX, LogSub, StagingSub,
                             TestRunSub)


class Table(Enum):
    """Modbus data tables this drive serves (coils and discrete inputs: none)."""

    HOLDING = "holding"  # FC 3 read, FC 6/16 write, FC 23 read/write
    INPUT = "input"  # FC 4 read


class MapValueError(ProtocolError, ValueError):
    """Register contents that the object's data type cannot hold (the server answers 03)."""


#: records per log-window read: 1 + 6 * 20 = 121 registers fit one FC 4 response (max 125)
LOG_WINDOW_RECORDS = 6
LOG_RECORD_WORDS = LOG_RECORD_SIZE // 2
LOG_WINDOW_ADDRESS = 1000
LOG_WINDOW_WORDS = 1 + LOG_WINDOW_RECORDS * LOG_RECORD_WORDS

#: Holding register of the Modbus communication watchdog: the timeout [ms], 0 = off (the
#: power-on value, as on vendors' drives), 1..65535 ms. When no Modbus request of any kind
#: came within it, the drive stops the axis as a heartbeat loss does (fault reaction, EMCY
#: 0x8130); the next request re-arms it. A Modbus-only setting (no object in the dictionary,
#: so not in REGISTER_MAP): read and written one register at a time, FC 3/6/16/23.
WATCHDOG_ADDRESS = 500

_SIGNED = {DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32}
_BITS = {
    DataType.UNSIGNED8: 8, DataType.INTEGER8: 8, DataType.UNSIGNED16: 16,
    DataType.INTEGER16: 16, DataType.UNSIGNED32: 32, DataType.INTEGER32: 32,
}


@dataclass(frozen=True, slots=True)
class RegisterDef:
    """One value in the map: ``words`` registers from ``address`` in ``table``, a view of the
    object-dictionary entry ``index:subindex``. ``access`` is what the object allows (the
    dictionary enforces it); ``unit`` is the raw unit on the bus."""

    table: Table
    address: int
    index: int
    subindex: int
    data_type: DataType
    words: int
    access: str  # "ro", "rw" or "wo"
    unit: str
    name: str
    description: str = ""

    @property
    def end(self) -> int:
        """One past the last register of this value."""
        return self.address + self.words

    @property
    def is_log_window(self) -> bool:
        return self.data_type is DataType.DOMAIN


def _words(data_type: DataType) -> int:
    return 2 if _BITS[data_type] == 32 else 1


def _row(table: Table, address: int, index: int, sub: int, dt: DataType, access: str,
         unit: str, name: str, description: str = "") -> RegisterDef:
    return RegisterDef(table, address, int(index), int(sub), dt, _words(dt), access, unit, name,
                       description)


H, IR = Table.HOLDING, Table.INPUT
U8, I8 = DataType.UNSIGNED8, DataType.INTEGER8
U16, I16 = DataType.UNSIGNED16, DataType.INTEGER16
U32, I32 = DataType.UNSIGNED32, DataType.INTEGER32

#: holding register of the first tuning parameter; the parameters follow in table order
PARAM_BASE_ADDRESS = 0

# the parameters in register order: the notch filters (added later) after 0x6072, so the
# addresses of the objects before them stay where they were
_PARAM_ORDER = (tuple(s for s in PARAMETERS if s.index not in NOTCH_INDICES) + (MAX_TORQUE_SPEC,)
                + tuple(s for s in PARAMETERS if s.index in NOTCH_INDICES))
_PARAM_ROWS = tuple(
    _row(H, PARAM_BASE_ADDRESS + i, spec.index, spec.subindex, U16, "rw", spec.unit_raw,
         spec.name, f"{spec.description} (range {spec.min_raw}..{spec.max_raw}, "
                    f"factory {spec.default_raw})")
    for i, spec in enumerate(_PARAM_ORDER)
)

#: The whole map. Addresses are PDU addresses (from 0).
REGISTER_MAP: tuple[RegisterDef, ...] = _PARAM_ROWS + (
    # --- parameter staging (transactional apply) -----------------------------------------
    _row(H, 100, STAGING_INDEX, StagingSub.STAGE_MODE, U8, "rw", "-", "stage mode",
         "1 = hold parameter writes until commit; reads return the staged values"),
    _row(H, 101, STAGING_INDEX, StagingSub.COMMIT, U8, "wo", "-", "commit",
         "write 1: apply every held write at one servo-cycle boundary"),
    _row(H, 102, STAGING_INDEX, StagingSub.DISCARD, U8, "wo", "-", "discard",
         "write 1: drop the held writes"),
    _row(H, 103, STAGING_INDEX, StagingSub.ACTIVE_SET, U16, "ro", "-", "active parameter set",
         "counter of applied parameter sets (the log's param_set)"),
    # --- CiA 402 control and the test run -------------------------------------------------
    _row(H, 200, 0x6040, 0, U16, "rw", "-", "controlword", "CiA 402 controlword"),
    _row(H, 201, 0x6060, 0, I8, "rw", "-", "modes of operation",
         "1 PP, 3 PV, 8 CSP, 9 CSV, 10 CST, -1 (0xFFFF) test run"),
    _row(H, 202, TEST_RUN_INDEX, TestRunSub.PROGRAM, U8, "rw", "-", "test run program",
         "1 constant speed, 2 variable speed, 3 point-to-point steps"),
    _row(H, 203, TEST_RUN_INDEX, TestRunSub.STROKE_MM, U32, "rw", "mm", "test run stroke"),
    _row(H, 205, TEST_RUN_INDEX, TestRunSub.SPEED1_MM_S, U32, "rw", "mm/s", "test run speed 1"),
    _row(H, 207, TEST_RUN_INDEX, TestRunSub.SPEED2_MM_S, U32, "rw", "mm/s", "test run speed 2"),
    _row(H, 209, TEST_RUN_INDEX, TestRunSub.ACCEL_MM_S2, U32, "rw", "mm/s^2",
         "test run acceleration"),
    _row(H, 211, TEST_RUN_INDEX, TestRunSub.DWELL_MS, U16, "rw", "ms", "test run dwell",
         "standstill at each end"),
    _row(H, 212, TEST_RUN_INDEX, TestRunSub.STEP_MM, U32, "rw", "mm", "test run step size"),
    # --- log read position and settings ---------------------------------------------------
    _row(H, 300, LOG_INDEX, LogSub.READ_SEQ, U32, "rw", "record", "log read seq",
         "first sequence number the next log-window read returns; advances by the records "
         "returned"),
    _row(H, 302, LOG_INDEX, LogSub.MAX_PER_READ, U16, "rw", "record", "log max records per read",
         "records per SDO DOMAIN read (a Modbus window read returns at most 6)"),
    _row(H, 303, LOG_INDEX, LogSub.PERIOD_MS, U16, "rw", "ms", "log period",
         "time between two log records"),
    # --- identity -------------------------------------------------------------------------
    _row(H, 400, 0x1018, 1, U32, "ro", "-", "vendor id"),
    _row(H, 402, 0x1018, 2, U32, "ro", "-", "product code"),
    _row(H, 404, 0x1018, 3, U32, "ro", "-", "revision number"),
    _row(H, 406, 0x1018, 4, U32, "ro", "-", "serial number"),
    # --- live signals (input registers) ---------------------------------------------------
    _row(IR, 0, 0x6041, 0, U16, "ro", "-", "statusword", "CiA 402 statusword"),
    _row(IR, 1, 0x6061, 0, I8, "ro", "-", "modes of operation display",
         "the mode running (sign-extended: -1 = 0xFFFF)"),
    _row(IR, 2, 0x6064, 0, I32, "ro", "um", "position actual value", "0.001 mm of travel"),
    _row(IR, 4, 0x606C, 0, I32, "ro", "um/s", "velocity actual value", "0.001 mm/s"),
    _row(IR, 6, 0x6077, 0, I16, "ro", "per mille", "torque actual value",
         "per mille of rated torque"),
    _row(IR, 7, 0x6074, 0, I16, "ro", "per mille", "torque demand",
         "per mille of rated torque"),
    _row(IR, 8, 0x60F4, 0, I32, "ro", "um", "following error actual value",
         "command minus actual position"),
    _row(IR, 10, STAGING_INDEX, StagingSub.ACTIVE_SET, U16, "ro", "-", "active parameter set",
         "counter of applied parameter sets"),
    _row(IR, 11, LOG_INDEX, LogSub.NEWEST_SEQ, U32, "ro", "record", "log newest seq",
         "0xFFFFFFFF while the log is empty"),
    _row(IR, 13, LOG_INDEX, LogSub.OLDEST_SEQ, U32, "ro", "record", "log oldest seq",
         "0xFFFFFFFF while the log is empty"),
    _row(IR, 15, 0x603F, 0, U16, "ro", "-", "error code", "last fault code, 0 after reset"),
    RegisterDef(IR, LOG_WINDOW_ADDRESS, LOG_INDEX, int(LogSub.RECORDS), DataType.DOMAIN,
                LOG_WINDOW_WORDS, "ro",
                "record", "log window",
                f"register {LOG_WINDOW_ADDRESS} = records returned (0..{LOG_WINDOW_RECORDS}), "
                f"then {LOG_WINDOW_RECORDS} x {LOG_RECORD_WORDS} registers of 40-byte records "
                f"from log read seq; read 1 + 20 k registers (k = 1..{LOG_WINDOW_RECORDS})"),
)


class RegisterMap:
    """Lookup over REGISTER_MAP: by (table, address) of any register and by OD key."""

    def __init__(self, rows: tuple[RegisterDef, ...] = REGISTER_MAP) -> None:
        self.rows = tuple(rows)
        self._at: dict[tuple[Table, int], RegisterDef] = {}
        self._by_key: dict[tuple[Table, int, int], RegisterDef] = {}
        for row in self.rows:
            if row.data_type is not DataType.DOMAIN and row.words != _words(row.data_type):
                raise ValueError(f"{row.name}: {row.data_type.name} takes {_words(row.data_type)} "
                                 f"registers, not {row.words}")
            if row.access not in ("ro", "rw", "wo"):
                raise ValueError(f"{row.name}: access must be ro, rw or wo")
            if row.table is Table.INPUT and row.access != "ro":
                raise ValueError(f"{row.name}: input registers are read-only")
            if not (0 <= row.address and row.end <= 0x10000):
                raise ValueError(f"{row.name}: address outside 0..65535")
            for a in range(row.address, row.end):
                if (row.table, a) in self._at:
                    raise ValueError(f"{row.table.value} register {a} mapped twice "
                                     f"({self._at[(row.table, a)].name}, {row.name})")
                self._at[(row.table, a)] = row
            self._by_key.setdefault((row.table, row.index, row.subindex), row)

    def at(self, table: Table, address: int) -> RegisterDef | None:
        """The value that register ``address`` belongs to, or None when unmapped."""
        return self._at.get((table, address))

    def find(self, table: Table, index: int, subindex: int) -> RegisterDef | None:
        """The row of object ``index:subindex`` in ``table``, or None."""
        return self._by_key.get((table, index, subindex))

    def span(self, table: Table, address: int, count: int) -> list[RegisterDef] | None:
        """The values exactly covering ``count`` registers from ``address``, in order, or None
        when the range touches an unmapped register or cuts a value."""
        rows: list[RegisterDef] = []
        a, end = address, address + count
        while a < end:
            row = self._at.get((table, a))
            if row is None or row.address != a or row.end > end:
                return None
            rows.append(row)
            a = row.end
        return rows


# --- value <-> registers -------------------------------------------------------------------
def registers_from_value(row: RegisterDef, value: int) -> list[int]:
    """The register contents of an integer value of ``row`` (high word first)."""
    bits = _BITS[row.data_type]
    v = int(value) & ((1 << bits) - 1)
    if row.data_type is DataType.INTEGER8 and v & 0x80:
        v |= 0xFF00  # sign-extend into the register
    if row.words == 2:
        return [(v >> 16) & 0xFFFF, v & 0xFFFF]
    return [v & 0xFFFF]


def value_from_registers(row: RegisterDef, registers: list[int]) -> int:
    """The integer value of ``row`` held by its registers; one the data type cannot hold ->
    MapValueError (e.g. 300 in an UNSIGNED8 register)."""
    if len(registers) != row.words:
        raise MapValueError(f"{row.name} takes {row.words} registers, got {len(registers)}")
    raw = 0
    for r in registers:
        if not 0 <= r <= 0xFFFF:
            raise MapValueError(f"a register holds 0..65535, got {r}")
        raw = (raw << 16) | r
    total = 16 * row.words
    bits = _BITS[row.data_type]
    if row.data_type in _SIGNED:
        value = raw - (1 << total) if raw >> (total - 1) else raw
        lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    else:
        value, lo, hi = raw, 0, (1 << bits) - 1
    if not lo <= value <= hi:
        raise MapValueError(f"{row.name}: {row.data_type.name} cannot hold {value}")
    return value


def registers_from_bytes(data: bytes) -> list[int]:
    """Registers carrying ``data`` in wire order (register j = bytes 2j, 2j+1, high byte first)."""
    if len(data) % 2:
        raise MapValueError(f"{len(data)} bytes do not fill whole registers")
    return [int.from_bytes(data[i:i + 2], "big") for i in range(0, len(data), 2)]


def bytes_from_registers(registers: list[int]) -> bytes:
    """The inverse of :func:`registers_from_bytes`."""
    return b"".join(int(r).to_bytes(2, "big") for r in registers)


# --- generated documentation ---------------------------------------------------------------
CSV_HEADER = ("table", "address", "words", "od_index", "od_subindex", "type", "access", "unit",
              "name", "description")


def _cells(row: RegisterDef) -> tuple[str, ...]:
    return (row.table.value, str(row.address), str(row.words), f"0x{row.index:04X}",
            str(row.subindex), row.data_type.name, row.access, row.unit, row.name,
            row.description)


def register_map_csv(rows: tuple[RegisterDef, ...] = REGISTER_MAP) -> str:
    """The register map as CSV text (the content of docs/modbus_register_map.csv)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_HEADER)
    for row in rows:
        writer.writerow(_cells(row))
    return buf.getvalue()


def register_map_markdown(rows: tuple[RegisterDef, ...] = REGISTER_MAP) -> str:
    """The register map as a Markdown table (without descriptions; the CSV has them)."""
    lines = ["| table | address | words | object | type | access | unit | name |",
             "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row.table.value} | {row.address} | {row.words} | "
                     f"0x{row.index:04X}:{row.subindex} | {row.data_type.name} | {row.access} | "
                     f"{row.unit} | {row.name} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # python -m protocol.vendor_modbus > docs/modbus_register_map.csv
    import sys

    sys.stdout.write(register_map_markdown() if "--markdown" in sys.argv else register_map_csv())
