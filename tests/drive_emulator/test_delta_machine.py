"""The Delta machine (drive_emulator.delta_machine): three section-3 drives on the Delta mechanism.

References: ``ZhaoDrive`` (the single drive discretised exactly by the matrix exponential) where
the mechanism reduces to a constant inertia; the static torques of eq. 9 for the start; the
encoder's quantum."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drive_emulator.delta import DeltaInertia, DeltaModelError, DeltaRobot
from drive_emulator.delta_machine import DeltaMachine
from drive_emulator.delta_plant import DeltaJoint, DeltaPlant
from drive_emulator.zhao import ZhaoDrive


def test_with_a_massless_plate_each_axis_is_the_zhao_drive_with_the_link_inertia():
    """Plate and rods of 1e-12 kg, no gravity: the axes decouple and each motor carries the
    constant I_A / j^2, so each must answer a velocity step as ZhaoDrive with that load."""
    robot = DeltaRobot(inertia=DeltaInertia(platform_kg=1e-12, payload_kg=0.0, distal_rods_kg=1e-12,
                                            gravity_mps2=0.0))
    machine = DeltaMachine(DeltaPlant(robot=robot))
    load = robot.link_inertia_kgm2 / robot.inertia.reduction ** 2
    cmd = (10.0, -5.0, 3.0)
    refs = [ZhaoDrive(rate_hz=8000.0, noise_radps=0.0, load_inertia_kgm2=load) for _ in cmd]
    worst = peak = 0.0
    for _ in range(40):                                        # 40 SYNCs of 1 ms
        machine.step_sync_velocity(cmd, 1e-3)
        for _ in range(8):
            ref = [d.step(c) for d, c in zip(refs, cmd)]
        got = machine.motor_velocity_radps()
        worst = max(worst, max(abs(g - r) for g, r in zip(got, ref)))
        peak = max(peak, max(abs(r) for r in ref))
    assert peak > 10.0                                          # it moved (and overshot)
    assert worst < 1e-5 * peak
    assert machine.time_s == pytest.approx(0.040)


def test_zero_commands_hold_the_robot_still_against_gravity():
    machine = DeltaMachine(plate_m=(0.12, -0.08, -0.95))
    start = machine.link_rad()
    hold = DeltaRobot().inverse_dynamics(np.array([0.12, -0.08, -0.95]), np.zeros(3), np.zeros(3))
    assert machine.motor_torque_nm() == pytest.approx(tuple(hold / (14.0)), rel=1e-12)
    for _ in range(20):
        machine.step_sync_velocity((0.0, 0.0, 0.0), 1e-3)
    assert max(abs(a - b) for a, b in zip(machine.link_rad(), start)) < 1e-9
    assert machine.plate_m() == pytest.approx([0.12, -0.08, -0.95], abs=1e-9)


def test_velocity_loops_hold_the_other_axes_while_one_moves():
    """Arm 1 accelerates: through the mechanism it drags arms 2 and 3 (their loops see a
    disturbance, by symmetry the same on both), and the velocity integrators settle all three.
    With the load of about 3 J' the Table 3 loop (tuned for the bare rotor) rings at about 10 Hz,
    so the settling takes 150 ms."""
    machine = DeltaMachine()
    dragged = 0.0
    for _ in range(150):
        machine.step_sync_velocity((20.0, 0.0, 0.0), 1e-3)
        w = machine.motor_velocity_radps()
        dragged = max(dragged, abs(w[1]))
        assert w[1] == pytest.approx(w[2], rel=1e-9, abs=1e-12)
    assert dragged > 0.05 * 20.0                               # the coupling is felt
    assert w[0] == pytest.approx(20.0, rel=0.03)
    assert abs(w[1]) < 0.03 * 20.0
    # the plate moved where arm 1 alone takes it: dr = J^-1 dtheta with the others near still
    assert machine.link_rad()[0] - DeltaMachine().link_rad()[0] > 0.02


def test_motor_angles_are_the_encoder_counts_of_j_times_the_link_angle():
    machine = DeltaMachine(plate_m=(0.05, 0.1, -0.85))
    quantum = 2 * math.pi / (1 << 20)
    for got, th in zip(machine.motor_rad(), machine.link_rad()):
        assert abs(got - 14.0 * th) <= 0.5 * quantum + 1e-15
    assert machine.motor_counts() == tuple(round(m / quantum) for m in machine.motor_rad())


def test_bad_commands_and_periods_are_refused():
    machine = DeltaMachine()
    with pytest.raises(DeltaModelError, match="three finite velocity commands"):
        machine.step((1.0, 2.0))
    with pytest.raises(DeltaModelError, match="three finite velocity commands"):
        machine.step((1.0, math.nan, 0.0))
    with pytest.raises(DeltaModelError, match="SYNC period"):
        machine.step_sync_velocity((0.0, 0.0, 0.0), 0.0)
    with pytest.raises(DeltaModelError, match="three finite target angles"):
        machine.step_sync((0.0, math.inf, 0.0), 2e-3)
    with pytest.raises(DeltaModelError, match="servo_rate_hz"):
        DeltaMachine(DeltaPlant(servo_rate_hz=-1.0))
    with pytest.raises(DeltaModelError, match="distinct"):
        DeltaMachine(DeltaPlant(joints=(DeltaJoint(1), DeltaJoint(1), DeltaJoint(3))))
    with pytest.raises(DeltaModelError, match="reduction"):
        DeltaMachine(DeltaPlant(joints=(DeltaJoint(1, 10.0), DeltaJoint(2), DeltaJoint(3))))
    with pytest.raises(DeltaModelError, match="3 axes"):
        DeltaMachine(DeltaPlant(joints=(DeltaJoint(1), DeltaJoint(2))))


# ---- cyclic synchronous position (issue 16's machine interface) -----------------------------------
def test_csp_step_on_one_axis_converges_at_the_position_gain_and_holds_the_others():
    """A 10 mrad link step on axis 1 under the P position loop (Kp = 15 /s) over the velocity PI:
    no steady-state error, the error decaying about as exp(-Kp t) (bound: twice that at 200 ms);
    axes 2 and 3, held at their targets, are pushed off them through the mechanism (the same on
    both, by the robot's symmetry about chain 1's plane) and brought back by their loops.
    Stepped at 4 kHz to halve the test's time (the loop's fastest pole, ~1,800 rad/s, is still
    well inside RK4's stability at 0.25 ms)."""
    machine = DeltaMachine(DeltaPlant(servo_rate_hz=4000.0))
    start = np.array(machine.link_rad())
    target = start + np.array([0.01, 0.0, 0.0])
    errors = []
    for _ in range(100):                                      # 100 SYNCs of 2 ms
        machine.step_sync(target, 2e-3)
        errors.append(target - np.array(machine.link_rad()))
    errors = np.array(errors)
    kp = machine.plant.kp_per_s
    assert abs(errors[-1, 0]) < 2 * math.exp(-kp * 0.2) * 0.01
    pushed = np.max(np.abs(errors[:, 1]))
    assert pushed > 0.0
    assert np.allclose(errors[:, 1], errors[:, 2], rtol=1e-9, atol=1e-15)
    assert abs(errors[-1, 1]) < 0.25 * pushed
    assert not any(machine.saturated)


def test_csp_targets_at_the_start_keep_the_robot_still():
    machine = DeltaMachine(plate_m=(-0.1, 0.2, -0.88))
    start = machine.link_rad()
    for _ in range(10):
        machine.step_sync(start, 2e-3)
    assert max(abs(a - b) for a, b in zip(machine.link_rad(), start)) < 1e-9


def test_csp_far_target_saturates_the_velocity_command():
    machine = DeltaMachine()
    machine.step_sync(np.array(machine.link_rad()) + np.array([0.0, 2.0, 0.0]), 2e-3)
    assert machine.saturated == [False, True, False]


def test_counts_agree_with_the_counts_per_radian_a_multi_node_machine_derives_from_the_plant():
    """drive_emulator.machine (issue 16) converts 0x607A counts to link radians with
    encoder_counts_per_rev * gear_ratio / (2 pi) from plant.joints: the same scale as ours."""
    machine = DeltaMachine(plate_m=(0.07, -0.12, -0.91))
    assert machine.n_axes == 3 and machine.plant.node_ids == (1, 2, 3)
    for j, jp in enumerate(machine.plant.joints):
        per_rad = jp.encoder_counts_per_rev * jp.gear_ratio / (2 * math.pi)
        assert machine.motor_counts()[j] == math.floor(machine.link_rad()[j] * per_rad + 0.5)
        arm_per_rad = jp.arm_encoder_counts_per_rev / (2 * math.pi)
        assert machine.arm_counts()[j] == math.floor(machine.link_rad()[j] * arm_per_rad + 0.5)
