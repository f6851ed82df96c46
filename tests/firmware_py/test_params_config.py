"""TunerParams, ParamLimits and TunerConfig: defaults are the paper's, validation names fields."""

import math

import pytest

from firmware_py.config import TunerConfig
from firmware_py.errors import ConfigError
from firmware_py.params import ParamLimits, TunerParams


def test_params_defaults_are_paper_table2_factory_set():
    p = TunerParams()
    # Table 2 of Karakaya et al.; torque filters "5" read in 0.1 ms units
    assert (p.inertia_ratio_pct, p.pos_gain1, p.spd_gain1, p.spd_int1, p.trq_filt1) == (
        100.0, 50.0, 75.0, 50.0, 0.5)
    assert (p.pos_gain2, p.spd_gain2, p.spd_int2, p.trq_filt2, p.pos_cmd_filter) == (
        30.0, 50.0, 50.0, 0.5, 0.0)
    assert p.stiffness == 10


def test_params_copy_from_copies_every_field_and_dict_round_trips():
    a = TunerParams(inertia_ratio_pct=90, pos_gain1=40, spd_gain1=60, spd_int1=69, trq_filt1=0.8,
                    pos_gain2=27, spd_gain2=45, spd_int2=61, trq_filt2=0.7, pos_cmd_filter=1,
                    stiffness=8)
    b = TunerParams()
    b.copy_from(a)
    assert b == a and b.equals(a)
    assert TunerParams.from_dict(a.as_dict()) == a
    b.stiffness = 9
    assert not b.equals(a)


def test_params_notch_fields_default_off_and_copy_compare_and_round_trip_field_by_field():
    p = TunerParams()
    assert (p.notch1_hz, p.notch2_hz) == (5000.0, 5000.0)        # MINAS: 5000 Hz = off
    values = dict(notch1_hz=310.0, notch1_width=0.4, notch1_depth=5.0,
                  notch2_hz=720.0, notch2_width=2.0, notch2_depth=50.0)
    a = TunerParams(**values)
    for name, value in values.items():     # each field on its own: copy_from and equals see it
        b = TunerParams()
        assert b.equals(TunerParams())
        setattr(b, name, value)
        assert not b.equals(TunerParams()), name
        c = TunerParams()
        c.copy_from(b)
        assert c.equals(b) and getattr(c, name) == value, name
    assert TunerParams.from_dict(a.as_dict()) == a


def test_params_from_dict_unknown_key_raises_config_error():
    with pytest.raises(ConfigError, match="spd_gain3"):
        TunerParams.from_dict({"spd_gain3": 1.0})


def test_limits_defaults_are_drive_dictionary_limits_and_flag_violations():
    lim = ParamLimits()
    assert (lim.spd_gain_min, lim.spd_gain_max, lim.trq_filt_max, lim.stiffness_max) == (
        1.0, 3276.7, 25.0, 20)
    assert lim.violations(TunerParams()) == []
    bad = TunerParams(pos_gain1=0.5, trq_filt2=math.nan, stiffness=21)
    assert sorted(lim.violations(bad)) == ["pos_gain1", "stiffness", "trq_filt2"]


def test_limits_min_above_max_raises_naming_field():
    with pytest.raises(ConfigError, match="pos_gain"):
        ParamLimits(pos_gain_min=10.0, pos_gain_max=5.0)


def test_limits_zero_gain_minimum_raises():
    # eqs. 10-11 divide by the old gains 1, so a gain must never be allowed to reach 0
    with pytest.raises(ConfigError, match="spd_gain_min"):
        ParamLimits(spd_gain_min=0.0)


def test_config_defaults_are_paper_values():
    c = TunerConfig()
    assert (c.dt_s, c.window_n, c.hop) == (0.1, 1000, 1000)
    assert (c.zcr_threshold, c.mae_vel_threshold, c.mae_pos_threshold) == (0.10, 5.0, 2.0)
    assert (c.inertia_factor_min, c.inertia_factor_max) == (0.5, 1.5)
    assert (c.osc_g_min, c.osc_g_slope, c.osc_i_max, c.osc_i_slope) == (0.80, 1.0, 1.30, 2.0)
    assert (c.trk_g_max, c.trk_g_slope, c.trk_i_min, c.trk_i_slope) == (1.30, 0.02, 0.70, 0.02)
    assert (c.sigma_trq_limit_pct, c.acc_limit_mm_s2, c.spd_int2_ratio) == (3.0, 50.0, 1.5)
    assert (c.osc_level_step, c.trk_level_step, c.trq_filt_max_steps) == (2, 2, 2)
    assert c.zcr_deadband == 0.0 and c.strategy == "table"


@pytest.mark.parametrize("kwargs, field", [
    (dict(dt_s=0.0), "dt_s"),
    (dict(window_n=2), "window_n"),
    (dict(hop=0), "hop"),
    (dict(window_n=10, hop=11), "hop"),
    (dict(strategy="fuzzy"), "strategy"),
    (dict(zcr_deadband=-1.0), "zcr_deadband"),
    (dict(moving_average_n=0), "moving_average_n"),
    (dict(lowpass_tau_s=-0.1), "lowpass_tau_s"),
    (dict(high_acc_percentile=100.0), "high_acc_percentile"),
    (dict(min_high_count=0), "min_high_count"),
    (dict(osc_g_min=1.5), "osc_g_min"),
    (dict(trk_i_min=0.0), "trk_i_min"),
    (dict(acc_limit_mm_s2=math.inf), "acc_limit_mm_s2"),
    (dict(hold_to_converge=0), "hold_to_converge"),
])
def test_config_invalid_value_raises_value_error_naming_field(kwargs, field):
    with pytest.raises(ValueError, match=f"TunerConfig.{field} "):
        TunerConfig(**kwargs)


def test_config_lowpass_alpha_from_time_constant():
    # tau = dt gives alpha = dt / (2 dt) = 0.5
    assert TunerConfig(lowpass_tau_s=0.1).lowpass_alpha == pytest.approx(0.5)
    assert TunerConfig().lowpass_alpha == 1.0
    assert TunerConfig(apply_timeout_s=2.0).apply_timeout_cycles == 20
