"""The SCARA mechanism against hand derivations: energy, a locked joint, the static twist."""

from __future__ import annotations

import dataclasses
import math

import pytest

from drive_emulator.scara import (DEFAULT_SCARA_PLANT, ScaraMachine, ScaraMechanism, ScaraPlant,
                                  ScaraPlantError, load_scara_plant, scara_plant_from_text)


def conservative_plant() -> ScaraPlant:
    p = ScaraPlant()
    arm = dataclasses.replace(p.arm, viscous1_nm_s_per_rad=0.0, viscous2_nm_s_per_rad=0.0)
    joints = tuple(dataclasses.replace(j, spring_damping_nm_s_per_rad=0.0,
                                       motor_viscous_nm_s_per_rad=0.0) for j in p.joints)
    return dataclasses.replace(p, arm=arm, joints=joints)


def test_energy_is_conserved_without_damping_friction_or_servo():
    """Free mechanism (no servo, no damping, no friction), arm and motors started with
    velocities and twisted springs: kinetic + spring energy stays constant (RK4 at 4 kHz over
    1 s: the drift is far below 1e-6 of the energy); with the damping back it falls."""
    def run(plant):
        m = ScaraMechanism(plant, servo_enabled=False)
        m.x = [0.3, -0.8, 1.5, -2.0, 0.31, -0.79, 1.2, -1.5]
        e0 = m.energy_j()
        es = []
        for _ in range(4000):
            m.step(2.5e-4)
            es.append(m.energy_j())
        return e0, es

    e0, es = run(conservative_plant())
    assert e0 > 1.0
    assert max(abs(e - e0) for e in es) / e0 < 1e-6
    e0d, esd = run(ScaraPlant())
    assert esd[-1] < 0.9 * e0d


@pytest.mark.parametrize("q2_rad", [0.0, 1.1, -2.0])
def test_locked_joint_two_reduces_to_a_two_mass_axis(q2_rad):
    """Joint 2 locked at q2: joint 1 is a two-mass oscillator, arm inertia m11 + 2 M12 cos q2,
    motor inertia Jm1, spring K_S1. From rest with a twist the exact solution is
    x(t) = x0 cos(w t) for the twist with w^2 = K_S1 (1/J_arm + 1/J_m), and the centre of mass
    (J_arm q1 + J_m p1) stays put."""
    plant = conservative_plant()
    m = ScaraMechanism(plant, locked=(False, True), servo_enabled=False)
    x0 = 0.01
    m.x = [0.0, q2_rad, 0.0, 0.0, x0, q2_rad, 0.0, 0.0]
    a = plant.arm
    j_arm = a.m11 + 2 * a.M12 * math.cos(q2_rad)
    j_m = plant.joints[0].jm_arm
    ks = plant.joints[0].stiffness_nm_per_rad
    w = math.sqrt(ks * (1 / j_arm + 1 / j_m))
    dt = 1e-4
    worst = 0.0
    for k in range(1, 3001):
        m.step(dt)
        twist = m.x[4] - m.x[0]
        worst = max(worst, abs(twist - x0 * math.cos(w * k * dt)))
        centre = j_arm * m.x[0] + j_m * m.x[4]
        assert abs(centre - j_m * x0) < 1e-12
        assert m.x[1] == q2_rad and m.x[3] == 0.0
    assert worst < 1e-7 * 1e2 * x0        # RK4 at w dt ~ 0.02: phase error ~1e-7 per period


def test_static_spring_twist_under_a_known_arm_torque():
    """Servo holding u = 0 and a constant torque tau_e on each link: at rest the spring carries
    -tau_e, the PD servo gives p = tau_e / Kp, the arm sits at q = p + tau_e / K_S."""
    plant = ScaraPlant()
    machine = ScaraMachine(plant)
    tau = (40.0, -6.0)
    machine.mech.ext = list(tau)
    for _ in range(2000):
        machine.step_sync((0.0, 0.0), 0.002)
    x = machine.mech.x
    for j in range(2):
        kp = plant.joints[j].kp_arm
        ks = plant.joints[j].stiffness_nm_per_rad
        p_expected = tau[j] / kp
        q_expected = p_expected + tau[j] / ks
        assert x[4 + j] == pytest.approx(p_expected, rel=1e-6)
        assert x[j] == pytest.approx(q_expected, rel=1e-6)
        assert abs(x[2 + j]) < 1e-9


def test_the_default_plant_file_is_the_built_in_plant_and_bad_files_are_named():
    assert load_scara_plant(DEFAULT_SCARA_PLANT) == ScaraPlant()
    with pytest.raises(ScaraPlantError, match="joint1.stiffnes"):
        scara_plant_from_text('[model]\nkind = "scara"\n[joint1]\nstiffnes_nm_per_rad = 1.0\n')
    with pytest.raises(ScaraPlantError, match="model.kind"):
        scara_plant_from_text('[arm]\nlink1_length_m = 0.4\n')
    with pytest.raises(ScaraPlantError, match="node ids must differ"):
        scara_plant_from_text('[model]\nkind = "scara"\n[joint2]\nnode_id = 1\n')
    with pytest.raises(ScaraPlantError, match="joint2.stiffness_nm_per_rad: must be > 0"):
        scara_plant_from_text('[model]\nkind = "scara"\n[joint2]\nstiffness_nm_per_rad = 0\n')
