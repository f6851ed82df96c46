"""Ctrl-C taken at safe points (tools.interrupt): a real SIGINT sent to this process."""

import os
import signal
import time

import pytest

from tools import interrupt


def _sigint_and_let_python_run_its_handler() -> None:
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.01)                 # the handler runs at the next bytecode boundary


def test_sigint_inside_deferred_waits_for_check_and_is_raised_once():
    with interrupt.deferred():
        _sigint_and_let_python_run_its_handler()      # no KeyboardInterrupt here
        assert interrupt.requested()
        with pytest.raises(KeyboardInterrupt):
            interrupt.check()
        interrupt.check()                             # raised once only
        _sigint_and_let_python_run_its_handler()      # during the job's own clean-up
        interrupt.check()                             # ignored: the clean-up runs undisturbed


def test_sleep_inside_deferred_wakes_at_sigint_and_raises():
    with interrupt.deferred():
        signal.setitimer(signal.ITIMER_REAL, 0.05)
        old = signal.signal(signal.SIGALRM, lambda *a: os.kill(os.getpid(), signal.SIGINT))
        t0 = time.monotonic()
        try:
            with pytest.raises(KeyboardInterrupt):
                interrupt.sleep(30.0)
        finally:
            signal.signal(signal.SIGALRM, old)
        assert time.monotonic() - t0 < 10.0


def test_outside_deferred_sigint_raises_at_once_and_check_does_nothing():
    interrupt.check()
    with pytest.raises(KeyboardInterrupt):
        _sigint_and_let_python_run_its_handler()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_pause_at_waits_for_a_signal_records_it_and_pauses_once(monkeypatch):
    """SERVOTUNE_PAUSE_AT: the pause ends at a real SIGTERM without raising; the next check()
    raises it (Interrupted, SIGTERM); the same phase does not pause a second time."""
    monkeypatch.setenv(interrupt.PAUSE_ENV, "apply")
    monkeypatch.setattr(interrupt, "_paused", set())
    old = signal.signal(signal.SIGALRM, lambda *a: os.kill(os.getpid(), signal.SIGTERM))
    try:
        with pytest.raises(interrupt.Interrupted) as caught:
            with interrupt.deferred():
                interrupt.pause_at("snapshot")                   # another phase: no pause
                signal.setitimer(signal.ITIMER_REAL, 0.05)
                t0 = time.monotonic()
                interrupt.pause_at("apply")                      # returns at the signal
                assert time.monotonic() - t0 < 10.0
                assert interrupt.requested()
                t0 = time.monotonic()
                interrupt.pause_at("apply")                      # once only
                assert time.monotonic() - t0 < 1.0
                interrupt.check()
                pytest.fail("check() did not raise the recorded signal")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert caught.value.signum == signal.SIGTERM


def test_pause_phase_refuses_an_unknown_phase(monkeypatch):
    monkeypatch.delenv(interrupt.PAUSE_ENV, raising=False)
    assert interrupt.pause_phase() is None
    monkeypatch.setenv(interrupt.PAUSE_ENV, "report")
    assert interrupt.pause_phase() == "report"
    monkeypatch.setenv(interrupt.PAUSE_ENV, "Report")
    with pytest.raises(ValueError, match="not a phase: use one of connect, snapshot"):
        interrupt.pause_phase()
    with pytest.raises(ValueError, match="unknown pause phase"):
        interrupt.pause_at("windows")
