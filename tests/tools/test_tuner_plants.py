"""The shipped tuning session (tools.session.loop.TuningSession, guard and validation included)
with the emulated drive's [tuner] overrides, on plants of the calibration grid, over SimLink
(tools.emulated.evaluate: the emulated axis in this process, no bus). It must improve MAE_vel on
the factory set, never measure a window worse than the factory set's, never fault, and estimate
the inertia ratio within 15 % (issue 5); and end as the grid of docs/tuner.md says: converged,
or - on the 1000 % / 175 Hz plant - stopped by the guard on the best window's set (the tuner's
last window, at R1 with the right inertia, measured 3.95 mm/s against 1.56 at R4 / 150 %).
About 20 s on this machine (the probe it replaced: 16 s)."""

import pytest

from firmware_py.config import TunerConfig
from firmware_py.params import TunerParams
from tools.emulated.evaluate import plant_with, run_sim_session, worst_mae_vel
from tools.profiles.profile import DriveProfile

# The paper's method with the calibration flags the emulated drive's profile carried until
# issue 13 (now --tuner fields only; the profile's [tuner] holds the drive's facts)
CALIBRATION_FLAGS = dict(mae_pos_threshold=1000.0, inertia_settle_tol=0.05, inertia_first=True,
                         osc_inertia_update=False, severe_mae_vel_mm_s=50.0,
                         inertia_keeps_torque_gain=True, torque_gain_level_slack=0.5,
                         osc_level_ceiling=True)
OVERRIDES = {**DriveProfile.default().tuner, **CALIBRATION_FLAGS}

# (true inertia ratio %, resonance Hz, test-run program, how the session ends)
PLANTS = [(90, 175, "constant", "converged"), (90, 175, "variable", "converged"),
          (50, 175, "constant", "converged"), (300, 400, "constant", "converged"),
          (1000, 175, "constant", "guard")]


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("ratio, resonance, program, status", PLANTS)
def test_session_improves_never_worsens_and_estimates_inertia_within_15_percent(
        ratio, resonance, program, status):
    res = run_sim_session(plant_with(ratio, resonance), program, OVERRIDES, max_windows=12,
                          method="paper")
    assert res["status"] == status, res["error"]
    factory = res["decisions"][0]
    assert factory["param_set"] == 0           # the first window ran on the factory set
    # improvement: at least 20 % lower MAE_vel than the factory set, on a fresh window
    assert res["after"]["mae_vel"] < 0.8 * res["before"]["mae_vel"]
    # never destabilised by the tuner: no window worse than the factory set's
    assert worst_mae_vel(res) <= factory["score"] * (1.0 + 1e-9)
    assert res["after"]["zcr"] <= 0.10
    assert abs(res["inertia_estimate_pct"] / ratio - 1.0) <= 0.15
    left = TunerParams.from_dict(res["params_after"])
    assert TunerConfig().limits.violations(left) == []
    if status == "converged":
        # the set left on the drive carries the estimate
        assert abs(res["params_after"]["inertia_ratio_pct"] / ratio - 1.0) <= 0.15
    else:
        # the guard put back the set of the best window measured
        best = min(res["decisions"], key=lambda d: d["score"])
        assert res["params_after"] == best["params"]


def test_emulated_drive_overrides_are_valid_tuner_config_fields():
    cfg = TunerConfig(**OVERRIDES)
    assert cfg.inertia_settle_tol > 0.0 and cfg.inertia_first and cfg.osc_level_ceiling


def test_the_profile_holds_facts_of_the_drive_and_no_calibration_flags():
    tuner = DriveProfile.default().tuner
    assert not set(tuner) & set(CALIBRATION_FLAGS)
    TunerConfig(**tuner)
