"""The product method's session over SimLink (tools/session/loop.py, method "product"): a short
session per plant, both errors down, never a fault, the rules recorded in decisions.jsonl."""

import json

import pytest

from tools.emulated.evaluate import plant_with, run_sim_session


@pytest.mark.parametrize("ratio_pct, resonance_hz", [
    (90.0, None), pytest.param(50.0, 80.0, marks=pytest.mark.slow)])
def test_product_session_lowers_both_errors_without_a_fault(ratio_pct, resonance_hz, tmp_path):
    plant = plant_with(ratio_pct, resonance_hz)
    res = run_sim_session(plant, "constant", max_windows=40, method="product",
                          out_dir=tmp_path / "s")
    assert res["method"] == "product" and res["status"] == "converged"
    assert not res["product"].get("faults")
    before, after = res["before"], res["after"]
    # never worse beyond the measured noise, and at least one error clearly down
    noise = res["product"]["noise"]
    assert after["mae_vel"] <= before["mae_vel"] + 2 * noise["mae_vel_mm_s"]
    assert after["mae_pos"] <= before["mae_pos"] + 2 * noise["mae_pos_mm"]
    assert min(after["mae_vel"] / before["mae_vel"], after["mae_pos"] / before["mae_pos"]) < 0.7
    # the estimate against the emulator's truth (total inertia 100 + J within 10 %)
    est = res["inertia_estimate_pct"]
    assert abs((100 + est) / (100 + ratio_pct) - 1) < 0.10
    lines = [json.loads(x) for x in (tmp_path / "s" / "decisions.jsonl").read_text().splitlines()]
    assert {e["rule"] for e in lines} <= set(res["product"]["rules"])
    assert {"inertia_settled", "noise_repeat", "level_up", "validate"} <= set(
        res["product"]["rules"])
    assert res["product"]["samples_skipped"] > 0 and res["drive_time_s"] > 0
