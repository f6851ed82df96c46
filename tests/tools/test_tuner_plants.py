"""The tuner with the emulated drive's [tuner] overrides, on plants of the calibration grid
(tools.emulated.tuneprobe: the session's loop without a bus): it must improve MAE_vel on the factory
set, never make a window worse than the factory set's, never fault, finish converged, and
estimate the inertia ratio within 15 % (issue 5). About 25 s on this machine."""

import math

import pytest

from firmware_py.config import TunerConfig
from firmware_py.params import TunerParams
from tools.profiles.profile import DriveProfile
from tools.emulated.tuneprobe import plant_with, simulate_session

OVERRIDES = DriveProfile.default().tuner

# (true inertia ratio %, resonance Hz, test-run program)
PLANTS = [(90, 175, 1), (90, 175, 2), (50, 175, 1), (300, 400, 1), (1000, 175, 1)]


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("ratio, resonance, program", PLANTS)
def test_tuner_improves_converges_and_estimates_inertia_within_15_percent(ratio, resonance,
                                                                          program):
    res = simulate_session(plant_with(ratio, resonance), program, OVERRIDES, max_windows=12)
    assert not res["faulted"] and res["error_id"] == "NONE"
    assert res["converged"]
    # improvement: at least 20 % lower MAE_vel than the factory set, on a fresh window
    assert res["after_mae_vel"] < 0.8 * res["before_mae_vel"]
    # never destabilised by the tuner: no window worse than the factory set's
    assert res["worst_mae_vel"] <= res["before_mae_vel"] * (1.0 + 1e-9)
    assert math.isfinite(res["after_mae_vel"]) and res["after_zcr"] <= 0.10
    assert abs(res["inertia_ratio_pct"] / ratio - 1.0) <= 0.15
    final = TunerParams.from_dict(res["params_after"])
    assert TunerConfig().limits.violations(final) == []


def test_emulated_drive_overrides_are_valid_tuner_config_fields():
    cfg = TunerConfig(**OVERRIDES)
    assert cfg.inertia_settle_tol > 0.0 and cfg.inertia_first and cfg.osc_level_ceiling
