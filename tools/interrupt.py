"""Ctrl-C as a request that long jobs take at safe points, not an exception raised anywhere.

Python raises KeyboardInterrupt in the main thread between any two bytecodes, also inside
python-can's virtual bus while it holds a queue's lock: the lock then stays held and every
later frame to that bus, the rollback's included, blocks for ever (seen: a Ctrl-C during a
session, once in about twenty). Inside ``deferred()`` the SIGINT handler only records the
request; ``check()`` and ``sleep()``, called where no lock is held (between SDO transfers,
SYNC bursts and control cycles), raise the KeyboardInterrupt there, once. The job's own
handling (rollback, command 0, drive off) then runs undisturbed: a second Ctrl-C while it runs
is ignored, and every step of it is bounded by its SDO timeout.

Outside ``deferred()`` nothing changes: ``check()`` is a no-op and Ctrl-C behaves as usual.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time

__all__ = ["deferred", "check", "sleep", "requested"]

_requested = threading.Event()
_state = {"active": False, "raised": False}


def _handler(signum, frame) -> None:
    if not _state["raised"]:
        _requested.set()


@contextlib.contextmanager
def deferred():
    """Within this block (main thread only) Ctrl-C is taken at the next check()."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, _handler)
    _requested.clear()
    _state.update(active=True, raised=False)
    try:
        yield
    finally:
        _state.update(active=False, raised=False)
        _requested.clear()
        signal.signal(signal.SIGINT, previous)


def requested() -> bool:
    return _requested.is_set()


def check() -> None:
    """Raise KeyboardInterrupt here if Ctrl-C was pressed (once per deferred block)."""
    if _requested.is_set():
        _requested.clear()
        _state["raised"] = True
        raise KeyboardInterrupt


def sleep(seconds: float) -> None:
    """time.sleep that wakes at Ctrl-C inside deferred() and raises it (after the check)."""
    if _state["active"]:
        _requested.wait(max(0.0, seconds))
        check()
    else:
        time.sleep(seconds)
