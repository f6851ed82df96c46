"""The protocol layer's exception tree and the SDO abort-code table (CiA 301).

The table is the reference file's plus the three block-transfer codes 0x05040002-4.

Every exception raised by ``protocol`` derives from :class:`ProtocolError`.
A parser given malformed bytes raises :class:`FrameError` and nothing else.
"""

from __future__ import annotations

from enum import IntEnum


class SdoAbortCode(IntEnum):
    """SDO abort codes (CiA 301 table 22, as listed in the reference file)."""

    TOGGLE_NOT_ALTERNATED = 0x05030000
    TIMED_OUT = 0x05040000
    INVALID_COMMAND = 0x05040001
    INVALID_BLOCK_SIZE = 0x05040002     # block transfer (CiA 301; not in the reference table)
    INVALID_SEQUENCE = 0x05040003       # block transfer
    CRC_ERROR = 0x05040004              # block transfer
    OUT_OF_MEMORY = 0x05040005
    UNSUPPORTED_ACCESS = 0x06010000
    READ_WRITE_ONLY = 0x06010001
    WRITE_READ_ONLY = 0x06010002
    NO_OBJECT = 0x06020000
    NOT_MAPPABLE = 0x06040041
    PDO_TOO_LONG = 0x06040042
    PARAMETER_INCOMPATIBLE = 0x06040043
    HARDWARE_ERROR = 0x06060000
    LENGTH_MISMATCH = 0x06070010
    LENGTH_TOO_HIGH = 0x06070012
    LENGTH_TOO_LOW = 0x06070013
    NO_SUBINDEX = 0x06090011
    VALUE_RANGE = 0x06090030
    VALUE_TOO_HIGH = 0x06090031
    VALUE_TOO_LOW = 0x06090032
    GENERAL = 0x08000000
    CANNOT_STORE = 0x08000020
    CANNOT_STORE_LOCAL_CONTROL = 0x08000021
    CANNOT_STORE_DEVICE_STATE = 0x08000022


ABORT_CODES: dict[int, str] = {
    0x05030000: "toggle bit not alternated",
    0x05040000: "SDO protocol timed out",
    0x05040001: "command specifier not valid or unknown",
    0x05040002: "invalid block size (block mode only)",
    0x05040003: "invalid sequence number (block mode only)",
    0x05040004: "CRC error (block mode only)",
    0x05040005: "out of memory",
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write-only object",
    0x06010002: "attempt to write a read-only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06040041: "object cannot be mapped to the PDO",
    0x06040042: "number and length of objects to be mapped would exceed PDO length",
    0x06040043: "general parameter incompatibility",
    0x06060000: "access failed due to a hardware error",
    0x06070010: "data type does not match, length of service parameter does not match",
    0x06070012: "data type does not match, length of service parameter too high",
    0x06070013: "data type does not match, length of service parameter too low",
    0x06090011: "sub-index does not exist",
    0x06090030: "value range of parameter exceeded (write access only)",
    0x06090031: "value of parameter written too high",
    0x06090032: "value of parameter written too low",
    0x08000000: "general error",
    0x08000020: "data cannot be transferred or stored to the application",
    0x08000021: "data cannot be transferred or stored to the application because of local control",
    0x08000022: "data cannot be transferred or stored to the application because of the present device state",
}


def abort_meaning(code: int) -> str:
    """The meaning of an abort code, or a hex placeholder for codes outside the table."""
    return ABORT_CODES.get(code, f"unknown abort code 0x{code:08X}")


class ProtocolError(Exception):
    """Root of every exception raised by the protocol layer."""


class FrameError(ProtocolError):
    """Malformed bytes were given to a parser (wrong length, bad constant, bad enum value)."""


class NodeIdError(ProtocolError, ValueError):
    """A CANopen node id outside 1..127."""


class SdoAbortError(ProtocolError):
    """An SDO transfer was aborted (by the server, the client or the object dictionary).

    Carries ``code`` (the CiA 301 abort code), ``meaning`` (its sentence),
    ``index`` and ``subindex`` of the object concerned.
    """

    def __init__(self, code: int, index: int = 0, subindex: int = 0, detail: str = "") -> None:
        self.code = int(code)
        self.meaning = abort_meaning(self.code)
        self.index = int(index)
        self.subindex = int(subindex)
        self.detail = detail
        text = f"SDO abort 0x{self.code:08X} at 0x{self.index:04X}:{self.subindex:02X}: {self.meaning}"
        if detail:
            text += f" ({detail})"
        super().__init__(text)


class SdoTimeoutError(ProtocolError):
    """The SDO client got no response within its timeout after all retries."""


class PdoError(ProtocolError):
    """A PDO could not be packed or applied.

    ``emcy_code`` is the EMCY code a device should report (0x8210 PDO length error, 0 when
    none applies); ``aborts`` the SdoAbortErrors of mapped objects that refused a value.
    """

    def __init__(self, message: str, *, emcy_code: int = 0,
                 aborts: "tuple[SdoAbortError, ...]" = ()) -> None:
        super().__init__(message)
        self.emcy_code = emcy_code
        self.aborts = tuple(aborts)
