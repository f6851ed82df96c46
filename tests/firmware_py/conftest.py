"""Helpers for the firmware_py tests: step a function block and check its handshake."""

from __future__ import annotations

import pytest

from firmware_py.autotuner import AutoTuner, TunerState
from firmware_py.config import TunerConfig
from firmware_py.errors import TunerError
from firmware_py.params import TunerParams
from firmware_py.tables import StiffnessTable
from tools.stiffness import default_table


def check_handshake(fb: AutoTuner) -> None:
    """The PLCopen invariants that must hold after every cycle."""
    out = fb.out
    assert not (out.done and out.error), "done and error together"
    assert not (out.busy and (out.done or out.error)), "busy together with done/error"
    assert out.error == (out.error_id != TunerError.NONE), "error without error_id or vice versa"
    assert out.busy == (out.state in (TunerState.COLLECT, TunerState.EVALUATE,
                                      TunerState.WAIT_APPLY))
    if out.update_ready:
        assert out.state == TunerState.WAIT_APPLY


def run_cycles(fb: AutoTuner, n: int, ack: bool = False, **inputs) -> list[dict]:
    """Set ``inputs`` on fb.inp, run n cycles checking the handshake each cycle; with
    ``ack`` the caller acknowledges every update on the next cycle. Returns a trace of
    (state, busy, done, error, update_ready) per cycle."""
    for name, value in inputs.items():
        setattr(fb.inp, name, value)
    trace = []
    for _ in range(n):
        if ack:
            fb.inp.applied = fb.out.update_ready
        fb.cycle()
        check_handshake(fb)
        o = fb.out
        trace.append(dict(state=o.state, busy=o.busy, done=o.done, error=o.error,
                          update_ready=o.update_ready, error_id=o.error_id))
    return trace


@pytest.fixture(scope="session")
def table() -> StiffnessTable:
    return default_table()


@pytest.fixture
def make_tuner(table):
    def make(**cfg) -> AutoTuner:
        return AutoTuner(TunerConfig(**cfg), table, TunerParams())
    return make
