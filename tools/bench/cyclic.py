"""Cyclic CSV runtime figures: cycles per second in lockstep against the emulator (sync timing)
on python-can's virtual bus, frames per cycle, the block's compute time per cycle.

The plant is the zhao drive model (``[model] kind = "zhao"``, noise 0) when the emulator has it,
else the default cascade plant; ``plant_kind`` in the figures says which. One cycle is SYNC,
the drive's TPDOs answering it (TPDO4 every cycle, TPDO2 and TPDO3 every 10th) and RPDO3.
"""

from __future__ import annotations

import uuid

import can

from drive_emulator import DriveEmulator
from drive_emulator.plant import Plant
from tools.master.cyclic import CyclicCsvRuntime
from tools.model.simulate import Gains, move_345

NODE = 1


def _plant() -> tuple[Plant, str]:
    try:
        return Plant.from_dict({"model": {"kind": "zhao"}, "zhao": {"noise_radps": 0.0}}), "zhao"
    except Exception:              # an emulator without the zhao kind: the default plant
        return Plant.default(), "cascade"


def run(quick: bool) -> dict:
    plant, kind = _plant()
    gains = Gains(100.0, 1.0, 0.002) if kind == "zhao" else Gains(40.0, 0.1, 0.01)
    traj = move_345("bench", 0.5, 0.2 if quick else 2.0, dwell_s=0.05)
    channel = f"bench-cyclic-{uuid.uuid4().hex}"
    dbus = can.Bus(interface="virtual", channel=channel)
    mbus = can.Bus(interface="virtual", channel=channel)
    lbus = can.Bus(interface="virtual", channel=channel)
    emulator = DriveEmulator(dbus, node_id=NODE, timing="sync", plant=plant).start()
    try:
        with CyclicCsvRuntime(mbus, NODE, interface_desc=f"virtual:{channel}") as rt:
            while lbus.recv(0.0) is not None:
                pass
            rt.run(traj, gains)
            frames = 0
            while lbus.recv(0.0) is not None:
                frames += 1
            st = rt.stats
    finally:
        emulator.stop()
        for bus in (lbus, mbus, dbus):
            bus.shutdown()
    return {
        "cyclic_plant_kind": kind,
        "cyclic_lockstep_cycles": st.cycles,
        "cyclic_lockstep_cycles_per_s": st.cycles / st.wall_s,
        "cyclic_lockstep_realtime_factor": st.cycles * rt.period_s / st.wall_s,
        "cyclic_frames_per_cycle": frames / st.cycles,
        "cyclic_compute_mean_us": st.compute_mean_s * 1e6,
        "cyclic_compute_max_us": st.compute_max_s * 1e6,
        "cyclic_tpdo_missing": st.tpdo_missing,
    }
