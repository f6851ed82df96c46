"""Profiles with a master-side data path ([motion], [sampling], [units], [apply], [limits]) and
`servotune profile check` against the emulated drive's object sets."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from tools.cli import main
from tools.profiles.profile import DriveProfile, ProfileError

PROFILES = Path(__file__).resolve().parents[2] / "tools" / "profiles"
GENERIC = PROFILES / "generic.toml"
VENDOR_B = PROFILES / "vendor_b.toml"


def _edited(tmp_path: Path, src: Path, old: str, new: str) -> Path:
    text = src.read_text(encoding="utf-8")
    assert old in text, old
    p = tmp_path / "edited.toml"
    p.write_text(text.replace(old, new, 1), encoding="utf-8")
    return p


def test_shipped_master_profiles_load_with_their_data_path():
    for path in (GENERIC, VENDOR_B):
        p = DriveProfile.load(path)
        assert p.data_path == "master" and p.staging == {} and p.log == {}
        mp = p.master
        assert mp.apply_method == "standstill" and mp.store is False
        assert mp.sampling.sync_period_ms == 10 and mp.sampling.syncs_per_record == 10
        assert mp.units.lead_mm is None                         # from 0x6092
    assert DriveProfile.default().data_path == "drive_log"
    vb = DriveProfile.load(VENDOR_B).params
    assert vb["spd_gain1"].index == 0x2111
    assert vb["spd_gain1"].to_eng(round(2 * math.pi * 750)) == pytest.approx(75.0, abs=0.01)
    assert vb["spd_int1"].to_raw(81.1) == 8110


@pytest.mark.parametrize("old, new, message", [
    ("sync_period_ms = 10 ", "sync_period_ms = 20 ", r"sampling\.sync_period_ms must be an "
                                                       r"integer 1\.\.10 \(got 20\)"),
    ("record_ms = 100 ", "record_ms = 105 ", r"sampling\.record_ms must be a multiple"),
    ("{ number = 3, objects = [0x6062, 0x606B] },", "",
     r"sampling\.tpdo must map 0x6062 \(demand position\)"),
    ("objects = [0x6077, 0x6041]", "objects = [0x6077, 0x6041, 0x6064]",
     r"sampling\.tpdo\[2\]\.objects: 0x6064 mapped twice"),
    ("objects = [0x6077, 0x6041]", "objects = [0x6077, 0x6041, 0x2F10]",
     r"sampling\.tpdo\[2\]\.objects: 0x2F10 cannot be sampled"),
    ('method = "standstill"', 'method = "staging"', r"apply\.method = \"staging\" needs a "
                                                    r"\[staging\] table"),
    ("store = false", 'store = "no"', r"apply\.store must be true or false"),
    ('mode = "pp"', 'mode = "jog"', r"motion\.mode must be one of pp"),
    ("travel_max_mm = 10050.0", "", r"limits\.travel_min_mm and limits\.travel_max_mm go together"),
    ("rotor_inertia_kgm2 = 2.6e-5", "", r"missing key drive\.rotor_inertia_kgm2"),
    ("stroke_mm = 10000.0", "stroke_mm = -1.0", r"motion\.stroke_mm must be > 0"),
])
def test_a_bad_master_profile_names_the_file_and_the_key(tmp_path, old, new, message):
    with pytest.raises(ProfileError, match=r"edited\.toml: " + message):
        DriveProfile.load(_edited(tmp_path, GENERIC, old, new))


def _check(drive, profile: Path) -> list[str]:
    return ["profile", "check", "--interface", "virtual", "--channel", drive.channel,
            "--node-id", "1", "--profile", str(profile)]


@pytest.mark.parametrize("objects, profile", [
    ("native", PROFILES / "emulated_drive.toml"), ("generic", GENERIC), ("vendor-b", VENDOR_B)])
def test_profile_check_passes_for_each_shipped_profile(emulated_drive, capsys, objects, profile):
    drive = emulated_drive(f"check-{objects}", timing="sync", objects=objects)
    assert main(_check(drive, profile)) == 0
    out = capsys.readouterr().out
    assert "MISSING" not in out and out.rstrip().endswith("objects match")
    assert "0x3101:00" in out or "0x2111:00" in out


def test_profile_check_names_the_object_the_drive_lacks(emulated_drive, capsys, tmp_path):
    drive = emulated_drive("check-missing", timing="sync", objects="generic")
    edited = _edited(tmp_path, GENERIC, "pos_cmd_filter    = { index = 0x3222",
                     "pos_cmd_filter    = { index = 0x3FFF")      # staging: hidden in generic
    assert main(_check(drive, edited)) == 1
    captured = capsys.readouterr()
    assert "0x3FFF:00  parameter pos_cmd_filter" in captured.out
    assert "MISSING  abort 0x06020000" in captured.out
    assert ("servotune profile: failed: the drive lacks object 0x3FFF:00 (parameter "
            "pos_cmd_filter)") in captured.err
    assert captured.err.count("\n") == 1


def test_the_cli_lists_the_emulators_object_sets():
    from drive_emulator.variants import OBJECT_SETS
    from tools.commands import emulate

    assert emulate.OBJECT_SETS == OBJECT_SETS       # written out so --help needs no emulator


def test_tune_limits_on_the_command_line_replace_the_profiles(tmp_path):
    from tools.commands.tune import with_limits
    from tools.errors import UserError

    p = with_limits(DriveProfile.load(GENERIC), 150.0, "-10:500")
    lim = p.master.limits
    assert (lim.max_torque_pct, lim.travel_min_mm, lim.travel_max_mm) == (150.0, -10.0, 500.0)
    assert DriveProfile.load(GENERIC).master.limits.max_torque_pct == 300.0
    with pytest.raises(UserError, match=r"--travel-mm must be MIN:MAX in mm \(got '5'\)"):
        with_limits(DriveProfile.load(GENERIC), None, "5")
    with pytest.raises(UserError, match=r"MIN must be below MAX"):
        with_limits(DriveProfile.load(GENERIC), None, "5:-5")
    with pytest.raises(UserError, match=r"need a profile with \[motion\]"):
        with_limits(DriveProfile.default(), 100.0, None)


def test_tune_refuses_a_program_outside_the_command_line_travel(emulated_drive, capsys,
                                                                tmp_path):
    drive = emulated_drive("tune-travel", timing="sync", objects="generic")
    rc = main(["tune", "--interface", "virtual", "--channel", drive.channel, "--node-id", "1",
               "--profile", str(GENERIC), "--lockstep", "--travel-mm=-10:500", "--quiet",
               "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert rc == 1
    assert "travels 0..10000 mm from the start, outside the software limits -10..500 mm" in err
    assert drive.emulator.dictionary.get(0x607A) == 0           # no move was sent
    assert drive.emulator.dictionary.get((0x607D, 2)) == 2**31 - 1   # restored
