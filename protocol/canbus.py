"""The one thin python-can adapter of the project.

:class:`CanPort` runs one reader (a ``can.Notifier``) on a bus and dispatches
every received data frame to the subscribers of its COB-ID (and to the
subscribers of ``None``, which see every frame). Callbacks run on the
reader thread; an exception in one is kept in ``errors`` and does not stop
the reader.
"""

from __future__ import annotations

import threading
from typing import Callable

import can

from protocol.errors import ProtocolError

Callback = Callable[[int, bytes, float], None]


class CanPort:
    """Send and subscribe on one python-can bus.

    The port does not shut the bus down on :meth:`close` unless ``owns_bus``.
    """

    def __init__(self, bus: can.BusABC, *, owns_bus: bool = False) -> None:
        self.bus = bus
        self.owns_bus = owns_bus
        self._subs: dict[int | None, list[Callback]] = {}
        # what the reader calls per COB-ID (the id's subscribers, then those of None), rebuilt
        # on every (un)subscribe: the reader looks a frame's callbacks up without a lock or a copy
        self._route: dict[int, tuple[Callback, ...]] = {}
        self._route_all: tuple[Callback, ...] = ()
        self._lock = threading.Lock()
        self.errors: list[BaseException] = []
        self._closed = False
        self._notifier = can.Notifier(bus, [self._on_message], timeout=0.05)

    def send(self, can_id: int, data: bytes) -> None:
        """Send one 11-bit data frame (0..8 bytes)."""
        if self._closed:
            raise ProtocolError("CAN port is closed")
        if not 0 <= can_id <= 0x7FF:
            raise ProtocolError(f"COB-ID must be 11-bit (0..0x7FF), got 0x{can_id:X}")
        if len(data) > 8:
            raise ProtocolError(f"a classic CAN frame carries at most 8 bytes, got {len(data)}")
        # a bytearray is kept as it is by can.Message: one copy of the caller's data, not two
        msg = can.Message(arbitration_id=can_id, data=bytearray(data), is_extended_id=False)
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            raise ProtocolError(f"CAN send of 0x{can_id:03X} failed: {exc}") from exc

    def subscribe(self, can_id: int | None, fn: Callback) -> Callable[[], None]:
        """Call ``fn(can_id, data, timestamp_s)`` for frames with ``can_id`` (None: all frames).

        Returns a function that removes the subscription.
        """
        with self._lock:
            self._subs.setdefault(can_id, []).append(fn)
            self._reroute()

        def unsubscribe() -> None:
            with self._lock:
                fns = self._subs.get(can_id, [])
                if fn in fns:
                    fns.remove(fn)
                    self._reroute()

        return unsubscribe

    def _reroute(self) -> None:
        everyone = tuple(self._subs.get(None, ()))
        self._route = {cid: tuple(fns) + everyone for cid, fns in self._subs.items()
                       if cid is not None}
        self._route_all = everyone

    def _on_message(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        fns = self._route.get(msg.arbitration_id, self._route_all)
        data = bytes(msg.data)
        for fn in fns:
            try:
                fn(msg.arbitration_id, data, msg.timestamp)
            except Exception as exc:  # keep the reader alive; the owner can inspect errors
                if len(self.errors) < 100:
                    self.errors.append(exc)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._notifier.stop()
        if self.owns_bus:
            self.bus.shutdown()

    def __enter__(self) -> "CanPort":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
