"""Window metrics (eqs. 1-5, 7, 13, 14, section 4.3) on hand-made windows, and the agreement
of the fixed-memory WindowEvaluator with the reference window_metrics."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.config import TunerConfig
from firmware_py.metrics import MetricsRecord, WindowEvaluator, preprocess, window_metrics

CFG = TunerConfig()
DT = 0.1


def metrics(cv, av, cp=None, ap=None, ct=None, at=None, config=CFG):
    n = len(cv)
    zeros = [0.0] * n
    return window_metrics(cv, av, cp or zeros, ap or zeros, ct or zeros, at or zeros, DT, config)


def test_mae_vel_and_pos_are_mean_absolute_errors():
    # |e_vel| = 2, 2, 0, 4 -> 2.0; |e_pos| = 0, 1, 2, 3 -> 1.5
    m = metrics([10, 10, 10, 10], [8, 12, 10, 6], [0, 1, 2, 3], [0, 0, 0, 0])
    assert m.mae_vel == 2.0
    assert m.mae_pos == 1.5


def test_zcr_alternating_pairs_is_half():
    # e = +,+,-,-,+,+,-,-,+,+,- : 5 sign changes over N - 1 = 10 intervals
    e = [1, 1, -1, -1, 1, 1, -1, -1, 1, 1, -1]
    m = metrics([0.0] * 11, [-x for x in e])
    assert m.zcr == pytest.approx(0.5)


def test_zcr_skips_exact_zeros():
    # non-zero states +, -, + : 2 changes; zeros neither count nor break a crossing
    e = [1, 0, -1, 0, 0, 1, 1, 1, 1, 1, 1]
    m = metrics([0.0] * 11, [-x for x in e])
    assert m.zcr == pytest.approx(0.2)


def test_zcr_deadband_is_hysteresis():
    e = [2, -0.5, 0.5, -0.5, -2, 0.5, 2, 2, 2, 2, 2]
    plain = metrics([0.0] * 11, [-x for x in e])
    # plain sign changes: 2->-0.5, -0.5->0.5, 0.5->-0.5, -2->0.5 = 4 over 10
    assert plain.zcr == pytest.approx(0.4)
    banded = metrics([0.0] * 11, [-x for x in e], config=TunerConfig(zcr_deadband=1.0))
    # states +1 (2), held, held, held, -1 (-2), held, +1 (2): 2 changes over 10
    assert banded.zcr == pytest.approx(0.2)


def torque_window(high_count=20, true_over_assumed=1.3, low_trq_high_acc=1):
    """101 samples: `high_count` accelerations of |a| = 1000 mm/s^2 (alternating sign) and
    100 - high_count small ones (distinct, 1..~99 mm/s^2). On the high samples the command
    torque is what the assumed inertia needs (0.02 %/(mm/s^2) * a) and the actual torque is
    true_over_assumed times that; `low_trq_high_acc` of them have a command below 5 %. On the
    low samples friction dominates (cmd 1 %, act 5 %), which must stay out of A_high."""
    m = 100
    a = np.empty(m)
    ct = np.empty(m)
    at = np.empty(m)
    high_idx = set(range(0, m, m // high_count)[:high_count]) if high_count else set()
    k_low = 1
    sign = 1.0
    for t in range(m):
        if t in high_idx:
            a[t] = 1000.0 * sign
            sign = -sign
            ct[t] = 0.02 * a[t]
            at[t] = true_over_assumed * ct[t]
        else:
            a[t] = float(k_low)
            k_low += 1
            ct[t], at[t] = 1.0, 5.0
    for t in sorted(high_idx)[:low_trq_high_acc]:
        ct[t] = 2.0 if ct[t] > 0 else -2.0
        at[t] = 10.0 * np.sign(ct[t])
    v = np.concatenate([[0.0], np.cumsum(a * DT)])
    ctf = np.concatenate([[0.0], ct])
    atf = np.concatenate([[0.0], at])
    return v, ctf, atf


def test_torque_factor_is_true_over_assumed_inertia():
    v, ct, at = torque_window(high_count=20, true_over_assumed=1.3, low_trq_high_acc=1)
    m = metrics(list(v), list(v), None, None, list(ct), list(at))
    # 20 samples above the 80th percentile, one of them below 5 % command torque
    assert m.high_count == 19
    assert m.torque_factor == pytest.approx(1.3)
    assert m.max_abs_acc == pytest.approx(1000.0)


def test_torque_factor_undefined_below_min_high_count():
    v, ct, at = torque_window(high_count=10, low_trq_high_acc=1)
    m = metrics(list(v), list(v), None, None, list(ct), list(at))
    assert m.high_count == 9
    assert math.isnan(m.torque_factor)
    assert m.finite


def test_torque_factor_lag_counts_the_sample_after_each_ramp_sample():
    # Ten ramps of one 100 ms sample: |a| = 1000 mm/s^2 there (|CmdTrq| 10 %, ActTrq 8 %), and
    # the motor's lagging torque lands in the next sample (CmdTrq 0, ActTrq 2 %), which eq. 5 as
    # printed never sees (TF = 8/10). Counting one lag sample: (10 x 8 + 10 x 2) / (10 x 10) = 1.
    a = np.zeros(60)
    ct = np.zeros(60)
    at = np.zeros(60)
    for k, t in enumerate(range(2, 60, 6)):
        sign = 1.0 if k % 2 == 0 else -1.0
        a[t], ct[t], at[t], at[t + 1] = 1000.0 * sign, 10.0 * sign, 8.0 * sign, 2.0 * sign
    v = np.concatenate([[0.0], np.cumsum(a * DT)])
    ctf = np.concatenate([[0.0], ct])
    atf = np.concatenate([[0.0], at])
    plain = metrics(list(v), list(v), None, None, list(ctf), list(atf))
    lagged = metrics(list(v), list(v), None, None, list(ctf), list(atf),
                     config=TunerConfig(torque_factor_lag_samples=1))
    assert plain.high_count == lagged.high_count == 10
    assert plain.torque_factor == pytest.approx(0.8)
    assert lagged.torque_factor == pytest.approx(1.0)


def _friction_window():
    """One 0 -> 100 mm/s ramp in sample 1 (|CmdTrq| 10 %), then a plateau at 100 mm/s.
    ActTrq: 9 % in the ramp (8 inertia + 1 friction), 3 % in the next sample (2 lagging + 1
    friction), 1 % (friction) on the other eight plateau samples."""
    v = [0.0] + [100.0] * 10
    ct = [0.0, 10.0] + [0.0] * 9
    at = [0.0, 9.0, 3.0] + [1.0] * 8
    return v, ct, at


def test_plateau_friction_is_the_mean_torque_at_speed_without_command_torque():
    from firmware_py.metrics import plateau_friction
    v, ct, at = _friction_window()
    # plateau samples t = 2..10 (|CmdTrq| < 1 %, CmdVel = peak): (3 + 8 x 1) / 9
    cfg = TunerConfig(min_cmd_trq_pct=1.0)
    assert plateau_friction(v, ct, at, cfg) == pytest.approx(11.0 / 9.0)
    # negative travel: ActTrq x sign(CmdVel) gives the same friction
    assert plateau_friction([-x for x in v], [-x for x in ct], [-x for x in at],
                            cfg) == pytest.approx(11.0 / 9.0)
    # no sample at speed: 0
    assert plateau_friction([0.0] * 11, ct, at, cfg) == 0.0


def test_torque_factor_friction_removes_plateau_friction_from_lag_samples():
    v, ct, at = _friction_window()
    # A_high = {t = 1} (the only nonzero |a|); lag 1 adds t = 2.
    base = dict(min_cmd_trq_pct=1.0, min_high_count=1)
    plain = metrics(v, v, None, None, ct, at, config=TunerConfig(**base))
    lagged = metrics(v, v, None, None, ct, at,
                     config=TunerConfig(torque_factor_lag_samples=1, **base))
    fixed_cfg = TunerConfig(torque_factor_lag_samples=1, torque_factor_friction=True, **base)
    fixed = metrics(v, v, None, None, ct, at, config=fixed_cfg)
    assert plain.high_count == lagged.high_count == fixed.high_count == 1
    assert plain.torque_factor == pytest.approx(9.0 / 10.0)
    assert lagged.torque_factor == pytest.approx((9.0 + 3.0) / 10.0)
    # F = 11/9: (|9 - 11/9| + |3 - 11/9|) / 10 = (70/9 + 16/9) / 10 = 86/90
    assert fixed.torque_factor == pytest.approx(86.0 / 90.0)
    ev = WindowEvaluator(TunerConfig(window_n=11, torque_factor_lag_samples=1,
                                     torque_factor_friction=True, **base))
    zeros = [0.0] * 11
    ev.signals[:] = np.array([v, v, zeros, zeros, ct, at])
    rec = MetricsRecord()
    ev.evaluate(rec)
    assert rec.torque_factor == pytest.approx(86.0 / 90.0, rel=1e-12)


def test_percentile_80_selects_top_fifth_with_decelerations():
    # |a| = 10, 20, ..., 100 (signs alternate); percentile80 of 10 values = 82 (linear
    # interpolation at index 7.2); samples above it: |a| = 90 and 100
    a = np.array([10, -20, 30, -40, 50, -60, 70, -80, 90, -100], dtype=float)
    v = np.concatenate([[0.0], np.cumsum(a * DT)])
    ct = np.concatenate([[0.0], np.where(np.abs(a) > 82, 10.0 * np.sign(a), 50.0)])
    at = np.concatenate([[0.0], np.where(np.abs(a) > 82, 20.0 * np.sign(a), 1.0)])
    m = metrics(list(v), list(v), None, None, list(ct), list(at),
                config=TunerConfig(min_high_count=2))
    assert m.high_count == 2
    assert m.torque_factor == pytest.approx(2.0)


def test_sigma_trq_and_sigma_vel_are_population_std():
    ct = [12, 8, 12, 8, 12, 8]
    at = [10] * 6
    m = metrics([5, 5, 5, 5, 5, 5], [2, 8, 2, 8, 2, 8], None, None, ct, at)
    assert m.sigma_trq == pytest.approx(2.0)      # CmdTrq - ActTrq = +-2 about 0
    assert m.sigma_vel == pytest.approx(3.0)      # e = +-3 about 0


def test_max_abs_acc_in_mm_per_s2():
    # +10 mm/s in one 0.1 s sample = 100 mm/s^2; -15 mm/s = -150 mm/s^2
    m = metrics([0.0] * 5, [0, 10, 10, -5, -5])
    assert m.max_abs_acc == pytest.approx(150.0)


def test_asymmetry_is_largest_sag_against_steady_command():
    cv = [600] * 8 + [500, 500]
    av = [600, 600, 600, 600, 600, 560, 600, 600, 500, 500]
    # the 40 mm/s sag at t = 5 counts; the 100 mm/s drop at t = 8 follows a falling command
    assert metrics(cv, av).asymmetry == pytest.approx(40.0 / 600.0)


def test_asymmetry_negative_direction_and_low_command_ignored():
    cv = [-600] * 6 + [-100] * 4
    av = [-600, -600, -550, -600, -600, -600, -100, -100, -40, -100]
    # sag toward zero at t = 2: 50 mm/s; the 60 mm/s sag at t = 8 is below half the peak command
    assert metrics(cv, av).asymmetry == pytest.approx(50.0 / 600.0)
    assert metrics([0.0] * 4, [0, -5, 5, 0]).asymmetry == 0.0


def test_non_finite_sample_makes_window_not_finite():
    m = metrics([1, 2, 3, 4], [1, 2, math.nan, 4])
    assert not m.finite
    m = metrics([1, 2, 3, 4], [1, 2, 3, 4], None, None, [0, 0, math.inf, 0], None)
    assert not m.finite
    assert metrics([1, 2, 3, 4], [1, 2, 3, 4]).finite


def test_window_metrics_rejects_unequal_lengths():
    with pytest.raises(ValueError, match="one length"):
        window_metrics([1, 2, 3], [1, 2], [1, 2, 3], [1, 2, 3], [1, 2, 3], [1, 2, 3], DT, CFG)


def test_preprocess_lowpass_and_moving_average_by_hand():
    # tau = dt: alpha = 0.5; x = 0, 2, 2, 2 -> y = 0, 1, 1.5, 1.75
    lp = TunerConfig(lowpass_tau_s=0.1)
    assert preprocess(np.array([0.0, 2, 2, 2]), lp) == pytest.approx([0, 1, 1.5, 1.75])
    # then a 2-sample moving average: 0, 0.5, 1.25, 1.625
    both = TunerConfig(lowpass_tau_s=0.1, moving_average_n=2)
    assert preprocess(np.array([0.0, 2, 2, 2]), both) == pytest.approx([0, 0.5, 1.25, 1.625])
    # moving average alone, length 3, growing at the start: 3, 4.5, 6, 9
    ma = TunerConfig(moving_average_n=3)
    assert preprocess(np.array([3.0, 6, 9, 12]), ma) == pytest.approx([3, 4.5, 6, 9])
    off = np.array([1.0, -2.0, 3.0])
    assert np.array_equal(preprocess(off, CFG), off)


# ---- fixed-memory evaluator == reference ---------------------------------------------------

values = st.one_of(
    st.floats(-1000, 1000, allow_nan=False),
    st.sampled_from([0.0, 1.0, -1.0, 5.0, 400.0]),   # ties and exact zeros
)


@st.composite
def windows(draw):
    n = draw(st.integers(3, 40))
    rows = [draw(st.lists(values, min_size=n, max_size=n)) for _ in range(6)]
    if draw(st.booleans()) and draw(st.booleans()):
        r, t = draw(st.integers(0, 5)), draw(st.integers(0, n - 1))
        rows[r][t] = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
    deadband = draw(st.sampled_from([0.0, 0.5, 10.0]))
    min_count = draw(st.integers(1, 5))
    lag = draw(st.integers(0, 2))
    friction = draw(st.booleans())
    return np.array(rows, dtype=float), deadband, min_count, lag, friction


@settings(max_examples=150, deadline=None)
@given(windows())
def test_evaluator_agrees_with_reference(w):
    rows, deadband, min_count, lag, friction = w
    cfg = TunerConfig(window_n=rows.shape[1], zcr_deadband=deadband, min_high_count=min_count,
                      torque_factor_lag_samples=lag, torque_factor_friction=friction)
    ev = WindowEvaluator(cfg)
    ev.signals[:] = rows
    rec = MetricsRecord()
    ev.evaluate(rec)
    ref = window_metrics(*rows, cfg.dt_s, cfg)
    got = rec.snapshot()
    assert got.finite == ref.finite
    if not ref.finite:
        return                      # a non-finite window is never used: only the flag matters
    assert got.high_count == ref.high_count
    for name in ("mae_vel", "mae_pos", "zcr", "sigma_trq", "sigma_vel", "max_abs_acc",
                 "asymmetry", "torque_factor"):
        a, b = getattr(got, name), getattr(ref, name)
        if math.isnan(b):
            assert math.isnan(a), name
        else:
            assert a == pytest.approx(b, rel=1e-9, abs=1e-9), name
