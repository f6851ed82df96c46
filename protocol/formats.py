"""Wire formats of CiA 301 services, declared with construct.

Every format is a module-level constant. CANopen is little-endian. A
``cs.BitStruct`` reads the most significant bit first, so the SDO command
bytes are declared from bit 7 down. The command specifier is a plain 3-bit field
here, not a ``cs.Enum``: one layout serves a client request and a server response
whose specifiers mean different things (SDO_INITIATE is both the initiate download
request, ccs 1, and the initiate upload response, scs 2), so the two IntEnums below
name the values and the services dispatch on them. :func:`parse` turns every construct
failure (short frame, bad constant, unknown enum value) into
:class:`protocol.errors.FrameError`, the only exception a parser raises.
"""

from __future__ import annotations

from enum import IntEnum

import construct as cs

from protocol.errors import FrameError


class ClientCommand(IntEnum):
    """SDO client command specifiers (ccs, bits 7-5 of byte 0 of a request)."""

    DOWNLOAD_SEGMENT = 0
    INITIATE_DOWNLOAD = 1
    INITIATE_UPLOAD = 2
    UPLOAD_SEGMENT = 3
    ABORT = 4
    BLOCK_UPLOAD = 5
    BLOCK_DOWNLOAD = 6


class ServerCommand(IntEnum):
    """SDO server command specifiers (scs, bits 7-5 of byte 0 of a response)."""

    UPLOAD_SEGMENT = 0
    DOWNLOAD_SEGMENT = 1
    INITIATE_UPLOAD = 2
    INITIATE_DOWNLOAD = 3
    ABORT = 4
    BLOCK_DOWNLOAD = 5
    BLOCK_UPLOAD = 6


# --- SDO: the command specifier alone (to dispatch) -------------------------
SDO_COMMAND_SPECIFIER = cs.BitStruct(
    "cs" / cs.BitsInteger(3),
    cs.Padding(5),
)

# --- SDO: initiate download request / initiate upload response ---------------
# byte 0: cs(3) | reserved(1) | n(2) unused bytes in an expedited frame | e | s
SDO_INITIATE_COMMAND = cs.BitStruct(
    "cs" / cs.BitsInteger(3),
    cs.Padding(1),
    "n" / cs.BitsInteger(2),
    "e" / cs.Flag,
    "s" / cs.Flag,
)
SDO_INITIATE = cs.Struct(
    "command" / SDO_INITIATE_COMMAND,
    "index" / cs.Int16ul,
    "subindex" / cs.Int8ul,
    "data" / cs.Bytes(4),  # expedited data, or the size (UINT32 LE) when e=0, s=1
)

# --- SDO: initiate upload request, initiate download response ---------------
SDO_ADDRESSED_COMMAND = cs.BitStruct(
    "cs" / cs.BitsInteger(3),
    cs.Padding(5),
)
SDO_ADDRESSED = cs.Struct(
    "command" / SDO_ADDRESSED_COMMAND,
    "index" / cs.Int16ul,
    "subindex" / cs.Int8ul,
    cs.Padding(4),
)

# --- SDO: download segment request / upload segment response ----------------
# byte 0: cs(3) | t toggle | n(3) unused bytes of the 7 | c last segment
SDO_SEGMENT_COMMAND = cs.BitStruct(
    "cs" / cs.BitsInteger(3),
    "t" / cs.BitsInteger(1),
    "n" / cs.BitsInteger(3),
    "c" / cs.Flag,
)
SDO_SEGMENT = cs.Struct(
    "command" / SDO_SEGMENT_COMMAND,
    "data" / cs.Bytes(7),
)

# --- SDO: upload segment request / download segment response ----------------
SDO_TOGGLE_COMMAND = cs.BitStruct(
    "cs" / cs.BitsInteger(3),
    "t" / cs.BitsInteger(1),
    cs.Padding(4),
)
SDO_TOGGLE = cs.Struct(
    "command" / SDO_TOGGLE_COMMAND,
    cs.Padding(7),
)

# --- SDO: abort transfer (both directions) -----------------------------------
SDO_ABORT = cs.Struct(
    "command" / cs.BitStruct("cs" / cs.Const(4, cs.BitsInteger(3)), cs.Padding(5)),
    "index" / cs.Int16ul,
    "subindex" / cs.Int8ul,
    "code" / cs.Int32ul,
)

# --- SDO block upload (client ccs 5, server scs 6) -----------------------------
# request byte 0: ccs(3) | reserved(2) | cc client CRC | cs(2): 0 initiate, 1 end,
# 2 block acknowledge, 3 start upload
SDO_BLOCK_UPLOAD_INITIATE = cs.Struct(
    "command" / cs.BitStruct(
        "cs" / cs.Const(5, cs.BitsInteger(3)),
        cs.Padding(2),
        "cc" / cs.Flag,
        "subcommand" / cs.Const(0, cs.BitsInteger(2)),
    ),
    "index" / cs.Int16ul,
    "subindex" / cs.Int8ul,
    "blksize" / cs.Int8ul,   # segments per block, 1..127
    "pst" / cs.Int8ul,       # protocol switch threshold in bytes, 0 = no switch
    cs.Padding(2),
)
SDO_BLOCK_UPLOAD_COMMAND = cs.Struct(   # start (3), acknowledge (2), end (1)
    "command" / cs.BitStruct(
        "cs" / cs.Const(5, cs.BitsInteger(3)),
        cs.Padding(3),
        "subcommand" / cs.BitsInteger(2),
    ),
    "ackseq" / cs.Int8ul,    # acknowledge: last segment received in sequence
    "blksize" / cs.Int8ul,   # acknowledge: size of the next block
    cs.Padding(5),
)
# response byte 0: scs(3) | reserved(2) | sc server CRC | s size indicated | ss=0
SDO_BLOCK_UPLOAD_INITIATE_RESPONSE = cs.Struct(
    "command" / cs.BitStruct(
        "cs" / cs.Const(6, cs.BitsInteger(3)),
        cs.Padding(2),
        "sc" / cs.Flag,
        "s" / cs.Flag,
        "ss" / cs.Const(0, cs.BitsInteger(1)),
    ),
    "index" / cs.Int16ul,
    "subindex" / cs.Int8ul,
    "size" / cs.Int32ul,
)
# one segment of a block: c (no more segments) | seqno(7) 1..127, then 7 data bytes
SDO_BLOCK_SEGMENT = cs.Struct(
    "header" / cs.BitStruct("c" / cs.Flag, "seqno" / cs.BitsInteger(7)),
    "data" / cs.Bytes(7),
)
# end: scs(3) | n(3) bytes of the last segment without data | reserved | ss=1
SDO_BLOCK_UPLOAD_END = cs.Struct(
    "command" / cs.BitStruct(
        "cs" / cs.Const(6, cs.BitsInteger(3)),
        "n" / cs.BitsInteger(3),
        cs.Padding(1),
        "ss" / cs.Const(1, cs.BitsInteger(1)),
    ),
    "crc" / cs.Int16ul,
    cs.Padding(5),
)


# --- SDO block download (client ccs 6, server scs 5) ----------------------------
# initiate request byte 0: ccs(3) | reserved(2) | cc client CRC | s size indicated | cs=0
SDO_BLOCK_DOWNLOAD_INITIATE = cs.Struct(
    "command" / cs.BitStruct(
        "cs" / cs.Const(6, cs.BitsInteger(3)),
        cs.Padding(2),
        "cc" / cs.Flag,
        "s" / cs.Flag,
        "subcommand" / cs.Const(0, cs.BitsInteger(1)),
    ),
    "index" / cs.Int16ul,
    "subindex" / cs.Int8ul,
    "size" / cs.Int32ul,
)
# end request byte 0: ccs(3) | n(3) bytes of the last segment without data | reserved | cs=1
SDO_BLOCK_DOWNLOAD_END = cs.Struct(
    "command" / cs.BitStruct(
        "cs" / cs.Const(6, cs.BitsInteger(3)),
        "n" / cs.BitsInteger(3),
        cs.Padding(1),
        "subcommand" / cs.Const(1, cs.BitsInteger(1)),
    ),
    "crc" / cs.Int16ul,
    cs.Padding(5),
)
# server responses byte 0: scs(3) | reserved(2) | sc server CRC | ss(2): 0 initiate,
# 1 end, 2 block acknowledge (ackseq, blksize); the initiate response carries the multiplexer
SDO_BLOCK_DOWNLOAD_RESPONSE = cs.Struct(
    "command" / cs.BitStruct(
        "cs" / cs.Const(5, cs.BitsInteger(3)),
        cs.Padding(2),
        "sc" / cs.Flag,
        "subcommand" / cs.BitsInteger(2),
    ),
    "index" / cs.Int16ul,     # initiate response; ackseq, blksize in bytes 1-2 otherwise
    "subindex" / cs.Int8ul,
    "blksize" / cs.Int8ul,    # initiate response: segments per block
    cs.Padding(3),
)
SDO_BLOCK_DOWNLOAD_ACK = cs.Struct(
    "command" / cs.BitStruct(
        "cs" / cs.Const(5, cs.BitsInteger(3)),
        cs.Padding(3),
        "subcommand" / cs.BitsInteger(2),
    ),
    "ackseq" / cs.Int8ul,
    "blksize" / cs.Int8ul,
    cs.Padding(5),
)


class BlockDownloadCommand(IntEnum):
    """Server sub-commands of block download responses (bits 1-0 of byte 0)."""

    INITIATE = 0
    END = 1
    ACKNOWLEDGE = 2


class BlockUploadCommand(IntEnum):
    """Client sub-commands of block upload (bits 1-0 of byte 0)."""

    INITIATE = 0
    END = 1
    ACKNOWLEDGE = 2
    START = 3


# --- NMT module control (COB-ID 0x000) ---------------------------------------
NMT_COMMAND = cs.Struct(
    "command" / cs.Int8ul,
    "node" / cs.Int8ul,  # 0 = all nodes
)

# --- Heartbeat / boot-up (COB-ID 0x700 + id) ----------------------------------
# bit 7 is the node-guarding toggle (0 in heartbeat), bits 6-0 the NMT state
HEARTBEAT = cs.BitStruct(
    "toggle" / cs.BitsInteger(1),
    "state" / cs.BitsInteger(7),
)

# --- SYNC (COB-ID 0x080): empty, or one counter byte 1..240 --------------------
SYNC_COUNTER = cs.Struct("counter" / cs.Int8ul)

# --- EMCY (COB-ID 0x080 + id) --------------------------------------------------
EMCY = cs.Struct(
    "code" / cs.Int16ul,
    "register" / cs.Int8ul,
    "manufacturer" / cs.Bytes(5),
)

# --- PDO mapping entry (UNSIGNED32 in 0x1600/0x1A00 sub1..8) -------------------
PDO_MAPPING_ENTRY = cs.Struct(
    "bits" / cs.Int8ul,
    "subindex" / cs.Int8ul,
    "index" / cs.Int16ul,
)


_SIZES: dict[int, int] = {}   # id(format) -> size in bytes (sizeof() walks the whole tree)


def parse(fmt: cs.Construct, data: bytes, *, exact: bool = True):
    """Parse ``data`` with ``fmt``; any failure (or a wrong length when ``exact``) -> FrameError."""
    raw = bytes(data)
    size = _SIZES.get(id(fmt))
    if size is None:
        try:
            size = _SIZES[id(fmt)] = fmt.sizeof()
        except cs.ConstructError as exc:  # pragma: no cover - every format here is fixed size
            raise FrameError(f"format has no fixed size: {exc}") from None
    if exact and len(raw) != size:
        raise FrameError(f"expected {size} bytes, got {len(raw)}")
    if len(raw) < size:
        raise FrameError(f"expected at least {size} bytes, got {len(raw)}")
    try:
        return fmt.parse(raw)
    except cs.ConstructError as exc:
        raise FrameError(f"malformed frame {raw.hex()}: {exc}") from None


def build(fmt: cs.Construct, value) -> bytes:
    """Build bytes from ``value``; a value the format cannot hold -> FrameError."""
    try:
        return fmt.build(value)
    except cs.ConstructError as exc:
        raise FrameError(f"cannot build frame from {value!r}: {exc}") from None
