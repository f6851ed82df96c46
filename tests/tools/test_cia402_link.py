"""Cia402Link over the virtual bus with the emulated drive in generic and vendor-b modes (issue 15).

The reference for every record is independent of the link: the drive's own 100 ms log, which
the emulator keeps inside even when its object set hides it from the bus (the test reads it
in-process), and for the averaged torque the raw TPDO frames heard by a second bus.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from protocol.vendor import LOG_DTYPE
from tests.tools.dropshim import DroppingBus
from tools.links.base import LinkError
from tools.links.cia402 import Cia402Link, program_plan
from tools.profiles.profile import DriveProfile

PROFILES = Path(__file__).resolve().parents[2] / "tools" / "profiles"
GENERIC = PROFILES / "generic.toml"
VENDOR_B = PROFILES / "vendor_b.toml"
N = 10                       # SYNC periods per record in the shipped profiles (100 ms / 10 ms)


def _profile_with(tmp_path: Path, src: Path, replace: dict[str, str]) -> DriveProfile:
    text = src.read_text(encoding="utf-8")
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    p = tmp_path / "edited.toml"
    p.write_text(text, encoding="utf-8")
    return DriveProfile.load(p)


def _link(drive, profile, bus=None) -> Cia402Link:
    return Cia402Link(bus or drive.bus(), 1, profile, lockstep=True,
                      interface_desc=f"virtual:{drive.channel}")


def _all_records(link) -> np.ndarray:
    lo, hi = link.log_bounds()
    out, seq = [], lo
    while seq <= hi:
        recs = link.read_log(seq, hi - seq + 1)
        if len(recs) == 0:
            break
        out.append(recs)
        seq = int(recs["seq"][-1]) + 1
    return np.concatenate(out) if out else np.zeros(0, dtype=LOG_DTYPE)


def _drive_log_by_time(drive) -> dict[int, np.void]:
    return {int(r["t_ms"]): r for r in drive.emulator.axis.log.records()}


def _assert_records_match_drive_log(recs, drive) -> None:
    native = _drive_log_by_time(drive)
    assert len(recs) > 0
    for rec in recs:
        ref = native[int(rec["t_ms"])]
        for f in ("cmd_pos", "act_pos", "cmd_vel", "act_vel", "following_error"):
            # TPDOs carry um and um/s: the record is the drive's value to that resolution
            assert abs(float(rec[f]) - float(ref[f])) <= 1.5e-3, (f, rec, ref)
        assert abs(float(rec["cmd_trq"]) - float(ref["cmd_trq"])) <= 1e-3, (rec, ref)


def test_generic_records_match_the_drives_own_log(emulated_drive):
    drive = emulated_drive("cia402-generic", timing="sync", objects="generic")
    listener = drive.bus()
    link = _link(drive, DriveProfile.load(GENERIC))
    try:
        link.connect()
        link.start_program("constant")
        link.enable()
        link.advance(8.0)
        recs = _all_records(link)
    finally:
        link.disable()
        link.close()
    assert link.lost_samples == 0 and link.lost_records == 0
    assert np.all(np.diff(recs["seq"].astype(int)) == 1)
    _assert_records_match_drive_log(recs, drive)
    assert float(np.max(recs["cmd_vel"])) == pytest.approx(400.0, abs=1e-3)  # the plateau
    # the torque mean: the test's own decoding of TPDO4 (0x6077, 0x6041) per record period
    frames = []
    while (msg := listener.recv(0)) is not None:
        if msg.arbitration_id == 0x481 and msg.dlc == 4:
            frames.append(int.from_bytes(msg.data[:2], "little", signed=True) * 0.1)
    for rec in recs[:40]:
        r = int(rec["seq"])
        want = np.mean(frames[N * r + 1:N * r + N + 1])     # sync N r + 2 .. N r + N + 1
        assert float(rec["act_trq"]) == pytest.approx(want, abs=1e-4)


def test_vendor_b_apply_at_standstill_converts_reads_back_and_resumes(emulated_drive):
    drive = emulated_drive("cia402-vendorb", timing="sync", objects="vendor-b")
    profile = DriveProfile.load(VENDOR_B)
    link = _link(drive, profile)
    try:
        link.connect()
        link.start_program("constant")
        link.enable()
        link.advance(3.0)
        spd = profile.params["spd_gain1"]
        raw = spd.to_raw(46.1)                      # 46.1 Hz in 0.1 rad/s
        assert raw == round(46.1 * 2 * math.pi * 10)
        counter = link.apply_raw({"spd_gain1": raw})
        assert counter == 1 and link.read_raw(spd) == raw
        # the drive's loops got 46.1 Hz (native 0x3101 in 0.1 Hz), converted by the drive
        assert drive.emulator.dictionary.get(0x3101) == 461
        link.advance(3.0)
        recs = _all_records(link)
    finally:
        link.disable()
        link.close()
    after = recs[recs["param_set"] == 1]
    assert len(after) >= 25                       # 3 s of records under the new set
    assert float(np.max(np.abs(after["cmd_vel"]))) == pytest.approx(400.0, abs=1e-3)  # moving
    _assert_records_match_drive_log(recs, drive)


def test_connect_refuses_a_profile_naming_an_object_the_drive_lacks(emulated_drive):
    drive = emulated_drive("cia402-missing", timing="sync", objects="vendor-b")
    link = _link(drive, DriveProfile.load(GENERIC))     # gains at 0x3003..: vendor-b has none
    with pytest.raises(LinkError, match=r"lacks object 0x3004:00 \(parameter "
                                        r"inertia_ratio_pct\) that profile .*generic\.toml"):
        try:
            link.connect()
        finally:
            link.close()


def test_limits_and_pdos_are_set_for_tuning_and_restored(emulated_drive, tmp_path):
    drive = emulated_drive("cia402-limits", timing="sync", objects="generic")
    od = drive.emulator.dictionary
    before = {k: od.get(k) for k in ((0x6072, 0), (0x607D, 1), (0x607D, 2), (0x1006, 0),
                                     (0x1A01, 1), (0x1A01, 2), (0x1A02, 1), (0x1801, 2))}
    profile = _profile_with(tmp_path, GENERIC, {"max_torque_pct = 300.0": "max_torque_pct = 250.0"})
    link = _link(drive, profile)
    try:
        link.connect()
        start_um = od.get(0x6064)
        assert od.get(0x6072) == 2500                          # 250 % in per mille
        assert od.get((0x607D, 1)) == start_um - 50_000         # -50 mm from the start
        assert od.get((0x607D, 2)) == start_um + 10_050_000
        assert od.get(0x1006) == 10_000
        assert od.get((0x1801, 2)) == 1                        # TPDO2 at every SYNC
    finally:
        link.close()
    assert {k: od.get(k) for k in before} == before


def test_a_program_outside_the_software_limits_is_refused_before_any_move(emulated_drive,
                                                                          tmp_path):
    drive = emulated_drive("cia402-stroke", timing="sync", objects="generic")
    profile = _profile_with(tmp_path, GENERIC, {"travel_max_mm = 10050.0": "travel_max_mm = 5000.0"})
    link = _link(drive, profile)
    try:
        link.connect()
        with pytest.raises(LinkError, match=r"travels 0\.\.10000 mm .* outside the software "
                                            r"limits -50\.\.5000 mm"):
            link.start_program("constant")
        assert drive.emulator.dictionary.get(0x607A) == 0        # no set-point was sent
        link.start_program("steps")                              # 100 mm: inside
    finally:
        link.close()


def test_dropped_tpdo_frames_are_counted_and_never_fed_as_data(emulated_drive):
    drive = emulated_drive("cia402-drop", timing="sync", objects="generic")
    # lose TPDO3 (demand position and velocity) of every 37th SYNC, and two in a row once
    shim = DroppingBus(drive.bus(), lambda msg, n: msg.arbitration_id == 0x381
                       and (n % 37 == 5 or n in (300, 301)))
    link = _link(drive, DriveProfile.load(GENERIC), bus=shim)
    try:
        link.connect()
        link.start_program("constant")
        link.enable()
        link.advance(10.0)
        recs = _all_records(link)
        syncs, lost_samples, lost_records = link._syncs, link.lost_samples, link.lost_records
    finally:
        link.disable()
        link.close()
        shim.shutdown()
    lost_syncs = {n for _, n in shim.dropped if n <= syncs}
    assert len(lost_syncs) >= 25
    assert lost_samples == len(lost_syncs)
    # record r is made from the samples of SYNCs N r + 2 .. N r + N + 1 and starts at the one
    # of SYNC N r + 1: any of them lost, no record r
    made = (syncs - 1) // N
    want_missing = {r for r in range(made) if any(N * r + 1 <= j <= N * r + N + 1
                                                  for j in lost_syncs)}
    have = {int(s) for s in recs["seq"]}
    assert set(range(made)) - have == want_missing
    assert lost_records == len(want_missing)
    _assert_records_match_drive_log(recs, drive)


def test_variable_program_plan_centres_each_ramp_on_its_section_boundary():
    profile = DriveProfile.load(GENERIC)
    fwd = program_plan("variable", profile.master)[0]
    assert fwd[:3] == ("move", 10000.0, 400.0)
    d = (600.0 ** 2 - 400.0 ** 2) / (2 * 1600.0)            # 62.5 mm of ramp
    assert [c[0] for c in fwd[3]] == pytest.approx([2200 - d / 2, 4200 - d / 2,
                                                    6200 - d / 2, 8200 - d / 2])
    assert [c[2] for c in fwd[3]] == [600.0, 400.0, 600.0, 400.0]



def _heard(listener) -> list:
    out = []
    while (msg := listener.recv(0)) is not None:
        out.append(msg)
    return out


def _i32(data: bytes, offset: int) -> int:
    return int.from_bytes(data[offset:offset + 4], "little", signed=True)


def test_fast_look_comes_from_the_sync_stream_and_never_fills_a_lost_sample(emulated_drive):
    drive = emulated_drive("cia402-look", timing="sync", objects="generic")
    listener = drive.bus()
    # one TPDO2 (actual position and velocity) lost in the look's second half
    shim = DroppingBus(drive.bus(), lambda msg, n: msg.arbitration_id == 0x281 and n == 260)
    link = _link(drive, DriveProfile.load(GENERIC), bus=shim)
    try:
        link.connect()
        link.start_program("constant")
        link.enable()
        link.advance(1.0)
        s0 = link._syncs
        look = link.fast_look(2.0)                           # SYNCs s0 + 1 .. s0 + 200
    finally:
        link.disable()
        link.close()
        shim.shutdown()
    assert s0 + 100 < 260 <= s0 + 200
    assert look.rate_hz == 100.0 and look.seconds == pytest.approx((260 - s0 - 1) / 100.0)
    # the reference: the test's own decoding of TPDO2 and TPDO3, frame k answering SYNC k
    msgs = _heard(listener)
    act = [_i32(m.data, 4) for m in msgs if m.arbitration_id == 0x281]     # 0x606C
    dem = [_i32(m.data, 4) for m in msgs if m.arbitration_id == 0x381]     # 0x606B
    first = s0 + 1                                          # the look's first SYNC
    want_cmd = np.array(dem[first - 1:first - 1 + look.n_samples]) * 1e-3
    want_err = want_cmd - np.array(act[first - 1:first - 1 + look.n_samples]) * 1e-3
    np.testing.assert_allclose(look.cmd_vel_mm_s, want_cmd, atol=1e-9)
    np.testing.assert_allclose(look.vel_err_mm_s, want_err, atol=1e-9)
    assert float(np.max(look.cmd_vel_mm_s)) == pytest.approx(400.0)      # on the plateau
