"""The zhao drive model against an independent solution of the same equations."""

import math

import numpy as np
import pytest

from drive_emulator.zhao import ZhaoDrive, ZhaoModelError, ZhaoParams, frequency_response, transfer_function


def test_transfer_function_coefficients_match_hand_derivation_with_table3_values():
    p = ZhaoParams()
    num, den = transfer_function(p, from_command=False)
    # worked out by hand from Table 3, Kpv = 2, Kiv = 200
    assert num == pytest.approx([60 * 1.58 * 2, 60 * 1.58 * 200])
    assert den == pytest.approx([1e-3 * 41.5e-3, 1e-3 * (16 + 60 * 1), 1.315 * 1.58 + 0.106 * 60 * 1.58 * 2,
                                 0.106 * 60 * 1.58 * 200])


def test_transfer_function_dc_gain_is_one_over_alpha_from_voltage():
    num, den = transfer_function(ZhaoParams(), from_command=False)
    assert num[-1] / den[-1] == pytest.approx(1 / 0.106)


def test_frequency_response_equals_state_space_resolvent():
    # second method: the drive's own state-space matrices, C (sI - A)^-1 B
    d = ZhaoDrive(noise_radps=0.0)
    for f in (1.0, 7.0, 50.0, 200.0):
        s = 2j * math.pi * f
        h_ss = np.linalg.solve(s * np.eye(4) - d._a, d._b)[2]
        assert frequency_response(d.params, np.array([f]))[0] == pytest.approx(h_ss, rel=1e-10)


def test_held_step_matches_fine_euler_integration():
    d = ZhaoDrive(rate_hz=1000.0, noise_radps=0.0)
    ys = [d.step(10.0) for _ in range(50)]
    # independent: explicit Euler with a 1 us step on the same equations
    p = ZhaoParams()
    z = i = w = 0.0
    h = 1e-6
    for _ in range(50_000):
        dz = p.command_v_per_radps * 10.0 - p.speed_feedback_v_s_per_rad * w
        ui = p.speed_gain_kpv * dz + p.speed_integral_kiv * z
        di = (p.current_gain_kpi * (ui - p.current_feedback_v_per_a * i)
              - p.stator_resistance_ohm * i - p.back_emf_v_s_per_rad * w) / p.stator_inductance_h
        dw = p.torque_constant_nm_per_a * i / p.rotor_inertia_kgm2
        z, i, w = z + h * dz, i + h * di, w + h * dw
    assert ys[-1] == pytest.approx(w, rel=2e-3)


def test_sine_steady_state_amplitude_matches_frequency_response():
    d = ZhaoDrive(rate_hz=4000.0, noise_radps=0.0)
    f = 20.0
    t, u, y = d.run_sine(1.0, f, 4000, settle_s=0.5)
    h = frequency_response(d.params, np.array([f]))[0]
    assert np.max(np.abs(y)) == pytest.approx(abs(h), rel=2e-3)


def test_load_inertia_slows_the_step_response():
    light = ZhaoDrive(noise_radps=0.0)
    heavy = ZhaoDrive(noise_radps=0.0, load_inertia_kgm2=2e-3)
    y_light = [light.step(1.0) for _ in range(10)][-1]
    y_heavy = [heavy.step(1.0) for _ in range(10)][-1]
    assert y_heavy < y_light


def test_noise_is_seeded_and_has_the_configured_sigma():
    a = ZhaoDrive(noise_radps=0.1, seed=3)
    b = ZhaoDrive(noise_radps=0.1, seed=3)
    ya = np.array([a.step(0.0) for _ in range(4000)])
    yb = np.array([b.step(0.0) for _ in range(4000)])
    assert np.array_equal(ya, yb)
    assert np.std(ya) == pytest.approx(0.1, rel=0.1)


def test_sine_above_nyquist_is_refused_with_the_limit_in_the_message():
    d = ZhaoDrive(rate_hz=2000.0)
    with pytest.raises(ZhaoModelError, match="Nyquist"):
        d.run_sine(1.0, 1500.0, 10)


@pytest.mark.parametrize("field", ["stator_inductance_h", "rotor_inertia_kgm2", "speed_gain_kpv"])
def test_params_non_positive_value_raises(field):
    with pytest.raises(ZhaoModelError, match=field):
        ZhaoParams(**{field: 0.0})


def test_step_non_finite_command_raises():
    with pytest.raises(ZhaoModelError):
        ZhaoDrive().step(float("nan"))


def test_sine_generator_matches_analytic_steady_state_response_sample_by_sample():
    d = ZhaoDrive(rate_hz=2000.0, noise_radps=0.0)
    f = 45.0
    t, u, y = d.run_sine(2.0, f, 400, settle_s=1.0)
    h = frequency_response(d.params, np.array([f]))[0]
    t_abs = t + 1.0 + 1.0 / 2000.0        # the first record is one step after the settle time
    expected = 2.0 * abs(h) * np.sin(2 * math.pi * f * t_abs + np.angle(h))
    np.testing.assert_allclose(y, expected, atol=1e-6)
    np.testing.assert_allclose(u, 2.0 * np.sin(2 * math.pi * f * t_abs), atol=1e-9)


def test_step_ramp_is_exact_for_a_ramp_command():
    coarse = ZhaoDrive(rate_hz=1000.0, noise_radps=0.0)
    fine = ZhaoDrive(rate_hz=200_000.0, noise_radps=0.0)
    slope = 500.0                                   # rad/s per s
    for k in range(1, 21):
        coarse.step_ramp(slope * k / 1000.0)
    # second method: 200 held steps per coarse step, each at the ramp's midpoint value
    for j in range(20 * 200):
        fine.step(slope * (j + 0.5) / 200_000.0)
    assert coarse.velocity_radps == pytest.approx(fine.velocity_radps, rel=1e-6)
    assert coarse.position_rad == pytest.approx(fine.position_rad, rel=1e-6)
