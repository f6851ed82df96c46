"""One session loop, two links: the same TuningSession over SimLink (the axis in this process)
and over python-can's virtual bus against DriveEmulator in sync timing, with the same seed,
measures the same windows, decides the same and leaves the same set - bit for bit; and a drive
fault ends both sessions the same way.

Why they can be equal and not merely close: in sync timing the device's time moves only by
SYNCs, each one communication cycle (0x1006 = 10 ms = 20 servo steps of 500 us) followed by its
supervision; SimLink advances in the same whole cycles with the same supervision. The master's
poll is 5 s = 500 SYNCs on both, a committed set waits for the next cycle boundary on both, the
axis is the same ServoAxis with the same seed, so the same floating-point operations run in the
same order. The wall-clock parts of the device (heartbeats, TPDO timers) do not touch the
simulated axis.
"""

from __future__ import annotations

import json
import uuid

import can

from drive_emulator import DriveEmulator
from tools.emulated.simlink import SimLink
from tools.profiles.profile import DriveProfile
from tools.session.loop import SessionOptions, TuningSession
from tools.session.runner import run_canopen_session

OPTIONS = dict(name="twin", program="constant", window=300, max_windows=5)


def _bus_session(out, overspeed_mm_s: float | None = None, **options) -> dict:
    channel = f"twin-{uuid.uuid4().hex}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    emu = DriveEmulator(drive_bus, node_id=1, timing="sync", seed=1)
    if overspeed_mm_s is not None:
        emu.axis.set_overspeed_limit(overspeed_mm_s)
    emu.start()
    try:
        return run_canopen_session(master_bus, 1, DriveProfile.default(),
                                   SessionOptions(**{**OPTIONS, **options}), out,
                                   interface_desc=f"virtual:{channel}", lockstep=True, quiet=True)
    finally:
        emu.stop()
        master_bus.shutdown()
        drive_bus.shutdown()


def _entries(folder) -> list[dict]:
    return [json.loads(line) for line in (folder / "decisions.jsonl").read_text().splitlines()]


def test_simlink_session_equals_the_virtual_bus_session_in_sync_timing(tmp_path):
    link = SimLink(seed=1)
    sim = TuningSession(link, DriveProfile.default(), SessionOptions(**OPTIONS),
                        tmp_path / "sim").run()
    bus = _bus_session(tmp_path / "bus")
    sim_entries, bus_entries = _entries(tmp_path / "sim"), _entries(tmp_path / "bus")
    assert len(sim_entries) == OPTIONS["max_windows"]
    assert sum(bool(e["changed"]) for e in sim_entries) >= 2    # sets were applied on the way
    for a, b in zip(sim_entries, bus_entries, strict=True):
        assert a == b, f"window {a['window']} differs"           # metrics, decisions, sets
    assert sim["params_after"] == bus["params_after"]
    raw = [json.loads((tmp_path / side / "params_after.json").read_text())["raw"]
           for side in ("sim", "bus")]
    assert raw[0] == raw[1]
    for key in ("status", "windows", "before", "after", "lost_records", "discarded_records",
                "inertia_estimate_pct"):
        assert sim[key] == bus[key], key
    # the same records, to the last bit of every float32 written to log.csv
    logs = [(tmp_path / side / "log.csv").read_bytes() for side in ("sim", "bus")]
    assert logs[0] == logs[1]


def test_simlink_drive_fault_ends_the_session_as_over_the_virtual_bus(tmp_path):
    # an over-speed limit below the program's 400 mm/s: the drive faults in the first poll
    link = SimLink(seed=1)
    link.axis.set_overspeed_limit(100.0)
    sim = TuningSession(link, DriveProfile.default(), SessionOptions(**OPTIONS),
                        tmp_path / "sim").run()
    bus = _bus_session(tmp_path / "bus", overspeed_mm_s=100.0)
    assert sim["status"] == bus["status"] == "drive_fault"
    assert sim["error"] == bus["error"]            # the same FAULT statusword
    assert sim["params_after"] == bus["params_after"] == sim["params_before"]
    logs = [(tmp_path / side / "log.csv").read_bytes() for side in ("sim", "bus")]
    assert logs[0] == logs[1]


def test_session_snapshot_and_final_set_carry_the_drive_notches(tmp_path):
    # a drive that starts with both notches set: the snapshot holds them, the paper's tuner
    # leaves them alone, and the set the session leaves on the drive (read back) still has them
    notches = {0x3201: 320, 0x3202: 40, 0x3203: 10, 0x3204: 900, 0x3205: 150, 0x3206: 0}
    link = SimLink(seed=1, params_raw=notches)
    result = TuningSession(link, DriveProfile.default(),
                           SessionOptions(name="notch", program="constant", window=300,
                                          max_windows=2), tmp_path).run()
    before = json.loads((tmp_path / "params_before.json").read_text())
    expect = {"notch1_hz": 320.0, "notch1_width": 0.4, "notch1_depth": 10.0,
              "notch2_hz": 900.0, "notch2_width": 1.5, "notch2_depth": 0.0}
    assert {k: before["engineering"][k] for k in expect} == expect
    assert {k: result["params_after"][k] for k in expect} == expect
    assert link.axis.params.notch1_hz == 320.0 and link.axis.params.notch2_width == 1.5
