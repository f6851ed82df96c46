"""`servotune demo --scenario scara`: the issue's thresholds on the default plant and seed."""

from __future__ import annotations

import json

import pytest

from tools.cli import main

METRICS = {"tracking_rms_deg", "tracking_max_deg", "residual_pp_deg", "residual_decay_ms"}


@pytest.mark.slow
def test_demo_scara_json_meets_the_thresholds(tmp_path, capsys):
    """Default SCARA plant and seed: residual vibration -70 % p-p and tracking RMS -50 % against
    the PD servo alone on both joints, the identifiable phi's within 10 % of the emulator's
    truth; the JSON keys as scripts read them; the plots and scara.json written."""
    rc = main(["demo", "--scenario", "scara", "--json", "--out", str(tmp_path)])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 0, doc.get("failures")
    assert [j["joint"] for j in doc["joints"]] == [1, 2]
    for j in doc["joints"]:
        assert set(j["pd"]) == METRICS and set(j["adaptive"]) == METRICS
        pd, ad = j["pd"], j["adaptive"]
        assert ad["residual_pp_deg"] <= 0.3 * pd["residual_pp_deg"]
        assert ad["tracking_rms_deg"] <= 0.5 * pd["tracking_rms_deg"]
        assert pd["tracking_rms_deg"] > 0.1          # the PD servo alone does lag
    assert len(doc["phi"]) == 14
    identifiable = [p for p in doc["phi"] if p["identifiable"]]
    assert len(identifiable) >= 7
    for p in doc["phi"]:
        assert {"name", "estimate", "true", "identifiable"} <= set(p)
        if p["identifiable"]:
            assert abs(p["estimate"] / p["true"] - 1) <= 0.10, p
    assert doc["seconds"] > 0
    for name in ("scara_pd.png", "scara_adaptive.png", "scara.json"):
        assert (tmp_path / "scara" / name).stat().st_size > 0
