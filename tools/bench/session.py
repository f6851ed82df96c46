"""End-to-end figures: a whole session over python-can's virtual bus and the same session over
SimLink (the emulated axis in this process, no bus), SDO round trips, log uploads."""

from __future__ import annotations

import tempfile
import time
import uuid
from pathlib import Path

import can

from drive_emulator import DriveEmulator
from protocol.od import DataType
from tools.emulated.simlink import SimLink
from tools.links.canopen import CanopenLink
from tools.profiles.profile import DriveProfile
from tools.session.runner import run_canopen_session
from tools.session.loop import SessionOptions, TuningSession


def _rig():
    channel = f"bench-{uuid.uuid4().hex}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    emu = DriveEmulator(drive_bus, node_id=1, timing="sync", seed=1)
    emu.start()
    return channel, drive_bus, master_bus, emu


def _close(drive_bus, master_bus, emu) -> None:
    emu.stop()
    master_bus.shutdown()
    drive_bus.shutdown()


def run(quick: bool) -> dict:
    figures: dict[str, float | int] = {}
    # A whole session (constant program) in lockstep: simulated drive time per wall second.
    channel, drive_bus, master_bus, emu = _rig()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            options = SessionOptions(name="bench", window=300 if quick else 1000, max_windows=3)
            t0 = time.perf_counter()
            result = run_canopen_session(master_bus, 1, DriveProfile.default(), options,
                                         Path(tmp) / "s", interface_desc=f"virtual:{channel}",
                                         lockstep=True, quiet=True)
            wall = time.perf_counter() - t0
        figures["session_sim_s"] = round(emu.sim_time_s, 1)
        figures["session_wall_s"] = round(wall, 2)
        figures["session_sim_s_per_wall_s"] = emu.sim_time_s / wall
        figures["session_windows"] = result["windows"]
    finally:
        _close(drive_bus, master_bus, emu)
    # The same session over SimLink: the emulated axis at its full speed, no bus.
    link = SimLink(seed=1)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        TuningSession(link, DriveProfile.default(), options, Path(tmp) / "s").run()
        wall = time.perf_counter() - t0
    figures["simlink_session_wall_s"] = round(wall, 2)
    figures["simlink_session_sim_s_per_wall_s"] = link.axis.t_s / wall
    # SDO round trips and log uploads against the emulated drive.
    channel, drive_bus, master_bus, emu = _rig()
    # The SYNCs of advance() are sent at once, and the drive answers the next request only after
    # it has simulated them all (seconds for 200 s of drive time): the link in lockstep waits for
    # a drive whose heartbeat comes (SdoClient busy), with the default SDO timeout.
    link = CanopenLink(master_bus, 1, DriveProfile.default(), lockstep=True)
    try:
        link.connect()
        link.start_program("constant")
        link.enable()
        link.advance(40.0 if quick else 200.0)     # 400 / 2000 records in the log
        link.statusword()                          # waits until the drive has caught up
        n = 300 if quick else 2000
        t0 = time.perf_counter()
        for _ in range(n):
            link._sdo.read(0x6041, 0, DataType.UNSIGNED16)
        figures["sdo_expedited_round_trips_per_s"] = n / (time.perf_counter() - t0)
        oldest, newest = link.log_bounds()
        link.set_log_chunk(200)
        for label, block in (("block", True), ("segmented", False)):
            link._block = block
            seq, got = oldest, 0
            t0 = time.perf_counter()
            while seq <= newest:
                recs = link.read_log(seq, newest - seq + 1)
                if len(recs) == 0:
                    break
                got += len(recs)
                seq = int(recs["seq"][-1]) + 1
            figures[f"log_records_per_s_{label}_upload"] = got / (time.perf_counter() - t0)
        figures["log_records_read"] = got
    finally:
        link.close()
        _close(drive_bus, master_bus, emu)
    return figures
