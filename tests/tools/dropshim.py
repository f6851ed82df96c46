"""A test shim: a real python-can bus that loses chosen received frames on the way.

``DroppingBus(inner, drop)`` is a ``can.BusABC`` whose ``recv`` takes frames from ``inner`` (a
python-can virtual bus) and drops those for which ``drop(msg, n)`` is true, ``n`` being the
1-based count of frames with that arbitration id seen so far; sends go to ``inner`` unchanged.
The dropped frames are kept in ``dropped`` as (arbitration id, n). No mock: the link under test
reads a real bus, which loses frames as a disturbed bus would.
"""

from __future__ import annotations

import threading
from collections import Counter

import can


class DroppingBus(can.BusABC):
    def __init__(self, inner: can.BusABC, drop, **kwargs) -> None:
        self._inner = inner
        self._drop = drop
        self._seen: Counter = Counter()
        self._lock = threading.Lock()
        self.dropped: list[tuple[int, int]] = []
        super().__init__(channel=getattr(inner, "channel_info", "dropshim"), **kwargs)
        self.channel_info = f"dropshim over {inner.channel_info}"

    def _recv_internal(self, timeout):
        msg = self._inner.recv(timeout)
        if msg is None:
            return None, False
        with self._lock:
            self._seen[msg.arbitration_id] += 1
            n = self._seen[msg.arbitration_id]
            if self._drop(msg, n):
                self.dropped.append((msg.arbitration_id, n))
                return None, False
        return msg, False

    def send(self, msg: can.Message, timeout=None) -> None:
        self._inner.send(msg, timeout)

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()
