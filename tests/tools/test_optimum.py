"""`servotune optimum` (tools.emulated.optimum): the search over the tuner's parameter space.

The references here are computed by the test itself: each set is run on a fresh SimLink with
the test's own raw values, and MAE_vel / MAE_pos are eq. 1 / eq. 2 in plain numpy over the
100 ms records of the window.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drive_emulator.plant import Plant
from tools.emulated.optimum import Candidate, OptimumError, Scorer, Space, search
from tools.emulated.simlink import SimLink
from tools.logs.table import records_to_columns
from tools.profiles.profile import DriveProfile
from tools.stiffness import default_table

ROOT = Path(__file__).resolve().parents[2]
PROFILE = DriveProfile.default()
WINDOW_S, SETTLE_S = 4.0, 1.0          # the steps program: 2 s per cycle, so 2 cycles a window


def _plant(**load) -> Plant:
    p = Plant.default()
    return dataclasses.replace(
        p, load=dataclasses.replace(p.load, **load),
        disturbance=dataclasses.replace(p.disturbance, noise_pct=0.2, bump_positions_mm=()))


RIGID_LIGHT = _plant(inertia_ratio_pct=0.0, resonance_hz=0.0)
HEAVY = _plant(inertia_ratio_pct=3000.0, resonance_hz=0.0)


def _raw_set(level: int, inertia: float, scale: float, vff: float) -> dict[int, int]:
    """The candidate's raw values, from the table and the factory set-2 ratios (50/30, 75/50)."""
    pg, sg, si, tf = default_table().lookup(level)
    eng = {"stiffness": level, "inertia_ratio_pct": inertia, "pos_gain1": pg * scale,
           "spd_gain1": sg, "spd_int1": si, "trq_filt1": tf, "pos_gain2": pg * scale * 0.6,
           "spd_gain2": sg * 50.0 / 75.0, "spd_int2": 1.5 * si, "trq_filt2": tf,
           "pos_cmd_filter": 0.0, "vel_ff_pct": vff}
    pmap = dict(PROFILE.params)
    return {pmap[k].index: int(round(v / pmap[k].scale)) for k, v in eng.items()}


def _reference(plant: Plant, raw: dict[int, int] | None, seed: int = 1):
    """(MAE_vel, MAE_pos) of one set, or None when the drive faults: the test's own run."""
    link = SimLink(plant, seed=seed, profile=PROFILE, params_raw=raw)
    link.start_program("steps")
    link.enable()
    for _ in range(int(SETTLE_S + WINDOW_S)):
        link.advance(1.0)
        if link.statusword() & 0x0008:                  # CiA 402 fault bit
            return None
    oldest, newest = link.log_bounds()
    recs = link.read_log(oldest, newest - oldest + 1)
    cols = records_to_columns(recs[recs["seq"] >= int(SETTLE_S * 10)][:int(WINDOW_S * 10)])
    return (float(np.mean(np.abs(cols["cmd_vel_mm_s"] - cols["act_vel_mm_s"]))),
            float(np.mean(np.abs(cols["cmd_pos_mm"] - cols["act_pos_mm"]))))


def _j(vel: float, pos: float, f_vel: float, f_pos: float) -> float:
    """The documented objective: the worse normalised error, the better one as tie-breaker."""
    rv, rp = vel / f_vel, pos / f_pos
    return max(rv, rp) + 1e-3 * min(rv, rp)


def test_score_is_the_window_metric_of_an_independent_run():
    sc = Scorer(RIGID_LIGHT, program="steps", window_s=WINDOW_S, settle_s=SETTLE_S, seed=1)
    for c in (Candidate(12, 100.0, 2.0, 70.0), Candidate(6, 0.0, 1.0, 30.0)):
        got = sc.score(sc.params_of(c))
        ref = _reference(RIGID_LIGHT, _raw_set(c.level, c.inertia_pct, c.pos_scale, c.vff_pct))
        assert not got.fault
        assert (got.mae_vel, got.mae_pos) == pytest.approx(ref, rel=1e-9)
    factory = sc.score(sc.factory)
    assert (factory.mae_vel, factory.mae_pos) == pytest.approx(_reference(RIGID_LIGHT, None))


def test_search_beats_or_equals_every_set_of_an_exhaustive_grid():
    """A rigid light plant on short moves: the lag v (1 - vff) / Kp dominates both errors, so the
    best sets run full velocity feed-forward; a small exhaustive grid, scored by the test's own
    runs, holds no set better than the search's best."""
    f_vel, f_pos = _reference(RIGID_LIGHT, None)
    grid = []
    for level in (8, 12, 16, 20):
        for inertia in (0.0, 100.0):
            for scale in (1.0, 2.0):
                for vff in (30.0, 100.0):
                    ref = _reference(RIGID_LIGHT, _raw_set(level, inertia, scale, vff))
                    if ref is not None:
                        grid.append((_j(ref[0], ref[1], f_vel, f_pos), vff))
    grid_best, grid_vff = min(grid)
    result = search(RIGID_LIGHT, program="steps", window_s=WINDOW_S, settle_s=SETTLE_S,
                    report_s=0, seed=1, budget=40)
    assert result.sets_scored <= 40
    assert not result.best.fault
    assert result.best_objective <= grid_best
    j = _j(result.best.mae_vel, result.best.mae_pos, f_vel, f_pos)
    assert j == pytest.approx(result.best_objective, rel=1e-9)
    assert grid_vff == 100.0 and result.best.params["vel_ff_pct"] >= 85.0


def test_a_set_that_faults_is_infeasible_and_never_the_best():
    sc = Scorer(HEAVY, program="steps", window_s=WINDOW_S, settle_s=SETTLE_S, seed=1)
    slow = sc.score(sc.params_of(Candidate(1, 0.0, 1.0, 30.0)))
    assert slow.fault and math.isinf(slow.mae_vel)
    assert _reference(HEAVY, _raw_set(1, 0.0, 1.0, 30.0)) is None        # faults there too
    space = Space(levels=(1,), inertia_pct=(0.0, 100.0, 3000.0), pos_scales=(1.0,),
                  vff_pct=(30.0,))
    result = search(HEAVY, program="steps", window_s=WINDOW_S, settle_s=SETTLE_S, report_s=0,
                    seed=1, budget=10, space=space)
    assert not result.best.fault
    faulted = [c for c, j in result.history if math.isinf(j)]
    assert Candidate(1, 0.0, 1.0, 30.0) in faulted
    assert result.best.candidate not in faulted
    js = dict(result.history)
    assert math.isfinite(js[Candidate(1, 3000.0, 1.0, 30.0)])     # the setting near the truth
    # every level-1 set is worse than the factory set (level 10), which stays the best
    assert result.best.params["stiffness"] == 10 and result.best.candidate is None


def test_search_is_deterministic():
    a = search(RIGID_LIGHT, program="steps", window_s=3.0, settle_s=SETTLE_S, report_s=3.0,
               seed=3, budget=8)
    b = search(RIGID_LIGHT, program="steps", window_s=3.0, settle_s=SETTLE_S, report_s=3.0,
               seed=3, budget=8)
    assert a.history == b.history and a.sets_scored == b.sets_scored == 8
    assert a.best.as_json() == b.best.as_json() and a.factory.as_json() == b.factory.as_json()


def test_bad_arguments_are_refused():
    with pytest.raises(OptimumError, match="program"):
        search(RIGID_LIGHT, program="zigzag")
    with pytest.raises(OptimumError, match="budget"):
        search(RIGID_LIGHT, budget=1)
    with pytest.raises(OptimumError, match="window"):
        search(RIGID_LIGHT, window_s=0.5)


def _cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "tools.cli", "optimum", *args],
                          capture_output=True, text=True, timeout=120, cwd=cwd)


def test_cli_json_schema_progress_and_text(tmp_path):
    plant_file = tmp_path / "rigid.toml"
    plant_file.write_text(RIGID_LIGHT.to_toml(), encoding="utf-8")
    common = ["--plant", str(plant_file), "--program", "steps", "--budget", "5",
              "--window-s", "3", "--report-s", "3"]
    proc = _cli(*common, "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert {"best", "factory", "sets_scored", "seconds"} <= set(doc)
    for part in ("best", "factory"):
        assert {"params", "mae_vel", "mae_pos"} <= set(doc[part])
        assert {"stiffness", "inertia_ratio_pct", "pos_gain1", "spd_gain1",
                "vel_ff_pct"} <= set(doc[part]["params"])
    assert doc["sets_scored"] == 5 and doc["seed"] == RIGID_LIGHT.disturbance.seed
    b, f = doc["best"], doc["factory"]
    assert _j(b["mae_vel"], b["mae_pos"], f["mae_vel"], f["mae_pos"]) <= 1.001 + 1e-12
    assert doc["factory"]["params"]["stiffness"] == 10
    text = _cli(*common, "--seed", "4")
    assert text.returncode == 0, text.stderr
    assert "optimum: 1/5 sets" in text.stderr and "optimum: 5/5 sets" in text.stderr
    assert "MAE_vel [mm/s]" in text.stdout and "seed 4" in text.stdout
    bad = _cli("--budget", "1")
    assert bad.returncode == 2 and "--budget" in bad.stderr and "Traceback" not in bad.stderr
    missing = _cli("--plant", str(tmp_path / "nope.toml"))
    assert missing.returncode == 2 and "no such plant file" in missing.stderr


def test_notch_at_the_measured_resonance_lets_the_level_rise():
    """drive_emulator/resonant_plant.toml: a 300 Hz mode the factory set (level 10) rings on.
    The search measures the ring by its fast look (not from the plant file), adds a notch
    there, and its best set (notch on, the highest level) beats every notch-off set, scored by
    the test's own runs."""
    plant = Plant.from_toml(ROOT / "drive_emulator/resonant_plant.toml")
    space = Space(levels=(6, 10, 14), inertia_pct=(100.0,), pos_scales=(1.0,), vff_pct=(30.0,))
    result = search(plant, program="steps", window_s=WINDOW_S, settle_s=SETTLE_S, report_s=0,
                    seed=1, budget=12, space=space)
    assert result.notch_measured_hz is not None
    assert 0.85 * 300.0 <= result.notch_measured_hz <= 1.15 * 300.0
    best = result.best
    assert best.candidate.notch_hz == result.notch_measured_hz
    assert best.params["notch1_hz"] == result.notch_measured_hz
    f_vel, f_pos = _reference(plant, None)
    for level in (6, 10, 14):
        vel, pos = _reference(plant, _raw_set(level, 100.0, 1.0, 30.0))
        assert result.best_objective < _j(vel, pos, f_vel, f_pos), level
