"""`servotune demo --scenario identify` and `servotune validate`: the whole Zhao et al. (2015) flow over
CANopen on the emulated zhao drive, as a user runs it."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from drive_emulator.plant import Plant
from tools.cli import main


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    proc = subprocess.run(
        [sys.executable, "-m", "tools.cli", "demo", "--scenario", "identify", "--json",
         "--out", str(out)], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout), out / "identify"


def test_demo_identify_json_has_the_documented_keys(demo):
    doc, _ = demo
    for key in ("fit.max_amp_err_db", "fit.max_phase_err_deg", "gains.kp", "gains.kd",
                "gains.kaff"):
        assert isinstance(doc[key], float) and math.isfinite(doc[key]), key
    assert doc["fit"]["max_amp_err_db"] == doc["fit.max_amp_err_db"]
    assert doc["gains"]["kp"] == doc["gains.kp"]
    names = [c["name"] for c in doc["comparison"]]
    assert names == ["fibonacci", "ziegler_nichols", "heuristic"]
    for c in doc["comparison"]:
        assert {"name", "settling_ms", "overshoot_pct", "tracking_mse"} <= set(c)


def test_demo_identify_fit_is_within_the_papers_bounds(demo):
    doc, _ = demo
    assert doc["fit.max_amp_err_db"] < 0.5
    assert doc["fit.max_phase_err_deg"] < 6.0


def test_tuned_set_settles_and_beats_the_baselines_where_they_keep_its_margins(demo):
    doc, _ = demo
    by = {c["name"]: c for c in doc["comparison"]}
    fib, zn, heur = by["fibonacci"], by["ziegler_nichols"], by["heuristic"]
    assert doc["unsettled"] == []
    assert fib["settling_ms"] < zn["settling_ms"]
    assert fib["overshoot_pct"] < zn["overshoot_pct"]
    assert doc["reduction_vs_zn_pct"]["settling_ms"] > 0
    # on tracking only against the baseline that keeps the margins too (ZN does not: with
    # about twice the Kp it follows closer, error about v / Kp, on less than 6 dB)
    assert doc["margins"]["sets"]["heuristic"]["meets"]
    assert not doc["margins"]["sets"]["ziegler_nichols"]["meets"]
    assert fib["tracking_mse"] < heur["tracking_mse"]


def test_demo_identify_writes_every_file_it_names(demo):
    doc, folder = demo
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["bode.png", "comparison.json", "gains.json", "model.json",
                     "step_responses.png", "tuning_rounds.png"]
    for f in doc["files"]:
        assert f.endswith(tuple(names))
    assert json.loads((folder / "comparison.json").read_text())["comparison"] == doc["comparison"]


def test_validate_command_runs_the_sets_it_is_given_and_writes_the_comparison(
        demo, tmp_path, capsys, emulated_drive):
    _, folder = demo
    (tmp_path / "gains.json").write_text((folder / "gains.json").read_text())
    plant = Plant.from_dict({"model": {"kind": "zhao"}, "zhao": {"load_inertia_kgm2": 1.5e-3}})
    drive = emulated_drive("validate-cli", node_id=2, plant=plant, timing="sync")
    rc = main(["validate", "-i", "virtual", "-c", drive.channel, "-n", "2", "--lockstep",
               "--gains", str(tmp_path / "gains.json"), "--sets", "fibonacci,heuristic",
               "--json", "-q"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert [c["name"] for c in doc["comparison"]] == ["fibonacci", "heuristic"]
    assert (tmp_path / "step_responses.png").stat().st_size > 1000
    assert doc["reduction_vs_zn_pct"] == {}


def test_validate_command_refuses_an_unknown_set_naming_the_known_ones(demo, tmp_path, capsys):
    _, folder = demo
    rc = main(["validate", "-i", "virtual", "-c", "unused", "--gains",
               str(folder / "gains.json"), "--sets", "fibonacci,pid"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "fibonacci, ziegler_nichols, heuristic" in err


def test_validate_command_refuses_a_model_file_given_as_gains(demo, capsys):
    _, folder = demo
    assert main(["validate", "-i", "virtual", "-c", "unused", "--gains",
                 str(folder / "model.json")]) == 2
    assert "not a gains file" in capsys.readouterr().err


def test_validate_command_fails_naming_a_set_that_does_not_settle(tmp_path, capsys,
                                                                   emulated_drive):
    from drive_emulator.zhao import ZhaoParams, transfer_function
    from tools.model.simulate import PlantModel
    from tools.model.zn import ultimate_gain

    # P only at the ultimate gain of the bare drive's own model: a closed-loop pole on the
    # unit circle, so the step response oscillates without decaying (it never settles)
    num, den = transfer_function(ZhaoParams())
    ku = ultimate_gain(PlantModel(tuple(num / den[0]), tuple(den / den[0]), 1e-3), 0.001).ku_per_s
    doc = {"kind": "servotune.gains",
           "sets": {"fibonacci": {"kp_per_s": ku, "kd": 0.0, "kaff_s": 0.0},
                    "heuristic": {"kp_per_s": 20.0, "kd": 0.0, "kaff_s": 0.0}},
           "tuning": {"period_s": 0.001,
                      "trajectories": [{"name": "adept_0deg", "weight": 0.5},
                                       {"name": "adept_30deg", "weight": 0.5}]}}
    (tmp_path / "gains.json").write_text(json.dumps(doc))
    plant = Plant.from_dict({"model": {"kind": "zhao"}, "zhao": {"load_inertia_kgm2": 0.0}})
    drive = emulated_drive("validate-cli", node_id=2, plant=plant, timing="sync")
    rc = main(["validate", "-i", "virtual", "-c", drive.channel, "-n", "2", "--lockstep",
               "--gains", str(tmp_path / "gains.json"), "--sets", "fibonacci,heuristic", "-q"])
    assert rc == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1
    assert "fibonacci" in err[0] and "did not settle" in err[0] and "heuristic" not in err[0]
    saved = json.loads((tmp_path / "comparison.json").read_text())
    assert saved["unsettled"] == ["fibonacci"]
    assert math.isinf({c["name"]: c for c in saved["comparison"]}["fibonacci"]["settling_ms"])


def test_demo_identify_on_the_cascade_plant_never_passes_a_set_that_does_not_settle(tmp_path):
    # the default plant is not the zhao structure the model assumes; whatever the recommendation
    # does there, the demo may end with exit 0 only if every set it validated settled
    proc = subprocess.run(
        [sys.executable, "-m", "tools.cli", "demo", "--scenario", "identify", "--plant",
         "drive_emulator/default_plant.toml", "--json", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=240)
    assert proc.stdout, proc.stderr
    doc = json.loads(proc.stdout)
    unsettled = [c["name"] for c in doc["comparison"] if not math.isfinite(c["settling_ms"])]
    assert (proc.returncode == 0) == (not unsettled), proc.stderr
    assert doc["unsettled"] == unsettled
    if unsettled:
        assert proc.returncode == 1
        last = proc.stderr.strip().splitlines()[-1]
        assert "did not settle" in last and all(f"set {n} " in last for n in unsettled)
    assert doc["margins"]["sets"]["fibonacci"]["meets"]
