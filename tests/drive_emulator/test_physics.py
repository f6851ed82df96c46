"""Physics of the emulated axis: expected values are worked out by hand from the plant numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drive_emulator.axis import AxisMode, ServoAxis
from drive_emulator.dynamics import continuous_matrices, discretise
from drive_emulator.params import MAX_TORQUE_SPEC, PARAMETERS, DriveParams, params_from_raw
from drive_emulator.plant import Plant
from drive_emulator.programs import TestRunConfig
from numerics.linalg import expm

JM = 2.6e-5          # rotor inertia, kg m^2
LEAD = 20.0          # mm per revolution
RATED = 1.27         # N m
MM_PER_RAD = LEAD / (2 * math.pi)

QUIET = {"noise_pct": 0.0, "cogging_pct": 0.0, "bump_torque_pct": 0.0}
NO_FRICTION = {"coulomb_friction_nm": 0.0, "viscous_friction_nm_s_per_rad": 0.0}


def plant(**load) -> Plant:
    load = {**NO_FRICTION, "softening_torque_nm": 0.0, **load}        # linear spring
    return Plant.from_dict({"load": load, "disturbance": dict(QUIET),
                            "sensor": {"torque_noise_pct": 0.0}})


def test_torque_step_on_rigid_load_gives_t_over_j_within_1_percent():
    ax = ServoAxis(plant(resonance_hz=0.0, inertia_ratio_pct=90.0),
                   DriveParams(trq_filt1_ms=0.0, trq_filt2_ms=0.0))
    ax.set_enabled(True)
    ax.set_mode(AxisMode.TORQUE)
    ax.set_torque_target(50.0)
    ax.run(0.02)
    v1, t1 = ax.motor_vel_mm_s, ax.t_s
    ax.run(0.1)
    acc_mm_s2 = (ax.motor_vel_mm_s - v1) / (ax.t_s - t1)
    expected = 0.5 * RATED / (JM * 1.9) * MM_PER_RAD        # T / J, rad/s^2 -> mm/s^2
    assert acc_mm_s2 == pytest.approx(expected, rel=0.01)
    assert ax.act_trq_pct == pytest.approx(50.0, abs=1e-6)


def test_torque_step_on_flexible_load_moves_the_centre_of_mass_at_t_over_j():
    ax = ServoAxis(plant(resonance_hz=300.0, inertia_ratio_pct=200.0, damping_ratio=0.05))
    ax.set_enabled(True)
    ax.set_mode(AxisMode.TORQUE)
    ax.set_torque_target(20.0)
    ax.run(0.5)
    # momentum of both masses grows at T: (J_m w_m + J_l w_l) = T t (no friction)
    momentum = JM * ax.motor_vel_mm_s / MM_PER_RAD + 2.0 * JM * ax.load_vel_mm_s / MM_PER_RAD
    expected = 0.2 * RATED * ax.t_s
    assert momentum == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("f_hz, ratio", [(40.0, 90.0), (160.0, 90.0), (400.0, 300.0),
                                         (600.0, 50.0)])
def test_free_resonance_measured_within_5_percent_of_configured(f_hz, ratio):
    ax = ServoAxis(plant(resonance_hz=f_hz, inertia_ratio_pct=ratio, damping_ratio=0.01))
    ax.reset_state(twist_mm=0.01)
    dt = ax.servo_dt_s
    n = int(0.5 / dt)
    tw = np.empty(n)
    for i in range(n):
        ax.step()
        tw[i] = ax.twist_rad
    # zero crossings with linear interpolation
    idx = np.nonzero(np.signbit(tw[:-1]) != np.signbit(tw[1:]))[0]
    tc = (idx + tw[idx] / (tw[idx] - tw[idx + 1])) * dt
    measured = (len(tc) - 1) / (2.0 * (tc[-1] - tc[0]))
    damped = f_hz * math.sqrt(1 - 0.01 ** 2)
    assert measured == pytest.approx(damped, rel=0.05)
    assert measured == pytest.approx(damped, rel=0.005)   # the exact discretisation does better


def test_rigid_plant_never_twists():
    ax = ServoAxis(plant(resonance_hz=0.0))
    ax.set_enabled(True)
    ax.set_mode(AxisMode.TORQUE)
    ax.set_torque_target(30.0)
    ax.run(0.2)
    assert ax.twist_rad == 0.0
    assert ax.load_vel_mm_s == pytest.approx(ax.motor_vel_mm_s, rel=1e-12)


def test_energy_conserved_over_10_s_with_friction_and_control_off():
    # tolerance 1e-6 relative: the step is the exact flow of the linear conservative system, so
    # only rounding accumulates (an explicit Euler step would gain ~ (w dt)^2 / 2 per step)
    f_hz, ratio = 300.0, 90.0
    ax = ServoAxis(plant(resonance_hz=f_hz, inertia_ratio_pct=ratio, damping_ratio=0.0))
    ax.reset_state(motor_vel_mm_s=100.0, twist_mm=0.002, load_vel_mm_s=40.0)
    jl = JM * ratio / 100
    k = (2 * math.pi * f_hz) ** 2 * JM * jl / (JM + jl)

    def energy() -> float:
        wm = ax.motor_vel_mm_s / MM_PER_RAD
        wl = ax.load_vel_mm_s / MM_PER_RAD
        return 0.5 * JM * wm ** 2 + 0.5 * jl * wl ** 2 + 0.5 * k * ax.twist_rad ** 2

    e0 = energy()
    worst = 0.0
    for _ in range(100):
        ax.run(0.1)
        worst = max(worst, abs(energy() - e0) / e0)
    assert ax.t_s == pytest.approx(10.0)
    assert worst < 1e-6
    assert ax.stored_energy_j() == pytest.approx(energy(), rel=1e-12)


def test_matrix_exponential_matches_eigen_decomposition():
    a, _ = continuous_matrices(JM, 0.9 * JM, 50.0, 1e-4, 1e-5, rigid=False)
    a = a * 5e-4
    w, v = np.linalg.eig(a[1:, 1:])            # the [w_m, delta, w_l] block is diagonalisable
    ref = (v @ np.diag(np.exp(w)) @ np.linalg.inv(v)).real
    assert np.allclose(expm(a)[1:, 1:], ref, rtol=1e-10, atol=1e-12)


def test_zoh_input_matrix_integrates_a_constant_torque_exactly_on_a_rigid_inertia():
    a, b = continuous_matrices(JM, JM, 0.0, 0.0, 0.0, rigid=True)
    ad, bd = discretise(a, b, 1e-3)
    # theta = T t^2 / (2 J), omega = T t / J with J = 2 JM, T = 1 N m, t = 1 ms
    assert bd[0, 0] == pytest.approx(1e-6 / (2 * 2 * JM), rel=1e-12)
    assert bd[1, 0] == pytest.approx(1e-3 / (2 * JM), rel=1e-12)
    assert ad[0, 1] == pytest.approx(1e-3, rel=1e-12)


def _velocity_bandwidth_hz(setting_pct: float, true_pct: float, gain_hz: float) -> float:
    ax = ServoAxis(plant(resonance_hz=0.0, inertia_ratio_pct=true_pct),
                   DriveParams(inertia_ratio_pct=setting_pct, spd_gain1_hz=gain_hz,
                               spd_int1_ms=1000.0, trq_filt1_ms=0.0, gain_switching=0))
    ax.set_enabled(True)
    ax.set_mode(AxisMode.VELOCITY)
    ax.set_velocity_target(10.0)
    n = int(0.3 / ax.servo_dt_s)
    v = np.empty(n)
    for i in range(n):
        ax.step()
        v[i] = ax.motor_vel_mm_s
    t = np.arange(1, n + 1) * ax.servo_dt_s
    rest = 1.0 - v / 10.0
    sel = (rest < 0.8) & (rest > 0.1)
    slope = np.polyfit(t[sel], np.log(rest[sel]), 1)[0]
    return -slope / (2 * math.pi)


def test_velocity_loop_bandwidth_follows_spd_gain_when_inertia_setting_is_right():
    # P-only velocity loop: Kv / J = 2 pi f (set/true); a low gain keeps the ~0.75 ms of
    # sampling, computation and current-loop delay below 3 % of the time constant
    assert _velocity_bandwidth_hz(90.0, 90.0, 5.0) == pytest.approx(5.0, rel=0.05)
    assert _velocity_bandwidth_hz(300.0, 300.0, 5.0) == pytest.approx(5.0, rel=0.05)


def test_velocity_loop_bandwidth_scales_with_setting_over_true_when_wrong():
    right = _velocity_bandwidth_hz(90.0, 90.0, 4.0)
    high = _velocity_bandwidth_hz(290.0, 90.0, 4.0)        # (1 + 2.9) / (1 + 0.9) = 2.0526
    low = _velocity_bandwidth_hz(0.0, 90.0, 4.0)           # 1 / 1.9
    assert high / right == pytest.approx(3.9 / 1.9, rel=0.05)
    assert low / right == pytest.approx(1.0 / 1.9, rel=0.05)


def _steady_velocity_error(ti_ms: float) -> float:
    ax = ServoAxis(plant(resonance_hz=0.0, coulomb_friction_nm=0.05),
                   DriveParams(inertia_ratio_pct=90.0, spd_gain1_hz=50.0, spd_int1_ms=ti_ms,
                               gain_switching=0))
    ax.set_enabled(True)
    ax.set_mode(AxisMode.VELOCITY)
    ax.set_velocity_target(100.0)
    ax.run(1.5)
    return 100.0 - ax.motor_vel_mm_s


def test_integral_time_1000_ms_means_integral_off():
    # P only: the Coulomb load 0.05 N m stays as an error F / Kv, Kv = 2 pi 50 J_m 1.9
    kv = 2 * math.pi * 50.0 * JM * 1.9
    expected_mm_s = 0.05 / kv * MM_PER_RAD
    assert _steady_velocity_error(1000.0) == pytest.approx(expected_mm_s, rel=0.02)
    assert abs(_steady_velocity_error(20.0)) < 0.01 * expected_mm_s


def test_gain_set_2_replaces_set_1_at_standstill_only_with_switching_on():
    for switching, at_rest in ((1, 2), (0, 1)):
        ax = ServoAxis(plant(), DriveParams(gain_switching=switching))
        ax.set_enabled(True)
        ax.set_mode(AxisMode.POSITION)
        ax.run(0.005)
        assert ax.gain_set == 1                     # hold time (10 ms) not yet over
        ax.run(0.02)
        assert ax.gain_set == at_rest
        ax.set_mode(AxisMode.VELOCITY)
        ax.set_velocity_target(50.0)
        ax.run(0.01)
        assert ax.gain_set == 1


def test_torque_is_limited_to_peak_and_to_max_torque():
    ax = ServoAxis(plant(resonance_hz=0.0), DriveParams(trq_filt1_ms=0.0, trq_filt2_ms=0.0,
                                                          max_torque_pct=500.0))
    ax.set_enabled(True)
    ax.set_mode(AxisMode.TORQUE)
    ax.set_torque_target(1000.0)
    ax.run(0.01)
    assert ax.act_trq_pct == pytest.approx(3.82 / 1.27 * 100.0, rel=1e-6)   # motor peak
    assert ax.torque_limited
    ax.set_params(DriveParams(trq_filt1_ms=0.0, trq_filt2_ms=0.0, max_torque_pct=100.0))
    ax.run(0.01)
    assert ax.act_trq_pct == pytest.approx(100.0, rel=1e-6)
    ax.set_torque_target(-50.0)
    ax.run(0.01)
    assert ax.act_trq_pct == pytest.approx(-50.0, rel=1e-6)
    assert not ax.torque_limited


def test_disabled_axis_makes_no_torque_and_command_follows_actual():
    ax = ServoAxis(plant(resonance_hz=0.0))
    ax.reset_state(motor_vel_mm_s=50.0)
    ax.run(0.1)
    assert ax.act_trq_pct == 0.0
    assert ax.motor_vel_mm_s == pytest.approx(50.0)          # coasting, no friction
    assert ax.cmd_pos_mm == pytest.approx(ax.act_pos_mm)
    # the encoder is sampled at the start of each cycle: the readout lags the truth by one step
    assert ax.act_pos_mm == pytest.approx(50.0 * (0.1 - ax.servo_dt_s), abs=1e-4)
    assert ax.motor_pos_mm == pytest.approx(5.0, abs=1e-9)


def test_set_params_applies_at_the_next_step_boundary_and_counts_sets():
    ax = ServoAxis(plant())
    new = DriveParams(spd_gain1_hz=33.0)
    ax.set_params(new)
    assert ax.params == DriveParams() and ax.param_set == 0
    ax.step()
    assert ax.params == new and ax.param_set == 1


def test_position_mode_holds_and_reaches_a_target():
    ax = ServoAxis(Plant.from_dict({"disturbance": dict(QUIET)}),
                   DriveParams(inertia_ratio_pct=90.0, spd_gain1_hz=30.0, pos_gain1_per_s=20.0,
                               spd_gain2_hz=30.0, pos_gain2_per_s=20.0, pos_cmd_filter_ms=20.0))
    ax.set_enabled(True)
    ax.set_mode(AxisMode.POSITION)
    ax.set_position_target(2.0)
    ax.run(1.0)
    assert ax.act_pos_mm == pytest.approx(2.0, abs=0.01)
    assert ax.at_standstill


def test_following_error_beyond_window_for_timeout_sets_the_fault():
    ax = ServoAxis(plant(), DriveParams(max_torque_pct=2.0))
    ax.set_enabled(True)
    ax.set_following_error_window(1.0, 20.0)
    ax.set_mode(AxisMode.POSITION)
    ax.set_position_target(50.0)        # 2 % torque cannot follow a 50 mm jump quickly
    ax.run(0.01)
    assert not ax.following_error_fault
    ax.run(0.05)
    assert ax.following_error_fault
    ax.clear_faults()
    assert not ax.following_error_fault


def test_speed_above_the_overspeed_limit_sets_the_flag():
    ax = ServoAxis(plant())
    ax.set_overspeed_limit(80.0)
    ax.velocity_accel_mm_s2 = 1000.0     # ramped targets: no PI overshoot through the limit
    ax.set_enabled(True)
    ax.set_mode(AxisMode.VELOCITY)
    ax.set_velocity_target(60.0)
    ax.run(0.3)
    assert not ax.overspeed
    ax.set_velocity_target(100.0)
    ax.run(0.3)
    assert ax.overspeed
    # default limit: 6000 rpm x 20 mm = 2000 mm/s
    assert ServoAxis(plant())._overspeed_mm_s == pytest.approx(2000.0)


def _free_frequency_hz(ax: ServoAxis, seconds: float) -> float:
    dt = ax.servo_dt_s
    n = int(seconds / dt)
    tw = np.empty(n)
    for i in range(n):
        ax.step()
        tw[i] = ax.twist_rad
    idx = np.nonzero(np.signbit(tw[:-1]) != np.signbit(tw[1:]))[0]
    tc = (idx + tw[idx] / (tw[idx] - tw[idx + 1])) * dt
    return (len(tc) - 1) / (2.0 * (tc[-1] - tc[0]))


def test_softening_spring_is_linear_below_and_tends_to_half_stiffness_far_above():
    f_hz, ratio, soft = 175.0, 90.0, 0.05
    jl = JM * ratio / 100
    k = (2 * math.pi * f_hz) ** 2 * JM * jl / (JM + jl)
    small = ServoAxis(plant(resonance_hz=f_hz, inertia_ratio_pct=ratio, damping_ratio=0.0,
                            softening_torque_nm=soft))
    small.reset_state(twist_mm=0.5 * soft / k * MM_PER_RAD)         # half the softening torque
    assert _free_frequency_hz(small, 0.3) == pytest.approx(f_hz, rel=0.005)
    big = ServoAxis(plant(resonance_hz=f_hz, inertia_ratio_pct=ratio, damping_ratio=0.0,
                          softening_torque_nm=soft))
    big.reset_state(twist_mm=100 * soft / k * MM_PER_RAD)
    # bilinear spring at 100x the break point: K_eff ~ K/2 (1 + 4/(pi 100)) -> f_r 0.7116
    assert _free_frequency_hz(big, 0.3) == pytest.approx(0.7116 * f_hz, rel=0.02)
    # each regime is stepped exactly: without damping the large swing keeps its amplitude
    peaks = []
    for _ in range(3):
        tw = []
        for _ in range(200):
            big.step()
            tw.append(abs(big.twist_rad))
        peaks.append(max(tw))
    assert peaks[-1] == pytest.approx(peaks[0], rel=0.02)
    assert peaks[0] > 50 * soft / k


@settings(max_examples=25, deadline=None)
@given(raw=st.fixed_dictionaries({s.index: st.integers(s.min_raw, s.max_raw)
                                  for s in PARAMETERS + (MAX_TORQUE_SPEC,)}),
       program=st.integers(1, 3))
def test_any_parameter_set_in_range_keeps_every_signal_finite_and_torque_limited(raw, program):
    params = params_from_raw(raw)
    ax = ServoAxis(Plant.default(), params)
    ax.set_log_period(10)
    ax.set_enabled(True)
    ax.start_program(TestRunConfig(program=program))
    ax.run(0.4)
    recs = ax.log.records()
    for name in ("cmd_vel", "act_vel", "cmd_pos", "act_pos", "cmd_trq", "act_trq",
                 "following_error"):
        assert np.all(np.isfinite(recs[name]))
    limit = min(3.82 / 1.27 * 100.0, params.max_torque_pct)
    assert np.all(np.abs(recs["act_trq"]) <= limit + 2.0)     # + sensor noise
