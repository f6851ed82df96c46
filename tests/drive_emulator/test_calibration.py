"""Calibration of the default plant and programs against the paper and the tuner's needs.

- the paper's factory defaults (Table 2) give a poor, oscillating response in both programs;
- a small search finds a parameter set that tracks with MAE below 2 mm/s;
- the default ramps hold enough 100 ms samples with CmdTrq clearly above friction, and the
  paper's eq. 5 on our log estimates true / assumed inertia.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from drive_emulator.axis import ServoAxis
from drive_emulator.params import DriveParams
from drive_emulator.plant import Plant
from drive_emulator.programs import TestRunConfig

WINDOW_S = 100.0          # 1000 samples at 100 ms, the paper's window


def run_log(params: DriveParams, program: int, seconds: float = WINDOW_S,
            plant: Plant | None = None) -> np.ndarray:
    ax = ServoAxis(plant or Plant.default(), params)
    ax.set_enabled(True)
    ax.start_program(TestRunConfig(program=program))
    ax.run(seconds)
    return ax.log.records()


def mae_and_zcr(recs: np.ndarray) -> tuple[float, float]:
    e = recs["cmd_vel"].astype(float) - recs["act_vel"].astype(float)
    zcr = float(np.mean(np.signbit(e[1:]) != np.signbit(e[:-1])))
    return float(np.mean(np.abs(e))), zcr


def good_candidates() -> list[DriveParams]:
    """A small grid in the region a drive maker would suggest for a 175 Hz resonance."""
    out = []
    for spd_hz, filt_ms in itertools.product((25.0, 35.0, 45.0), (0.3, 1.0)):
        out.append(DriveParams(inertia_ratio_pct=90.0, spd_gain1_hz=spd_hz,
                               pos_gain1_per_s=0.6 * spd_hz, spd_int1_ms=30.0,
                               trq_filt1_ms=filt_ms, spd_gain2_hz=0.7 * spd_hz,
                               pos_gain2_per_s=0.4 * spd_hz, spd_int2_ms=45.0,
                               trq_filt2_ms=filt_ms, vff_pct=100.0))
    return out


@pytest.fixture(scope="module")
def default_logs() -> dict[int, np.ndarray]:
    return {prog: run_log(DriveParams(), prog) for prog in (1, 2)}


@pytest.fixture(scope="module")
def best_set() -> DriveParams:
    scored = [(mae_and_zcr(run_log(p, 2, 30.0))[0], i) for i, p in enumerate(good_candidates())]
    return good_candidates()[min(scored)[1]]


@pytest.mark.parametrize("program", [1, 2])
def test_factory_defaults_oscillate_on_the_default_plant(default_logs, program):
    mae, zcr = mae_and_zcr(default_logs[program])
    assert zcr > 0.10 or mae > 5.0               # the criterion
    assert mae > 5.0                             # and the error is large, not just noise


@pytest.mark.parametrize("program", [1, 2])
def test_small_search_finds_a_set_tracking_below_2_mm_s(best_set, default_logs, program):
    mae, _ = mae_and_zcr(run_log(best_set, program))
    assert mae < 2.0
    assert mae < 0.5 * mae_and_zcr(default_logs[program])[0]


def test_factory_default_velocity_loop_oscillates_in_the_resonance_band():
    # the poor response is a real oscillation, not sensor noise: at a 1 ms log the velocity
    # error of the defaults has its spectral peak where the loop phase reaches -180 deg
    # (~1.2 ms of total delay: ~210 Hz), just above the 175 Hz mode that lifts the loop gain there
    ax = ServoAxis(Plant.default(), DriveParams())
    ax.set_log_period(1)
    ax.set_enabled(True)
    ax.start_program(TestRunConfig(program=1))
    ax.run(3.0)
    recs = ax.log.records()[1000:]                          # cruising at 400 mm/s
    e = recs["cmd_vel"].astype(float) - recs["act_vel"].astype(float)
    spec = np.abs(np.fft.rfft(e - e.mean()))
    freq = np.fft.rfftfreq(len(e), 1e-3)
    band = (freq > 50) & (freq < 450)
    peak = freq[band][np.argmax(spec[band])]
    assert 150.0 < peak < 260.0
    assert e.std() > 5.0


def test_default_ramps_give_enough_samples_and_cmd_trq_above_friction(default_logs):
    p = Plant.default()
    cfg = TestRunConfig()
    recs = default_logs[1]
    # (c) CmdTrq in a full ramp sample = J_m (1 + 100/100) a 2 pi / lead, by hand in % rated
    expected_pct = 2.6e-5 * 2.0 * cfg.accel_mm_s2 * 2 * math.pi / 20.0 / 1.27 * 100
    assert np.abs(recs["cmd_trq"]).max() == pytest.approx(expected_pct, rel=1e-5)
    # (b) every 1000-sample window (100 s) holds >= 15 samples taken (at least half) in ramps
    in_ramp = np.abs(recs["cmd_trq"]) >= 0.5 * expected_pct
    assert in_ramp.sum() >= 15
    assert expected_pct > 1.5
    # (a) inertia torque in ramps at least 3x the friction torque at 400 mm/s
    inertia_nm = p.total_inertia_kgm2 * cfg.accel_mm_s2 * 2 * math.pi / 20.0
    friction_nm = (p.load.coulomb_friction_nm
                   + p.load.viscous_friction_nm_s_per_rad * 400.0 * 2 * math.pi / 20.0)
    assert inertia_nm > 3.0 * friction_nm


@pytest.mark.parametrize("setting, truth", [(90.0, 1.0), (50.0, 1.9 / 1.5)])
def test_paper_eq5_on_the_log_estimates_true_over_assumed_inertia(best_set, setting, truth):
    params = dataclasses.replace(best_set, inertia_ratio_pct=setting)
    recs = run_log(params, 1)
    act_vel = recs["act_vel"].astype(float)
    acc = np.diff(act_vel) / 0.1
    act = np.abs(recs["act_trq"][1:].astype(float))
    cmd = np.abs(recs["cmd_trq"][1:].astype(float))
    high = (acc > np.percentile(acc, 80)) & (cmd >= 1.0)
    assert high.sum() >= 4
    factor = act[high].mean() / cmd[high].mean()
    assert factor == pytest.approx(truth, rel=0.12)
