"""`servotune bench --part scara`: the SCARA compensation block and the emulated machine.

Figures (time.perf_counter, medians over single cycles):
  cycle_us_estimating     one cycle of ScaraCompensator during a move with estimation on
                          (trajectory, regressors, feed-forward, two RLS updates, projection)
  cycle_us_feedforward    one cycle during a move with estimation off
  memory_growth_bytes     traced memory growth over the timed cycles after a warm-up
                          (tracemalloc; 0 or a few bytes: no growth)
  machine_sim_s_per_wall_s  the two-axis mechanism at its servo rate (4 kHz), SYNC 2 ms
"""

from __future__ import annotations

import statistics
import time
import tracemalloc

from drive_emulator.scara import ScaraMachine, ScaraPlant
from firmware_py.scara_comp import ScaraCompConfig, ScaraCompensator


def _block(plant: ScaraPlant) -> ScaraCompensator:
    j1, j2 = plant.joints
    return ScaraCompensator(ScaraCompConfig(
        jm_arm_kgm2=(j1.jm_arm, j2.jm_arm), dm_arm_nm_s_per_rad=(j1.dm_arm, j2.dm_arm),
        kp_arm_nm_per_rad=(j1.kp_arm, j2.kp_arm)))


def _timed_cycles(b: ScaraCompensator, n: int, estimate: bool,
                  record: bool = True) -> list[float]:
    """Cycles until ``n`` of them ran during a move; their durations (when ``record``)."""
    b.inp.estimate = estimate
    clock = time.perf_counter
    out: list[float] = [0.0] * n
    count = 0
    k = 0
    while count < n:
        start = b.out.busy and not b.out.in_motion and not b.inp.move
        b.inp.move = start
        if start:
            b.inp.target1_rad = -b.inp.target1_rad if b.inp.target1_rad else 0.4
            b.inp.target2_rad = -b.inp.target1_rad
        b.inp.act1_rad = b.out.qd1_rad
        b.inp.act2_rad = b.out.qd2_rad
        moving = b.out.in_motion
        t0 = clock()
        b.cycle()
        t1 = clock()
        if moving:
            if record:
                out[count] = t1 - t0
            count += 1
        k += 1
    return out


def run(quick: bool) -> dict[str, float | int | str]:
    plant = ScaraPlant()
    n = 500 if quick else 3000
    b = _block(plant)
    b.inp.execute = True
    _timed_cycles(b, 300, True)
    est = _timed_cycles(b, n, True)
    ff = _timed_cycles(b, n, False)
    tracemalloc.start()
    try:
        _timed_cycles(b, 50, True, record=False)
        before = tracemalloc.get_traced_memory()[0]
        _timed_cycles(b, 200 if quick else 600, True, record=False)
        after = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    m = ScaraMachine(plant)
    syncs = 250 if quick else 1500
    t0 = time.perf_counter()
    for k in range(syncs):
        m.step_sync((0.3 * (k % 500) / 500, -0.2), 0.002)
    wall = time.perf_counter() - t0
    return {
        "cycle_us_estimating": statistics.median(est) * 1e6,
        "cycle_us_feedforward": statistics.median(ff) * 1e6,
        "cycle_us_estimating_p99": sorted(est)[int(0.99 * len(est))] * 1e6,
        "memory_growth_bytes": int(after - before),
        "machine_sim_s_per_wall_s": syncs * 0.002 / wall,
        "machine_servo_rate_hz": plant.servo_rate_hz,
    }
