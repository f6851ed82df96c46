"""Fast simulation against the real block on the drive model; ZN ultimate gain; trajectories."""

import math

import numpy as np
import pytest

from drive_emulator.zhao import ZhaoDrive, ZhaoParams, transfer_function
from tools.model import IdentError
from tools.model.optimize import TuneConfig
from tools.emulated.offline import run_on_drive
from tools.model.simulate import (Gains, PlantModel, SimResult, Trajectory, closed_loop_poles,
                                  move_345, simulate, step_metrics, step_trajectory, stroke)
from tools.model.zn import ultimate_gain, zn_pd


def true_plant():
    num, den = transfer_function(ZhaoParams())
    return PlantModel(tuple(num / den[0]), tuple(den / den[0]), 1e-3)


def test_move_345_ends_at_distance_with_peak_acceleration_10_sqrt3_over_3():
    tr = move_345("m", 2.0, 0.2, 0.0001, dwell_s=0.01, lead_s=0.0)
    assert tr.pos_rad[-1] == pytest.approx(2.0)
    assert np.max(tr.acc_radps2) == pytest.approx(10 * math.sqrt(3) / 3 * 2.0 / 0.04, rel=1e-3)
    # velocity and acceleration are the derivatives of the position (central differences)
    acc_fd = np.diff(tr.pos_rad, 2) / 0.0001 ** 2
    assert np.max(np.abs(acc_fd - tr.acc_radps2[1:-1])) < 1e-3 * np.max(tr.acc_radps2)
    vel_fd = (tr.pos_rad[2:] - tr.pos_rad[:-2]) / 0.0002
    assert np.max(np.abs(vel_fd - tr.vel_radps[1:-1])) < 1e-3 * np.max(tr.vel_radps)
    assert np.max(tr.vel_radps) == pytest.approx(1.875 * 2.0 / 0.2, rel=1e-3)


def test_stroke_10000mm_through_20mm_lead_is_500_revolutions():
    tr = stroke(period_s=0.01)
    assert tr.pos_rad[-1] == pytest.approx(500 * 2 * math.pi)


@pytest.mark.parametrize("load", [0.0, 1.5e-3])
def test_simulate_agrees_with_block_on_drive_model(load):
    gains = Gains(120.0, 0.8, 0.004)
    tr = move_345("m", 1.0, 0.1, 0.001, load_inertia_kgm2=(load, load) if load else None)
    fast = simulate(true_plant(), gains, tr, inertia_quantum=1e-9)   # no quantisation
    drive = ZhaoDrive(rate_hz=1000.0, noise_radps=0.0, load_inertia_kgm2=load)
    slow = run_on_drive(drive, gains, tr, TuneConfig())
    np.testing.assert_allclose(fast.act_pos_rad, slow.act_pos_rad, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(fast.vel_cmd_radps, slow.vel_cmd_radps, rtol=1e-6, atol=1e-6)


def test_ultimate_gain_puts_a_closed_loop_pole_on_the_unit_circle():
    pl = true_plant()
    u = ultimate_gain(pl, 0.001)
    poles = closed_loop_poles(pl, Gains(u.ku_per_s, 0.0, 0.0), 0.001)
    crit = poles[np.argmax(np.abs(poles))]
    assert abs(crit) == pytest.approx(1.0, abs=1e-6)
    assert abs(np.angle(crit)) / 0.001 == pytest.approx(2 * math.pi / u.tu_s, rel=1e-6)


def test_simulated_p_loop_decays_below_and_grows_above_ultimate_gain():
    pl = true_plant()
    u = ultimate_gain(pl, 0.001)
    tr = step_trajectory(0.01, 1.0)
    def tail_amp(k):
        r = simulate(pl, Gains(k, 0.0, 0.0), tr, vel_limit_radps=1e9)
        e = r.error_rad
        return np.max(np.abs(e[-200:])), np.max(np.abs(e[200:400]))
    late, early = tail_amp(0.95 * u.ku_per_s)
    assert late < early
    late, early = tail_amp(1.05 * u.ku_per_s)
    assert late > early


def test_zn_pd_rule_is_0_8_ku_and_tu_over_8():
    from tools.model.zn import Ultimate
    g = zn_pd(Ultimate(ku_per_s=100.0, tu_s=0.04, w_u_radps=157.0))
    assert g.kp_per_s == pytest.approx(80.0)
    assert g.kd == pytest.approx(80.0 * 0.005)
    assert g.kaff_s == 0.0


def test_step_metrics_on_hand_made_response():
    t = np.arange(11) * 0.001
    y = np.array([0, 0, 0.5, 1.1, 1.05, 0.99, 1.0, 1.0, 1.0, 1.0, 1.0])
    r = SimResult(t, np.ones(11), y, np.zeros(11), 1 - y, 0)
    m = step_metrics(r, 1.0, 1)
    assert m.overshoot_pct == pytest.approx(10.0)
    assert m.settling_ms == pytest.approx(4.0)     # last outside the band at index 4 (1.05)


def test_plant_wrong_order_raises():
    with pytest.raises(IdentError, match="third-order"):
        PlantModel((1.0,), (1.0, 2.0), 1e-3)


def test_trajectory_length_mismatch_raises():
    with pytest.raises(IdentError, match="differ"):
        Trajectory("x", 0.001, np.zeros(3), np.zeros(3), np.zeros(4))


def test_simulate_with_varying_inertia_close_to_drive_with_varying_inertia():
    # two realisations of a time-varying inertia (canonical form vs physical states, and a
    # quantised vs a 0.2 %-step inertia): equal for constant inertia, close when it varies
    from tools.model.pipeline import default_trajectories
    gains = Gains(200.0, 1.5, 0.003)
    for tr in default_trajectories():
        fast = simulate(true_plant(), gains, tr)
        slow = run_on_drive(ZhaoDrive(rate_hz=1000.0, noise_radps=0.0), gains, tr, TuneConfig())
        scale = np.max(np.abs(fast.error_rad))
        assert np.max(np.abs(fast.error_rad - slow.error_rad)) < 0.02 * scale
        assert fast.mse_rad2 == pytest.approx(slow.mse_rad2, rel=0.03)
