"""Delta robot figures: the kinematics over many poses at once, the eq. 19 mass matrix, and the
three-axis mechanism's Runge-Kutta step, and the machine of three drives on it (8 kHz, CSV at a
1 ms SYNC) in simulated seconds per wall second."""

from __future__ import annotations

import time

import numpy as np

from drive_emulator.delta import DeltaMechanism, DeltaRobot
from drive_emulator.delta_machine import DeltaMachine
from drive_emulator.delta_plant import DeltaPlant
from numerics.delta import DeltaGeometry, forward_kinematics, inverse_kinematics
from tools.model.adept import table4_cycles


def _per_call_us(fn, repeats: int) -> float:
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats * 1e6


def run(quick: bool) -> dict:
    geom = DeltaGeometry()
    robot = DeltaRobot(geom)
    rng = np.random.default_rng(1)
    n = 2000
    pts = np.column_stack([rng.uniform(-0.24, 0.24, n), rng.uniform(-0.24, 0.24, n),
                           rng.uniform(-1.0, -0.8, n)])
    theta = inverse_kinematics(geom, pts)
    reps = 3 if quick else 10
    ik_us = _per_call_us(lambda: inverse_kinematics(geom, pts), reps) / n
    fk_us = _per_call_us(lambda: forward_kinematics(geom, theta), reps) / n
    mass_us = _per_call_us(lambda: robot.motor_load_inertia(pts), reps) / n
    cycles_ms = _per_call_us(table4_cycles, reps) / 1e3
    mech = DeltaMechanism(robot)
    hold = robot.inverse_dynamics(mech.plate_m(), np.zeros(3), np.zeros(3))
    steps = 200 if quick else 1000
    step_us = _per_call_us(lambda: mech.step(2.5e-4, hold), steps)
    machine = DeltaMachine(DeltaPlant(robot=robot))
    syncs = 20 if quick else 100
    t0 = time.perf_counter()
    for _ in range(syncs):
        machine.step_sync_velocity((5.0, -3.0, 1.0), 1e-3)
    machine_rate = syncs * 1e-3 / (time.perf_counter() - t0)
    return {
        "inverse_kinematics_us_per_pose": ik_us,
        "forward_kinematics_us_per_pose": fk_us,
        "eq19_load_inertia_us_per_pose": mass_us,
        "table4_cycles_sampled_ms": cycles_ms,
        "mechanism_rk4_step_us": step_us,
        "mechanism_sim_s_per_wall_s_at_4khz": 250.0 / step_us,
        "machine_sim_s_per_wall_s": machine_rate,     # three drives + mechanism at 8 kHz, CSV 1 ms
    }
