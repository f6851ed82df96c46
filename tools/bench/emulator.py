"""Emulator speed: ServoAxis.run on the default plant, test-run program 1, default servo rate.

Figures (units in the names): simulated seconds per wall-clock second and microseconds per servo
step of the bare axis; and the simulated-time rate of the whole CANopen device
(``DriveEmulator``, timing "free") idling on a python-can virtual bus (power stage off, no
master: the device's own overhead over the physics); the bare axis with both notch filters on;
and the wall time of a 1 s fast look (DriveLink.fast_look) over SimLink and over CANopen.
Measured with time.perf_counter; nothing here is asserted in tests.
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
    figures["servo_step_us_two_notches_on"] = _notch_step_us(sim_s / 4)
    figures.update(_fast_look_wall_s(1.0))
    return figures


def _notch_step_us(sim_s: float) -> float:
    """The same run with both notch filters on the torque command (Pr2.01..2.06)."""
    from drive_emulator.params import DriveParams

    axis = ServoAxis(Plant.default(), DriveParams(notch1_hz=175.0, notch2_hz=420.0,
                                                  notch2_width=0.5))
    axis.set_enabled(True)
    axis.start_program(TestRunConfig(program=1))
    axis.run(1.0)
    steps0, t0 = axis.steps, time.perf_counter()
    axis.run(sim_s)
    return (time.perf_counter() - t0) / (axis.steps - steps0) * 1e6


def _fast_look_wall_s(look_s: float) -> dict[str, float]:
    """Wall time of one fast look of ``look_s`` during the constant-speed test run: over
    SimLink, and over CANopen (lockstep, sync timing, virtual bus: capture start, the SYNCs,
    the block upload of 2000 12-byte samples per second)."""
    import uuid

    from drive_emulator.device import DriveEmulator
    from tools.emulated.simlink import SimLink
    from tools.links.canopen import CanopenLink
    from tools.profiles.profile import DriveProfile

    def timed(link) -> float:
        link.start_program("constant")
        link.enable()
        link.advance(1.0)
        t0 = time.perf_counter()
        link.fast_look(look_s)
        return time.perf_counter() - t0

    out = {"fast_look_s": look_s, "fast_look_simlink_wall_s": timed(SimLink())}
    channel = f"servotune-bench-fastlook-{uuid.uuid4().hex[:8]}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel)
    try:
        with DriveEmulator(drive_bus, node_id=1, timing="sync"):
            link = CanopenLink(master_bus, 1, DriveProfile.default(), lockstep=True)
            link.connect()
            try:
                out["fast_look_canopen_lockstep_wall_s"] = timed(link)
            finally:
                link.close()
    finally:
        master_bus.shutdown()
        drive_bus.shutdown()
    return out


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
