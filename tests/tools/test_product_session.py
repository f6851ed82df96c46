"""The product method's session over SimLink (tools/session/loop.py, method "product"): short
sessions per plant in the unit stage (a window limit, then the validation window), whole ones in
the slow stage: both errors down, never a fault, the rules recorded in decisions.jsonl."""

import json

import pytest

from tools.emulated.evaluate import plant_with, run_sim_session

PLANTS = [(90.0, None), (50.0, 80.0)]


@pytest.mark.parametrize("ratio_pct, resonance_hz", PLANTS)
def test_short_product_session_validates_its_best_set_at_the_window_limit(
        ratio_pct, resonance_hz, tmp_path):
    res = run_sim_session(plant_with(ratio_pct, resonance_hz), "constant", max_windows=5,
                          method="product", out_dir=tmp_path / "s")
    # the best set of five windows, validated; worse than the start set -> the start set back
    assert res["method"] == "product" and res["status"] in ("max_windows", "restored_start")
    assert not res["product"].get("faults")
    assert res["product"]["rules"]["window_limit"] == 1
    lines = [json.loads(x) for x in (tmp_path / "s" / "decisions.jsonl").read_text().splitlines()]
    assert [e["phase"] for e in lines][:2] == ["SAFE_START", "INERTIA"]
    assert lines[-1]["phase"] == "VALIDATE"
    noise = res["product"]["noise"]
    before, after = res["before"], res["after"]
    worse = (after["mae_vel"] > before["mae_vel"] + noise["mae_vel_mm_s"]
             or after["mae_pos"] > before["mae_pos"] + noise["mae_pos_mm"])
    assert worse == (res["status"] == "restored_start")
    if worse:
        assert res["params_after"] == res["params_before"]
    assert res["product"]["samples_skipped"] > 0 and res["drive_time_s"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("ratio_pct, resonance_hz", PLANTS)
def test_product_session_lowers_both_errors_without_a_fault(ratio_pct, resonance_hz, tmp_path):
    plant = plant_with(ratio_pct, resonance_hz)
    res = run_sim_session(plant, "constant", method="product", out_dir=tmp_path / "s")
    assert res["method"] == "product" and res["status"] == "converged"
    assert not res["product"].get("faults")
    before, after = res["before"], res["after"]
    # never worse beyond the measured noise, and at least one error clearly down
    noise = res["product"]["noise"]
    assert after["mae_vel"] <= before["mae_vel"] + noise["mae_vel_mm_s"]
    assert after["mae_pos"] <= before["mae_pos"] + noise["mae_pos_mm"]
    assert min(after["mae_vel"] / before["mae_vel"], after["mae_pos"] / before["mae_pos"]) < 0.7
    # the estimate against the emulator's truth (total inertia 100 + J within 10 %)
    est = res["inertia_estimate_pct"]
    assert abs((100 + est) / (100 + ratio_pct) - 1) < 0.10
    lines = [json.loads(x) for x in (tmp_path / "s" / "decisions.jsonl").read_text().splitlines()]
    assert {e["rule"] for e in lines} <= set(res["product"]["rules"])
    assert {"inertia_settled", "noise_repeat", "level_up", "validate"} <= set(
        res["product"]["rules"])
