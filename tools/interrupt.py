"""Ctrl-C, SIGTERM and SIGHUP as a request that long jobs take at safe points, not an
exception raised anywhere.

Python raises KeyboardInterrupt in the main thread between any two bytecodes, also inside
python-can's virtual bus while it holds a queue's lock: the lock then stays held and every
later frame to that bus, the rollback's included, blocks for ever (seen: a Ctrl-C during a
session, once in about twenty). Inside ``deferred()`` the SIGINT handler only records the
request; ``check()`` and ``sleep()``, called where no lock is held (between SDO transfers,
SYNC bursts and control cycles), raise the KeyboardInterrupt there, once. The job's own
handling (rollback, command 0, drive off) then runs undisturbed: a second Ctrl-C while it runs
is ignored, and every step of it is bounded by its SDO timeout.

SIGTERM (``kill``, ``timeout``) and SIGHUP (a closed terminal or SSH session) would end the
process at once, the drive left enabled and moving: inside ``deferred()`` they are taken the
same way, raised as ``Interrupted`` (a KeyboardInterrupt that knows its signal), so every job
handles the three alike and the command exits with 128 + the signal number after its rollback.
A signal that arrives when no check() follows (the job's last steps) is raised as the block
ends, so the exit status still says the job was interrupted.

Outside ``deferred()`` nothing changes: ``check()`` is a no-op and the signals behave as usual.

A testing aid lands a signal exactly in a short phase: with ``SERVOTUNE_PAUSE_AT=<phase>`` in
the environment (one of PAUSE_PHASES) the session prints ``servotune: paused at <phase>`` on
stderr the first time it reaches that phase and waits there until a signal comes (at most
PAUSE_MAX_S). The signal is only recorded, as it would be at any moment of that phase, and
taken at the next check() that would have taken it anyway: the pause changes when a signal
arrives, not how it is handled.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time

__all__ = ["Interrupted", "SIGNALS", "deferred", "check", "sleep", "requested", "request", "exit_status",
           "PAUSE_ENV", "PAUSE_PHASES", "pause_phase", "pause_at"]

#: the testing aid's environment variable and the phases it can pause in, in session order:
#: before the link connects, the snapshot read, a tuning window evaluated, a new set about
#: to be applied, the validation window started, the report about to be written
PAUSE_ENV = "SERVOTUNE_PAUSE_AT"
PAUSE_PHASES = ("connect", "snapshot", "window", "apply", "validation", "report")
PAUSE_MAX_S = 60.0
_paused: set[str] = set()

#: the signals taken at safe points inside deferred() (SIGHUP does not exist on Windows)
SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP"))
                if s is not None)

_requested = threading.Event()
_state = {"active": False, "raised": False, "signum": signal.SIGINT}


class Interrupted(KeyboardInterrupt):
    """A deferred SIGINT, SIGTERM or SIGHUP raised at a safe point; ``signum`` says which."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


def exit_status(exc: KeyboardInterrupt) -> int:
    """The shell's status for a job ended by ``exc``: 128 + its signal (130 for a Ctrl-C)."""
    return 128 + int(getattr(exc, "signum", signal.SIGINT))


def _handler(signum, frame) -> None:
    if not _state["raised"] and not _requested.is_set():
        _state["signum"] = signum
        _requested.set()


@contextlib.contextmanager
def deferred():
    """Within this block (main thread only) SIGINT, SIGTERM and SIGHUP are taken at the next
    check(); one that came after the last check() is raised when the block ends."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _handler) for s in SIGNALS}
    _requested.clear()
    _state.update(active=True, raised=False, signum=signal.SIGINT)
    try:
        yield
        check()
    finally:
        _state.update(active=False, raised=False)
        _requested.clear()
        for s, handler in previous.items():
            signal.signal(s, handler)


def requested() -> bool:
    return _requested.is_set()


def request(signum: int = signal.SIGINT) -> bool:
    """Ask for what the signal ``signum`` would do, from any thread (the live view's Stop
    button: exactly a Ctrl-C). False when no deferred() block is active to take it."""
    if not _state["active"]:
        return False
    _handler(signum, None)
    return True


def check() -> None:
    """Raise Interrupted here if a signal came (once per deferred block)."""
    if _requested.is_set():
        _requested.clear()
        _state["raised"] = True
        raise Interrupted(_state["signum"])


def sleep(seconds: float) -> None:
    """time.sleep that wakes at a signal inside deferred() and raises it (after the check)."""
    if _state["active"]:
        _requested.wait(max(0.0, seconds))
        check()
    else:
        time.sleep(seconds)


def pause_phase() -> str | None:
    """The phase named by SERVOTUNE_PAUSE_AT (None when unset or empty); ValueError naming the
    phases when it names another."""
    phase = os.environ.get(PAUSE_ENV, "")
    if not phase:
        return None
    if phase not in PAUSE_PHASES:
        raise ValueError(f"{PAUSE_ENV}={phase!r} is not a phase: use one of "
                         f"{', '.join(PAUSE_PHASES)}")
    return phase


def pause_at(phase: str) -> None:
    """The testing aid (module docstring): wait here, once per process, when SERVOTUNE_PAUSE_AT
    names ``phase``, until a signal was recorded (inside deferred()) or PAUSE_MAX_S passed."""
    if phase not in PAUSE_PHASES:
        raise ValueError(f"unknown pause phase {phase!r}")
    if os.environ.get(PAUSE_ENV) != phase or phase in _paused:
        return
    _paused.add(phase)
    print(f"servotune: paused at {phase} ({PAUSE_ENV}), waiting for a signal "
          f"(at most {PAUSE_MAX_S:.0f} s)", file=sys.stderr, flush=True)
    if _state["active"]:
        _requested.wait(PAUSE_MAX_S)    # recorded only: taken at the next check()
    else:
        time.sleep(PAUSE_MAX_S)         # outside deferred() a signal acts as usual
