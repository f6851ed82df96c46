"""The decision rules (eqs. 6-18, sections 3.5-3.6, 4.3) on hand-made metrics, with
expected values worked out by hand against a hand-made table, plus property tests."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.config import TunerConfig
from firmware_py.decide import Regime, decide
from firmware_py.errors import TunerError
from firmware_py.metrics import WindowMetrics
from firmware_py.params import ParamLimits, TunerParams
from firmware_py.tables import TRQ_FILT, StiffnessTable

# hand-made table: pos = 5 R, spd = 10 R, int = 200 - 9 R, trq = 2.1 - 0.1 R
ROWS = [(r, 5.0 * r, 10.0 * r, 200.0 - 9.0 * r, round(2.1 - 0.1 * r, 2)) for r in range(1, 21)]
T = StiffnessTable(ROWS, "hand-made")
CFG = TunerConfig()
PROP = TunerConfig(strategy="proportional")


def M(**kw) -> WindowMetrics:
    """A quiet window (hold) with fields overridden."""
    base = dict(mae_vel=1.0, mae_pos=0.5, torque_factor=math.nan, high_count=0, zcr=0.05,
                sigma_trq=1.0, sigma_vel=1.0, max_abs_acc=10.0, asymmetry=0.0, finite=True)
    base.update(kw)
    return WindowMetrics(**base)


def D(m, p=None, cfg=CFG, table=T):
    return decide(m, p or TunerParams(), cfg, table)


def test_quiet_window_holds_and_changes_nothing():
    d = D(M())
    assert d.regime == Regime.HOLD
    assert (d.g_factor, d.i_factor, d.inertia_factor) == (1.0, 1.0, 1.0)
    assert d.params_after == TunerParams() and not d.changed
    assert d.rules_fired == ("eq5_undefined",)
    assert "changed: nothing" in d.explain()


def test_non_finite_window_holds_with_error_id_and_no_change():
    d = D(M(finite=False, zcr=0.9, mae_vel=100.0, torque_factor=1.4, sigma_trq=9.0,
            max_abs_acc=1e4))
    assert d.regime == Regime.ERROR
    assert d.error_id == TunerError.NONFINITE_WINDOW
    assert d.params_after == d.params_before == TunerParams()
    assert d.rules_fired == ("s36_nonfinite",)


@pytest.mark.parametrize("tf, inertia", [(1.3, 130.0), (1.5, 150.0), (2.0, 150.0),
                                         (0.5, 50.0), (0.2, 50.0), (0.9, 90.0)])
def test_eq6_inertia_bounded_update(tf, inertia):
    d = D(M(torque_factor=tf, high_count=50))
    assert d.params_after.inertia_ratio_pct == pytest.approx(inertia)
    assert "eq6_inertia" in d.rules_fired


@pytest.mark.parametrize("asym, tf, inertia", [
    (0.05, math.nan, 100.0),   # exactly at threshold: no boost
    (0.10, math.nan, 110.0),   # (0.10 - 0.05) * 2 = +10 %
    (0.50, math.nan, 120.0),   # boost capped at +20 %
    (0.50, 1.4, 150.0),        # 1.4 * 1.2 = 1.68, clamped to the eq. 6 bound 1.5
])
def test_asymmetry_scales_inertia_up_by_at_most_20_percent(asym, tf, inertia):
    d = D(M(asymmetry=asym, torque_factor=tf))
    assert d.params_after.inertia_ratio_pct == pytest.approx(inertia)
    assert ("s43_asymmetry" in d.rules_fired) == (asym > 0.05)


def test_eq7_zcr_exactly_at_threshold_is_not_oscillation():
    assert D(M(zcr=0.10)).regime == Regime.HOLD


def test_eq7_oscillation_lowers_level_by_two_and_maps_table():
    d = D(M(zcr=0.15))
    assert d.regime == Regime.OSCILLATION
    assert d.g_factor == pytest.approx(0.95)          # eq. 15: 1 - (0.15 - 0.10)
    assert d.i_factor == pytest.approx(1.10)          # eq. 16: 1 + 2 (0.15 - 0.10)
    a = d.params_after
    assert a.stiffness == 8
    # eq. 9 at R = 8 of the hand-made table: 40 /s, 80 Hz, 128 ms, 1.3 ms
    assert (a.pos_gain1, a.spd_gain1, a.spd_int1) == (40.0, 80.0, 128.0)
    assert a.pos_gain2 == pytest.approx(30.0 * 40.0 / 50.0)   # eqs. 10-11: 24
    assert a.spd_gain2 == pytest.approx(50.0 * 80.0 / 75.0)   # 53.33
    assert a.spd_int2 == pytest.approx(1.5 * 128.0)           # eq. 12: 192
    assert a.trq_filt1 == pytest.approx(1.3 + 0.1)            # table + 1 step
    assert a.trq_filt2 == pytest.approx(0.5 + (1.4 - 0.5))    # moves with filter 1
    assert a.pos_cmd_filter == 0.0
    assert {"eq7_oscillation", "eq9_table", "eq10_11_gain2", "eq12_spd_int2",
            "s43_trq_filter_osc"} <= set(d.rules_fired)


def test_eq15_16_factors_saturate():
    d = D(M(zcr=0.5))
    assert d.g_factor == pytest.approx(0.80)   # max(0.80, 0.6)
    assert d.i_factor == pytest.approx(1.30)   # min(1.30, 1.8)


def test_oscillation_is_checked_before_tracking():
    d = D(M(zcr=0.2, mae_vel=50.0, mae_pos=20.0))
    assert d.regime == Regime.OSCILLATION and d.params_after.stiffness == 8


def test_eq8_mae_exactly_at_thresholds_is_hold():
    assert D(M(mae_vel=5.0, mae_pos=2.0)).regime == Regime.HOLD


@pytest.mark.parametrize("mae_vel, mae_pos, g, i", [
    (15.0, 0.0, 1.20, 0.80),     # e = 10
    (5.5, 4.0, 1.04, 0.96),      # e = max(2.0, 0.5) = 2
    (100.0, 0.0, 1.30, 0.70),    # e = 95: both saturate
    (5.0, 2.5, 1.01, 0.99),      # position alone triggers, e = 0.5
])
def test_eq8_17_18_tracking_factors(mae_vel, mae_pos, g, i):
    d = D(M(mae_vel=mae_vel, mae_pos=mae_pos))
    assert d.regime == Regime.TRACKING
    assert d.g_factor == pytest.approx(g)
    assert d.i_factor == pytest.approx(i)
    assert d.params_after.stiffness == 12
    assert d.params_after.spd_gain1 == 120.0      # table at R = 12


@pytest.mark.parametrize("level, zcr, mae_vel, expected", [
    (1, 0.5, 0.0, 1), (2, 0.5, 0.0, 1), (3, 0.5, 0.0, 1),
    (19, 0.0, 50.0, 20), (20, 0.0, 50.0, 20), (18, 0.0, 50.0, 20),
])
def test_level_stays_in_1_to_20(level, zcr, mae_vel, expected):
    d = D(M(zcr=zcr, mae_vel=mae_vel), TunerParams(stiffness=level))
    assert d.params_after.stiffness == expected
    assert ("level_saturated" in d.rules_fired) == (level + (2 if mae_vel else -2)
                                                    not in range(1, 21))


def test_proportional_strategy_scales_gains():
    d = D(M(zcr=0.15), cfg=PROP)
    a = d.params_after
    assert a.pos_gain1 == pytest.approx(50.0 * 0.95)
    assert a.spd_gain1 == pytest.approx(75.0 * 0.95)
    assert a.spd_int1 == pytest.approx(50.0 * 1.10)
    assert a.pos_gain2 == pytest.approx(30.0 * 0.95)          # lambda_pos = g
    assert a.spd_gain2 == pytest.approx(50.0 * 0.95)
    assert a.spd_int2 == pytest.approx(1.5 * 55.0)
    assert a.trq_filt1 == pytest.approx(0.6)                  # current + 1 step, cap 1.5
    assert a.stiffness == 8
    assert "s43_proportional" in d.rules_fired and "s43_envelope" not in d.rules_fired


def test_proportional_strategy_clamps_to_table_envelope():
    p = TunerParams(spd_gain1=190.0, pos_gain1=90.0, spd_int1=25.0)
    d = D(M(mae_vel=100.0), p, cfg=PROP)        # g = 1.3, i = 0.7
    a = d.params_after
    assert a.spd_gain1 == 200.0                 # 247 -> table max 200
    assert a.pos_gain1 == 100.0                 # 117 -> table max 100
    assert a.spd_int1 == 20.0                   # 17.5 -> table min 20
    assert a.spd_gain2 == pytest.approx(50.0 * 200.0 / 190.0)
    assert "s43_envelope" in d.rules_fired


def test_sigma_trq_raises_torque_filter_one_step_at_threshold_plus():
    assert D(M(sigma_trq=3.0)).params_after.trq_filt1 == 0.5
    d = D(M(sigma_trq=3.01))
    assert d.params_after.trq_filt1 == pytest.approx(0.6)
    assert d.params_after.trq_filt2 == pytest.approx(0.6)
    assert d.regime == Regime.HOLD and "s36_sigma_trq" in d.rules_fired


def test_torque_filter_capped_at_table_plus_two_steps():
    # R = 10: table 1.1 ms, cap 1.3 ms; current 1.3 + 1 step would be 1.4
    d = D(M(sigma_trq=5.0), TunerParams(trq_filt1=1.3))
    assert d.params_after.trq_filt1 == pytest.approx(1.3)
    assert "s36_trq_filter_cap" in d.rules_fired
    # oscillation + sigma at R 10 -> 8: table 1.3 + 2 steps = 1.5, exactly the cap
    d = D(M(zcr=0.3, sigma_trq=5.0))
    assert d.params_after.trq_filt1 == pytest.approx(1.5)


def test_eq14_acceleration_limit_raises_position_command_filter():
    assert D(M(max_abs_acc=50.0)).params_after.pos_cmd_filter == 0.0
    d = D(M(max_abs_acc=50.5), TunerParams(pos_cmd_filter=2.0))
    assert d.params_after.pos_cmd_filter == 3.0
    assert "eq14_acc_limit" in d.rules_fired


def test_outputs_clamped_to_drive_limits():
    p = TunerParams(pos_gain2=2990.0, inertia_ratio_pct=9000.0)
    d = D(M(mae_vel=50.0, torque_factor=1.5), p)      # R 10 -> 12: lambda_pos = 60 / 50
    assert d.params_after.pos_gain2 == 3000.0
    assert d.params_after.inertia_ratio_pct == 10000.0
    assert "s36_clamp" in d.rules_fired
    lim = ParamLimits(pos_cmd_filter_max=1.5)
    d = D(M(max_abs_acc=99.0), TunerParams(pos_cmd_filter=1.0), cfg=TunerConfig(limits=lim))
    assert d.params_after.pos_cmd_filter == 1.5


def test_explain_names_regime_rules_and_changes():
    text = D(M(zcr=0.15, torque_factor=1.3, high_count=40)).explain()
    assert "regime OSCILLATION" in text
    assert "eq7_oscillation" in text and "eq6_inertia" in text
    assert "stiffness 10 -> 8" in text and "inertia_ratio_pct 100 -> 130" in text


# ---- properties -----------------------------------------------------------------------------

metric_floats = st.floats(0.0, 1e6, allow_nan=False)


@st.composite
def cases(draw):
    m = WindowMetrics(
        mae_vel=draw(metric_floats), mae_pos=draw(metric_floats),
        torque_factor=draw(st.one_of(st.just(math.nan), st.floats(0.0, 100.0))),
        high_count=draw(st.integers(0, 1000)), zcr=draw(st.floats(0.0, 1.0)),
        sigma_trq=draw(metric_floats), sigma_vel=draw(metric_floats),
        max_abs_acc=draw(metric_floats), asymmetry=draw(st.floats(0.0, 10.0)), finite=True)
    lim = ParamLimits()
    p = TunerParams(
        inertia_ratio_pct=draw(st.floats(lim.inertia_ratio_pct_min, lim.inertia_ratio_pct_max)),
        pos_gain1=draw(st.floats(lim.pos_gain_min, lim.pos_gain_max)),
        spd_gain1=draw(st.floats(lim.spd_gain_min, lim.spd_gain_max)),
        spd_int1=draw(st.floats(lim.spd_int_min, lim.spd_int_max)),
        trq_filt1=draw(st.floats(lim.trq_filt_min, lim.trq_filt_max)),
        pos_gain2=draw(st.floats(lim.pos_gain_min, lim.pos_gain_max)),
        spd_gain2=draw(st.floats(lim.spd_gain_min, lim.spd_gain_max)),
        spd_int2=draw(st.floats(lim.spd_int_min, lim.spd_int_max)),
        trq_filt2=draw(st.floats(lim.trq_filt_min, lim.trq_filt_max)),
        pos_cmd_filter=draw(st.floats(lim.pos_cmd_filter_min, lim.pos_cmd_filter_max)),
        stiffness=draw(st.integers(lim.stiffness_min, lim.stiffness_max)))
    strategy = draw(st.sampled_from(["table", "proportional"]))
    return m, p, strategy


@settings(max_examples=300, deadline=None)
@given(case=cases())
def test_property_outputs_within_limits_and_bounds(case, table):
    m, p, strategy = case
    cfg = TunerConfig(strategy=strategy)
    d = decide(m, p, cfg, table)
    a = d.params_after
    lim = cfg.limits
    assert lim.violations(a) == []
    assert 1 <= a.stiffness <= 20
    # (a subnormal inertia such as 5e-324 underflows to 0 when halved: not a real ratio)
    if p.inertia_ratio_pct > 1e-300 and a.inertia_ratio_pct < lim.inertia_ratio_pct_max:
        ratio = a.inertia_ratio_pct / p.inertia_ratio_pct
        assert 0.5 - 1e-12 <= ratio <= 1.5 + 1e-12
    if d.regime == Regime.OSCILLATION:
        assert 0.80 <= d.g_factor <= 1.0 and 1.0 <= d.i_factor <= 1.30
    elif d.regime == Regime.TRACKING:
        assert 1.0 <= d.g_factor <= 1.30 and 0.70 <= d.i_factor <= 1.0
    else:
        assert d.regime == Regime.HOLD and d.g_factor == d.i_factor == 1.0
        assert (a.pos_gain1, a.spd_gain1, a.spd_int1) == (p.pos_gain1, p.spd_gain1, p.spd_int1)
        assert a.stiffness == p.stiffness
    cap = table.value(TRQ_FILT, a.stiffness) + 2 * cfg.trq_filt_step_ms
    assert a.trq_filt1 <= cap + 1e-12
    assert abs(a.stiffness - p.stiffness) in (0, 1, 2)


def test_proportional_from_factory_set_reproduces_paper_table3_gains(table):
    """Karakaya et al.: Table 2 (factory) -> Table 3 (optimised) has inertia 100 -> 90, PosGain1
    50 -> 40, SpdGain1 75 -> 60: a strongly oscillating window (g at its 0.80 floor) with a
    torque factor of 0.9 gives exactly that. Eq. 12 then sets SpdInt2 = 1.5 SpdInt1, which
    the paper's Table 3 does not follow (see docs/tuner.md)."""
    d = decide(M(zcr=0.4, torque_factor=0.9, high_count=100), TunerParams(), PROP, table)
    a = d.params_after
    assert a.inertia_ratio_pct == pytest.approx(90.0)
    assert a.pos_gain1 == pytest.approx(40.0)
    assert a.spd_gain1 == pytest.approx(60.0)
    assert a.spd_int1 == pytest.approx(65.0)      # 50 x 1.3; the paper's Table 5 value
    assert a.spd_int2 == pytest.approx(1.5 * 65.0)


# ---- calibration rules (ours; all off by default), hand-made table T: spd = 10 R, pos = 5 R --

def test_severe_mae_vel_is_oscillation_without_inertia_update():
    m = M(mae_vel=60.0, zcr=0.05, torque_factor=1.4, high_count=50)
    d = D(m, cfg=TunerConfig(severe_mae_vel_mm_s=50.0))
    assert d.regime == Regime.OSCILLATION
    assert d.params_after.stiffness == 8
    assert (d.params_after.pos_gain1, d.params_after.spd_gain1) == (40.0, 80.0)
    assert d.params_after.inertia_ratio_pct == 100.0 and d.inertia_factor == 1.0
    # below the ZCR threshold the strongest eq. 15-16 factors apply: g = 0.80, i = 1.30
    assert (d.g_factor, d.i_factor) == (0.80, 1.30)
    assert "c_severe" in d.rules_fired
    assert "eq6_inertia" not in d.rules_fired and "eq7_oscillation" not in d.rules_fired
    # the paper (rule off): a tracking window, inertia x 1.4
    d = D(m)
    assert d.regime == Regime.TRACKING and d.params_after.inertia_ratio_pct == pytest.approx(140.0)
    # exactly at the limit is not severe
    d = D(M(mae_vel=50.0, zcr=0.05), cfg=TunerConfig(severe_mae_vel_mm_s=50.0))
    assert d.regime == Regime.TRACKING and "c_severe" not in d.rules_fired


def test_oscillation_window_keeps_inertia_when_osc_inertia_update_is_off():
    cfg = TunerConfig(osc_inertia_update=False)
    d = D(M(zcr=0.3, torque_factor=1.4, high_count=50, asymmetry=0.2), cfg=cfg)
    assert d.regime == Regime.OSCILLATION
    assert d.params_after.inertia_ratio_pct == 100.0
    assert "c_osc_no_inertia" in d.rules_fired and "s43_asymmetry" not in d.rules_fired
    # paper: 1.4 x (1 + 0.2) = 1.68, clamped to 1.5
    d = D(M(zcr=0.3, torque_factor=1.4, high_count=50, asymmetry=0.2))
    assert d.params_after.inertia_ratio_pct == pytest.approx(150.0)
    # a quiet window still updates the inertia
    d = D(M(torque_factor=1.4, high_count=50), cfg=cfg)
    assert d.params_after.inertia_ratio_pct == pytest.approx(140.0)


@pytest.mark.parametrize("tf, settled", [(1.04, True), (0.96, True), (1.06, False),
                                         (0.94, False), (math.nan, False)])
def test_inertia_settled_within_tolerance_and_only_when_measured(tf, settled):
    d = D(M(torque_factor=tf, high_count=50), cfg=TunerConfig(inertia_settle_tol=0.05))
    assert d.inertia_settled is settled


def test_inertia_settled_always_when_tolerance_is_off():
    assert D(M(torque_factor=1.4, high_count=50)).inertia_settled
    assert D(M()).inertia_settled


def test_inertia_first_defers_tracking_while_inertia_moves():
    cfg = TunerConfig(inertia_settle_tol=0.05, inertia_first=True)
    d = D(M(mae_vel=8.0, torque_factor=1.3, high_count=50), cfg=cfg)
    assert d.regime == Regime.TRACKING
    assert d.params_after.stiffness == 10
    assert (d.params_after.pos_gain1, d.params_after.spd_gain1) == (50.0, 75.0)
    assert d.params_after.inertia_ratio_pct == pytest.approx(130.0)
    assert (d.g_factor, d.i_factor) == (1.0, 1.0)
    assert "c_inertia_first" in d.rules_fired
    # settled inertia (|1.02 - 1| <= 0.05): tracking raises R to 12 (pos 5 x 12 = 60)
    d = D(M(mae_vel=8.0, torque_factor=1.02, high_count=50), cfg=cfg)
    assert d.params_after.stiffness == 12 and d.params_after.pos_gain1 == 60.0


KV = TunerParams(spd_gain1=100.0)      # level 10 of T exactly (spd = 10 R)


def test_rising_inertia_lowers_level_to_keep_torque_gain():
    # J 100 -> 150: Kv x (1 + J/100) kept: 100 x 200 / 250 = 80 Hz = level 8
    cfg = TunerConfig(inertia_keeps_torque_gain=True)
    d = D(M(torque_factor=1.5, high_count=50), p=KV, cfg=cfg)
    a = d.params_after
    assert d.regime == Regime.HOLD
    assert a.inertia_ratio_pct == pytest.approx(150.0)
    assert a.stiffness == 8
    assert (a.pos_gain1, a.spd_gain1, a.spd_int1) == (40.0, 80.0, 128.0)
    assert d.g_factor == pytest.approx(0.8)
    assert "c_torque_gain" in d.rules_fired
    # J 100 -> 120: 100 x 200 / 220 = 90.9 Hz = level 9.09 -> 9; the slack never rounds up
    # when the inertia rises (9.09 + 0.95 would give 10)
    d = D(M(torque_factor=1.2, high_count=50), p=KV,
          cfg=TunerConfig(inertia_keeps_torque_gain=True, torque_gain_level_slack=0.95))
    assert d.params_after.stiffness == 9


@pytest.mark.parametrize("slack, level", [(0.0, 13), (0.5, 13), (0.7, 14)])
def test_falling_inertia_raises_level_to_keep_torque_gain(slack, level):
    # J 100 -> 50: 100 x 200 / 150 = 133.3 Hz = level 13.33; floor(13.33 + slack)
    cfg = TunerConfig(inertia_keeps_torque_gain=True, torque_gain_level_slack=slack)
    d = D(M(torque_factor=0.5, high_count=50), p=KV, cfg=cfg)
    assert d.params_after.inertia_ratio_pct == pytest.approx(50.0)
    assert d.params_after.stiffness == level
    assert d.params_after.spd_gain1 == 10.0 * level


def test_falling_inertia_never_raises_level_in_an_oscillation_window():
    cfg = TunerConfig(inertia_keeps_torque_gain=True)
    d = D(M(zcr=0.3, torque_factor=0.5, high_count=50), p=KV, cfg=cfg)
    assert d.regime == Regime.OSCILLATION and d.params_after.stiffness == 8


def test_paper_keeps_level_when_inertia_moves():
    d = D(M(torque_factor=1.5, high_count=50), p=KV)
    assert d.params_after.stiffness == 10 and d.params_after.spd_gain1 == 100.0


@pytest.mark.parametrize("ceiling, level, regime", [(0, 12, Regime.TRACKING),
                                                    (13, 12, Regime.TRACKING),
                                                    (12, 11, Regime.TRACKING),
                                                    (11, 10, Regime.HOLD)])
def test_level_ceiling_keeps_tracking_below_the_lowest_oscillating_level(ceiling, level, regime):
    cfg = TunerConfig(osc_level_ceiling=True)
    d = decide(M(mae_vel=8.0), TunerParams(), cfg, T, level_ceiling=ceiling)
    assert d.params_after.stiffness == level and d.regime == regime
    assert ("c_level_ceiling" in d.rules_fired) == (ceiling in (11, 12))
    if regime == Regime.HOLD:
        assert not d.changed


def test_level_ceiling_off_is_the_paper():
    d = decide(M(mae_vel=8.0), TunerParams(), CFG, T, level_ceiling=11)
    assert d.params_after.stiffness == 12


def test_level_ceiling_caps_the_torque_gain_raise():
    cfg = TunerConfig(osc_level_ceiling=True, inertia_keeps_torque_gain=True)
    d = decide(M(torque_factor=0.5, high_count=50), KV, cfg, T, level_ceiling=12)
    assert d.params_after.stiffness == 11


CALIBRATED = dict(inertia_settle_tol=0.05, inertia_first=True, osc_inertia_update=False,
                  severe_mae_vel_mm_s=50.0, inertia_keeps_torque_gain=True,
                  torque_gain_level_slack=0.5, osc_level_ceiling=True)


@settings(max_examples=150, deadline=None)
@given(case=cases(), ceiling=st.integers(0, 21))
def test_property_calibration_rules_keep_outputs_within_limits(case, ceiling, table):
    m, p, strategy = case
    cfg = TunerConfig(strategy=strategy, **CALIBRATED)
    d = decide(m, p, cfg, table, level_ceiling=ceiling)
    a = d.params_after
    assert cfg.limits.violations(a) == []
    assert 1 <= a.stiffness <= 20
    if p.inertia_ratio_pct > 1e-300 and a.inertia_ratio_pct < cfg.limits.inertia_ratio_pct_max:
        ratio = a.inertia_ratio_pct / p.inertia_ratio_pct
        assert 0.5 - 1e-12 <= ratio <= 1.5 + 1e-12
    if d.regime == Regime.OSCILLATION or m.mae_vel > 50.0:
        assert a.inertia_ratio_pct == p.inertia_ratio_pct
    if d.regime == Regime.TRACKING and ceiling > 0 and a.stiffness > p.stiffness:
        assert a.stiffness < ceiling
    cap = table.value(TRQ_FILT, a.stiffness) + 2 * cfg.trq_filt_step_ms
    assert a.trq_filt1 <= cap + 1e-12


def test_torque_gain_rule_ignores_inertia_moves_within_the_settle_tolerance():
    # J 100 -> 104: 100 x 200 / 204 = 98.0 Hz = level 9.80 -> 9 without a tolerance; within
    # inertia_settle_tol = 0.05 the level stays 10
    d = D(M(torque_factor=1.04, high_count=50), p=KV,
          cfg=TunerConfig(inertia_keeps_torque_gain=True))
    assert d.params_after.stiffness == 9
    d = D(M(torque_factor=1.04, high_count=50), p=KV,
          cfg=TunerConfig(inertia_keeps_torque_gain=True, inertia_settle_tol=0.05))
    assert d.params_after.stiffness == 10 and "c_torque_gain" not in d.rules_fired


def test_torque_gain_reference_keeps_rounding_from_accumulating():
    # The set R7 (70 Hz), J 160 came from keeping 100 Hz x (100 + 100) = 20000 (R10, J 100):
    # 20000 / 260 = 76.9 Hz, rounded down to level 7. Now J 160 -> 176: the kept target is
    # 20000 / 276 = 72.5 Hz = level 7.25 -> R7; from the rounded set instead,
    # 70 x 260 / 276 = 65.9 Hz = level 6.59 -> R6.
    p = TunerParams(inertia_ratio_pct=160.0, pos_gain1=35.0, spd_gain1=70.0, stiffness=7)
    cfg = TunerConfig(inertia_keeps_torque_gain=True, inertia_settle_tol=0.05)
    m = M(torque_factor=1.1, high_count=50)
    d = decide(m, p, cfg, T, trq_gain_ref=20000.0)
    assert d.params_after.stiffness == 7
    d = decide(m, p, cfg, T)
    assert d.params_after.stiffness == 6
