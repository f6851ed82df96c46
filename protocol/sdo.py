"""SDO server (device side) and SDO client (master side), CiA 301 section 7.2.4.

Expedited and segmented upload and download, block upload and block download
(with CRC). A block upload sends a whole block of frames for one request, so only
:meth:`SdoServer.handle_all` serves it; :meth:`SdoServer.handle` (one frame in,
at most one out) answers block upload requests with 0x05040001.

Server decisions where CiA 301 leaves room (documented in docs/protocol.md):
- A request frame must be 8 bytes; a shorter one gets abort 0x05040001
  (index and sub-index taken from the frame when present, else 0).
- An abort from the client ends any transfer and gets no response.
- An initiate request while a segmented transfer is open starts a new
  transfer (the old one is dropped), so a master that lost a frame recovers.
- A segment request with no transfer open gets abort 0x05040001; a wrong
  toggle bit abort 0x05030000.
- A segmented download whose byte count differs from the indicated size
  gets 0x06070010; more bytes than MAX_SEGMENTED_BYTES get 0x05040005.

Why server and client share one file of more than 600 lines: they are the two ends of the
same four transfer state machines (expedited, segmented, block up and down) over the same
frame formats and CRC, and a reader checks each step of one against the other.
"""

from __future__ import annotations

import contextlib
import queue
import struct
import threading
import time
from dataclasses import dataclass
from enum import IntEnum
from types import SimpleNamespace
from typing import TYPE_CHECKING, Callable

from protocol import formats as f
from protocol.cobid import check_node_id, sdo_rx_cobid, sdo_tx_cobid
from protocol.errors import FrameError, ProtocolError, SdoAbortCode, SdoAbortError, SdoTimeoutError
from protocol.od import DataType, ObjectDictionary, decode_value, encode_value, type_size

if TYPE_CHECKING:  # pragma: no cover
    from protocol.canbus import CanPort

MAX_SEGMENTED_BYTES = 65536  # largest segmented download the server buffers

# The members as namespace attributes for the per-frame code: in CPython 3.11 reading an Enum
# member through its class (ServerCommand.ABORT) costs about 0.15 us, and a frame takes several.
_CCS = SimpleNamespace(**f.ClientCommand.__members__)
_SCS = SimpleNamespace(**f.ServerCommand.__members__)


# --- the hot frames, without construct ------------------------------------------------
# Every request and response of an expedited or segmented transfer and every block segment is
# packed and unpacked here with struct: construct takes tens of microseconds per frame, more
# than the rest of a request's service. The construct formats in protocol/formats.py stay the
# specification; tests/protocol/test_sdo_fastpath.py holds each function below to its format,
# byte for byte, refusals included. A value a fast builder cannot pack goes to construct,
# which raises FrameError as before.
_MUX = struct.Struct("<BHB")          # command byte, index, sub-index (SDO_ADDRESSED, padded)
_MUX_DATA = struct.Struct("<BHB4s")   # SDO_INITIATE
_MUX_CODE = struct.Struct("<BHBL")    # SDO_ABORT
_CMD_DATA = struct.Struct("<B7s")     # SDO_SEGMENT, SDO_BLOCK_SEGMENT
_BLOCK_UPLOAD_INITIATE = struct.Struct("<BHBBB2x")   # SDO_BLOCK_UPLOAD_INITIATE
_BLOCK_UPLOAD_COMMAND = struct.Struct("<BBB5x")      # SDO_BLOCK_UPLOAD_COMMAND
_BLOCK_END = struct.Struct("<BH5x")                  # SDO_BLOCK_UPLOAD_END
_ZEROS = bytes(7)
# command byte of an expedited initiate upload response by data length: scs 2, n, e=1, s=1
_EXPEDITED_UPLOAD = {k: 2 << 5 | (4 - k) << 2 | 0b11 for k in range(1, 5)}


def _frame_error(fmt, frame: bytes) -> FrameError:
    """The FrameError construct gives for ``frame`` (called once the fast path refused it)."""
    try:
        f.parse(fmt, frame)
    except FrameError as exc:
        return exc
    raise AssertionError(f"fast path refused a frame construct accepts: {frame.hex()}")


def build_abort(index: int, sub: int, code: int) -> bytes:
    try:
        return _MUX_CODE.pack(0x80, index, sub, code)
    except struct.error:
        return f.build(f.SDO_ABORT, dict(command=dict(), index=index, subindex=sub, code=code))


def _build_addressed(cs_: int, index: int, sub: int) -> bytes:
    if 0 <= cs_ <= 7:
        try:
            return _MUX.pack(cs_ << 5, index, sub) + _ZEROS[:4]
        except struct.error:
            pass
    return f.build(f.SDO_ADDRESSED, dict(command=dict(cs=cs_), index=index, subindex=sub))


def build_initiate_upload_request(index: int, sub: int) -> bytes:
    return _build_addressed(_CCS.INITIATE_UPLOAD, index, sub)


def build_initiate_download_response(index: int, sub: int) -> bytes:
    return _build_addressed(_SCS.INITIATE_DOWNLOAD, index, sub)


def build_initiate(cs_: int, index: int, sub: int, data: bytes | None, size: int | None) -> bytes:
    """Initiate download request (cs 1) or initiate upload response (cs 2).

    ``data`` given (<= 4 bytes): expedited with size indicated. Otherwise
    segmented; ``size`` indicated when not None.
    """
    if data is not None:
        if not 1 <= len(data) <= 4:
            raise FrameError(f"expedited data is 1..4 bytes, got {len(data)}")
        n, e, s = 4 - len(data), True, True
        payload = bytes(data).ljust(4, b"\x00")
    else:
        n, e, s = 0, False, size is not None
        payload = (size or 0).to_bytes(4, "little")
    if 0 <= cs_ <= 7:
        try:
            return _MUX_DATA.pack(cs_ << 5 | n << 2 | e << 1 | s, index, sub, payload)
        except struct.error:
            pass
    return f.build(f.SDO_INITIATE, dict(command=dict(cs=cs_, n=n, e=e, s=s), index=index,
                                        subindex=sub, data=payload))


def build_segment(cs_: int, toggle: int, chunk: bytes, last: bool) -> bytes:
    """Download segment request (cs 0) or upload segment response (cs 0): up to 7 bytes."""
    if len(chunk) > 7:
        raise FrameError(f"a segment carries at most 7 bytes, got {len(chunk)}")
    if 0 <= cs_ <= 7 and toggle in (0, 1):
        return (cs_ << 5 | toggle << 4 | (7 - len(chunk)) << 1 | bool(last)).to_bytes(1, "little") \
            + bytes(chunk) + _ZEROS[len(chunk):]
    return f.build(f.SDO_SEGMENT, dict(command=dict(cs=cs_, t=toggle, n=7 - len(chunk), c=last),
                                       data=bytes(chunk).ljust(7, b"\x00")))


def build_toggle(cs_: int, toggle: int) -> bytes:
    """Upload segment request (cs 3) or download segment response (cs 1)."""
    if 0 <= cs_ <= 7 and toggle in (0, 1):
        return (cs_ << 5 | toggle << 4).to_bytes(1, "little") + _ZEROS
    return f.build(f.SDO_TOGGLE, dict(command=dict(cs=cs_, t=toggle)))


def build_block_segment(seqno: int, chunk: bytes, last: bool) -> bytes:
    """One segment of a block (both directions): sequence number 1..127, up to 7 bytes."""
    if len(chunk) > 7:
        raise FrameError(f"a segment carries at most 7 bytes, got {len(chunk)}")
    if 0 <= seqno <= 127:
        return (bool(last) << 7 | seqno).to_bytes(1, "little") + bytes(chunk) + _ZEROS[len(chunk):]
    return f.build(f.SDO_BLOCK_SEGMENT, dict(header=dict(c=last, seqno=seqno),
                                             data=bytes(chunk).ljust(7, b"\x00")))


def parse_initiate(frame: bytes) -> tuple[int, int, bool, bool, int, int, bytes]:
    """SDO_INITIATE as (cs, n, e, s, index, subindex, data)."""
    try:
        cmd, index, sub, data = _MUX_DATA.unpack(frame)
    except struct.error:
        raise _frame_error(f.SDO_INITIATE, frame) from None
    return cmd >> 5, (cmd >> 2) & 3, bool(cmd & 2), bool(cmd & 1), index, sub, data


def parse_addressed(frame: bytes) -> tuple[int, int, int]:
    """SDO_ADDRESSED as (cs, index, subindex)."""
    if len(frame) != 8:
        raise _frame_error(f.SDO_ADDRESSED, frame)
    cmd, index, sub = _MUX.unpack_from(frame)
    return cmd >> 5, index, sub


def parse_segment(frame: bytes) -> tuple[int, int, int, bool, bytes]:
    """SDO_SEGMENT as (cs, t, n, c, data)."""
    try:
        cmd, data = _CMD_DATA.unpack(frame)
    except struct.error:
        raise _frame_error(f.SDO_SEGMENT, frame) from None
    return cmd >> 5, (cmd >> 4) & 1, (cmd >> 1) & 7, bool(cmd & 1), data


def parse_toggle(frame: bytes) -> tuple[int, int]:
    """SDO_TOGGLE as (cs, t)."""
    if len(frame) != 8:
        raise _frame_error(f.SDO_TOGGLE, frame)
    return frame[0] >> 5, (frame[0] >> 4) & 1


def parse_abort(frame: bytes) -> tuple[int, int, int]:
    """SDO_ABORT as (index, subindex, code); a command specifier other than 4 is refused."""
    try:
        cmd, index, sub, code = _MUX_CODE.unpack(frame)
    except struct.error:
        raise _frame_error(f.SDO_ABORT, frame) from None
    if cmd >> 5 != _CCS.ABORT:
        raise _frame_error(f.SDO_ABORT, frame)
    return index, sub, code


def parse_block_segment(frame: bytes) -> tuple[bool, int, bytes]:
    """SDO_BLOCK_SEGMENT as (c, seqno, data)."""
    try:
        header, data = _CMD_DATA.unpack(frame)
    except struct.error:
        raise _frame_error(f.SDO_BLOCK_SEGMENT, frame) from None
    return bool(header & 0x80), header & 0x7F, data


def crc16_ccitt(data: bytes, crc: int = 0) -> int:
    """CRC of SDO block transfer (CiA 301): polynomial 0x1021, initial value 0, no reflection."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def build_block_upload_initiate(index: int, sub: int, blksize: int = 127, *, crc: bool = True,
                                pst: int = 0) -> bytes:
    try:
        return _BLOCK_UPLOAD_INITIATE.pack(0xA0 | bool(crc) << 2, index, sub, blksize, pst)
    except struct.error:
        return f.build(f.SDO_BLOCK_UPLOAD_INITIATE, dict(command=dict(cc=crc), index=index,
                                                         subindex=sub, blksize=blksize, pst=pst))


def build_block_upload_command(subcommand: int, ackseq: int = 0, blksize: int = 0) -> bytes:
    if 0 <= subcommand <= 3:
        try:
            return _BLOCK_UPLOAD_COMMAND.pack(0xA0 | subcommand, ackseq, blksize)
        except struct.error:
            pass
    return f.build(f.SDO_BLOCK_UPLOAD_COMMAND, dict(command=dict(subcommand=subcommand),
                                                    ackseq=ackseq, blksize=blksize))


def parse_block_upload_initiate_response(frame: bytes) -> tuple[bool, bool, int, int, int]:
    """SDO_BLOCK_UPLOAD_INITIATE_RESPONSE as (sc, s, index, subindex, size)."""
    try:
        cmd, index, sub, size = _MUX_CODE.unpack(frame)
    except struct.error:
        raise _frame_error(f.SDO_BLOCK_UPLOAD_INITIATE_RESPONSE, frame) from None
    if cmd >> 5 != _SCS.BLOCK_UPLOAD or cmd & 0x01:
        raise _frame_error(f.SDO_BLOCK_UPLOAD_INITIATE_RESPONSE, frame)
    return bool(cmd & 0x04), bool(cmd & 0x02), index, sub, size


def parse_block_upload_end(frame: bytes) -> tuple[int, int]:
    """SDO_BLOCK_UPLOAD_END as (n, crc)."""
    try:
        cmd, crc = _BLOCK_END.unpack(frame)
    except struct.error:
        raise _frame_error(f.SDO_BLOCK_UPLOAD_END, frame) from None
    if cmd >> 5 != _SCS.BLOCK_UPLOAD or not cmd & 0x01:
        raise _frame_error(f.SDO_BLOCK_UPLOAD_END, frame)
    return (cmd >> 2) & 7, crc


class _Transfer(IntEnum):
    IDLE = 0
    DOWNLOAD = 10
    UPLOAD = 20
    BLOCK_UPLOAD_INIT = 30     # initiate answered, waiting for "start"
    BLOCK_UPLOAD = 31          # a block sent, waiting for its acknowledge
    BLOCK_UPLOAD_END = 32      # end sent, waiting for the client's end response
    BLOCK_DOWNLOAD = 40        # receiving the segments of a block
    BLOCK_DOWNLOAD_END = 41    # last segment acknowledged, waiting for the client's end request


@dataclass(slots=True)
class _State:
    kind: _Transfer = _Transfer.IDLE
    index: int = 0
    sub: int = 0
    toggle: int = 0
    size: int | None = None
    buffer: bytearray | None = None
    data: bytes = b""
    offset: int = 0
    blksize: int = 0
    crc: bool = False
    block_start: int = 0       # offset of the first byte of the block in flight
    block_sent: int = 0        # segments in that block
    block_last: bool = False   # the block carries the last segment
    seq: int = 0               # block download: last segment received in sequence


_KIND = SimpleNamespace(**_Transfer.__members__)   # see _CCS


# no transfer open; never changed in place (every service checks the kind before it writes to
# the state), so one instance serves every idle moment
_IDLE = _State()


class SdoServer:
    """The device side of one SDO channel: one request payload in, one response out."""

    def __init__(self, od: ObjectDictionary, node_id: int, *, block_size: int = 127,
                 timeout_s: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        """``block_size``: segments per block this server asks for in a block download.
        ``timeout_s``: an open segmented or block transfer that saw no frame for this long is
        dropped when the next frame arrives, which is then served as a fresh request (so a
        master that vanished mid-transfer cannot leave the server deaf to new requests).
        ``clock`` returns seconds (injectable for tests)."""
        if not 1 <= block_size <= 127:
            raise ValueError(f"block size must be 1..127 segments, got {block_size}")
        if timeout_s <= 0:
            raise ValueError(f"timeout must be > 0 s, got {timeout_s}")
        self.od = od
        self.block_size = block_size
        self.timeout_s = float(timeout_s)
        self._clock = clock
        self._last_s = 0.0
        self.expired_transfers = 0
        self.node_id = check_node_id(node_id)
        self.rx_cobid = sdo_rx_cobid(node_id)
        self.tx_cobid = sdo_tx_cobid(node_id)
        self._s = _IDLE
        # the idle state of the request in service, naming its object for an abort: one
        # instance per server, reused (kind stays IDLE, so no service writes to it)
        self._request = _State()
        self._lock = threading.Lock()
        self.last_exception: BaseException | None = None  # an unexpected hook error, for debugging

    @property
    def busy(self) -> bool:
        """True while a segmented or block transfer is open."""
        return self._s.kind is not _KIND.IDLE

    @property
    def receiving_block(self) -> bool:
        """True while block download segments are expected: CiA 301 answers only the
        last segment of each block, so most of these frames get no response."""
        return self._s.kind is _KIND.BLOCK_DOWNLOAD

    def handle(self, data: bytes) -> bytes | None:
        """Answer one request (the payload of COB-ID 0x600+id) with at most one frame.

        Never raises. Block upload requests get abort 0x05040001 (use handle_all).
        """
        data = bytes(data)
        if len(data) == 8 and data[0] >> 5 == _CCS.BLOCK_UPLOAD:
            with self._lock:
                self._s = _IDLE
                return build_abort(int.from_bytes(data[1:3], "little"), data[3],
                                   SdoAbortCode.INVALID_COMMAND)
        frames = self.handle_all(data)
        return frames[0] if frames else None

    def handle_all(self, data: bytes) -> list[bytes]:
        """Answer one request with every frame it calls for, in order (none, one, or a
        whole block of a block upload). Never raises."""
        with self._lock:
            now = self._clock()
            if self._s.kind is not _KIND.IDLE and now - self._last_s > self.timeout_s:
                self._s = _IDLE
                self.expired_transfers += 1
            self._last_s = now
            try:
                out = self._handle(bytes(data))
            except SdoAbortError as exc:
                self._s = _IDLE
                return [build_abort(exc.index, exc.subindex, exc.code)]
            except Exception as exc:  # a hook's bug must not reach the bus
                self.last_exception = exc
                index, sub = self._s.index, self._s.sub
                self._s = _IDLE
                return [build_abort(index, sub, SdoAbortCode.GENERAL)]
        if out is None:
            return []
        return out if isinstance(out, list) else [out]

    def _at(self, index: int, sub: int) -> _State:
        s = self._request
        s.index = index
        s.sub = sub
        return s

    def _abort(self, code: int, index: int | None = None, sub: int | None = None) -> bytes:
        index = self._s.index if index is None else index
        sub = self._s.sub if sub is None else sub
        self._s = _IDLE
        return build_abort(index, sub, code)

    def _handle(self, data: bytes) -> bytes | None:
        # during a block download every frame is a segment (c | seqno), except 0x80:
        # sequence number 0 does not exist, so that byte is the client's abort
        if self._s.kind is _KIND.BLOCK_DOWNLOAD and data and data[0] != 0x80:
            return self._block_download_segment(data)
        if not data:
            return self._abort(SdoAbortCode.INVALID_COMMAND, 0, 0)
        ccs = data[0] >> 5
        if ccs == _CCS.ABORT:
            self._s = _IDLE
            return None
        if len(data) != 8:
            index = int.from_bytes(data[1:3], "little") if len(data) >= 3 else 0
            sub = data[3] if len(data) >= 4 else 0
            return self._abort(SdoAbortCode.INVALID_COMMAND, index, sub)
        return self._SERVICES[ccs](self, data)

    def _undefined(self, data: bytes) -> bytes:   # ccs 7
        index = int.from_bytes(data[1:3], "little")
        return self._abort(SdoAbortCode.INVALID_COMMAND, index, data[3])

    def _initiate_upload(self, data: bytes) -> bytes:
        # The most frequent request of all, served here in one step: _initiate_upload_of and
        # parse_addressed inlined (five calls less per request; _handle checked the 8 bytes).
        _cmd, index, sub = _MUX.unpack_from(data)
        s = self._request      # self._at(index, sub): the object an abort names
        s.index = index
        s.sub = sub
        self._s = s
        value = self.od.read_raw(index, sub)
        if 1 <= len(value) <= 4:
            self._s = _IDLE
            return _MUX_DATA.pack(_EXPEDITED_UPLOAD[len(value)], index, sub,
                                  value.ljust(4, b"\x00"))
        return self._initiate_upload_of(index, sub, value)

    # --- download ------------------------------------------------------------
    def _initiate_download(self, data: bytes) -> bytes:
        _cs, n, e, s, index, sub, req_data = parse_initiate(data)
        self._s = self._at(index, sub)
        entry = self.od.check_writable(index, sub)
        if e:
            if s:
                payload = req_data[: 4 - n]
            else:  # size not indicated: the object's own size, else all 4 bytes
                size = type_size(entry.data_type)
                payload = req_data[:size] if size is not None and size <= 4 else req_data
            self.od.write_raw(index, sub, payload)
            self._s = _IDLE
            return build_initiate_download_response(index, sub)
        size = int.from_bytes(req_data, "little") if s else None
        fixed = type_size(entry.data_type)
        if size is not None and fixed is not None and size != fixed:
            code = SdoAbortCode.LENGTH_TOO_HIGH if size > fixed else SdoAbortCode.LENGTH_TOO_LOW
            raise SdoAbortError(code, index, sub)
        if size is not None and size > MAX_SEGMENTED_BYTES:
            raise SdoAbortError(SdoAbortCode.OUT_OF_MEMORY, index, sub)
        self._s = _State(_KIND.DOWNLOAD, index, sub, 0, size, bytearray())
        return build_initiate_download_response(index, sub)

    def _download_segment(self, data: bytes) -> bytes:
        _cs, t, n, c, chunk = parse_segment(data)
        s = self._s
        if s.kind is not _KIND.DOWNLOAD:
            return self._abort(SdoAbortCode.INVALID_COMMAND)
        if t != s.toggle:
            return self._abort(SdoAbortCode.TOGGLE_NOT_ALTERNATED)
        s.buffer += chunk[: 7 - n]
        if len(s.buffer) > (s.size if s.size is not None else MAX_SEGMENTED_BYTES):
            code = SdoAbortCode.LENGTH_MISMATCH if s.size is not None else SdoAbortCode.OUT_OF_MEMORY
            return self._abort(code)
        toggle = s.toggle
        if c:
            if s.size is not None and len(s.buffer) != s.size:
                return self._abort(SdoAbortCode.LENGTH_MISMATCH)
            self.od.write_raw(s.index, s.sub, bytes(s.buffer))
            self._s = _IDLE
        else:
            s.toggle ^= 1
        return build_toggle(_SCS.DOWNLOAD_SEGMENT, toggle)

    # --- upload --------------------------------------------------------------
    def _initiate_upload_of(self, index: int, sub: int, data: bytes | None = None) -> bytes:
        """The response to an initiate upload of ``index:sub`` (``data``: its value when
        already read)."""
        self._s = self._at(index, sub)
        if data is None:
            data = self.od.read_raw(index, sub)  # DOMAIN: snapshot taken here
        if 1 <= len(data) <= 4:
            self._s = _IDLE
            # build_initiate(INITIATE_UPLOAD, index, sub, data, None) without its checks
            return _MUX_DATA.pack(_EXPEDITED_UPLOAD[len(data)], index, sub, data.ljust(4, b"\x00"))
        self._s = _State(_KIND.UPLOAD, index, sub, 0, len(data), None, data, 0)
        return build_initiate(_SCS.INITIATE_UPLOAD, index, sub, None, len(data))

    def _upload_segment(self, data: bytes) -> bytes:
        _cs, t = parse_toggle(data)
        s = self._s
        if s.kind is not _KIND.UPLOAD:
            return self._abort(SdoAbortCode.INVALID_COMMAND)
        if t != s.toggle:
            return self._abort(SdoAbortCode.TOGGLE_NOT_ALTERNATED)
        chunk = s.data[s.offset : s.offset + 7]
        s.offset += len(chunk)
        last = s.offset >= len(s.data)
        frame = build_segment(_SCS.UPLOAD_SEGMENT, s.toggle, chunk, last)
        if last:
            self._s = _IDLE
        else:
            s.toggle ^= 1
        return frame


    # --- block download --------------------------------------------------------
    def _block_download(self, data: bytes) -> bytes | None:
        if data[0] & 0x01 == 0:   # initiate
            req = f.parse(f.SDO_BLOCK_DOWNLOAD_INITIATE, data)
            index, sub = req.index, req.subindex
            self._s = self._at(index, sub)
            entry = self.od.check_writable(index, sub)
            size = req.size if req.command.s else None
            fixed = type_size(entry.data_type)
            if size is not None and fixed is not None and size != fixed:
                code = SdoAbortCode.LENGTH_TOO_HIGH if size > fixed else SdoAbortCode.LENGTH_TOO_LOW
                raise SdoAbortError(code, index, sub)
            if size is not None and size > MAX_SEGMENTED_BYTES:
                raise SdoAbortError(SdoAbortCode.OUT_OF_MEMORY, index, sub)
            self._s = _State(_KIND.BLOCK_DOWNLOAD, index, sub, size=size, buffer=bytearray(),
                             blksize=self.block_size, crc=req.command.cc)
            return f.build(f.SDO_BLOCK_DOWNLOAD_RESPONSE, dict(
                command=dict(sc=True, subcommand=f.BlockDownloadCommand.INITIATE),
                index=index, subindex=sub, blksize=self.block_size))
        s = self._s
        if s.kind is not _KIND.BLOCK_DOWNLOAD_END:
            return self._abort(SdoAbortCode.INVALID_COMMAND)
        end = f.parse(f.SDO_BLOCK_DOWNLOAD_END, data)
        if end.command.n > len(s.buffer):
            return self._abort(SdoAbortCode.LENGTH_MISMATCH)
        value = bytes(s.buffer[: len(s.buffer) - end.command.n])
        if s.size is not None and len(value) != s.size:
            return self._abort(SdoAbortCode.LENGTH_MISMATCH)
        if s.crc and crc16_ccitt(value) != end.crc:
            return self._abort(SdoAbortCode.CRC_ERROR)
        self.od.write_raw(s.index, s.sub, value)
        self._s = _IDLE
        return f.build(f.SDO_BLOCK_DOWNLOAD_ACK, dict(
            command=dict(subcommand=f.BlockDownloadCommand.END), ackseq=0, blksize=0))

    def _block_download_segment(self, data: bytes) -> bytes | None:
        s = self._s
        if len(data) != 8:
            return self._abort(SdoAbortCode.INVALID_COMMAND)
        last, seqno, chunk = parse_block_segment(data)
        if seqno == s.seq + 1:   # out-of-sequence segments are dropped
            s.seq += 1
            s.buffer += chunk
            s.block_last = last
            if len(s.buffer) > MAX_SEGMENTED_BYTES + 7:
                return self._abort(SdoAbortCode.OUT_OF_MEMORY)
        if not (last or seqno >= s.blksize):
            return None   # the block goes on: no answer
        ack = f.build(f.SDO_BLOCK_DOWNLOAD_ACK, dict(
            command=dict(subcommand=f.BlockDownloadCommand.ACKNOWLEDGE), ackseq=s.seq,
            blksize=s.blksize))
        if s.block_last and s.seq > 0 and seqno == s.seq:
            s.kind = _KIND.BLOCK_DOWNLOAD_END
        s.seq = 0
        return ack

    # --- block upload ----------------------------------------------------------
    def _block_upload(self, data: bytes):
        sub_cmd = data[0] & 0x03
        s = self._s
        if sub_cmd == f.BlockUploadCommand.INITIATE:
            req = f.parse(f.SDO_BLOCK_UPLOAD_INITIATE, data)
            index, sub = req.index, req.subindex
            self._s = self._at(index, sub)
            if not 1 <= req.blksize <= 127:
                raise SdoAbortError(SdoAbortCode.INVALID_BLOCK_SIZE, index, sub)
            value = self.od.read_raw(index, sub)
            if req.pst and len(value) <= req.pst:   # protocol switch: answer as a normal upload
                return self._initiate_upload_of(index, sub)
            self._s = _State(_KIND.BLOCK_UPLOAD_INIT, index, sub, size=len(value), data=value,
                             blksize=req.blksize, crc=req.command.cc)
            return f.build(f.SDO_BLOCK_UPLOAD_INITIATE_RESPONSE, dict(
                command=dict(sc=True, s=True), index=index, subindex=sub, size=len(value)))
        cmd = f.parse(f.SDO_BLOCK_UPLOAD_COMMAND, data)
        if sub_cmd == f.BlockUploadCommand.START:
            if s.kind is not _KIND.BLOCK_UPLOAD_INIT:
                return self._abort(SdoAbortCode.INVALID_COMMAND)
            return self._send_block(0)
        if sub_cmd == f.BlockUploadCommand.ACKNOWLEDGE:
            if s.kind is not _KIND.BLOCK_UPLOAD:
                return self._abort(SdoAbortCode.INVALID_COMMAND)
            if cmd.ackseq > s.block_sent:
                return self._abort(SdoAbortCode.INVALID_SEQUENCE)
            if not 1 <= cmd.blksize <= 127:
                return self._abort(SdoAbortCode.INVALID_BLOCK_SIZE)
            s.blksize = cmd.blksize
            if cmd.ackseq == s.block_sent and s.block_last:
                n = (7 - len(s.data) % 7) % 7 if s.data else 7
                crc = crc16_ccitt(s.data) if s.crc else 0
                s.kind = _KIND.BLOCK_UPLOAD_END
                return f.build(f.SDO_BLOCK_UPLOAD_END, dict(command=dict(n=n), crc=crc))
            # the next block, or a retransmission from the first segment not acknowledged
            return self._send_block(s.block_start + 7 * cmd.ackseq)
        # END: the client's end response closes the transfer, no answer
        if s.kind is not _KIND.BLOCK_UPLOAD_END:
            return self._abort(SdoAbortCode.INVALID_COMMAND)
        self._s = _IDLE
        return None

    def _send_block(self, start: int) -> list[bytes]:
        s = self._s
        frames = []
        pos = start
        last = False
        for seqno in range(1, s.blksize + 1):
            chunk = s.data[pos : pos + 7]
            pos += 7
            last = pos >= len(s.data)
            frames.append(build_block_segment(seqno, chunk, last))
            if last:
                break
        s.kind = _KIND.BLOCK_UPLOAD
        s.block_start, s.block_sent, s.block_last = start, len(frames), last
        return frames

    # the service of each client command specifier (ClientCommand), abort (4) served above
    _SERVICES = (_download_segment, _initiate_download, _initiate_upload, _upload_segment, None,
                 _block_upload, _block_download, _undefined)


class SdoClient:
    """The master side of the default SDO channel of one node.

    ``timeout`` (s) is the wait for each response; an initiate request is
    re-sent up to ``retries`` times before SdoTimeoutError. A silent server
    during a segmented transfer gets abort 0x05040000 and the client raises
    SdoTimeoutError (re-sending a segment would break the toggle sequence).
    On its own protocol errors the client sends the abort frame (CiA 301) and
    raises SdoAbortError with that code. An initiate response or abort that names
    another object is a late answer to an earlier transfer: it is skipped (counted in
    ``stale_frames``) and the client keeps waiting within the same timeout.

    ``busy`` (optional) says that the server is alive but behind: an emulated drive in lockstep
    still simulating the SYNCs sent before the request, whose heartbeat keeps coming. While it
    returns True a timeout is not a lost answer: the client waits on, without re-sending (a
    second request would meet the first one still queued), for at most ``busy_limit_s`` per
    response; each extension is counted in ``busy_waits``. Without ``busy`` (a real drive, whose
    SDO server answers in milliseconds) the timeout is the timeout.
    """

    def __init__(self, port: "CanPort", node_id: int, timeout: float = 0.5, retries: int = 2,
                 *, busy: Callable[[], bool] | None = None, busy_limit_s: float = 60.0) -> None:
        self.node_id = check_node_id(node_id)
        if timeout <= 0:
            raise ValueError(f"timeout must be > 0 s, got {timeout}")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        if not busy_limit_s > 0:
            raise ValueError(f"busy_limit_s must be > 0 s, got {busy_limit_s}")
        self.port = port
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.busy = busy
        self.busy_limit_s = float(busy_limit_s)
        self.busy_waits = 0
        self.rx_cobid = sdo_rx_cobid(node_id)  # we send here
        self.tx_cobid = sdo_tx_cobid(node_id)  # the server answers here
        # SimpleQueue: put and a get with timeout are single C calls, where queue.Queue runs
        # a Condition in Python on both sides of every response
        self._responses: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._lock = threading.Lock()  # one transfer at a time
        self.stale_frames = 0  # responses skipped because they named another object
        self._unsubscribe = port.subscribe(self.tx_cobid, self._on_frame)

    def close(self) -> None:
        self._unsubscribe()

    def _on_frame(self, can_id: int, data: bytes, timestamp: float) -> None:
        self._responses.put(bytes(data))

    # --- plumbing --------------------------------------------------------------
    def _drain(self) -> None:
        responses = self._responses
        while not responses.empty():   # only this thread takes from the queue
            responses.get_nowait()

    def _wait(self) -> bytes | None:
        try:
            return self._responses.get(timeout=self.timeout)
        except queue.Empty:
            pass
        return self._wait_while_busy(time.monotonic() - self.timeout)

    def _wait_while_busy(self, since: float) -> bytes | None:
        """After a timeout: wait on while ``busy()`` says the server is alive but behind, up
        to ``busy_limit_s`` after ``since``; None when it is not (or no longer) busy."""
        if self.busy is None:
            return None
        while time.monotonic() - since < self.busy_limit_s and self.busy():
            self.busy_waits += 1
            try:
                return self._responses.get(timeout=self.timeout)
            except queue.Empty:
                continue
        return None

    def _responses_until_timeout(self):
        """The responses that come within the timeout (extended while the server is busy)."""
        start = time.monotonic()
        deadline = start + self.timeout
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                yield self._responses.get(timeout=remaining)
            except queue.Empty:
                break
        while (late := self._wait_while_busy(start)) is not None:
            yield late

    def _request(self, frame: bytes, index: int, sub: int, *, retry: bool) -> bytes:
        attempts = 1 + (self.retries if retry else 0)
        for _ in range(attempts):
            self._drain()
            self.port.send(self.rx_cobid, frame)
            for response in self._responses_until_timeout():
                if self._stale(response, index, sub, initiate=retry):
                    self.stale_frames += 1
                    continue
                return self._check_abort(response, index, sub)
            if retry:
                # close whatever the server may still hold open (a half-done transfer, a
                # block download that swallows frames) before asking again
                self._send_abort(index, sub, SdoAbortCode.TIMED_OUT)
        if not retry:
            self._send_abort(index, sub, SdoAbortCode.TIMED_OUT)
        raise SdoTimeoutError(
            f"node {self.node_id}: no SDO response for 0x{index:04X}:{sub:02X} within "
            f"{self.timeout} s ({attempts} attempt{'s' if attempts > 1 else ''})")

    @staticmethod
    def _stale(response: bytes, index: int, sub: int, initiate: bool = False) -> bool:
        """A response that names another object (initiate responses and aborts carry the
        multiplexer) belongs to an earlier transfer, e.g. a late answer after a timeout.
        The answer to an initiate request always names its object, so there an unaddressed
        frame (a segment of a block the server was still sending when the client aborted it)
        is stale too."""
        if len(response) != 8:
            return False
        scs = response[0] >> 5
        addressed = scs in (_SCS.ABORT, _SCS.INITIATE_UPLOAD,
                            _SCS.INITIATE_DOWNLOAD) or (
            scs == _SCS.BLOCK_UPLOAD and not response[0] & 0x01) or (
            scs == _SCS.BLOCK_DOWNLOAD and not response[0] & 0x03)
        if not addressed:
            return initiate
        return (int.from_bytes(response[1:3], "little"), response[3]) != (index, sub)

    def _check_abort(self, response: bytes, index: int, sub: int) -> bytes:
        if len(response) != 8:
            self._fail(index, sub, SdoAbortCode.INVALID_COMMAND)
        if response[0] >> 5 == _SCS.ABORT:
            index, sub, code = parse_abort(response)
            raise SdoAbortError(code, index, sub)
        return response

    def _send_abort(self, index: int, sub: int, code: int) -> None:
        self.port.send(self.rx_cobid, build_abort(index, sub, code))

    def _fail(self, index: int, sub: int, code: int):
        self._send_abort(index, sub, code)
        raise SdoAbortError(code, index, sub, "detected by the client")

    def _expect(self, response: bytes, scs: int, index: int, sub: int, *, addressed: bool) -> None:
        if response[0] >> 5 != scs:
            self._fail(index, sub, SdoAbortCode.INVALID_COMMAND)
        if addressed and (int.from_bytes(response[1:3], "little") != index or response[3] != sub):
            self._fail(index, sub, SdoAbortCode.INVALID_COMMAND)

    @contextlib.contextmanager
    def _transfer(self, index: int, sub: int):
        """One transfer at a time; a transfer left by anything but an SDO error (Ctrl-C's
        KeyboardInterrupt, a bus error) sends the abort frame, so that the server does not stay
        in the middle of it and refuse the next request (CiA 301: either side may abort)."""
        with self._lock:
            try:
                yield
            except (SdoAbortError, SdoTimeoutError):
                raise                      # the abort was received, or already sent
            except BaseException:
                try:
                    self._send_abort(index, sub, SdoAbortCode.GENERAL)
                except Exception:          # the bus itself may be what failed
                    pass
                raise

    # --- services --------------------------------------------------------------
    def upload(self, index: int, sub: int) -> bytes:
        """Read the raw bytes of an object (expedited or segmented, as the server chooses)."""
        with self._transfer(index, sub):
            response = self._request(build_initiate_upload_request(index, sub), index, sub, retry=True)
            return self._upload_after_initiate(response, index, sub)

    def _upload_after_initiate(self, response: bytes, index: int, sub: int) -> bytes:
        self._expect(response, _SCS.INITIATE_UPLOAD, index, sub, addressed=True)
        _cs, n, e, s, _index, _sub, data = parse_initiate(response)
        if e:
            return data[: 4 - n] if s else data
        size = int.from_bytes(data, "little") if s else None
        out = bytearray()
        toggle = 0
        while True:
            seg = self._request(build_toggle(_CCS.UPLOAD_SEGMENT, toggle), index, sub,
                                retry=False)
            self._expect(seg, _SCS.UPLOAD_SEGMENT, index, sub, addressed=False)
            _cs, t, n, last, chunk = parse_segment(seg)
            if t != toggle:
                self._fail(index, sub, SdoAbortCode.TOGGLE_NOT_ALTERNATED)
            out += chunk[: 7 - n]
            if size is not None and len(out) > size:
                self._fail(index, sub, SdoAbortCode.LENGTH_MISMATCH)
            if last:
                break
            toggle ^= 1
        if size is not None and len(out) != size:
            self._fail(index, sub, SdoAbortCode.LENGTH_MISMATCH)
        return bytes(out)

    def upload_block(self, index: int, sub: int, blksize: int = 127, *, crc: bool = True) -> bytes:
        """Read an object with SDO block upload (CRC checked when both sides support it).

        A server that switches to the normal protocol (answering with an initiate upload
        response, as CiA 301 allows) is followed transparently. A lost segment is
        re-requested through the block acknowledge.
        """
        if not 1 <= blksize <= 127:
            raise ValueError(f"block size must be 1..127 segments, got {blksize}")
        with self._transfer(index, sub):
            request = build_block_upload_initiate(index, sub, blksize, crc=crc)
            response = self._request(request, index, sub, retry=True)
            if response[0] >> 5 == _SCS.INITIATE_UPLOAD:
                return self._upload_after_initiate(response, index, sub)
            if response[0] >> 5 != _SCS.BLOCK_UPLOAD or response[0] & 0x01:
                self._fail(index, sub, SdoAbortCode.INVALID_COMMAND)
            sc, s, init_index, init_sub, init_size = parse_block_upload_initiate_response(response)
            if (init_index, init_sub) != (index, sub):
                self._fail(index, sub, SdoAbortCode.INVALID_COMMAND)
            size = init_size if s else None
            use_crc = crc and sc
            self._drain()
            self.port.send(self.rx_cobid, build_block_upload_command(f.BlockUploadCommand.START))
            out = bytearray()
            finished = False
            while not finished:
                ackseq = 0
                while True:
                    frame = self._next_block_frame(index, sub)
                    last, seqno, chunk = parse_block_segment(frame)
                    if seqno == ackseq + 1:
                        ackseq += 1
                        out += chunk
                        finished = last
                    if last or seqno >= blksize:
                        break
                self.port.send(self.rx_cobid, build_block_upload_command(
                    f.BlockUploadCommand.ACKNOWLEDGE, ackseq, blksize))
            end = self._next_block_frame(index, sub)
            if end[0] >> 5 != _SCS.BLOCK_UPLOAD or not end[0] & 0x01:
                self._fail(index, sub, SdoAbortCode.INVALID_COMMAND)
            n, end_crc = parse_block_upload_end(end)
            del out[len(out) - n:]
            if size is not None and len(out) != size:
                self._fail(index, sub, SdoAbortCode.LENGTH_MISMATCH)
            if use_crc and crc16_ccitt(bytes(out)) != end_crc:
                self._fail(index, sub, SdoAbortCode.CRC_ERROR)
            self.port.send(self.rx_cobid, build_block_upload_command(f.BlockUploadCommand.END))
            return bytes(out)

    def download_block(self, index: int, sub: int, data: bytes, *, crc: bool = True) -> None:
        """Write an object with SDO block download (size indicated, CRC when both support it).

        Segments the server did not acknowledge are sent again in the next block.
        """
        data = bytes(data)
        with self._transfer(index, sub):
            request = f.build(f.SDO_BLOCK_DOWNLOAD_INITIATE, dict(
                command=dict(cc=crc, s=True), index=index, subindex=sub, size=len(data)))
            response = self._request(request, index, sub, retry=True)
            if response[0] >> 5 != _SCS.BLOCK_DOWNLOAD or response[0] & 0x03 != 0:
                self._fail(index, sub, SdoAbortCode.INVALID_COMMAND)
            init = f.parse(f.SDO_BLOCK_DOWNLOAD_RESPONSE, response)
            if (init.index, init.subindex) != (index, sub):
                self._fail(index, sub, SdoAbortCode.INVALID_COMMAND)
            blksize = init.blksize
            use_crc = crc and init.command.sc
            segments = [data[i : i + 7] for i in range(0, len(data), 7)] or [b""]
            pos = 0
            while pos < len(segments):
                if not 1 <= blksize <= 127:
                    self._fail(index, sub, SdoAbortCode.INVALID_BLOCK_SIZE)
                block = segments[pos : pos + blksize]
                for seqno, chunk in enumerate(block, start=1):
                    last = pos + seqno == len(segments)
                    self.port.send(self.rx_cobid, build_block_segment(seqno, chunk, last))
                ack = self._next_block_frame(index, sub)
                if ack[0] >> 5 != _SCS.BLOCK_DOWNLOAD or ack[0] & 0x03 != 2:
                    self._fail(index, sub, SdoAbortCode.INVALID_COMMAND)
                msg = f.parse(f.SDO_BLOCK_DOWNLOAD_ACK, ack)
                if msg.ackseq > len(block):
                    self._fail(index, sub, SdoAbortCode.INVALID_SEQUENCE)
                pos += msg.ackseq
                blksize = msg.blksize
            n = (7 - len(data) % 7) % 7 if data else 7
            end = f.build(f.SDO_BLOCK_DOWNLOAD_END, dict(
                command=dict(n=n), crc=crc16_ccitt(data) if use_crc else 0))
            response = self._request(end, index, sub, retry=False)
            if response[0] >> 5 != _SCS.BLOCK_DOWNLOAD or response[0] & 0x03 != 1:
                self._fail(index, sub, SdoAbortCode.INVALID_COMMAND)

    def _next_block_frame(self, index: int, sub: int) -> bytes:
        frame = self._wait()
        if frame is None:
            self._send_abort(index, sub, SdoAbortCode.TIMED_OUT)
            raise SdoTimeoutError(f"node {self.node_id}: block upload of 0x{index:04X}:{sub:02X} "
                                  f"stalled (no frame within {self.timeout} s)")
        if len(frame) != 8:
            self._fail(index, sub, SdoAbortCode.INVALID_COMMAND)
        if frame[0] == 0x80:   # an abort (a segment never has sequence number 0)
            index, sub, code = parse_abort(frame)
            raise SdoAbortError(code, index, sub)
        return frame

    def download(self, index: int, sub: int, data: bytes) -> None:
        """Write raw bytes: expedited for 1..4 bytes, segmented (size indicated) otherwise."""
        data = bytes(data)
        with self._transfer(index, sub):
            if 1 <= len(data) <= 4:
                frame = build_initiate(_CCS.INITIATE_DOWNLOAD, index, sub, data, None)
                response = self._request(frame, index, sub, retry=True)
                self._expect(response, _SCS.INITIATE_DOWNLOAD, index, sub, addressed=True)
                return
            frame = build_initiate(_CCS.INITIATE_DOWNLOAD, index, sub, None, len(data))
            response = self._request(frame, index, sub, retry=True)
            self._expect(response, _SCS.INITIATE_DOWNLOAD, index, sub, addressed=True)
            toggle = 0
            offset = 0
            while True:
                chunk = data[offset : offset + 7]
                offset += len(chunk)
                last = offset >= len(data)
                seg = build_segment(_CCS.DOWNLOAD_SEGMENT, toggle, chunk, last)
                response = self._request(seg, index, sub, retry=False)
                self._expect(response, _SCS.DOWNLOAD_SEGMENT, index, sub, addressed=False)
                if (response[0] >> 4) & 1 != toggle:
                    self._fail(index, sub, SdoAbortCode.TOGGLE_NOT_ALTERNATED)
                if last:
                    return
                toggle ^= 1

    def read(self, index: int, sub: int, data_type: DataType) -> object:
        """Upload and decode. An expedited answer without size is cut to the type's size."""
        data = self.upload(index, sub)
        size = type_size(data_type)
        if size is not None and len(data) > size:
            data = data[:size]
        return decode_value(data_type, data)

    def write(self, index: int, sub: int, value: object, data_type: DataType) -> None:
        """Encode ``value`` as ``data_type`` and download it."""
        self.download(index, sub, encode_value(data_type, value))


__all__ = ["SdoServer", "SdoClient", "MAX_SEGMENTED_BYTES", "build_abort", "build_initiate",
           "build_segment", "build_toggle", "build_initiate_upload_request",
           "build_initiate_download_response", "ProtocolError"]
