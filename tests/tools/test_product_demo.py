"""The issue's demo thresholds for the product method (slow: two sessions over the virtual bus)."""

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("scenario", ["constant", "variable"])
def test_demo_product_meets_the_issue_thresholds(scenario, tmp_path):
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "demo", "--json", "--scenario",
                           scenario, "--out", str(tmp_path)], capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    s = json.loads(proc.stdout)["scenarios"][0]
    b, a = s["before"], s["after"]
    assert s["method"] == "product" and s["status"] == "converged"
    assert a["mae_vel"] <= 0.25 * b["mae_vel"]
    assert a["mae_pos"] <= 0.5 * b["mae_pos"]
    true = s["true_inertia_ratio_pct"]
    assert abs(s["inertia_estimate_pct"] - true) <= 0.10 * true
    assert 0 < s["drive_time_s"] <= 600.0          # reported; the aim is under 300 s
