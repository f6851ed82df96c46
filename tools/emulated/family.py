"""A seeded family of plants across the tuner's envelope (issue 13, item 8).

``plant_family(n, seed)`` returns ``n`` (name, Plant) pairs. Member 0 is always the default plant
(drive_emulator/default_plant.toml); members 1.. are drawn across the envelope below, each from
its own generator seeded by (seed, member number), so a member does not depend on ``n``
(``plant_family(5, s)`` is the first five of ``plant_family(30, s)``) and every member carries its
own disturbance seed (``[disturbance] seed``) for the axis' noise.

The envelope (what a 400 W class axis meets on machines; values referred to the motor):

| dimension | span | how drawn |
|---|---|---|
| inertia ratio (load / rotor) | 0-3000 % | 0 % with p = 0.08 (bare motor), else log-uniform 5-3000 % |
| resonance (two-mass, free) | none or 60-600 Hz | none with p = 0.2, else log-uniform 60-600 Hz |
| damping ratio of the mode | 0.005-0.1 | log-uniform |
| Coulomb friction | 0.1-8 % rated torque | log-uniform |
| viscous friction | 0.05-5 % rated torque at rated speed (3000 rpm) | log-uniform |
| load-torque noise | 0-2 % rated | uniform |
| measured-torque noise | 0.1-1 % rated | uniform |
| friction bumps | 0-5 bumps of 0-25 % rated, 20-100 mm wide, anywhere on the 10 m stroke | uniform |
| cogging | 0-2 % rated, 12 or 24 periods per revolution | uniform |

A plant with inertia ratio 0 % has no load to resonate against, so it is rigid whatever the
resonance draw was. Values are rounded to what the name shows, so the name is the plant's truth:
``s7-03: J 1240 %, res 212 Hz z 0.020, fric 2.1 %, visc 0.4 %, noise 1.3 %, bumps 3x18 %,
cog 0.7 %``. ``write_family(dir, family)`` writes one plant file per member that
``servotune emulate --plant FILE`` (and ``demo``, ``optimum``) read back unchanged.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from drive_emulator.plant import DisturbanceParams, LoadParams, Plant, SensorParams

# The envelope (see the module docstring); percentages of the motor's rated torque.
INERTIA_RATIO_MAX_PCT = 3000.0
INERTIA_RATIO_MIN_NONZERO_PCT = 5.0
P_NO_LOAD = 0.08
RESONANCE_HZ = (60.0, 600.0)
P_RIGID = 0.2
DAMPING_RATIO = (0.005, 0.1)
COULOMB_PCT = (0.1, 8.0)
VISCOUS_PCT_AT_RATED = (0.05, 5.0)
RATED_SPEED_RPM = 3000.0           # the 400 W motor's rated speed (paper seed 001)
NOISE_PCT = (0.0, 2.0)
TORQUE_NOISE_PCT = (0.1, 1.0)
BUMPS_MAX = 5
BUMP_PCT = (0.0, 25.0)
BUMP_WIDTH_MM = (20.0, 100.0)
STROKE_MM = 10000.0                # the test-run programs' default stroke (0x2E00:02)
COGGING_PCT = (0.0, 2.0)
COGGING_CYCLES = (12, 24)          # below the 1 kHz Nyquist limit of the 2 kHz servo at 600 mm/s


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _pct(nm: float, rated_nm: float) -> float:
    return 100.0 * nm / rated_nm


def plant_name(label: str, plant: Plant) -> str:
    """``label: J .. %, res .. Hz z .., fric .. %, visc .. %, noise .. %, bumps .., cog .. %``."""
    ld, d, rated = plant.load, plant.disturbance, plant.motor.rated_torque_nm
    w_rated = RATED_SPEED_RPM * 2.0 * math.pi / 60.0
    res = ("res none" if plant.rigid else
           f"res {ld.resonance_hz:.0f} Hz z {ld.damping_ratio:.3f}")
    nb = len(d.bump_positions_mm)
    bumps = f"bumps {nb}x{d.bump_torque_pct:.0f} %" if nb and d.bump_torque_pct > 0 else "bumps 0"
    return (f"{label}: J {ld.inertia_ratio_pct:.0f} %, {res}, "
            f"fric {_pct(ld.coulomb_friction_nm, rated):.1f} %, "
            f"visc {_pct(ld.viscous_friction_nm_s_per_rad * w_rated, rated):.1f} %, "
            f"noise {d.noise_pct:.1f} %, {bumps}, cog {d.cogging_pct:.1f} %")


def _member(seed: int, i: int) -> Plant:
    """Member ``i`` >= 1 of family ``seed`` (its own generator: independent of n)."""
    rng = np.random.default_rng([int(seed), int(i)])
    base = Plant.default()
    rated = base.motor.rated_torque_nm
    w_rated = RATED_SPEED_RPM * 2.0 * math.pi / 60.0
    # every draw is made whatever its outcome, so one dimension never shifts another's stream
    u_load, ratio = rng.uniform(), _log_uniform(rng, INERTIA_RATIO_MIN_NONZERO_PCT,
                                                INERTIA_RATIO_MAX_PCT)
    u_rigid, res = rng.uniform(), _log_uniform(rng, *RESONANCE_HZ)
    zeta = _log_uniform(rng, *DAMPING_RATIO)
    coulomb = _log_uniform(rng, *COULOMB_PCT)
    viscous = _log_uniform(rng, *VISCOUS_PCT_AT_RATED)
    noise = rng.uniform(*NOISE_PCT)
    trq_noise = rng.uniform(*TORQUE_NOISE_PCT)
    n_bumps = int(rng.integers(0, BUMPS_MAX + 1))
    bump_pos = np.sort(rng.uniform(0.0, STROKE_MM, BUMPS_MAX))[:n_bumps]
    bump_pct = rng.uniform(*BUMP_PCT)
    bump_w = rng.uniform(*BUMP_WIDTH_MM)
    cog = rng.uniform(*COGGING_PCT)
    cog_cycles = int(COGGING_CYCLES[int(rng.integers(0, len(COGGING_CYCLES)))])
    dist_seed = int(rng.integers(1, 2**31 - 1))

    ratio = 0.0 if u_load < P_NO_LOAD else float(round(ratio))
    rigid = u_rigid < P_RIGID or ratio == 0.0
    load = LoadParams(
        inertia_ratio_pct=ratio,
        resonance_hz=0.0 if rigid else float(round(res)),
        damping_ratio=base.load.damping_ratio if rigid else round(zeta, 3),
        coulomb_friction_nm=round(rated * round(coulomb, 1) / 100.0, 6),
        viscous_friction_nm_s_per_rad=float(f"{rated * round(viscous, 1) / 100.0 / w_rated:.4g}"),
        softening_torque_nm=base.load.softening_torque_nm,
    )
    dist = DisturbanceParams(
        bump_positions_mm=tuple(float(round(p)) for p in bump_pos),
        bump_torque_pct=float(round(bump_pct)) if n_bumps else 0.0,
        bump_width_mm=float(round(bump_w)),
        cogging_pct=round(cog, 1),
        cogging_cycles_per_rev=cog_cycles,
        noise_pct=round(noise, 1),
        seed=dist_seed,
    )
    sensor = dataclasses.replace(base.sensor, torque_noise_pct=round(trq_noise, 2))
    assert isinstance(sensor, SensorParams)
    return dataclasses.replace(base, load=load, disturbance=dist, sensor=sensor)


def plant_family(n: int, seed: int) -> list[tuple[str, Plant]]:
    """``n`` named plants of family ``seed``; member 0 is the default plant (see module doc)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"plant_family: n must be an integer >= 1 (got {n!r})")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"plant_family: seed must be an integer >= 0 (got {seed!r})")
    width = max(2, len(str(n - 1)))
    out = []
    for i in range(n):
        plant = Plant.default() if i == 0 else _member(seed, i)
        label = f"s{seed}-{i:0{width}d}" + (" (default plant)" if i == 0 else "")
        out.append((plant_name(label, plant), plant))
    return out


def member_file_name(seed: int, i: int, n: int) -> str:
    """The plant file name of member ``i`` of family ``seed`` (of ``n``): ``s1-03.toml``."""
    return f"s{seed}-{i:0{max(2, len(str(n - 1)))}d}.toml"


def write_family(out_dir: str | Path, family: list[tuple[str, Plant]], seed: int) -> list[Path]:
    """One plant file per member in ``out_dir`` (created), each headed by its name as a TOML
    comment; returns the paths in member order."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, (name, plant) in enumerate(family):
        path = out / member_file_name(seed, i, len(family))
        path.write_text(f"# {name}\n# servotune plant family seed {seed}, member {i}\n"
                        + plant.to_toml(), encoding="utf-8")
        paths.append(path)
    return paths
