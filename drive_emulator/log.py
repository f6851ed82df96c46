"""The drive's periodic log: a 40-byte record every log period, kept in a ring buffer.

Record layout (little-endian, 40 bytes), the format a master decodes from object 0x2F10:

| offset | field | type | unit |
|---|---|---|---|
| 0 | seq | UINT32 | record number, 0, 1, 2, ... without gaps |
| 4 | t_ms | UINT32 | simulated time of the sample |
| 8 | cmd_vel | REAL32 | mm/s, commanded velocity (after the position command filter) |
| 12 | act_vel | REAL32 | mm/s, detected motor velocity |
| 16 | cmd_pos | REAL32 | mm, commanded position |
| 20 | act_pos | REAL32 | mm, encoder position |
| 24 | cmd_trq | REAL32 | % rated, J_motor (1 + ratio setting/100) x commanded angular acceleration |
| 28 | act_trq | REAL32 | % rated, measured motor torque |
| 32 | following_error | REAL32 | mm, cmd_pos - act_pos |
| 36 | statusword | UINT16 | CiA 402 0x6041 at the sample |
| 38 | param_set | UINT16 | count of committed parameter sets (mod 65536) |
"""

from __future__ import annotations

import struct
import threading

import construct as cs
import numpy as np

LOG_RECORD = cs.Struct(
    "seq" / cs.Int32ul,
    "t_ms" / cs.Int32ul,
    "cmd_vel" / cs.Float32l,
    "act_vel" / cs.Float32l,
    "cmd_pos" / cs.Float32l,
    "act_pos" / cs.Float32l,
    "cmd_trq" / cs.Float32l,
    "act_trq" / cs.Float32l,
    "following_error" / cs.Float32l,
    "statusword" / cs.Int16ul,
    "param_set" / cs.Int16ul,
)
LOG_RECORD_SIZE = 40

LOG_DTYPE = np.dtype([
    ("seq", "<u4"), ("t_ms", "<u4"),
    ("cmd_vel", "<f4"), ("act_vel", "<f4"), ("cmd_pos", "<f4"), ("act_pos", "<f4"),
    ("cmd_trq", "<f4"), ("act_trq", "<f4"), ("following_error", "<f4"),
    ("statusword", "<u2"), ("param_set", "<u2"),
])

# the same layout for the hot path (struct is several times faster than construct)
_PACK = struct.Struct("<II7fHH")
assert _PACK.size == LOG_RECORD_SIZE == LOG_RECORD.sizeof() == LOG_DTYPE.itemsize


class LogRangeError(LookupError):
    """A read from a sequence number the buffer does not hold (overwritten or in the future)."""


def decode_records(data: bytes) -> np.ndarray:
    """Records (LOG_DTYPE) from a whole number of 40-byte records."""
    if len(data) % LOG_RECORD_SIZE:
        raise ValueError(f"log data length {len(data)} is not a multiple of {LOG_RECORD_SIZE}")
    return np.frombuffer(bytes(data), dtype=LOG_DTYPE).copy()


class LogBuffer:
    """Ring buffer of log records addressed by sequence number.

    ``newest_seq`` and ``oldest_seq`` are -1 while the buffer is empty. Appends and reads are
    serialised by a lock, so a bus thread may read while the control loop appends.
    """

    def __init__(self, capacity: int = 10000) -> None:
        if capacity < 1:
            raise ValueError(f"log capacity must be >= 1 (got {capacity})")
        self.capacity = int(capacity)
        self._buf = bytearray(self.capacity * LOG_RECORD_SIZE)
        self._next_seq = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return min(self._next_seq, self.capacity)

    @property
    def newest_seq(self) -> int:
        return self._next_seq - 1

    @property
    def oldest_seq(self) -> int:
        if self._next_seq == 0:
            return -1
        return max(0, self._next_seq - self.capacity)

    def clear(self) -> None:
        with self._lock:
            self._next_seq = 0

    def append(self, t_ms: int, cmd_vel: float, act_vel: float, cmd_pos: float, act_pos: float,
               cmd_trq: float, act_trq: float, following_error: float, statusword: int,
               param_set: int) -> int:
        """Store one record; returns its sequence number."""
        with self._lock:
            seq = self._next_seq
            _PACK.pack_into(self._buf, (seq % self.capacity) * LOG_RECORD_SIZE,
                            seq & 0xFFFFFFFF, t_ms & 0xFFFFFFFF, cmd_vel, act_vel, cmd_pos,
                            act_pos, cmd_trq, act_trq, following_error, statusword & 0xFFFF,
                            param_set & 0xFFFF)
            self._next_seq = seq + 1
            return seq

    def read_bytes(self, from_seq: int, max_count: int) -> bytes:
        """Up to ``max_count`` consecutive records starting at ``from_seq``, as bytes.

        ``from_seq == newest_seq + 1`` gives b"" (nothing new yet).
        """
        with self._lock:
            nxt = self._next_seq
            oldest = max(0, nxt - self.capacity)
            if from_seq < oldest:
                raise LogRangeError(f"log record {from_seq} was overwritten; oldest held is "
                                    f"{oldest}")
            if from_seq > nxt:
                raise LogRangeError(f"log record {from_seq} does not exist yet; newest is "
                                    f"{nxt - 1}")
            n = max(0, min(int(max_count), nxt - from_seq))
            if n == 0:
                return b""
            start = from_seq % self.capacity
            end = start + n
            size = LOG_RECORD_SIZE
            if end <= self.capacity:
                return bytes(self._buf[start * size:end * size])
            first = self.capacity - start
            return bytes(self._buf[start * size:]) + bytes(self._buf[:(n - first) * size])

    def records(self, from_seq: int | None = None, n: int | None = None) -> np.ndarray:
        """Records as a numpy array; defaults: everything held."""
        if from_seq is None:
            from_seq = max(0, self.oldest_seq)
        if n is None:
            n = self.capacity
        return decode_records(self.read_bytes(from_seq, n))
