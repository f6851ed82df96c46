"""SYNC object (COB-ID 0x080): empty, or one counter byte 1..240 (CiA 301 7.2.5)."""

from __future__ import annotations

from protocol import formats as f
from protocol.errors import FrameError
from protocol.heartbeat import TIME_EPSILON_S

MAX_COUNTER = 240


def build_sync(counter: int | None = None) -> bytes:
    """SYNC payload: empty without counter, else the counter byte (1..240)."""
    if counter is None:
        return b""
    if not 1 <= counter <= MAX_COUNTER:
        raise FrameError(f"SYNC counter must be 1..240, got {counter}")
    return f.build(f.SYNC_COUNTER, dict(counter=counter))


def parse_sync(data: bytes) -> int | None:
    """The counter (None for a SYNC without counter); other lengths or values -> FrameError."""
    if len(data) == 0:
        return None
    counter = f.parse(f.SYNC_COUNTER, data).counter
    if not 1 <= counter <= MAX_COUNTER:
        raise FrameError(f"SYNC counter must be 1..240, got {counter}")
    return counter


class SyncProducer:
    """Says when to send SYNC and with which counter.

    ``period_s`` is the communication cycle period (0x1006, here in s); ``overflow`` the
    counter overflow value (0x1019: 0 = no counter, else 2..240). Time is passed in.
    """

    def __init__(self, period_s: float, overflow: int = 0) -> None:
        if period_s <= 0:
            raise ValueError(f"SYNC period must be > 0 s, got {period_s}")
        if overflow not in (0,) and not 2 <= overflow <= MAX_COUNTER:
            raise ValueError(f"counter overflow must be 0 or 2..240, got {overflow}")
        self.period_s = float(period_s)
        self.overflow = overflow
        self._counter = 0
        self._next_s: float | None = None

    def tick(self, now_s: float) -> bytes | None:
        """The SYNC payload when one is due at ``now_s`` (the first tick sends), else None."""
        if self._next_s is not None and now_s < self._next_s - TIME_EPSILON_S:
            return None
        self._next_s = now_s + self.period_s if self._next_s is None else self._next_s + self.period_s
        if self._next_s <= now_s:
            self._next_s = now_s + self.period_s
        if self.overflow == 0:
            return build_sync()
        self._counter = self._counter % self.overflow + 1
        return build_sync(self._counter)
