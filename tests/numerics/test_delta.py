"""Delta robot kinematics (numerics.delta) against independent references: the chains' own
geometry (A_i, B_i, the plate's joints), central finite differences, and round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from numerics.delta import (DeltaGeometry, KinematicsError, chain_azimuths_rad, forward_kinematics,
                            inverse_kinematics, jacobian, jacobian_dot, joint_acceleration,
                            joint_velocity)

GEOM = DeltaGeometry()


def workspace_grid() -> np.ndarray:
    """The cylinder of radius a_R = 350 mm between z = -1.0 and -0.8 m: 5 radii x 24 azimuths x 5 depths."""
    pts = [(r * math.cos(az), r * math.sin(az), z)
           for r in np.linspace(0.0, 0.35, 5)
           for az in np.radians(np.arange(0, 360, 15))
           for z in np.linspace(-1.0, -0.8, 5)]
    return np.array(pts)


def test_inverse_then_forward_within_1e_9_mm_over_the_workspace():
    r = workspace_grid()
    back = forward_kinematics(GEOM, inverse_kinematics(GEOM, r))
    assert np.max(np.abs(back - r)) * 1e3 < 1e-9


def test_forward_then_inverse_returns_the_angles():
    rng = np.random.default_rng(7)
    theta = rng.uniform(math.radians(-20), math.radians(60), size=(200, 3))
    assert np.max(np.abs(inverse_kinematics(GEOM, forward_kinematics(GEOM, theta)) - theta)) < 1e-11


def test_inverse_kinematics_closes_every_chain_with_the_physical_joints():
    """|B_i - C_i| = l2 with A_i on the base circle of radius a and C_i on the plate circle of
    radius b: the real joints, not the offset model e = a - b."""
    r = workspace_grid()
    theta = inverse_kinematics(GEOM, r)
    g = chain_azimuths_rad()
    radial = np.stack([np.cos(g), np.sin(g), np.zeros(3)], axis=1)
    a_i = GEOM.base_radius_m * radial
    u = np.stack([np.cos(theta)[..., None] * radial, -np.sin(theta)[..., None] * np.array([0, 0, 1.0])],
                 axis=0).sum(axis=0)
    b_i = a_i + GEOM.proximal_m * u
    c_i = r[:, None, :] + GEOM.plate_radius_m * radial
    assert np.max(np.abs(np.linalg.norm(b_i - c_i, axis=-1) - GEOM.distal_m)) < 1e-12
    # elbows outwards: every elbow lies outside the base circle
    assert np.all(np.einsum("nij,ij->ni", b_i, radial) > GEOM.base_radius_m)


def test_centre_pose_has_three_equal_angles_from_the_planar_triangle():
    z = -0.9
    theta = inverse_kinematics(GEOM, np.array([0.0, 0.0, z]))
    e, l1, l2 = GEOM.offset_m, GEOM.proximal_m, GEOM.distal_m
    # in a chain's vertical plane: (e + l1 cos t)^2 + (z + l1 sin t)^2 = l2^2, solved by bisection
    lo, hi = 0.0, math.radians(60)
    f = lambda t: (e + l1 * math.cos(t)) ** 2 + (z + l1 * math.sin(t)) ** 2 - l2 ** 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(lo) * f(mid) > 0 else (lo, mid)
    assert theta == pytest.approx([lo] * 3, abs=1e-12)


def test_jacobian_matches_central_differences_of_the_inverse_kinematics():
    h = 1e-6
    for r in workspace_grid()[::17]:
        fd = np.stack([(inverse_kinematics(GEOM, r + h * np.eye(3)[k])
                        - inverse_kinematics(GEOM, r - h * np.eye(3)[k])) / (2 * h) for k in range(3)],
                      axis=1)
        assert np.allclose(jacobian(GEOM, r), fd, rtol=1e-7, atol=1e-7)


def test_jacobian_dot_matches_central_differences_of_the_jacobian_along_a_velocity():
    h = 1e-6
    v = np.array([1.3, -0.7, 0.4])
    for r in workspace_grid()[::23]:
        fd = (jacobian(GEOM, r + h * v) - jacobian(GEOM, r - h * v)) / (2 * h)
        assert np.allclose(jacobian_dot(GEOM, r, v), fd, rtol=1e-6, atol=1e-6)


def test_joint_acceleration_matches_second_differences_of_the_angles_along_a_curved_path():
    r0, v, a = np.array([0.1, -0.05, -0.88]), np.array([2.0, 1.0, -0.5]), np.array([-40.0, 25.0, 30.0])
    def angles(h):
        return [inverse_kinematics(GEOM, r0 + v * t + 0.5 * a * t * t) for t in (-h, 0.0, h)]
    # the differences converge as h^2 (checked at 1e-3, 1e-4, 1e-5): errors ~1e-8 and ~2e-5 here
    th = angles(1e-5)
    assert np.allclose(joint_velocity(GEOM, r0, v), (th[2] - th[0]) / 2e-5, rtol=0, atol=1e-7)
    th = angles(1e-4)
    assert np.allclose(joint_acceleration(GEOM, r0, v, a), (th[2] - 2 * th[1] + th[0]) / 1e-8,
                       rtol=0, atol=2e-4)


def test_point_outside_the_workspace_names_it_in_mm():
    with pytest.raises(KinematicsError, match=r"\(0.0, 0.0, -2000.0\) mm"):
        inverse_kinematics(GEOM, np.array([[0.0, 0.0, -0.9], [0.0, 0.0, -2.0]]))


def test_point_above_the_elbows_is_refused_not_mirrored():
    """The arms could reach (0, 0, +1 m) pointing upwards, but the forward kinematics (the plate
    below the elbows) would never give it back: found by the property test below."""
    with pytest.raises(KinematicsError, match="not below the elbows"):
        inverse_kinematics(GEOM, np.array([0.0, 0.0, 1.0]))


def test_bad_shapes_and_values_are_refused():
    with pytest.raises(KinematicsError, match="3 components"):
        inverse_kinematics(GEOM, np.zeros(2))
    with pytest.raises(KinematicsError, match="finite"):
        forward_kinematics(GEOM, np.array([0.0, math.nan, 0.0]))
    with pytest.raises(KinematicsError, match="a - b"):
        DeltaGeometry(base_radius_m=0.05, plate_radius_m=0.05)
    with pytest.raises(KinematicsError, match="> 0"):
        DeltaGeometry(proximal_m=-1.0)


@settings(max_examples=200, deadline=None)
@given(radius=st.floats(0.0, 0.35), azimuth=st.floats(0.0, 2 * math.pi), z=st.floats(-1.0, -0.8))
def test_round_trip_holds_anywhere_in_the_workspace_cylinder(radius, azimuth, z):
    r = np.array([radius * math.cos(azimuth), radius * math.sin(azimuth), z])
    assert np.max(np.abs(forward_kinematics(GEOM, inverse_kinematics(GEOM, r)) - r)) * 1e3 < 1e-9


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=3, max_size=3))
def test_any_point_gives_angles_or_the_workspace_error(xyz):
    """Outside input: every point either has finite angles that close the chains or raises
    KinematicsError (never an overflow or invalid-value warning, a NaN or another exception)."""
    r = np.array(xyz)
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        try:
            theta = inverse_kinematics(GEOM, r)
        except KinematicsError:
            return
    assert np.all(np.isfinite(theta))
    assert np.max(np.abs(forward_kinematics(GEOM, theta) - r)) < 1e-6


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3))
def test_any_angles_give_a_closed_pose_or_the_assembly_error(angles):
    theta = np.array(angles)
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        try:
            r = forward_kinematics(GEOM, theta)
        except KinematicsError:
            return
    c = GEOM.base_offsets() + GEOM.proximal_m * np.stack(
        [np.cos(theta) * np.cos(chain_azimuths_rad()), np.cos(theta) * np.sin(chain_azimuths_rad()),
         -np.sin(theta)], axis=1)
    assert np.allclose(np.linalg.norm(r - c, axis=1), GEOM.distal_m, rtol=0, atol=1e-9)
