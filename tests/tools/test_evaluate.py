"""`servotune evaluate` (tools.emulated.evaluation): the session and the optimum on a family.

Unit: a small seeded sample (3 plants, short windows and budget) through the CLI; the summary
counts are recomputed here from the rows' figures by the definitions of docs/tuner.md.
Slow: the issue's Done-when thresholds on 30 plants of seed 2027.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tools.emulated.evaluation import evaluate_family, inertia_within, split_half_noise
from tools.emulated.family import plant_family

ROOT = Path(__file__).resolve().parents[2]
PLANT_KEYS = {"name", "before", "after", "optimum", "inertia_estimate_pct",
              "true_inertia_ratio_pct", "fault", "drive_time_s"}
SUMMARY_KEYS = {"n", "faults", "worse", "improved_30pct", "inertia_within_10pct",
                "within_optimum"}


def _recount(plants: list[dict]) -> dict:
    """The summary from the rows' figures, by the definitions (not from the rows' flags)."""
    c = dict.fromkeys(SUMMARY_KEYS, 0)
    c["n"] = len(plants)
    for p in plants:
        b, a, o = p["before"], p["after"], p["optimum"]
        c["faults"] += p["fault"]
        have = a["mae_vel"] is not None and b["mae_vel"] is not None
        nv, npos = p["noise"]["mae_vel"], p["noise"]["mae_pos"]
        if have:
            c["worse"] += (a["mae_vel"] - b["mae_vel"] > nv) or (a["mae_pos"] - b["mae_pos"] > npos)
            c["improved_30pct"] += (a["mae_vel"] / b["mae_vel"] <= 0.7
                                    or a["mae_pos"] / b["mae_pos"] <= 0.7)
            c["within_optimum"] += (o["mae_vel"] is not None and a["mae_vel"] / o["mae_vel"] <= 1.3
                                    and a["mae_pos"] / o["mae_pos"] <= 1.5)
        else:
            c["worse"] += p["fault"]
        est, true = p["inertia_estimate_pct"], p["true_inertia_ratio_pct"]
        if est is not None:
            c["inertia_within_10pct"] += (abs(est - true) <= 10.0 if true == 0
                                          else abs(est - true) <= 0.1 * true)
    return c


def test_evaluate_json_keys_and_summary_recounted():
    proc = subprocess.run(
        [sys.executable, "-m", "tools.cli", "evaluate", "--plants", "3", "--seed", "5",
         "--max-windows", "2", "--window", "200", "--budget", "3", "--window-s", "5",
         "--report-s", "5", "--json"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert len(doc["plants"]) == 3 and SUMMARY_KEYS <= set(doc["summary"])
    names = [n for n, _ in plant_family(3, 5)]
    for p, name, (_, plant) in zip(doc["plants"], names, plant_family(3, 5)):
        assert PLANT_KEYS <= set(p)
        assert p["name"] == name
        assert p["true_inertia_ratio_pct"] == plant.load.inertia_ratio_pct
        for part in ("before", "after", "optimum"):
            assert set(p[part]) == {"mae_vel", "mae_pos"}
        assert isinstance(p["fault"], bool) and p["drive_time_s"] >= 0
    recount = _recount(doc["plants"])
    assert {k: doc["summary"][k] for k in SUMMARY_KEYS} == recount


def test_progress_and_table_on_one_plant():
    proc = subprocess.run(
        [sys.executable, "-m", "tools.cli", "evaluate", "--plants", "1", "--seed", "3",
         "--max-windows", "1", "--window", "100", "--budget", "2", "--window-s", "3",
         "--report-s", "3"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert "evaluate: 1/1 plants" in proc.stderr
    assert "| s3-00 (default plant)" in proc.stdout and "plants 1: faults" in proc.stdout
    bad = subprocess.run([sys.executable, "-m", "tools.cli", "evaluate", "--plants", "0"],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert bad.returncode == 2 and "--plants" in bad.stderr and "Traceback" not in bad.stderr


def test_inertia_rule_and_split_half_noise_by_hand():
    assert inertia_within(98.9, 90.0) and inertia_within(81.1, 90.0)
    assert not inertia_within(99.1, 90.0) and not inertia_within(80.9, 90.0)
    assert inertia_within(9.5, 0.0) and not inertia_within(10.5, 0.0)
    assert not inertia_within(None, 50.0)
    n = 40
    cmd = np.full(n, 400.0)
    act = np.concatenate([np.full(20, 399.0), np.full(20, 397.0)])       # |e| 1 then 3 mm/s
    pos = np.zeros(n)
    cols = {"seq": np.arange(n), "cmd_vel_mm_s": cmd, "act_vel_mm_s": act, "cmd_pos_mm": pos,
            "act_pos_mm": pos - np.r_[np.full(20, 0.5), np.full(20, 0.25)]}
    vel, p = split_half_noise(cols)
    assert vel == pytest.approx(2.0) and p == pytest.approx(0.25)


@pytest.mark.acceptance
def test_the_issue_13_thresholds_on_30_held_out_plants():
    """Issue 13's Done-when on 30 plants of seed 2027, a seed no rule was designed on (rules are
    tuned on seed 1 only): 0 faults, 0 worse beyond the noise, improved_30pct >= 90 %,
    inertia_within_10pct >= 90 %, within_optimum >= 80 %.

    Issue 13 is open: on the design seed 1 the product method measured 2 faults, 0 worse,
    28/30 improved, inertia within 10 % on 12/30, within the optimum on 14/30 (docs/tuner.md),
    so this check is in the acceptance stage (`make acceptance`), outside `make test`; it moves
    to the slow stage, unchanged, when the issue is resolved. Never weaken it."""
    res = evaluate_family(30, 2027, workers=2)
    s, n = res["summary"], 30
    assert s["n"] == n
    worst = sorted(res["plants"], key=lambda r: -(r["ratio_after_optimum"]["mae_vel"] or 1e9))
    detail = "\n".join(f"{r['name']}: {r['after']} vs {r['optimum']}, fault {r['fault']}"
                       for r in worst[:5])
    assert s["faults"] == 0, detail
    assert s["worse"] == 0, detail
    assert s["improved_30pct"] >= 0.9 * n, detail
    assert s["inertia_within_10pct"] >= 0.9 * n, detail
    assert s["within_optimum"] >= 0.8 * n, detail


def test_demo_json_reports_inertia_estimate_and_drive_time(tmp_path, capsys):
    from tools.cli import main

    code = main(["demo", "--scenario", "constant", "--window", "50", "--max-windows", "1",
                 "--json", "--out", str(tmp_path / "demo")])
    assert code == 0
    [s] = json.loads(capsys.readouterr().out)["scenarios"]
    assert "inertia_estimate_pct" in s and s["inertia_estimate_pct"] is not None
    # one 50-record window (5 s) and the validation window at least, in whole polls
    assert 10.0 <= s["drive_time_s"] <= 120.0


def test_method_is_passed_to_the_session_where_it_has_one():
    import dataclasses

    from tools.emulated.evaluation import _session_options
    from tools.session.loop import SessionOptions

    if "method" in {f.name for f in dataclasses.fields(SessionOptions)}:
        assert _session_options("constant", "paper", None).method == "paper"
        assert _session_options("constant", None, None).method == SessionOptions().method
    else:
        with pytest.raises(ValueError, match="--method"):
            _session_options("constant", "paper", None)
    opts = _session_options("variable", None, 3, 200)
    assert (opts.program, opts.max_windows, opts.window) == ("variable", 3, 200)
