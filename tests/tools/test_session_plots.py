"""The plots an engineer wants from a session: velocity and following error against time
(before/after), threshold lines and the validation/guard marks per window (issue 14 item 22)."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_py.config import TunerConfig
from tools.session.plots import error_series, errors_figure, window_metrics_figure


def _cols(n: int, offset_vel: float, lag_mm: float) -> dict[str, np.ndarray]:
    cmd_vel = np.full(n, 400.0)
    cmd_pos = np.arange(n) * 40.0
    return {"seq": np.arange(n) + 100, "cmd_vel_mm_s": cmd_vel, "act_vel_mm_s": cmd_vel + offset_vel,
            "cmd_pos_mm": cmd_pos, "act_pos_mm": cmd_pos - lag_mm}


def test_error_series_is_time_from_the_first_record_velocity_error_and_following_error():
    t, ev, ef = error_series(_cols(5, -2.5, 7.0), period_s=0.1)
    assert t == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    assert ev == pytest.approx([-2.5] * 5)        # ActVel - CmdVel
    assert ef == pytest.approx([7.0] * 5)         # CmdPos - ActPos


def test_errors_figure_draws_both_errors_before_and_after_against_time():
    fig = errors_figure(_cols(50, -2.5, 7.0), _cols(50, -0.5, 3.0), "constant")
    vel_ax, fol_ax = fig.axes
    assert "time [s]" in fol_ax.get_xlabel()
    assert {l.get_label() for l in vel_ax.get_lines()} == {"before", "after"}
    by = {l.get_label(): l for l in fol_ax.get_lines()}
    assert by["after"].get_ydata() == pytest.approx([3.0] * 50)
    assert by["before"].get_xdata()[-1] == pytest.approx(4.9)


def test_window_metrics_figure_has_threshold_lines_and_guard_and_validation_marks():
    cfg = TunerConfig()
    windows = [
        {"mae_vel": 8.0, "mae_pos": 5.0, "zcr": 0.3, "inertia_ratio_pct": 100, "stiffness": 10,
         "guard_limit": None},
        {"mae_vel": 4.0, "mae_pos": 4.0, "zcr": 0.1, "inertia_ratio_pct": 90, "stiffness": 9,
         "guard_limit": 30.0},
        {"mae_vel": 9.0, "mae_pos": 6.0, "zcr": 0.2, "inertia_ratio_pct": 90, "stiffness": 11,
         "guard_limit": 5.5, "guard_fired": True},
    ]
    after = {"mae_vel": 3.5, "mae_pos": 3.9, "zcr": 0.05}
    fig = window_metrics_figure(windows, "constant", cfg, after)
    ax_vel, ax_pos, ax_zcr = fig.axes[:3]
    labels = {l.get_label(): l for l in ax_vel.get_lines()}
    assert labels["MAE_vel threshold"].get_ydata()[0] == pytest.approx(cfg.mae_vel_threshold)
    assert list(labels["guard limit"].get_ydata()[1:]) == pytest.approx([30.0, 5.5])
    assert labels["guard fired"].get_xdata()[0] == pytest.approx(3)
    assert labels["validation"].get_ydata()[0] == pytest.approx(3.5)
    pos = {l.get_label(): l for l in ax_pos.get_lines()}
    assert pos["MAE_pos threshold"].get_ydata()[0] == pytest.approx(cfg.mae_pos_threshold)
    zcr = {l.get_label(): l for l in ax_zcr.get_lines()}
    assert zcr["ZCR threshold"].get_ydata()[0] == pytest.approx(cfg.zcr_threshold)
    assert zcr["validation"].get_ydata()[0] == pytest.approx(0.05)
