"""Drive profiles: the default loads; a broken profile names the file and the key."""

from pathlib import Path

import pytest

from tools.profiles.profile import (LOGICAL_PARAMS, NOTCH_PARAMS, OPTIONAL_PARAMS, DriveProfile,
                                   ProfileError)

DEFAULT = Path(__file__).resolve().parents[2] / "tools" / "profiles" / "emulated_drive.toml"


def test_default_profile_maps_every_logical_parameter_to_panasonic_numbering():
    p = DriveProfile.default()
    assert set(p.params) == set(LOGICAL_PARAMS)
    assert p.params["spd_gain1"].index == 0x3101 and p.params["spd_gain1"].scale == 0.1
    assert p.params["trq_filt1"].to_raw(0.5) == 50
    assert p.params["pos_gain1"].to_eng(500) == pytest.approx(50.0)


def test_raw_conversion_clamps_to_the_data_type():
    p = DriveProfile.default()
    assert p.params["inertia_ratio_pct"].to_raw(1e9) == 0xFFFF
    assert p.params["inertia_ratio_pct"].to_raw(-5) == 0


def _write(tmp_path, text: str) -> Path:
    path = tmp_path / "p.toml"
    path.write_text(text)
    return path


def test_missing_parameter_is_named(tmp_path):
    text = DEFAULT.read_text().replace(
        'spd_int2          = { index = 0x3107, subindex = 0, scale = 0.1,  type = "UNSIGNED16", unit = "ms" }\n', "")
    with pytest.raises(ProfileError, match=r"p\.toml: missing parameter params\.spd_int2"):
        DriveProfile.load(_write(tmp_path, text))


def _without(text: str, *names: str) -> str:
    return "".join(line for line in text.splitlines(keepends=True)
                   if not any(line.startswith(f"{n} ") for n in names))


def test_a_profile_without_notch_filters_loads_and_maps_no_notch(tmp_path):
    # a drive without notches (or a profile written before them): both notches left out
    text = _without(DEFAULT.read_text(), *OPTIONAL_PARAMS)
    p = DriveProfile.load(_write(tmp_path, text))
    assert set(p.params) == set(LOGICAL_PARAMS) - set(OPTIONAL_PARAMS)
    # only notch 2 left out: notch 1 stays mapped
    p = DriveProfile.load(_write(tmp_path, _without(DEFAULT.read_text(), *NOTCH_PARAMS[1])))
    assert "notch1_hz" in p.params and "notch2_hz" not in p.params


def test_a_notch_mapped_in_part_is_refused_naming_the_missing_entry(tmp_path):
    text = _without(DEFAULT.read_text(), "notch2_width")
    with pytest.raises(ProfileError, match=r"missing parameter params\.notch2_width \(a notch"):
        DriveProfile.load(_write(tmp_path, text))


def test_session_with_a_profile_without_notches_neither_reads_nor_writes_them(tmp_path):
    import json

    from tools.emulated.simlink import SimLink
    from tools.session.loop import SessionOptions, TuningSession

    profile = DriveProfile.load(_write(tmp_path, _without(DEFAULT.read_text(),
                                                          *OPTIONAL_PARAMS)))
    link = SimLink(seed=1, profile=profile, params_raw={0x3201: 400})   # a notch set on it
    result = TuningSession(link, profile, SessionOptions(name="nonotch", window=200,
                                                         max_windows=2), tmp_path / "s").run()
    before = json.loads((tmp_path / "s" / "params_before.json").read_text())
    assert not any(k.startswith("notch") for k in before["raw"])
    assert not any(k.startswith("notch") for k in result["params_after"])
    assert link.axis.params.notch1_hz == 400.0          # left as the drive had it


def test_bad_type_and_scale_are_named(tmp_path):
    text = DEFAULT.read_text().replace('scale = 0.01, type = "UNSIGNED16"', 'scale = 0.01, type = "FLOAT"', 1)
    with pytest.raises(ProfileError, match=r"params\.trq_filt1\.type"):
        DriveProfile.load(_write(tmp_path, text))
    text = DEFAULT.read_text().replace("scale = 0.01,", "scale = -1.0,", 1)
    with pytest.raises(ProfileError, match=r"params\.trq_filt1\.scale must be > 0"):
        DriveProfile.load(_write(tmp_path, text))


def test_not_toml_and_missing_file_are_clear(tmp_path):
    with pytest.raises(ProfileError, match="not a valid TOML"):
        DriveProfile.load(_write(tmp_path, "[params\nx="))
    with pytest.raises(ProfileError, match="no such profile file"):
        DriveProfile.load(tmp_path / "none.toml")
