"""CAN traces: read any format python-can reads, and recover the drive's log from them.

A session's trace (or a ``candump -L`` recording made beside it) holds every SDO transfer of
the drive's log buffer (object 0x2F10:02, a DOMAIN of packed LOG_RECORDs). ``log_from_trace``
re-assembles those uploads passively, exactly as CiA 301 frames them (expedited, segmented
with toggle bit and unused-byte counts, and block upload), and decodes the records. A trace that
cannot be parsed raises TraceError naming the file and the line (or byte offset for BLF).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import can
import numpy as np

from protocol.vendor import LOG_DTYPE, LOG_INDEX, LOG_RECORD_SIZE, LogSub, decode_records
from tools.errors import ToolsError

TEXT_READERS = {
    ".log": can.CanutilsLogReader,
    ".asc": can.ASCReader,
    ".trc": can.TRCReader,
    ".csv": can.CSVReader,
}
BINARY_READERS = {".blf": can.BLFReader}
TRACE_SUFFIXES = tuple(TEXT_READERS) + tuple(BINARY_READERS)

LOG_RECORDS_SUB = LogSub.RECORDS


class TraceError(ToolsError, ValueError):
    """A trace file that cannot be used; the message names the file and the line."""


class _LineCounter:
    """A text file wrapper that counts the lines a reader has consumed."""

    def __init__(self, fh) -> None:
        self._fh = fh
        self.line = 0

    def __iter__(self):
        return self

    def __next__(self) -> str:
        text = self._fh.readline()
        if not text:
            raise StopIteration
        self.line += 1
        return text

    def readline(self, *args) -> str:
        text = self._fh.readline(*args)
        if text:
            self.line += 1
        return text

    def __getattr__(self, name):
        return getattr(self._fh, name)


def read_frames(path: str | Path) -> Iterator[tuple[int, bytes, float]]:
    """Yield (can_id, data, timestamp) of every data frame in a trace file."""
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise TraceError(f"{path}: no such file")
    if suffix in TEXT_READERS:
        with open(path, encoding="ascii", errors="strict", newline=None) as fh:
            counter = _LineCounter(fh)
            reader = TEXT_READERS[suffix](counter)
            it = iter(reader)
            while True:
                try:
                    msg = next(it)
                except StopIteration:
                    break
                except (ValueError, IndexError, KeyError, TypeError, UnicodeDecodeError) as exc:
                    raise TraceError(
                        f"{path}:{counter.line}: cannot parse this line as a "
                        f"{suffix} CAN frame ({exc.__class__.__name__}: {exc})") from None
                if not msg.is_error_frame and not msg.is_remote_frame:
                    yield msg.arbitration_id, bytes(msg.data), msg.timestamp
    elif suffix in BINARY_READERS:
        size = os.path.getsize(path)
        try:
            reader = can.BLFReader(str(path))
        except Exception as exc:  # python-can raises struct.error, BLFParseError, ...
            raise TraceError(f"{path}: not a BLF file ({exc.__class__.__name__}: {exc})") from None
        if reader.file_size and size < reader.file_size:
            reader.stop()
            raise TraceError(
                f"{path}: truncated BLF file (header says {reader.file_size} bytes, "
                f"the file has {size})")
        count = 0
        try:
            for msg in reader:
                count += 1
                if not msg.is_error_frame and not msg.is_remote_frame:
                    yield msg.arbitration_id, bytes(msg.data), msg.timestamp
        except Exception as exc:
            raise TraceError(
                f"{path}: corrupt BLF data after frame {count} at byte "
                f"{reader.file.tell()} ({exc.__class__.__name__}: {exc})") from None
        finally:
            reader.stop()
        if reader.object_count and count < reader.object_count:
            raise TraceError(
                f"{path}: truncated BLF file ({count} of {reader.object_count} frames)")
    else:
        raise TraceError(
            f"{path}: unknown trace format {suffix!r} (known: {', '.join(TRACE_SUFFIXES)})")


@dataclass
class _Upload:
    index: int
    sub: int
    data: bytearray
    size: int | None
    toggle: int = 0
    block: bool = False
    block_seq: int = 0
    block_buf: bytearray | None = None


class LogRecovery:
    """Passive decoder of the SDO uploads of the log DOMAIN, kept apart per node."""

    def __init__(self) -> None:
        self._uploads: dict[int, _Upload] = {}
        self.chunks: dict[int, list[bytes]] = {}    # node id -> uploaded log data, in order
        self.frames = 0

    def feed(self, can_id: int, data: bytes) -> None:
        self.frames += 1
        if 0x601 <= can_id <= 0x67F:
            self._request(can_id - 0x600, data)
        elif 0x581 <= can_id <= 0x5FF:
            self._response(can_id - 0x580, data)

    def nodes(self) -> list[int]:
        """The nodes whose log uploads hold at least one record."""
        return [n for n in sorted(self.chunks) if len(self.records(n))]

    def _request(self, node: int, d: bytes) -> None:
        if len(d) < 1:
            return
        ccs = d[0] >> 5
        if ccs == 2 and len(d) >= 4:  # initiate upload
            self._uploads[node] = _Upload(d[1] | d[2] << 8, d[3], bytearray(), None)
        elif ccs == 5 and len(d) >= 4 and (d[0] & 0x03) == 0:  # block upload initiate
            self._uploads[node] = _Upload(d[1] | d[2] << 8, d[3], bytearray(), None, block=True)
        elif ccs == 4:  # abort by the client
            self._uploads.pop(node, None)
        elif ccs == 1:  # a download cancels nothing but starts no upload
            pass

    def _response(self, node: int, d: bytes) -> None:
        up = self._uploads.get(node)
        if up is None or len(d) < 1:
            return
        if up.block and up.block_buf is not None:
            self._block_segment(node, up, d)
            return
        scs = d[0] >> 5
        if scs == 4:
            self._uploads.pop(node, None)
            return
        if up.block:
            if scs == 6 and len(d) == 8:  # block upload initiate response
                up.size = int.from_bytes(d[4:8], "little") if d[0] & 0x02 else None
                up.block_buf = bytearray()
            elif scs == 2:  # server fell back to a normal upload
                up.block = False
                self._initiate_response(node, up, d)
            return
        if scs == 2:
            self._initiate_response(node, up, d)
        elif scs == 0 and len(d) == 8:
            n = (d[0] >> 1) & 0x07
            up.data += d[1:8 - n]
            if d[0] & 0x01:
                self._complete(node, up)

    def _initiate_response(self, node: int, up: _Upload, d: bytes) -> None:
        if len(d) != 8:
            return
        if d[0] & 0x02:  # expedited
            n = (d[0] >> 2) & 0x03 if d[0] & 0x01 else 0
            up.data = bytearray(d[4:8 - n])
            self._complete(node, up)
        else:
            up.size = int.from_bytes(d[4:8], "little") if d[0] & 0x01 else None

    def _block_segment(self, node: int, up: _Upload, d: bytes) -> None:
        # During a block, server frames are segments: bit 7 = last, bits 0-6 = seqno; the
        # end frame (scs 6, ss 1) carries the unused-byte count of the last segment.
        if up.block_seq == -1:  # waiting for "end block upload"
            if len(d) == 8 and d[0] >> 5 == 6 and d[0] & 0x03 == 1:
                n = (d[0] >> 2) & 0x07
                if n:
                    del up.data[-n:]
                self._complete(node, up)
            elif d[0] >> 5 == 4:
                self._uploads.pop(node, None)
            return
        if len(d) != 8:
            return
        seqno = d[0] & 0x7F
        if seqno == up.block_seq + 1:
            up.block_seq = seqno
            up.data += d[1:8]
            if d[0] & 0x80:
                up.block_seq = -1
        elif seqno == 1 and up.block_seq != 0:
            # a new sub-block after the client's acknowledgement
            up.block_seq = 1
            up.data += d[1:8]
            if d[0] & 0x80:
                up.block_seq = -1

    def _complete(self, node: int, up: _Upload) -> None:
        self._uploads.pop(node, None)
        if up.index == LOG_INDEX and up.sub == LOG_RECORDS_SUB and up.data:
            self.chunks.setdefault(node, []).append(bytes(up.data))

    def records(self, node: int) -> np.ndarray:
        """Every log record of ``node`` seen, in sequence order, each once."""
        parts = []
        for chunk in self.chunks.get(node, ()):
            if len(chunk) % LOG_RECORD_SIZE:
                continue
            parts.append(decode_records(chunk))
        if not parts:
            return np.zeros(0, dtype=LOG_DTYPE)
        recs = np.concatenate(parts)
        # np.unique gives the first occurrence of each seq, in seq order (retries repeat data).
        _, first = np.unique(recs["seq"], return_index=True)
        return recs[first]


def _nodes_text(nodes: list[int]) -> str:
    return (f"node {nodes[0]}" if len(nodes) == 1
            else "nodes " + ", ".join(str(n) for n in nodes))


def log_from_trace(path: str | Path, node_id: int | None = None) -> np.ndarray:
    """The drive log records of ``node_id`` recovered from the log uploads in a trace file.

    ``node_id`` None: the trace must hold the log of exactly one node. A node the trace holds
    no log of raises TraceError naming the nodes whose log it does hold.
    """
    rec = LogRecovery()
    for can_id, data, _ in read_frames(path):
        rec.feed(can_id, data)
    nodes = rec.nodes()
    if not nodes:
        raise TraceError(
            f"{path}: no upload of the drive log (object 0x2F10:02) in {rec.frames} frames; "
            "record the whole session, e.g. with `candump -L vcan0 > trace.log`")
    if node_id is None:
        if len(nodes) > 1:
            raise TraceError(f"{path}: the trace holds the logs of {_nodes_text(nodes)}; "
                             "choose one with --node-id")
        node_id = nodes[0]
    if node_id not in nodes:
        raise TraceError(
            f"{path}: no upload of the log of node {node_id} in {rec.frames} frames; the trace "
            f"holds the log of {_nodes_text(nodes)}: give --node-id {nodes[0]}")
    return rec.records(node_id)
