"""EMCY object (COB-ID 0x080 + id): error code, error register (0x1001), 5 manufacturer bytes."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from protocol import formats as f
from protocol.errors import FrameError


class EmcyCode(IntEnum):
    """Error codes used by this project (CiA 301 table 21 and drive lists; see the reference)."""

    NO_ERROR = 0x0000             # error reset / no error
    OVER_CURRENT = 0x2310         # continuous over-current
    DC_LINK_OVER_VOLTAGE = 0x3210
    EXCESS_TEMPERATURE = 0x4210
    DATA_STORAGE = 0x5530
    INTERNAL_SOFTWARE = 0x6100
    COMMUNICATION = 0x8100        # communication, generic (here: NMT STOPPED, 0x6007 = 1)
    CAN_OVERRUN = 0x8110
    HEARTBEAT_ERROR = 0x8130      # life guard / heartbeat error
    PDO_LENGTH = 0x8210           # PDO not processed due to length error (CiA 301)
    OVER_SPEED = 0x8400           # velocity speed controller
    FOLLOWING_ERROR = 0x8611      # manufacturer drive lists, not confirmed from the CiA document
    DEVICE_SPECIFIC = 0xFF00


class ErrorRegister(IntEnum):
    """Bits of 0x1001."""

    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    DEVICE_PROFILE = 0x20
    MANUFACTURER = 0x80


@dataclass(frozen=True, slots=True)
class Emcy:
    code: int
    register: int
    manufacturer: bytes = bytes(5)


def build_emcy(code: int, register: int, manufacturer: bytes = b"") -> bytes:
    """The 8-byte EMCY payload; ``manufacturer`` (0..5 bytes) is padded with zeros."""
    if len(manufacturer) > 5:
        raise FrameError(f"EMCY carries 5 manufacturer bytes, got {len(manufacturer)}")
    return f.build(f.EMCY, dict(code=code, register=register,
                                manufacturer=bytes(manufacturer).ljust(5, b"\x00")))


def parse_emcy(data: bytes) -> Emcy:
    msg = f.parse(f.EMCY, data)
    return Emcy(msg.code, msg.register, bytes(msg.manufacturer))
