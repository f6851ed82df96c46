"""The Delta plant file (drive_emulator.delta_plant): the default file is the code's defaults, keys
override, mistakes are named."""

from __future__ import annotations

import pytest

from drive_emulator.delta import DeltaModelError
from drive_emulator.delta_plant import (DEFAULT_DELTA_PLANT, DeltaPlant, delta_plant_from_text,
                                        is_delta_plant_text, load_delta_plant)


def test_default_file_holds_the_code_defaults():
    got, want = load_delta_plant(), DeltaPlant()
    assert got.robot.geometry == want.robot.geometry
    assert got.robot.inertia == want.robot.inertia
    assert got.drive == want.drive
    assert got.joints == want.joints
    assert (got.kp_per_s, got.kd, got.kaff_s, got.vel_limit_radps, got.servo_rate_hz) == (
        want.kp_per_s, want.kd, want.kaff_s, want.vel_limit_radps, want.servo_rate_hz)
    assert is_delta_plant_text(DEFAULT_DELTA_PLANT.read_text(encoding="utf-8"))


def test_keys_override_and_the_gear_ratio_follows_the_reduction():
    plant = delta_plant_from_text('[model]\nkind = "delta"\n[geometry]\ndistal_m = 1.0\n'
                                  '[inertia]\npayload_kg = 0.5\nreduction = 10\n'
                                  '[drive]\nspeed_gain_kpv = 8\nservo_rate_hz = 4000\n'
                                  '[position_loop]\nkp_per_s = 40\n[joint2]\nnode_id = 7\n')
    assert plant.robot.geometry.distal_m == 1.0
    assert plant.robot.plate_mass_kg == pytest.approx(0.718 + 0.5 + 0.773)
    assert plant.drive.speed_gain_kpv == 8.0 and plant.servo_rate_hz == 4000.0
    assert plant.kp_per_s == 40.0 and plant.node_ids == (1, 7, 3)
    assert all(j.gear_ratio == 10.0 for j in plant.joints)


@pytest.mark.parametrize("text, message", [
    ('[model]\nkind = "scara"\n', "model.kind"),
    ('[geometry]\nproximal_m = 0.3\n', "model.kind"),
    ('[model]\nkind = "delta"\n[arm]\nx = 1\n', r"\[arm\]: unknown section"),
    ('[model]\nkind = "delta"\n[geometry]\nlength = 1\n', "geometry.length: unknown key"),
    ('[model]\nkind = "delta"\n[inertia]\npayload_kg = "heavy"\n', "inertia.payload_kg: must be a number"),
    ('[model]\nkind = "delta"\n[drive]\nstator_resistance_ohm = -1\n', r"\[drive\]"),
    ('[model]\nkind = "delta"\n[geometry]\nbase_radius_m = 0.01\n', r"\[geometry\]"),
    ('[model]\nkind = "delta"\n[position_loop]\nki = 3\n', "position_loop.ki: unknown key"),
    ('[model]\nkind = "delta"\n[joint1]\ngear_ratio = 10\n', "reduction instead"),
    ('[model]\nkind = "delta"\n[joint3]\nnode_id = 1\n', "distinct"),
    ('[model]\nkind = "delta"\n[joint1]\nencoder_counts_per_rev = 1.5\n', "must be an integer"),
    ('[model]\nkind = "delta"\n[position_loop]\nkp_per_s = -1\n', "kp_per_s"),
    ("not toml [", "not TOML"),
])
def test_mistakes_are_named(text, message):
    with pytest.raises(DeltaModelError, match=message):
        delta_plant_from_text(text)


def test_missing_file_is_one_clear_error(tmp_path):
    with pytest.raises(DeltaModelError, match="cannot read"):
        load_delta_plant(tmp_path / "none.toml")
    assert not is_delta_plant_text('[model]\nkind = "zhao"\n')
