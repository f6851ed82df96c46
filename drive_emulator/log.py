"""The drive's periodic log: one record every log period, kept in a ring buffer.

The record (40 bytes little-endian, seq, t_ms, commanded and actual velocity and position,
commanded and actual torque, following error, statusword, parameter-set counter) is declared
with the family's vendor objects in ``protocol.vendor`` (``LOG_RECORD``, ``LOG_DTYPE``,
``decode_records``), where a master reads it too; this module is the drive's buffer of them,
read through object 0x2F10.
"""

from __future__ import annotations

import threading

import numpy as np

from protocol.errors import SdoAbortCode, SdoAbortError
from protocol.vendor import (LOG_DTYPE, LOG_INDEX, LOG_RECORD, LOG_RECORD_SIZE,
                             LOG_RECORD_STRUCT, LogSub, decode_records)

from drive_emulator.errors import EmulatorError

__all__ = ["LOG_DTYPE", "LOG_RECORD", "LOG_RECORD_SIZE", "LogBuffer", "LogCursor",
           "LogRangeError", "decode_records"]

_PACK = LOG_RECORD_STRUCT     # the hot path packs with struct, not construct


class LogRangeError(EmulatorError, LookupError):
    """A read from a sequence number the buffer does not hold (overwritten or in the future)."""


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


class LogCursor:
    """The read position of object 0x2F10 over a LogBuffer.

    0x2F10:01 is the first sequence number the next upload of 0x2F10:02 returns; every upload
    advances it by the records returned, and a master that loses an upload rewinds it. Writing
    a value below the oldest record aborts 0x06090032 (too low), above newest + 1 0x06090031
    (too high); an upload whose records were overwritten since aborts 0x08000020.
    """

    def __init__(self, log: LogBuffer) -> None:
        self.log = log
        self.read_seq = 0

    def reset(self) -> None:
        self.read_seq = 0

    def seek(self, value: int) -> None:
        """A write of 0x2F10:01."""
        log = self.log
        oldest = max(0, log.oldest_seq)
        if value < oldest:
            raise SdoAbortError(SdoAbortCode.VALUE_TOO_LOW, LOG_INDEX, LogSub.READ_SEQ,
                                f"record {value} was overwritten; the oldest held is {oldest}")
        if value > log.newest_seq + 1:
            raise SdoAbortError(SdoAbortCode.VALUE_TOO_HIGH, LOG_INDEX, LogSub.READ_SEQ,
                                f"record {value} does not exist yet; the newest is "
                                f"{log.newest_seq}")
        self.read_seq = value

    def read(self, max_count: int) -> bytes:
        """An upload of 0x2F10:02: up to ``max_count`` records from the read position."""
        try:
            data = self.log.read_bytes(self.read_seq, max_count)
        except LogRangeError as exc:
            raise SdoAbortError(SdoAbortCode.CANNOT_STORE, LOG_INDEX, LogSub.RECORDS,
                                str(exc)) from None
        self.read_seq += len(data) // LOG_RECORD_SIZE
        return data
