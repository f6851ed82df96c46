"""Emulator speed: ServoAxis.run on the default plant, test-run program 1, default servo rate.

Figures (units in the names): simulated seconds per wall-clock second and microseconds per servo
step of the bare axis; and the simulated-time rate of the whole CANopen device
(``DriveEmulator``, timing "free") idling on a python-can virtual bus (power stage off, no
master: the device's own overhead over the physics). Measured with time.perf_counter; nothing
here is asserted in tests.
"""

from __future__ import annotations

import time

import can

from drive_emulator.axis import ServoAxis
from drive_emulator.plant import Plant
from drive_emulator.programs import TestRunConfig


def run(quick: bool) -> dict[str, float | int | str]:
    plant = Plant.default()
    axis = ServoAxis(plant)
    axis.set_enabled(True)
    axis.start_program(TestRunConfig(program=1))
    axis.run(1.0)                                   # warm-up (ramp, first log records)
    sim_s = 20.0 if quick else 120.0
    steps0 = axis.steps
    t0 = time.perf_counter()
    axis.run(sim_s)
    wall = time.perf_counter() - t0
    steps = axis.steps - steps0
    figures: dict[str, float | int | str] = {
        "servo_rate_hz": plant.drive.servo_rate_hz,
        "simulated_s": sim_s,
        "axis_sim_s_per_wall_s": sim_s / wall,
        "servo_step_us": wall / steps * 1e6,
    }
    figures["device_free_idle_sim_s_per_wall_s"] = _device_free_rate(1.0 if quick else 3.0)
    return figures


def _device_free_rate(wall_s: float) -> float:
    from drive_emulator.device import DriveEmulator

    bus = can.Bus(interface="virtual", channel="servotune-bench-emulator",
                  receive_own_messages=False)
    try:
        with DriveEmulator(bus, node_id=1, timing="free") as emu:
            time.sleep(0.2)
            s0, t0 = emu.sim_time_s, time.perf_counter()
            time.sleep(wall_s)
            s1, t1 = emu.sim_time_s, time.perf_counter()
    finally:
        bus.shutdown()
    return (s1 - s0) / (t1 - t0)
