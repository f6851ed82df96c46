"""The notch filters on the torque command (Pr2.01..2.06), measured on the axis.

References are independent of the filter's code: the continuous notch written out here from its
definition (docs/emulator_physics.md, "Notch filters"), the bilinear map of frequencies
(tan prewarping) derived by hand, a trajectory digest recorded with the code from before the
notches existed, and the table's gains for the resonant plant.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drive_emulator.axis import AxisMode, ServoAxis
from drive_emulator.notch import notch_coefficients, notch_response_discrete
from drive_emulator.param_store import read_params_file, write_params_file
from drive_emulator.params import DriveParams, ParamError, params_from_raw, params_to_raw
from drive_emulator.plant import Plant
from drive_emulator.programs import TestRunConfig

RATE_HZ = 2000.0
ROOT = Path(__file__).resolve().parents[2]
RESONANT_PLANT = ROOT / "drive_emulator" / "resonant_plant.toml"


def quiet_plant() -> Plant:
    return Plant.from_dict({"disturbance": {"noise_pct": 0.0, "cogging_pct": 0.0,
                                            "bump_torque_pct": 0.0},
                            "sensor": {"torque_noise_pct": 0.0}})


def continuous_notch(f_hz: float, f0_hz: float, width: float, depth_pct: float) -> complex:
    """H(j w) = (w0^2 - w^2 + j d W w0 w) / (w0^2 - w^2 + j W w0 w), W = bandwidth / f0."""
    w, w0, d = 2 * math.pi * f_hz, 2 * math.pi * f0_hz, depth_pct / 100.0
    return complex(w0 * w0 - w * w, d * width * w0 * w) / complex(w0 * w0 - w * w, width * w0 * w)


def prewarped(f_hz: float, f0_hz: float) -> float:
    """The analogue frequency the bilinear transform prewarped at f0 maps f to."""
    return f0_hz * math.tan(math.pi * f_hz / RATE_HZ) / math.tan(math.pi * f0_hz / RATE_HZ)


def measured_response(params: DriveParams, f_hz: float, amplitude_pct: float = 5.0) -> complex:
    """Torque target = a sine at f, one value per servo cycle; the axis's torque command after
    the notches (torque filters off), fitted by least squares to sin/cos over the last 0.2 s."""
    ax = ServoAxis(quiet_plant(), params)
    ax.set_enabled(True)
    ax.set_mode(AxisMode.TORQUE)
    n_settle, n_fit = 600, 400
    dt = 1.0 / RATE_HZ
    k = np.arange(n_settle + n_fit)
    x = amplitude_pct * np.sin(2 * math.pi * f_hz * k * dt)
    y = np.empty_like(x)
    for i, xi in enumerate(x):
        ax.set_torque_target(float(xi))
        ax.step()
        y[i] = ax.torque_command_pct
    kk = k[n_settle:]
    basis = np.column_stack([np.sin(2 * math.pi * f_hz * kk * dt),
                             np.cos(2 * math.pi * f_hz * kk * dt)])
    (a, b), *_ = np.linalg.lstsq(basis, y[n_settle:], rcond=None)
    return complex(a, b) / amplitude_pct


def notch_params(**kw) -> DriveParams:
    return DriveParams(trq_filt1_ms=0.0, trq_filt2_ms=0.0, **kw)


@pytest.mark.parametrize("f0, width, depth", [(100.0, 1.0, 0.0), (300.0, 0.5, 0.0),
                                              (300.0, 2.0, 30.0), (700.0, 0.2, 10.0)])
@pytest.mark.parametrize("ratio", [0.5, 0.8, 0.95, 1.0, 1.05, 1.25])
def test_notch_on_the_axis_is_the_continuous_notch_at_the_prewarped_frequency(f0, width, depth,
                                                                              ratio):
    f = f0 * ratio
    h = measured_response(notch_params(notch1_hz=f0, notch1_width=width,
                                       notch1_depth_pct=depth), f)
    assert abs(h - continuous_notch(prewarped(f, f0), f0, width, depth)) < 1e-6


@pytest.mark.parametrize("f0, width, depth", [(100.0, 1.0, 0.0), (300.0, 0.5, 0.0),
                                              (450.0, 2.0, 30.0), (700.0, 0.2, 10.0)])
def test_notch_centre_gain_is_the_depth_with_zero_phase(f0, width, depth):
    h = measured_response(notch_params(notch1_hz=f0, notch1_width=width,
                                       notch1_depth_pct=depth), f0)
    assert h.real == pytest.approx(depth / 100.0, abs=1e-6)
    assert h.imag == pytest.approx(0.0, abs=1e-6)


def test_notch_well_below_nyquist_is_the_continuous_notch_at_the_same_frequency():
    # 100 Hz at 2 kHz: the bilinear warping moves 50..125 Hz by under 0.7 %, so the sampled
    # notch must be the continuous one to within what that shift changes (< 0.01)
    for f in (50.0, 80.0, 95.0, 100.0, 105.0, 125.0):
        h = measured_response(notch_params(notch1_hz=100.0, notch1_width=1.0), f)
        assert abs(h - continuous_notch(f, 100.0, 1.0, 0.0)) < 0.01, f


def test_narrow_notch_half_power_points_are_where_the_width_puts_them():
    # width W: |H| = 1/sqrt(2) where |w0^2 - w^2| = W w0 w, i.e. at the analogue frequencies
    # f0 (sqrt(1 + W^2/4) -+ W/2), which the sampled filter shows at their inverse warping
    f0, width = 200.0, 0.3
    for fa in (f0 * (math.sqrt(1 + width ** 2 / 4) - width / 2),
               f0 * (math.sqrt(1 + width ** 2 / 4) + width / 2)):
        f = RATE_HZ / math.pi * math.atan(fa / f0 * math.tan(math.pi * f0 / RATE_HZ))
        h = measured_response(notch_params(notch1_hz=f0, notch1_width=width), f)
        assert abs(h) == pytest.approx(1 / math.sqrt(2), abs=1e-6)


def test_two_notches_in_series_multiply():
    p = notch_params(notch1_hz=250.0, notch1_width=0.7, notch1_depth_pct=20.0,
                     notch2_hz=600.0, notch2_width=1.5, notch2_depth_pct=0.0)
    for f in (200.0, 250.0, 400.0, 600.0):
        h = measured_response(p, f)
        expect = (continuous_notch(prewarped(f, 250.0), 250.0, 0.7, 20.0)
                  * continuous_notch(prewarped(f, 600.0), 600.0, 1.5, 0.0))
        assert abs(h - expect) < 1e-6


# --- off is exactly pass-through -------------------------------------------------------------
# sha256 of the trajectory below on the default plant, recorded with the code of commit e44e023
# (before the notch filters existed); a notch that is off must leave every bit of it alone
DIGEST_BEFORE_NOTCHES = "e7eda42410881b1bb5a447e2c215f7d06cc4d353135be8579fc7519a6918172c"


def trajectory_digest(params: DriveParams = DriveParams()) -> str:
    ax = ServoAxis(Plant(), params)
    ax.set_log_period(1)
    ax.set_enabled(True)
    ax.start_program(TestRunConfig())
    h = hashlib.sha256()
    for _ in range(400):            # 2 s at 2 kHz, a sample every 10 cycles
        ax.run_steps(10)
        h.update(np.array([ax.motor_pos_mm, ax.motor_vel_mm_s, ax.act_vel_mm_s, ax.act_trq_pct,
                           ax.trq_demand_pct, ax.following_error_mm]).tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("off", [
    {},                                                   # factory: 5000 Hz = off
    {"notch1_hz": 300.0, "notch1_depth_pct": 100.0},      # depth 100 % = pass-through
    {"notch2_hz": 1000.0},                                # at Nyquist (2 kHz servo rate)
    {"notch1_hz": 4999.0, "notch2_hz": 1500.0, "notch2_width": 3.0},   # above Nyquist
])
def test_notch_off_leaves_the_default_plant_trajectory_bit_identical(off):
    assert trajectory_digest(DriveParams(**off)) == DIGEST_BEFORE_NOTCHES


def test_notch_on_changes_the_trajectory():
    # the digest can fail: an active notch at the default plant's 175 Hz mode changes it
    assert trajectory_digest(DriveParams(notch1_hz=175.0)) != DIGEST_BEFORE_NOTCHES


def test_notch_switched_on_under_a_constant_torque_starts_without_a_jump():
    ax = ServoAxis(quiet_plant(), notch_params())
    ax.set_enabled(True)
    ax.set_mode(AxisMode.TORQUE)
    ax.set_torque_target(40.0)
    ax.run(0.05)
    assert ax.torque_command_pct == pytest.approx(40.0, abs=1e-9)
    ax.set_params(notch_params(notch1_hz=150.0, notch1_width=2.0,
                               notch2_hz=400.0, notch2_width=1.0))
    worst = 0.0
    for _ in range(200):
        ax.step()
        worst = max(worst, abs(ax.torque_command_pct - 40.0))
    assert worst < 1e-9       # the steady state of a constant input is the input (DC gain 1)


# --- the resonant plant ---------------------------------------------------------------------
def table_level(level: int) -> dict[str, float]:
    """Gains of one row of the shipped stiffness table (set 2 as the table strategy derives
    it does not matter: the test run's constant program keeps set 1 while it moves)."""
    text = (ROOT / "tables" / "stiffness_400w.csv").read_text(encoding="utf-8")
    rows = [line.split(",") for line in text.splitlines()
            if line and not line.startswith("#") and not line.startswith("level")]
    row = next(r for r in rows if int(r[0]) == level)
    kp, kv, ti, tf = (float(v) for v in row[1:5])
    return dict(stiffness=level, pos_gain1_per_s=kp, spd_gain1_hz=kv, spd_int1_ms=ti,
                trq_filt1_ms=tf)


def servo_rate_velocity_error(params: DriveParams, seconds: float = 1.0) -> tuple[float, float]:
    """(RMS [mm/s], dominant frequency [Hz]) of commanded minus actual velocity, sampled every
    servo cycle during the constant-speed test run (after 1 s of it)."""
    ax = ServoAxis(Plant.from_toml(RESONANT_PLANT), params)
    ax.set_enabled(True)
    ax.start_program(TestRunConfig())
    ax.run(1.0)
    n = int(seconds * RATE_HZ)
    e = np.empty(n)
    for i in range(n):
        ax.step()
        e[i] = ax.cmd_vel_mm_s - ax.act_vel_mm_s
    assert not (ax.overspeed or ax.following_error_fault)
    e -= e.mean()
    spectrum = np.abs(np.fft.rfft(e * np.hanning(n)))
    freqs = np.fft.rfftfreq(n, 1.0 / RATE_HZ)
    low = int(20.0 * seconds)            # above 20 Hz: the program's own ramps sit below
    return float(np.sqrt(np.mean(e * e))), float(freqs[low + np.argmax(spectrum[low:])])


def test_resonant_plant_oscillates_at_a_high_level_and_a_notch_at_its_resonance_stops_it():
    plant = Plant.from_toml(RESONANT_PLANT)
    f_res = plant.load.resonance_hz
    stable_rms, _ = servo_rate_velocity_error(DriveParams(**table_level(4)))
    rms, f_osc = servo_rate_velocity_error(DriveParams(**table_level(12)))
    # a sustained oscillation, at the mode: the anti-resonance/resonance pair of the loop sits
    # within a few tens of per cent above the free resonance
    assert rms > 25 * stable_rms and rms > 100.0
    assert f_res <= f_osc <= 1.15 * f_res
    cured, _ = servo_rate_velocity_error(DriveParams(**table_level(12), notch1_hz=f_res,
                                                     notch1_width=1.0, notch1_depth_pct=0.0))
    assert cured <= stable_rms          # as quiet as the stable low level, or quieter
    assert cured < 0.01 * 400.0         # under 1 % of the 400 mm/s test-run speed


# --- the parameter table's side ---------------------------------------------------------------
def test_notch_parameters_round_trip_raw_engineering_and_the_params_file(tmp_path):
    p = DriveParams(notch1_hz=312.0, notch1_width=0.35, notch1_depth_pct=12.0,
                    notch2_hz=80.0, notch2_width=4.2, notch2_depth_pct=100.0)
    raw = params_to_raw(p)
    assert (raw[0x3201], raw[0x3202], raw[0x3203]) == (312, 35, 12)
    assert (raw[0x3204], raw[0x3205], raw[0x3206]) == (80, 420, 100)
    path = tmp_path / "params.json"
    write_params_file(path, raw)
    back = params_from_raw(read_params_file(path))
    assert back.notch1_hz == 312.0 and back.notch1_width == pytest.approx(0.35)
    assert back.notch2_width == pytest.approx(4.2) and back.notch2_depth_pct == 100.0


@pytest.mark.parametrize("index, raw", [(0x3201, 49), (0x3201, 5001), (0x3202, 4), (0x3202, 501),
                                        (0x3203, 101), (0x3204, 0), (0x3205, 0), (0x3206, 200)])
def test_notch_raw_value_outside_its_range_is_refused(index, raw):
    with pytest.raises(ParamError, match=f"0x{index:04X}"):
        params_from_raw({index: raw})


def test_notch_coefficients_refuse_impossible_values():
    with pytest.raises(ValueError):
        notch_coefficients(300.0, 0.0, 0.0, RATE_HZ)
    with pytest.raises(ValueError):
        notch_coefficients(300.0, 1.0, -5.0, RATE_HZ)


@settings(max_examples=200)
@given(f0=st.floats(50.0, 999.0), width=st.floats(0.05, 5.0), depth=st.floats(0.0, 99.9),
       ratio=st.floats(0.05, 3.0))
def test_notch_coefficients_are_the_prewarped_bilinear_map_for_any_setting(f0, width, depth,
                                                                           ratio):
    """The biquad of any allowed setting (frequency below Nyquist) evaluated on the unit circle
    is the continuous notch at the prewarped frequency; unit gain at DC and Nyquist."""
    f = min(f0 * ratio, 0.999 * RATE_HZ / 2)
    c = notch_coefficients(f0, width, depth, RATE_HZ)
    assert c is not None
    expect = continuous_notch(prewarped(f, f0), f0, width, depth)
    assert abs(notch_response_discrete(c, f, RATE_HZ) - expect) < 1e-7
    assert abs(notch_response_discrete(c, 0.0, RATE_HZ) - 1.0) < 1e-9
    assert abs(notch_response_discrete(c, RATE_HZ / 2, RATE_HZ) - 1.0) < 1e-6
