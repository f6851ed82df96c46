"""The Extended Adept Cycle (tools.model.adept) and the Cartesian cost of eq. 18
(tools.model.cartesian): boundary conditions, the acceleration limits, the 3-4-5 shape, the joint
trajectory against the kinematics, and the cost with known offsets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from numerics.delta import DeltaGeometry, forward_kinematics, inverse_kinematics, jacobian
from tools.model import IdentError
from tools.model.adept import AdeptSettings, adept_cycle, segment_duration_s, table4_cycles
from tools.model.cartesian import (cartesian_errors_mm, cartesian_mse_mm2, motor_to_link,
                                   weighted_cartesian_cost_mm2)

GEOM = DeltaGeometry()


def direction(angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg)
    return np.array([math.cos(a), math.sin(a), 0.0])


@pytest.mark.parametrize("angle", [0.0, 30.0, -75.0])
def test_cycle_starts_at_pick_ends_at_place_at_rest(angle):
    c = adept_cycle(angle)
    pick = np.array([0.0, 0.0, -0.9]) - 0.15 * direction(angle)
    place = np.array([0.0, 0.0, -0.9]) + 0.15 * direction(angle)
    assert np.allclose(c.position_m[0], pick, atol=1e-15)
    assert np.allclose(c.position_m[-1], place, atol=1e-15)
    for k in (0, -1):
        assert np.all(c.velocity_mps[k] == 0.0) and np.all(c.acceleration_mps2[k] == 0.0)
        assert np.allclose(c.link_velocity_radps[k], 0.0, atol=1e-15)
        assert np.allclose(c.link_acceleration_radps2[k], 0.0, atol=1e-12)


def test_path_goes_25_mm_up_300_mm_across_25_mm_down_inside_the_workspace_cylinder():
    c = adept_cycle(30.0)
    z = c.position_m[:, 2]
    assert z.max() == pytest.approx(-0.9 + 0.025, abs=1e-15)
    assert z.min() == pytest.approx(-0.9, abs=1e-15)
    along = c.position_m @ direction(30.0)
    assert along.max() - along.min() == pytest.approx(0.300, abs=1e-15)
    across = c.position_m @ np.array([-math.sin(math.radians(30)), math.cos(math.radians(30)), 0.0])
    assert np.max(np.abs(across)) < 1e-15                        # stays in its vertical plane
    assert np.max(np.hypot(c.position_m[:, 0], c.position_m[:, 1])) <= 0.350
    # the plate moves across only at the top (rest-to-rest corners)
    moving_across = np.abs(c.velocity_mps @ direction(30.0)) > 0
    assert np.all(z[moving_across] == pytest.approx(-0.875, abs=1e-15))


def test_acceleration_limits_hold_and_are_reached():
    c = adept_cycle(0.0, settings=AdeptSettings(period_s=0.0002))
    horiz = np.hypot(c.acceleration_mps2[:, 0], c.acceleration_mps2[:, 1])
    vert = np.abs(c.acceleration_mps2[:, 2])
    assert horiz.max() <= 100.0 * (1 + 1e-12) and horiz.max() > 99.9
    assert vert.max() <= 50.0 * (1 + 1e-12) and vert.max() > 49.9


def test_segment_durations_follow_the_3_4_5_peak_acceleration():
    # hand value: the 3-4-5 peak is 10 / sqrt(3) D / T^2, so T = sqrt(5.7735 * 0.3 / 100)
    assert segment_duration_s(0.3, 100.0) == pytest.approx(0.1316074, abs=1e-7)
    c = adept_cycle(0.0)
    assert c.segments_s == pytest.approx((0.0537285, 0.1316074, 0.0537285), abs=1e-7)
    assert c.t_s[-1] >= sum(c.segments_s) > c.t_s[-2]


def test_across_segment_has_the_3_4_5_shape():
    st = AdeptSettings(period_s=1e-4)
    c = adept_cycle(0.0, settings=st)
    t_up, t_across, _ = c.segments_s
    u = (c.t_s - t_up) / t_across
    inside = (u > 0) & (u < 1)
    x = c.position_m[inside, 0] + 0.15
    uu = u[inside]
    # symmetric about the middle, s(1 - u) = D - s(u), and half way at u = 1/2
    mirror = np.interp(1 - uu, uu, x)
    assert np.allclose(x + mirror, 0.3, atol=1e-6)
    # the velocity peaks at 1.875 D / T at the middle and the jerk starts at 60 D / T^3
    assert np.max(c.velocity_mps[:, 0]) == pytest.approx(1.875 * 0.3 / t_across, rel=1e-6)
    k0 = np.argmax(inside)
    jerk0 = (c.acceleration_mps2[k0 + 1, 0] - c.acceleration_mps2[k0, 0]) / st.period_s
    assert jerk0 == pytest.approx(60 * 0.3 / t_across ** 3, rel=0.02)
    # velocity and acceleration are the derivatives of the sampled position
    assert np.allclose(np.gradient(c.position_m[:, 0], st.period_s), c.velocity_mps[:, 0],
                       rtol=0, atol=2e-3)
    assert np.allclose(np.gradient(c.velocity_mps[:, 0], st.period_s), c.acceleration_mps2[:, 0],
                       rtol=0, atol=0.5)


def test_joint_trajectory_is_the_kinematics_of_the_plate_path():
    c = adept_cycle(30.0, settings=AdeptSettings(period_s=1e-4))
    assert np.max(np.abs(forward_kinematics(GEOM, c.link_angle_rad) - c.position_m)) < 1e-12
    inner = slice(1, -1)                                # central differences only
    assert np.allclose(np.gradient(c.link_angle_rad, c.period_s, axis=0)[inner],
                       c.link_velocity_radps[inner], rtol=0, atol=5e-3)
    assert np.allclose(np.gradient(c.link_velocity_radps, c.period_s, axis=0)[inner],
                       c.link_acceleration_radps2[inner], rtol=0, atol=1.0)   # jerk steps at corners
    assert np.allclose(c.motor_angle_rad, 14.0 * c.link_angle_rad)


def test_table4_gives_0_and_30_deg_with_weight_half():
    cycles = table4_cycles()
    assert [(c.name, c.angle_deg, c.weight) for c in cycles] == [("adept_0deg", 0.0, 0.5),
                                                                ("adept_30deg", 30.0, 0.5)]
    assert all(c.period_s == 0.002 for c in cycles)


def test_bad_settings_are_refused_with_the_field_named():
    with pytest.raises(IdentError, match="horizontal_acc_mps2"):
        AdeptSettings(horizontal_acc_mps2=0.0)
    with pytest.raises(IdentError, match="pick_depth_m"):
        AdeptSettings(pick_depth_m=0.1)
    with pytest.raises(IdentError, match="workspace"):
        adept_cycle(0.0, settings=AdeptSettings(pick_depth_m=-1.6))


# ---- eq. 18 ---------------------------------------------------------------------------------------
def test_cost_of_a_constant_cartesian_offset_is_its_squared_length():
    cycles = table4_cycles()
    delta = np.array([1e-3, -2e-3, 0.5e-3])                           # |delta|^2 = 5.25 mm^2
    actual = [inverse_kinematics(GEOM, c.position_m + delta) for c in cycles]
    e = cartesian_errors_mm(GEOM, cycles[0], actual[0])
    assert np.allclose(e, math.sqrt(5.25), rtol=0, atol=1e-9)
    assert weighted_cartesian_cost_mm2(GEOM, cycles, actual) == pytest.approx(5.25, abs=1e-8)


def test_cost_weights_each_trajectory():
    cycles = table4_cycles()
    shifts = [np.array([0.0, 0.0, 1e-3]), np.array([3e-3, 0.0, 0.0])]   # 1 and 9 mm^2
    actual = [inverse_kinematics(GEOM, c.position_m + s) for c, s in zip(cycles, shifts)]
    assert weighted_cartesian_cost_mm2(GEOM, cycles, actual) == pytest.approx(0.5 * 1 + 0.5 * 9, abs=1e-8)


def test_cost_of_the_commanded_angles_is_zero():
    cycles = table4_cycles()
    assert weighted_cartesian_cost_mm2(GEOM, cycles, [c.link_angle_rad for c in cycles]) < 1e-18


def test_small_motor_offset_moves_the_plate_by_the_inverse_jacobian_column():
    c = adept_cycle(0.0)
    d_motor = 1e-4                                                     # rad at motor 1
    actual_motor = c.motor_angle_rad + np.array([d_motor, 0.0, 0.0])
    e = cartesian_errors_mm(GEOM, c, motor_to_link(actual_motor, 14.0))
    col = np.linalg.inv(jacobian(GEOM, c.position_m))[:, :, 0]        # dr/dtheta_1
    expected = 1e3 * np.linalg.norm(col, axis=-1) * d_motor / 14.0
    assert np.allclose(e, expected, rtol=1e-4)
    assert cartesian_mse_mm2(GEOM, c, motor_to_link(actual_motor, 14.0)) == pytest.approx(
        float(np.mean(expected ** 2)), rel=2e-4)


def test_cost_refuses_mismatched_or_non_finite_angles():
    cycles = table4_cycles()
    with pytest.raises(IdentError, match="shape"):
        cartesian_errors_mm(GEOM, cycles[0], cycles[0].link_angle_rad[:-1])
    bad = cycles[0].link_angle_rad.copy()
    bad[3, 1] = math.nan
    with pytest.raises(IdentError, match="finite"):
        cartesian_errors_mm(GEOM, cycles[0], bad)
    with pytest.raises(IdentError, match="one actual-angle array per trajectory"):
        weighted_cartesian_cost_mm2(GEOM, cycles, [cycles[0].link_angle_rad])
    with pytest.raises(IdentError, match="reduction"):
        motor_to_link(np.zeros(3), 0.0)
