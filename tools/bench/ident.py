"""Identification figures: the sine sweep over CANopen (block against segmented trace upload),
the transfer-function fit and the Fibonacci tuning on the identified model.

The drive is the emulated zhao drive in sync timing on python-can's virtual bus, so the wall
time is what the bus, the SDO transfers and the simulation cost, not drive time.
"""

from __future__ import annotations

import time
import uuid

import can

from drive_emulator import DriveEmulator
from drive_emulator.plant import Plant
from tools.model.document import default_datasheet, identify_document
from tools.model.pipeline import SweepConfig
from tools.model.simulate import PlantModel
from tools.ident.sweep_canopen import prepare_drive, sweep_over_canopen
from tools.links.canopen import CanopenLink
from tools.profiles.profile import DriveProfile


def _sweep(cfg: SweepConfig, block: bool):
    plant = Plant.from_dict({"model": {"kind": "zhao"}})
    channel = f"bench-ident-{uuid.uuid4().hex}"
    dbus = can.Bus(interface="virtual", channel=channel)
    mbus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    emulator = DriveEmulator(dbus, node_id=1, plant=plant, timing="sync", seed=1).start()
    link = CanopenLink(mbus, 1, DriveProfile.default(), interface_desc=channel, lockstep=True,
                       block_upload=block)
    try:
        link.connect()
        prepare_drive(link)
        t0 = time.perf_counter()
        sw, fig = sweep_over_canopen(link, cfg)
        wall = time.perf_counter() - t0
        link.disable()
    finally:
        link.close()
        emulator.stop()
        mbus.shutdown()
        dbus.shutdown()
    return sw, fig, wall


def run(quick: bool) -> dict:
    from tools.model.optimize import tune
    from tools.model.pipeline import default_trajectories

    cfg = SweepConfig(count=6 if quick else 20)
    sw, fig, wall_block = _sweep(cfg, block=True)
    _, fig_seg, wall_seg = _sweep(cfg, block=False)
    ds, st = default_datasheet()
    t0 = time.perf_counter()
    doc = identify_document(sw, ds, st)
    fit_s = time.perf_counter() - t0
    m = doc["model"]
    plant = PlantModel(tuple(m["num"]), tuple(m["den"]), m["rotor_inertia_kgm2"])
    t0 = time.perf_counter()
    tuned = tune(plant, default_trajectories())
    tune_s = time.perf_counter() - t0
    return {
        "sweep_frequencies": int(sw.freq_hz.size),
        "sweep_drive_time_s": fig["simulated_s"],
        "sweep_wall_s_block_upload": wall_block,
        "sweep_wall_s_segmented_upload": wall_seg,
        "trace_samples_uploaded": fig["samples"],
        "trace_kB_per_s_block": fig["bytes_uploaded"] / wall_block / 1e3,
        "trace_kB_per_s_segmented": fig_seg["bytes_uploaded"] / wall_seg / 1e3,
        "fit_and_groups_ms": fit_s * 1e3,
        "fibonacci_tuning_s": tune_s,
        "fibonacci_evaluations": tuned.evaluations,
    }
