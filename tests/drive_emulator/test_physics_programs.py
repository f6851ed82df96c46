"""Test-run motion programs: shapes worked out by hand from stroke, speeds and acceleration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drive_emulator.axis import AxisMode, ServoAxis
from drive_emulator.plant import Plant
from drive_emulator.programs import ProgramError, TestRunConfig, make_program

DT = 5e-4


def sample(cfg: TestRunConfig, seconds: float) -> tuple[np.ndarray, ...]:
    prog = make_program(cfg)
    n = int(round(seconds / DT))
    out = np.array([prog.next(DT) for _ in range(n)])
    t = np.arange(1, n + 1) * DT
    return t, out[:, 0], out[:, 1], out[:, 2]


def test_program_1_runs_0_to_stroke_and_back_at_speed1_with_the_set_acceleration():
    cfg = TestRunConfig(program=1, stroke_mm=10000.0, speed1_mm_s=400.0, accel_mm_s2=1600.0,
                        dwell_ms=500.0)
    # one way: 10000/400 + 400/1600 = 25.25 s; period = 2 x 25.25 + 2 x 0.5 = 51.5 s
    assert make_program(cfg).period_s == pytest.approx(51.5)
    t, x, v, a = sample(cfg, 51.5)
    assert x.max() == pytest.approx(10000.0, abs=1e-6)
    assert np.abs(v).max() == pytest.approx(400.0, abs=1e-9)
    assert np.abs(a).max() == pytest.approx(1600.0)
    assert x[np.searchsorted(t, 25.5)] == pytest.approx(10000.0)       # dwell at the far end
    assert x[-1] == pytest.approx(0.0, abs=1e-6)
    # velocity is the derivative of position
    assert np.allclose(np.diff(x) / DT, 0.5 * (v[1:] + v[:-1]), atol=1e-3)


def test_program_1_repeats_after_one_period():
    cfg = TestRunConfig(program=1, stroke_mm=100.0, speed1_mm_s=100.0, accel_mm_s2=1000.0,
                        dwell_ms=100.0)
    period = make_program(cfg).period_s          # 2 x (1 + 0.1) + 0.2 = 2.4 s
    assert period == pytest.approx(2.4)
    t, x, _, _ = sample(cfg, 2 * period)
    half = len(t) // 2
    assert np.allclose(x[:half], x[half:], atol=1e-6)


def test_program_2_meets_400_and_600_mm_s_where_the_paper_saw_them():
    cfg = TestRunConfig(program=2)
    prog = make_program(cfg)
    t, x, v, _ = sample(cfg, prog.period_s)
    fwd = v > 0
    back = v < 0

    def speed_at(pos: float, mask: np.ndarray) -> float:
        i = np.nonzero(mask)[0]
        return abs(v[i[np.argmin(np.abs(x[i] - pos))]])

    for pos, speed in ((1500.0, 400.0), (3000.0, 600.0), (5000.0, 400.0), (7500.0, 600.0),
                       (9000.0, 400.0)):
        assert speed_at(pos, fwd) == pytest.approx(speed)
        assert speed_at(pos, back) == pytest.approx(speed)
    assert x.max() == pytest.approx(10000.0, abs=1e-6)
    # no speed change on a default friction bump (1000, 2000, 5000, 9500 mm)
    ramping = np.abs(np.gradient(np.abs(v), DT)) > 1.0
    moving = np.abs(v) > 399.0
    for bump in (1000.0, 2000.0, 5000.0, 9500.0):
        near = np.abs(x - bump) < 30.0
        assert not np.any(near & ramping & moving)


def test_program_3_makes_steps_of_step_mm_with_dwell():
    cfg = TestRunConfig(program=3, step_mm=25.0, speed1_mm_s=400.0, accel_mm_s2=1600.0,
                        dwell_ms=200.0)
    # 25 mm < v^2/a = 100 mm: triangle with peak sqrt(a L) = 200 mm/s, 2 x 0.125 s per move
    prog = make_program(cfg)
    assert prog.period_s == pytest.approx(2 * 0.25 + 2 * 0.2)
    _, x, v, _ = sample(cfg, prog.period_s)
    assert x.max() == pytest.approx(25.0, abs=1e-9)
    assert np.abs(v).max() == pytest.approx(200.0, abs=1.0)


@pytest.mark.parametrize("cfg, field", [
    (TestRunConfig(program=4), "program"),
    (TestRunConfig(accel_mm_s2=0.0), "accel_mm_s2"),
    (TestRunConfig(speed1_mm_s=-1.0), "speed1_mm_s"),
    (TestRunConfig(dwell_ms=-5.0), "dwell_ms"),
    (TestRunConfig(program=2, stroke_mm=200.0), "stroke_mm"),
])
def test_impossible_program_configuration_raises_naming_the_field(cfg, field):
    with pytest.raises(ProgramError, match=field):
        make_program(cfg)


def test_axis_runs_a_program_from_its_present_position_and_stops_with_the_ramp():
    ax = ServoAxis(Plant.default())
    ax.set_enabled(True)
    ax.set_mode(AxisMode.POSITION)
    ax.run(0.2)
    start = ax.cmd_pos_mm
    ax.start_program(TestRunConfig(program=1, accel_mm_s2=1600.0))
    assert ax.mode == AxisMode.TEST_RUN and ax.program_running
    ax.run(1.25)          # 0.25 s ramp (50 mm) + 1 s at 400 mm/s
    assert ax.cmd_pos_mm - start == pytest.approx(450.0, abs=1e-6)
    ax.stop_program()
    ax.run(0.5)           # 0.25 s to stop: + 50 mm
    assert not ax.program_running
    assert ax.cmd_vel_mm_s == 0.0
    assert ax.cmd_pos_mm - start == pytest.approx(500.0, abs=1e-6)
    assert abs(ax.following_error_mm) < 1.0


_pos = st.floats(min_value=1e-3, max_value=1e5, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(program=st.integers(0, 4), stroke=_pos, speed1=_pos, speed2=_pos,
       accel=st.floats(min_value=1.0, max_value=1e6), dwell=st.floats(0.0, 2000.0),
       step=_pos)
def test_any_program_configuration_builds_a_bounded_profile_or_raises_program_error(
        program, stroke, speed1, speed2, accel, dwell, step):
    cfg = TestRunConfig(program=program, stroke_mm=stroke, speed1_mm_s=speed1,
                        speed2_mm_s=speed2, accel_mm_s2=accel, dwell_ms=dwell, step_mm=step)
    try:
        prog = make_program(cfg)
    except ProgramError as exc:
        assert "\n" not in str(exc)
        return
    length = step if program == 3 else stroke
    vmax = max(speed1, speed2) if program == 2 else speed1
    dt = prog.period_s / 500.0
    for _ in range(520):
        x, v, a = prog.next(dt)
        assert -1e-6 * length - 1e-9 <= x <= length * (1 + 1e-6) + 1e-9
        assert abs(v) <= vmax * (1 + 1e-9) + 1e-9
        assert abs(a) <= accel * (1 + 1e-9)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -1.0, 0.0])
def test_non_finite_or_non_positive_sub_entries_are_refused(bad):
    with pytest.raises(ProgramError, match="stroke_mm"):
        make_program(TestRunConfig(stroke_mm=bad))


def test_time_step_longer_than_the_period_stays_on_the_profile():
    # 1 mm at 1000 mm/s^2: triangle of 2 x 31.6 ms; a 0.5 s step wraps several periods
    prog = make_program(TestRunConfig(program=3, step_mm=1.0, accel_mm_s2=1000.0, dwell_ms=0.0))
    for _ in range(10):
        x, v, _ = prog.next(0.5)
        assert -1e-9 <= x <= 1.0 + 1e-9
        assert abs(v) <= math.sqrt(1000.0) + 1e-9
    assert prog.cycles >= 10
