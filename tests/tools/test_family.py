"""The seeded plant family (tools.emulated.family): deterministic, valid, across the envelope."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from drive_emulator.plant import Plant
from tools.emulated.family import plant_family, write_family
from tools.emulated.plantfile import load_plant

ROOT = Path(__file__).resolve().parents[2]
RATED_NM = Plant.default().motor.rated_torque_nm
W_RATED = 3000.0 * 2.0 * math.pi / 60.0


def test_same_seed_same_family_other_seed_other_family():
    a, b, c = plant_family(12, 5), plant_family(12, 5), plant_family(12, 6)
    assert a == b
    assert [n for n, _ in a] == [n for n, _ in b]
    assert [p for _, p in a[1:]] != [p for _, p in c[1:]]
    assert all(pa != pc for (_, pa), (_, pc) in zip(a[1:], c[1:]))


def test_member_zero_is_the_default_plant_file():
    [(name, plant)] = plant_family(1, 9)
    assert plant == Plant.from_toml(ROOT / "drive_emulator/default_plant.toml")
    assert "default" in name


def test_members_do_not_depend_on_n_and_names_are_unique():
    small, big = plant_family(5, 3), plant_family(40, 3)
    assert [p for _, p in small] == [p for _, p in big[:5]]
    names = [n for n, _ in big]
    assert len(set(names)) == len(names)
    assert len({n.split(":")[0] for n in names}) == len(names)


def test_each_member_has_its_own_disturbance_seed():
    seeds = [p.disturbance.seed for _, p in plant_family(30, 1)[1:]]
    assert len(set(seeds)) == len(seeds)


def test_every_member_validates_and_the_name_tells_its_truth():
    for name, plant in plant_family(60, 11):
        # validation: rebuilding from the plain dict runs every check of drive_emulator.plant
        assert Plant.from_dict(plant.to_dict()) == plant
        ld = plant.load
        assert f"J {ld.inertia_ratio_pct:.0f} %" in name
        if plant.rigid:
            assert "res none" in name
        else:
            assert f"res {ld.resonance_hz:.0f} Hz z {ld.damping_ratio:.3f}" in name
        assert f"fric {100 * ld.coulomb_friction_nm / RATED_NM:.1f} %" in name
        assert f"noise {plant.disturbance.noise_pct:.1f} %" in name


def test_envelope_is_covered_by_200_plants():
    """Min and max of each dimension over 200 plants, against issue 13's envelope."""
    plants = [p for _, p in plant_family(200, 4)[1:]]
    ratio = [p.load.inertia_ratio_pct for p in plants]
    assert min(ratio) == 0.0 and 2000.0 <= max(ratio) <= 3000.0
    nonzero = [r for r in ratio if r > 0]
    assert min(nonzero) <= 10.0
    # log-uniform-ish: every decade 10-100, 100-1000, 1000-3000 holds a fair share
    for lo, hi in ((10, 100), (100, 1000), (1000, 3000)):
        assert sum(lo <= r < hi for r in nonzero) >= 20, (lo, hi)
    res = [p.load.resonance_hz for p in plants if not p.rigid]
    assert sum(p.rigid for p in plants) >= 20                  # "none" is reachable
    assert min(res) >= 60.0 and max(res) <= 600.0
    assert min(res) <= 70.0 and max(res) >= 500.0
    zeta = [p.load.damping_ratio for p in plants if not p.rigid]
    assert min(zeta) >= 0.005 and max(zeta) <= 0.1
    assert min(zeta) <= 0.007 and max(zeta) >= 0.08
    coulomb = [100 * p.load.coulomb_friction_nm / RATED_NM for p in plants]
    assert min(coulomb) <= 0.2 and 7.0 <= max(coulomb) <= 8.0 + 1e-9
    visc = [100 * p.load.viscous_friction_nm_s_per_rad * W_RATED / RATED_NM for p in plants]
    assert min(visc) <= 0.1 + 1e-3 and 4.0 <= max(visc) <= 5.0 + 1e-3   # 4 digits in the file
    noise = [p.disturbance.noise_pct for p in plants]
    assert min(noise) <= 0.1 and 1.9 <= max(noise) <= 2.0
    bumps = [p.disturbance.bump_torque_pct for p in plants if p.disturbance.bump_positions_mm]
    assert min(bumps) <= 2.0 and 23.0 <= max(bumps) <= 25.0
    assert any(not p.disturbance.bump_positions_mm for p in plants)
    cog = [p.disturbance.cogging_pct for p in plants]
    assert min(cog) <= 0.1 and 1.8 <= max(cog) <= 2.0


def test_written_files_read_back_unchanged(tmp_path):
    family = plant_family(6, 2)
    paths = write_family(tmp_path, family, 2)
    assert [p.name for p in paths] == [f"s2-0{i}.toml" for i in range(6)]
    for path, (name, plant) in zip(paths, family):
        assert load_plant(path) == plant
        assert path.read_text(encoding="utf-8").startswith(f"# {name}\n")


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="n must be"):
        plant_family(0, 1)
    with pytest.raises(ValueError, match="seed must be"):
        plant_family(3, -1)


def test_cli_plants_writes_the_family(tmp_path):
    out = tmp_path / "fam"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "plants", "--n", "3", "--seed",
                           "8", "--out", str(out)], capture_output=True, text=True, timeout=60,
                          cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    family = plant_family(3, 8)
    for i, (name, plant) in enumerate(family):
        assert load_plant(out / f"s8-0{i}.toml") == plant
        assert name in proc.stdout
    bad = subprocess.run([sys.executable, "-m", "tools.cli", "plants", "--n", "0", "--out",
                          str(out)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "--n" in bad.stderr
