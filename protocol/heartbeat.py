"""Heartbeat producer (0x1017) and consumer (0x1016), CiA 301 7.2.8.3.2.

Time is passed in by the caller, in seconds (any monotonic origin).
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.errors import SdoAbortCode, SdoAbortError
from protocol.nmt import NmtState

# schedules are sums of float periods (0.1 + 0.1 + 0.1 > 0.3): a due time counts as
# reached within this tolerance
TIME_EPSILON_S = 1e-9


class HeartbeatProducer:
    """Says when to send a heartbeat. ``period_ms`` 0 disables the producer.

    The first ``tick`` starts the schedule (no frame); then one frame is due every
    period. A caller that fell behind by more than a period is re-synchronised
    instead of sending a burst.
    """

    def __init__(self, period_ms: int = 0) -> None:
        self.period_ms = 0
        self._next_s: float | None = None
        self.set_period(period_ms)

    def set_period(self, period_ms: int) -> None:
        """New 0x1017 value: restarts the schedule."""
        if not 0 <= period_ms <= 0xFFFF:
            raise ValueError(f"heartbeat period must be 0..65535 ms, got {period_ms}")
        self.period_ms = int(period_ms)
        self._next_s = None

    def tick(self, now_s: float) -> bool:
        """True when a heartbeat is due at ``now_s``."""
        if self.period_ms == 0:
            return False
        period_s = self.period_ms / 1000.0
        if self._next_s is None:
            self._next_s = now_s + period_s
            return False
        if now_s < self._next_s - TIME_EPSILON_S:
            return False
        self._next_s += period_s
        if self._next_s <= now_s:
            self._next_s = now_s + period_s
        return True


def parse_consumer_entry(value: int) -> tuple[int, int]:
    """(node id, time ms) of one 0x1016 sub-entry: bits 23-16 node, 15-0 time."""
    return (value >> 16) & 0xFF, value & 0xFFFF


def consumer_entry(node: int, time_ms: int) -> int:
    return (node & 0xFF) << 16 | (time_ms & 0xFFFF)


def check_consumer_entries(values: list[int]) -> None:
    """CiA 301: one node may be monitored once; a duplicate aborts 0x06040043."""
    seen: set[int] = set()
    for v in values:
        node, time_ms = parse_consumer_entry(v)
        if node == 0 or time_ms == 0:
            continue
        if node > 127:
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, 0x1016, 0, f"node id {node} > 127")
        if node in seen:
            raise SdoAbortError(SdoAbortCode.PARAMETER_INCOMPATIBLE, 0x1016, 0,
                                f"node {node} is monitored twice")
        seen.add(node)


@dataclass(slots=True)
class _Monitor:
    time_s: float
    last_s: float | None = None
    state: NmtState | None = None
    timed_out: bool = False


class HeartbeatConsumer:
    """Watches the heartbeats of other nodes.

    Monitoring of a node starts with its first heartbeat (CiA 301); ``check`` reports a node
    once when its heartbeat is overdue and again only after it came back and was lost again.
    """

    def __init__(self, entries: list[int] | None = None) -> None:
        self._monitors: dict[int, _Monitor] = {}
        self.configure(entries or [])

    def configure(self, entries: list[int]) -> None:
        """Set from the 0x1016 sub-entries (``node << 16 | time_ms``); 0 entries are unused."""
        check_consumer_entries(entries)
        monitors = {}
        for v in entries:
            node, time_ms = parse_consumer_entry(v)
            if node and time_ms:
                monitors[node] = _Monitor(time_ms / 1000.0)
        self._monitors = monitors

    @property
    def nodes(self) -> list[int]:
        return sorted(self._monitors)

    def on_heartbeat(self, node: int, now_s: float, state: NmtState | None = None) -> None:
        m = self._monitors.get(node)
        if m is None:
            return
        m.last_s = now_s
        m.state = state
        m.timed_out = False

    def state(self, node: int) -> NmtState | None:
        m = self._monitors.get(node)
        return None if m is None else m.state

    def check(self, now_s: float) -> list[int]:
        """Node ids whose heartbeat became overdue since the last check."""
        lost = []
        for node, m in sorted(self._monitors.items()):
            if m.last_s is None or m.timed_out:
                continue
            if now_s - m.last_s > m.time_s:
                m.timed_out = True
                lost.append(node)
        return lost
