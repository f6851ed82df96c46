"""The fast ServoAxis loop agrees with the readable block-by-block reference (reference.py)."""

from __future__ import annotations

import numpy as np
import pytest

from drive_emulator.axis import ServoAxis
from drive_emulator.params import DriveParams
from drive_emulator.plant import Plant
from drive_emulator.reference import ReferenceAxis
from drive_emulator.programs import TestRunConfig

GOOD = DriveParams(inertia_ratio_pct=90.0, pos_gain1_per_s=27.0, spd_gain1_hz=45.0,
                   spd_int1_ms=30.0, trq_filt1_ms=0.3, pos_gain2_per_s=18.0, spd_gain2_hz=31.5,
                   spd_int2_ms=45.0, trq_filt2_ms=0.3, vff_pct=100.0, tff_pct=50.0,
                   pos_cmd_filter_ms=2.0)


def side_by_side(plant: Plant, params: DriveParams, cfg: TestRunConfig, seconds: float):
    fast = ServoAxis(plant, params, seed=5)
    fast.set_enabled(True)
    fast.start_program(cfg)
    ref = ReferenceAxis(plant, params, cfg, seed=5)
    n = int(round(seconds / fast.servo_dt_s))
    out = np.empty((n, 6))
    for i in range(n):
        fast.step()
        ref.step()
        assert fast.gain_set == (2 if (params.gain_switching and
                                       ref.cascade.still >= ref.cascade.hold) else 1)
        th, wm, tw, wl = ref.plant_model.x
        out[i] = (fast.motor_vel_mm_s - wm / plant.rad_per_mm,
                  fast.load_vel_mm_s - wl / plant.rad_per_mm,
                  fast.twist_rad - tw,
                  fast.act_vel_mm_s - ref.encoder.vel_mm_s,
                  fast.act_trq_pct - ref.act_trq_pct,
                  fast.cmd_pos_mm - ref.pos_cmd)
    return out


# a 2^40-count encoder: the two implementations round differently in the last bit, and with
# 2^20 counts such a difference can flip one count (0.04 mm/s of detected velocity) at rest
FINE = Plant.from_dict({"sensor": {"encoder_counts_per_rev": 2 ** 40}})


@pytest.mark.parametrize("plant", [Plant.default(), FINE], ids=["2^20", "2^40"])
def test_fast_loop_matches_reference_on_program_1_through_the_1000_mm_bump(plant):
    # 0.25 s ramp to 50 mm + 2.75 s at 400 mm/s: 1150 mm, across the bump at 1000 mm
    diff = side_by_side(plant, GOOD, TestRunConfig(program=1), 3.0)
    _assert_close(diff)


def test_fast_loop_matches_reference_on_program_3_with_gain_switching_at_rest():
    cfg = TestRunConfig(program=3, step_mm=30.0, dwell_ms=100.0)
    diff = side_by_side(FINE, GOOD, cfg, 3.0)
    _assert_close(diff)


def _assert_close(diff: np.ndarray) -> None:
    assert np.max(np.abs(diff[:, 0])) < 1e-6          # motor velocity, mm/s
    assert np.max(np.abs(diff[:, 1])) < 1e-6          # load velocity, mm/s
    assert np.max(np.abs(diff[:, 3])) < 1e-6          # detected velocity, mm/s
    assert np.max(np.abs(diff[:, 4])) < 1e-6          # measured torque, % rated
    assert np.max(np.abs(diff[:, 5])) < 1e-9          # command position, mm


def test_fast_loop_matches_reference_in_the_softened_spring_regime():
    # the factory set limit-cycles through the nut's lift-off: both regimes are exercised
    plant = Plant.default()
    diff = side_by_side(plant, DriveParams(), TestRunConfig(program=1), 1.0)
    assert np.max(np.abs(diff[:, 0])) < 1e-3
    assert np.max(np.abs(diff[:, 4])) < 1e-3
