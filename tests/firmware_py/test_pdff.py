"""PD + acceleration feed-forward function block: law, handshake, fixed memory."""

import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.errors import ConfigError
from firmware_py.pdff import (PdffConfig, PdffController, PdffError, PdffState, pdff_reference)


def check_handshake(fb: PdffController) -> None:
    o = fb.out
    assert not (o.done and o.error)
    assert not (o.busy and o.error)
    assert o.error == (o.error_id != PdffError.NONE)
    assert o.busy == (fb.state == PdffState.RUN)
    if not o.busy:
        assert o.vel_cmd == 0.0


def run_cycles(fb: PdffController, n: int, **inputs) -> list[float]:
    for k, v in inputs.items():
        setattr(fb.inp, k, v)
    out = []
    for _ in range(n):
        fb.cycle()
        check_handshake(fb)
        out.append(fb.out.vel_cmd)
    return out


def test_law_by_hand_two_cycles_matches_worked_values():
    fb = PdffController(PdffConfig(period_s=0.001))
    run_cycles(fb, 1, execute=True, kp=10.0, kd=0.5, kaff=0.002, cmd_pos=1.0, cmd_vel=4.0,
               act_pos=0.9, cmd_acc=100.0)
    # first cycle, measured velocity taken as 0: 10 * 0.1 + 0.5 * 4 + 0.002 * 100 = 3.2
    assert fb.out.vel_cmd == pytest.approx(3.2)
    run_cycles(fb, 1, cmd_pos=1.1, cmd_vel=2.0, act_pos=0.902, cmd_acc=0.0)
    # e = 0.198, measured velocity 0.002 / 0.001 = 2 -> 1.98 + 0.5 * (2 - 2) = 1.98
    assert fb.out.vel_cmd == pytest.approx(1.98)
    assert fb.out.following_error == pytest.approx(0.198)


def test_position_setpoint_jump_gives_no_derivative_kick():
    fb = PdffController(PdffConfig(period_s=0.001))
    run_cycles(fb, 3, execute=True, kp=10.0, kd=2.0, cmd_pos=0.0, act_pos=0.0)
    run_cycles(fb, 1, cmd_pos=0.1)          # a step: Kp only, 10 * 0.1
    assert fb.out.vel_cmd == pytest.approx(1.0)


def test_output_limit_saturates_and_reports():
    fb = PdffController(PdffConfig(vel_limit_radps=5.0))
    run_cycles(fb, 1, execute=True, kp=100.0, cmd_pos=1.0, act_pos=0.0)
    assert fb.out.vel_cmd == 5.0 and fb.out.saturated
    run_cycles(fb, 1, cmd_pos=-1.0)
    assert fb.out.vel_cmd == -5.0 and fb.out.saturated


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-1e4, 1e4),
                          st.floats(-100, 100)),
                min_size=1, max_size=60),
       st.floats(0, 500), st.floats(0, 5), st.floats(0, 0.05))
def test_block_agrees_with_reference_on_random_sequences(samples, kp, kd, kaff):
    cfg = PdffConfig(period_s=0.002, vel_limit_radps=200.0)
    fb = PdffController(cfg)
    fb.inp.execute = True
    fb.inp.kp, fb.inp.kd, fb.inp.kaff = kp, kd, kaff
    got = []
    for cmd, act, acc, vel in samples:
        fb.inp.cmd_pos, fb.inp.act_pos, fb.inp.cmd_acc, fb.inp.cmd_vel = cmd, act, acc, vel
        fb.cycle()
        check_handshake(fb)
        got.append(fb.out.vel_cmd)
    arr = np.array(samples)
    ref, _ = pdff_reference(arr[:, 0], arr[:, 3], arr[:, 2], arr[:, 1], kp, kd, kaff, 0.002, 200.0)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-9)


def test_execute_falls_returns_to_idle_and_rising_edge_restarts_without_kick():
    fb = PdffController(PdffConfig())
    run_cycles(fb, 3, execute=True, kp=1.0, kd=1.0, cmd_pos=0.0, act_pos=0.0)
    run_cycles(fb, 2, execute=False, act_pos=0.3)  # the axis was moved while idle
    assert fb.state == PdffState.IDLE and not fb.out.busy
    run_cycles(fb, 1, execute=True, cmd_pos=0.5, act_pos=0.4)
    # Kp * 0.1 only: the 0.4 rad moved since the last run is not taken as a velocity
    assert fb.out.vel_cmd == pytest.approx(0.1)


def test_nan_input_sets_error_until_execute_falls():
    fb = PdffController(PdffConfig())
    run_cycles(fb, 2, execute=True, kp=1.0)
    run_cycles(fb, 3, act_pos=math.nan)
    assert fb.out.error and fb.out.error_id == PdffError.NONFINITE_INPUT
    run_cycles(fb, 2, act_pos=0.0)                  # still latched while execute stays high
    assert fb.out.error and fb.state == PdffState.ERROR
    run_cycles(fb, 1, execute=False)
    assert not fb.out.error and fb.out.error_id == PdffError.NONE


def test_negative_gain_sets_invalid_gain():
    fb = PdffController(PdffConfig())
    run_cycles(fb, 1, execute=True, kp=-1.0)
    assert fb.out.error_id == PdffError.INVALID_GAIN


def test_following_error_beyond_limit_sets_error():
    fb = PdffController(PdffConfig(max_following_error_rad=0.2))
    run_cycles(fb, 1, execute=True, kp=1.0, cmd_pos=0.1)
    assert not fb.out.error
    run_cycles(fb, 1, cmd_pos=0.3)
    assert fb.out.error_id == PdffError.FOLLOWING_ERROR


def test_config_zero_period_raises():
    with pytest.raises(ConfigError, match="period_s"):
        PdffConfig(period_s=0.0)


def test_cycle_fixed_memory_no_growth_over_many_cycles():
    fb = PdffController(PdffConfig())
    fb.inp.execute = True
    fb.inp.kp, fb.inp.kd, fb.inp.kaff = 50.0, 1.0, 0.01
    for k in range(2000):                     # warm up
        fb.inp.cmd_pos = math.sin(k * 1e-3)
        fb.cycle()
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for k in range(20000):
        fb.inp.cmd_pos = math.sin(k * 1e-3)
        fb.inp.act_pos = 0.9 * fb.inp.cmd_pos
        fb.cycle()
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    stats = after.compare_to(before, "filename")
    grown = sum(s.size_diff for s in stats if "pdff" in s.traceback[0].filename)
    # a float output is replaced each cycle, so a few dozen bytes may differ between the
    # snapshots; anything growing per cycle would show as at least 20,000 bytes
    assert grown < 256
