"""Delta robot dynamics (drive_emulator.delta): eq. 19's mass matrix against the bodies' kinetic
energies computed from their own velocities, eq. 9's inverse dynamics against the energy balance
and the static virtual work, all with positions from the inverse kinematics and time derivatives by
central differences (no Jacobian on the reference side)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drive_emulator.delta import DeltaInertia, DeltaMechanism, DeltaModelError, DeltaRobot
from numerics.delta import forward_kinematics, jacobian, joint_acceleration

ROBOT = DeltaRobot()
P = ROBOT.inertia
L1 = ROBOT.geometry.proximal_m


def path(t: float) -> np.ndarray:
    """A smooth 3-D path through the workspace with non-zero velocity and acceleration [m]."""
    return np.array([0.12 * math.sin(3.0 * t) + 0.05, 0.10 * math.cos(2.0 * t) - 0.03,
                     -0.9 + 0.06 * math.sin(5.0 * t)])


def body_energy_j(t: float, h: float = 1e-6) -> float:
    """Sum of the bodies' kinetic energies, each from its own velocity: the plate, payload and the
    plate-end thirds of the rods at the plate's velocity, the elbow-end two thirds at the elbow's,
    each arm and each reducer (at j times the link speed) in rotation."""
    rm, rp = path(t - h), path(t + h)
    thm, thp = ROBOT.inverse_kinematics(rm), ROBOT.inverse_kinematics(rp)
    v_plate = (rp - rm) / (2 * h)
    v_elbow = (ROBOT.elbows_m(thp) - ROBOT.elbows_m(thm)) / (2 * h)        # (3, 3)
    w = (thp - thm) / (2 * h)
    m_plate = P.platform_kg + P.payload_kg + 3 * P.distal_rods_kg / 3
    e = 0.5 * m_plate * v_plate @ v_plate
    e += 0.5 * (2 * P.distal_rods_kg / 3) * np.sum(v_elbow * v_elbow)
    e += 0.5 * P.arm_kgm2 * w @ w + 0.5 * P.gear_kgm2 * (P.reduction * w) @ (P.reduction * w)
    return float(e)


def potential_j(theta: np.ndarray) -> float:
    """Gravity's potential: the plate mass at the forward-kinematics height, each arm's
    mass-radius product at its height -l1 ... sin(theta)."""
    z = forward_kinematics(ROBOT.geometry, theta)[2]
    return float(P.gravity_mps2 * (ROBOT.plate_mass_kg * z
                                   - ROBOT.link_mass_radius_kgm * np.sum(np.sin(theta))))


@pytest.mark.parametrize("t", [0.0, 0.37, 1.1, 2.5])
def test_kinetic_energy_of_eq_19_equals_the_sum_of_the_bodies_energies(t):
    h = 1e-6
    v = (path(t + h) - path(t - h)) / (2 * h)
    assert float(ROBOT.kinetic_energy(path(t), v)) == pytest.approx(body_energy_j(t), rel=1e-7)


def test_mass_matrix_is_symmetric_positive_definite_and_motor_side_is_over_j_squared():
    r = np.array([[0.0, 0.0, -0.9], [0.3, 0.1, -0.95], [-0.2, 0.25, -0.82]])
    m = ROBOT.link_mass_matrix(r)
    assert np.allclose(m, np.swapaxes(m, -1, -2), rtol=1e-13, atol=0)
    assert np.all(np.linalg.eigvalsh(m) > ROBOT.link_inertia_kgm2 * (1 - 1e-12))
    assert np.allclose(ROBOT.motor_mass_matrix(r) * P.reduction ** 2, m, rtol=1e-14)
    assert np.allclose(ROBOT.motor_load_inertia(r), np.diagonal(m, axis1=1, axis2=2) / 196.0, rtol=1e-14)


def test_centre_load_inertia_is_equal_on_the_three_motors_and_grows_with_depth():
    shallow, deep = ROBOT.motor_load_inertia(np.array([[0, 0, -0.8], [0, 0, -1.0]]))
    assert shallow == pytest.approx([shallow[0]] * 3, rel=1e-12)
    assert np.all(deep > shallow)
    # the part that does not depend on the pose: I_A / j^2 of Table 2 (hand sum: 0.23716875 / 196)
    assert ROBOT.link_inertia_kgm2 == pytest.approx(0.0422 + 196 * 6.25e-4 + 2 / 3 * 0.773 * 0.375 ** 2)


@pytest.mark.parametrize("t", [0.2, 0.9, 1.7])
def test_inverse_dynamics_power_equals_the_rate_of_total_energy(t):
    """tau . theta' = d(T + V)/dt along the path, T and V from the bodies, not from the model."""
    h = 1e-4
    r = path(t)
    v = (path(t + h) - path(t - h)) / (2 * h)
    a = (path(t + h) - 2 * r + path(t - h)) / h ** 2
    tau = ROBOT.inverse_dynamics(r, v, a)
    th = ROBOT.inverse_kinematics(r)
    w = (ROBOT.inverse_kinematics(path(t + 1e-6)) - ROBOT.inverse_kinematics(path(t - 1e-6))) / 2e-6
    total = lambda s: body_energy_j(s) + potential_j(ROBOT.inverse_kinematics(path(s)))
    rate = (total(t + h) - total(t - h)) / (2 * h)
    assert float(tau @ w) == pytest.approx(rate, rel=1e-5, abs=1e-6)
    assert np.all(np.isfinite(th))


def test_static_torques_do_the_virtual_work_of_gravity_on_every_joint():
    r = np.array([0.15, -0.1, -0.92])
    tau = ROBOT.inverse_dynamics(r, np.zeros(3), np.zeros(3))
    th = ROBOT.inverse_kinematics(r)
    h = 1e-6
    dv = np.array([(potential_j(th + h * np.eye(3)[k]) - potential_j(th - h * np.eye(3)[k])) / (2 * h)
                   for k in range(3)])
    assert tau == pytest.approx(dv, rel=1e-7, abs=1e-9)


def test_heavier_payload_raises_the_load_inertia_by_its_mass_times_the_jacobian_norm():
    r = np.array([0.1, 0.05, -0.9])
    heavy = DeltaRobot(inertia=DeltaInertia(payload_kg=1.1))
    th, h = ROBOT.inverse_kinematics(r), 1e-6
    dr = np.stack([(forward_kinematics(ROBOT.geometry, th + h * np.eye(3)[k])
                    - forward_kinematics(ROBOT.geometry, th - h * np.eye(3)[k])) / (2 * h)
                   for k in range(3)])                                      # row k: dr/dtheta_k
    extra = 1.0 * np.sum(dr * dr, axis=1) / 196.0                           # 1 kg more
    assert heavy.motor_load_inertia(r) - ROBOT.motor_load_inertia(r) == pytest.approx(extra, rel=1e-7)


def test_bad_parameters_and_poses_raise_the_emulator_error():
    with pytest.raises(DeltaModelError, match="reduction"):
        DeltaInertia(reduction=0.0)
    with pytest.raises(DeltaModelError, match="payload_kg"):
        DeltaInertia(payload_kg=-0.1)
    with pytest.raises(DeltaModelError, match="workspace"):
        ROBOT.motor_load_inertia(np.array([0.0, 0.0, -3.0]))


# ---- forward dynamics and the three-axis mechanism ------------------------------------------------
def random_states(n: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    r = np.column_stack([rng.uniform(-0.25, 0.25, n), rng.uniform(-0.25, 0.25, n),
                         rng.uniform(-0.98, -0.82, n)])
    return r, rng.normal(0.0, 1.5, (n, 3)), rng.normal(0.0, 60.0, (n, 3))


def test_forward_dynamics_undoes_the_inverse_dynamics():
    r, v, a = random_states(20)
    tau = ROBOT.inverse_dynamics(r, v, a)
    th = ROBOT.inverse_kinematics(r)
    w = np.einsum("nij,nj->ni", jacobian(ROBOT.geometry, r), v)                        # J r'
    expected = joint_acceleration(ROBOT.geometry, r, v, a)
    assert np.allclose(ROBOT.forward_dynamics(th, w, tau), expected, rtol=1e-9, atol=1e-9)
    # the rotors: j^2 J' th'' more torque gives the same accelerations
    jr = 10e-4
    tau_r = tau + P.reduction ** 2 * jr * expected
    assert np.allclose(ROBOT.forward_dynamics(th, w, tau_r, jr), expected, rtol=1e-9, atol=1e-9)


def test_torque_at_rest_without_gravity_accelerates_through_the_inverse_mass_matrix():
    robot = DeltaRobot(inertia=DeltaInertia(gravity_mps2=0.0))
    r = np.array([0.2, -0.1, -0.93])
    th = robot.inverse_kinematics(r)
    tau = np.array([3.0, -1.0, 0.5])
    m = robot.link_mass_matrix(r) + 196 * 10e-4 * np.eye(3)
    assert robot.forward_dynamics(th, np.zeros(3), tau, 10e-4) == pytest.approx(
        np.linalg.solve(m, tau), rel=1e-10)


def test_mechanism_coasting_under_gravity_keeps_its_total_energy():
    mech = DeltaMechanism(plate_m=(0.05, 0.02, -0.86))
    mech.omega_radps = np.array([1.0, -0.5, 0.3])
    # the potential against the test's own (forward kinematics heights)
    assert mech.robot.potential_energy(mech.theta_rad) == pytest.approx(potential_j(mech.theta_rad),
                                                                        rel=1e-12)
    e0 = mech.energy_j()
    for _ in range(200):
        mech.step(2.5e-4, np.zeros(3))
    assert mech.time_s == pytest.approx(0.05)
    assert np.max(np.abs(mech.omega_radps)) > 1.0            # it moved (gravity and momentum)
    assert mech.energy_j() == pytest.approx(e0, rel=1e-9)


def test_mechanism_holds_still_under_the_gravity_torques():
    mech = DeltaMechanism(plate_m=(0.1, -0.15, -0.95))
    start = mech.theta_rad.copy()
    hold = ROBOT.inverse_dynamics(mech.plate_m(), np.zeros(3), np.zeros(3))
    for _ in range(50):
        mech.step(5e-4, hold)
    assert np.max(np.abs(mech.theta_rad - start)) < 1e-12
    assert np.max(np.abs(mech.omega_radps)) < 1e-10
    assert mech.motor_rad() == pytest.approx(14.0 * start)
    assert mech.motor_load_inertia() == pytest.approx(ROBOT.motor_load_inertia(mech.plate_m()))


def test_mechanism_refuses_a_negative_rotor_inertia():
    with pytest.raises(DeltaModelError, match="rotor_inertia_kgm2"):
        DeltaMechanism(rotor_inertia_kgm2=-1.0)


def test_mechanism_fast_derivative_agrees_with_the_numpy_forward_dynamics():
    r, _, _ = random_states(40, seed=11)
    rng = np.random.default_rng(12)
    mech = DeltaMechanism()
    for k in range(len(r)):
        th = ROBOT.inverse_kinematics(r[k])
        w, tau = rng.normal(0.0, 2.0, 3), rng.normal(0.0, 20.0, 3)
        thd, thdd = mech.derivative(th, w, tau)
        assert thd == tuple(w)
        ref = ROBOT.forward_dynamics(th, w, tau, mech.rotor_inertia_kgm2)
        assert np.allclose(thdd, ref, rtol=1e-10, atol=1e-10 * np.max(np.abs(ref)))
