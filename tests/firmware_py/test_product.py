"""The product method's function block on small deterministic strokes: handshake on every
cycle, the phases' rules, the reference metrics, NaN safety and fixed memory."""

import math
import tracemalloc

import pytest

from firmware_py.params import TunerParams
from firmware_py.product import (Phase, ProductConfig, ProductError, ProductTuner, Rule,
                                 stroke_metrics)

SIGNALS = ("cmd_vel", "act_vel", "cmd_pos", "act_pos", "cmd_trq", "act_trq")


def stroke(v=400.0, ramp=3, plateau=40, rest=4, trq=2.0, tf=1.0, pos_err=5.0, osc=0.0,
           sign=1.0):
    """One synthetic stroke of 100 ms samples: rest, ramp up, plateau, ramp down, rest.
    Ramp samples command ``trq`` % and the drive delivers ``tf`` x that (eq. 5's truth); the
    velocity error alternates +-``osc`` mm/s on the plateau (ZCR ~1 when osc > deadband)."""
    rows = [(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)] * rest
    for k in range(ramp):
        rows.append((sign * v * (k + 1) / ramp, sign * v * (k + 1) / ramp, 0.0, 0.0,
                     sign * trq, sign * trq * tf))
    for k in range(plateau):
        e = osc if k % 2 else -osc
        rows.append((sign * v, sign * v + e, 0.0, -sign * pos_err, 0.0, 0.0))
    for k in range(ramp):
        rows.append((sign * v * (ramp - 1 - k) / ramp, sign * v * (ramp - 1 - k) / ramp, 0.0,
                     0.0, -sign * trq, -sign * trq * tf))
    rows += [(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)] * rest
    return rows


def check_handshake(fb):
    out = fb.out
    assert not (out.done and out.error)
    assert not (out.busy and (out.done or out.error))
    assert out.error == (out.error_id != ProductError.NONE)


def feed(fb, rows, ack=True):
    """One sample per cycle; the caller acknowledges every update at once (as the session)."""
    for sample in rows:
        for name, value in zip(SIGNALS, sample):
            setattr(fb.inp, name, float(value))
        fb.cycle()
        check_handshake(fb)
        if fb.out.update_ready and ack:
            fb.inp.applied = True
            fb.cycle()
            fb.inp.applied = False
            check_handshake(fb)


@pytest.fixture
def make(table):
    def build(**cfg):
        fb = ProductTuner(ProductConfig(**cfg), table, TunerParams())
        fb.inp.execute = True
        return fb
    return build


def test_idle_until_rising_edge_then_safe_start(make, table):
    fb = ProductTuner(ProductConfig(), table, TunerParams())
    feed(fb, stroke())
    assert fb.out.phase == Phase.IDLE and not fb.out.busy and fb.out.windows_evaluated == 0
    fb.inp.execute = True
    fb.cycle()
    assert fb.out.busy and fb.out.phase == Phase.SAFE_START


def test_quiet_start_goes_to_the_conservative_level(make):
    fb = make(inertia_level=6)
    feed(fb, stroke())
    assert fb.out.rule == Rule.SAFE_START_OK
    assert fb.out.phase == Phase.INERTIA and fb.out.params.stiffness == 6


def test_swinging_start_drops_two_levels_below_the_start(make):
    fb = make(inertia_level=9)
    feed(fb, stroke(osc=8.0))        # +-8 mm/s alternating: ZCR ~1 > 0.10
    assert fb.out.oscillating and fb.out.rule == Rule.SAFE_START_DROP
    assert fb.out.params.stiffness == 8        # factory level 10 - 2


def test_start_near_the_following_error_window_drops_to_the_safe_level(make):
    fb = make(following_window_mm=6.0, safe_level=2)   # 5 mm lag > 0.6 x 6 mm
    feed(fb, stroke(pos_err=5.0))
    assert fb.out.rule == Rule.SAFE_START_DROP and fb.out.params.stiffness == 2


def test_fault_during_safe_start_drops_to_the_lowest_level(make):
    fb = make(safe_level=2)
    feed(fb, stroke()[:10])
    fb.inp.fault = True
    fb.cycle()
    fb.inp.fault = False
    assert fb.out.rule == Rule.SAFE_START_DROP
    assert fb.out.update_ready and fb.out.params.stiffness == 1    # a trip: the lowest level
    assert fb.out.faults == 1


def test_repeated_faults_end_in_error(make):
    fb = make(max_faults=2)
    fb.cycle()                                 # the rising edge of execute starts the run
    for _ in range(3):
        fb.inp.fault = True
        fb.cycle()
        fb.inp.fault = False
        fb.inp.applied = True
        fb.cycle()
        fb.inp.applied = False
    assert fb.out.error and fb.out.error_id == ProductError.REPEATED_FAULTS and not fb.out.busy
    fb.inp.execute = False
    fb.cycle()
    assert not fb.out.error and fb.out.phase == Phase.IDLE


def test_inertia_steps_follow_the_torque_factor_and_keep_the_torque_gain(make):
    fb = make(inertia_step_max=2.0)
    feed(fb, stroke())                         # safe start
    level0 = fb.out.params.stiffness
    spd0 = fb.out.params.spd_gain1
    feed(fb, stroke(tf=1.5))                   # the load is 1.5 x the setting (total)
    p = fb.out.params
    assert fb.out.rule == Rule.INERTIA_STEP
    # total inertia (100 + J) x 1.5: 200 % -> 300 %, J = 200 %
    assert p.inertia_ratio_pct == pytest.approx(200.0, rel=0.02)
    assert p.stiffness < level0                # torque gain kept: lower level
    assert p.spd_gain1 * (100 + p.inertia_ratio_pct) <= spd0 * 200.0 + 1e-9


def test_settled_inertia_is_measured_twice_for_the_noise_figure(make):
    fb = make()
    feed(fb, stroke())
    feed(fb, stroke(tf=1.0))
    assert fb.out.rule == Rule.INERTIA_SETTLED
    first = stroke_metrics(*fb.window(), fb.config)["mae_pos"]
    feed(fb, stroke(tf=1.0, pos_err=5.5, sign=-1.0))
    second = stroke_metrics(*fb.window(), fb.config)["mae_pos"]
    assert fb.out.rule_counts[Rule.NOISE_REPEAT] == 1
    # the difference of the two windows relative to their mean, at least the 5 % floor
    expected = max(abs(second - first) / (0.5 * (first + second)), 0.05)
    assert second > first and fb.out.noise_pos_rel == pytest.approx(expected, rel=1e-9)
    assert fb.out.noise_vel_rel == pytest.approx(0.05)    # equal MAE_vel: the floor
    assert fb.out.phase == Phase.LEVEL and fb.out.rule == Rule.LEVEL_UP


def test_undefined_torque_factor_repeats_the_window(make):
    fb = make(min_ramp_samples=4)
    feed(fb, stroke())
    feed(fb, stroke(ramp=1))                   # 2 ramp samples < 4
    assert fb.out.rule == Rule.INERTIA_UNDEFINED and math.isnan(fb.out.torque_factor)


def test_level_search_climbs_while_better_then_refines_and_validates(make):
    fb = make()
    feed(fb, stroke())
    feed(fb, stroke())                         # settled
    feed(fb, stroke(pos_err=5.0))              # noise window -> level up
    errs = [4.0, 3.0, 2.9, 2.9]                # better, better, then no gain twice
    for e in errs:
        feed(fb, stroke(pos_err=e))
    assert fb.out.rule_counts[Rule.LEVEL_PLATEAU] == 1
    assert fb.out.phase == Phase.REFINE and fb.out.rule == Rule.POS_GAIN_UP
    # refinement: the trial does not help -> rejected; later trials likewise; validation
    for _ in range(6):
        if fb.out.phase == Phase.DONE:
            break
        feed(fb, stroke(pos_err=3.5))
    assert fb.out.rule_counts[Rule.TRIAL_REJECTED] >= 1
    assert fb.out.phase == Phase.DONE and fb.out.done and fb.out.validated


def test_oscillation_in_the_level_search_backs_off_with_the_margin(make):
    fb = make(margin_levels=1, level_step=1)
    feed(fb, stroke())
    feed(fb, stroke())
    feed(fb, stroke(pos_err=5.0))              # -> level up to 7
    feed(fb, stroke(pos_err=4.0))              # better at 7 -> 8
    level = fb.out.params.stiffness
    feed(fb, stroke(pos_err=3.0, osc=8.0))     # oscillates at 8
    assert fb.out.rule == Rule.OSC_BACK_OFF
    assert fb.out.highest_stable_level == level - 1
    assert fb.out.params.stiffness == level - 2    # one stable level below the highest stable


def test_nan_samples_are_rejected_and_the_block_goes_on(make):
    fb = make()
    fb.cycle()                                 # the rising edge of execute starts the run
    bad = [(math.nan, 0.0, 0.0, 0.0, 0.0, 0.0), (0.0, math.inf, 0.0, 0.0, 0.0, 0.0)] * 5
    feed(fb, bad + stroke())
    assert fb.out.samples_rejected == 10 and fb.out.rule == Rule.SAFE_START_OK


def test_block_metrics_agree_with_the_reference(make):
    fb = make()
    rows = stroke(tf=1.3, osc=4.0, pos_err=3.0)
    feed(fb, rows)
    w = fb.window()
    ref = stroke_metrics(*w, fb.config)
    for name in ("mae_vel", "mae_pos", "zcr", "torque_factor", "peak_pos_err_mm"):
        assert getattr(fb.out, name) == pytest.approx(ref[name], rel=1e-9), name
    assert ref["torque_factor"] == pytest.approx(1.3, rel=0.05)


def test_cycle_allocates_nothing_that_stays(make):
    fb = make()
    rows = stroke() + stroke(tf=1.2) + stroke() + stroke(sign=-1.0)
    feed(fb, rows)                 # warm up every path once
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(5):
            feed(fb, rows)
        after = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert after - before < 2000, f"traced memory grew by {after - before} bytes"


def test_bad_configuration_is_refused():
    from firmware_py.errors import ConfigError
    with pytest.raises(ConfigError):
        ProductConfig(safe_level=8, inertia_level=6)
    with pytest.raises(ConfigError):
        ProductConfig(pos_scale_step=1.0)


def _to_level_search(fb):
    """Safe start, inertia settled, noise repeat: the block is in LEVEL with a best set."""
    feed(fb, stroke())
    feed(fb, stroke())
    feed(fb, stroke(pos_err=5.0))
    assert fb.out.phase == Phase.LEVEL


def test_violent_samples_close_the_window_at_once_and_back_off(make):
    fb = make()
    _to_level_search(fb)
    rows = stroke(pos_err=4.0)
    n_before = fb.out.windows_evaluated
    # two samples 200 mm/s off at speed: the window closes there, long before its end
    wild = rows[:10] + [(400.0, 600.0, 0.0, -4.0, 0.0, 0.0), (400.0, 200.0, 0.0, -4.0, 0.0, 0.0)]
    feed(fb, wild)
    assert fb.out.windows_evaluated == n_before + 1
    assert fb.out.oscillating and fb.out.rule_counts[Rule.OSC_BACK_OFF] == 1
    assert fb.out.window_n <= 16                 # closed at the wild samples, not at rest (54)
    assert fb.out.phase == Phase.REFINE


def test_notch_on_a_fresh_fast_look_goes_onto_the_best_set_and_comes_off_when_it_swings(make):
    fb = make(notch_available=True)
    _to_level_search(fb)
    best_level = fb.best_params.stiffness
    rows = stroke(pos_err=4.0)
    feed(fb, rows[:20])
    fb.inp.fast_valid = True                     # a servo-band line far above the 100 ms RMS
    fb.inp.fast_vel_err_rms = 200.0
    fb.inp.fast_dominant_hz = 310.0
    feed(fb, rows[20:22])
    fb.inp.fast_valid = False
    feed(fb, rows[22:])
    assert fb.out.rule == Rule.NOTCH_SET
    assert fb.out.params.notch1_hz == pytest.approx(310.0)
    assert fb.out.params.stiffness == best_level     # measured on the best set first
    feed(fb, stroke(pos_err=4.0, osc=8.0))           # the notched set swings (ZCR)
    assert fb.out.rule_counts[Rule.NOTCH_REMOVED] == 1
    assert fb.best_params.notch1_hz >= 5000.0        # off again


def test_feed_forward_trial_kept_when_the_lag_falls(make):
    fb = make(vff_available=True)
    _to_level_search(fb)
    feed(fb, stroke(pos_err=4.0))
    feed(fb, stroke(pos_err=4.0))
    feed(fb, stroke(pos_err=4.0))                # no gain twice: refinement
    assert fb.out.phase == Phase.REFINE and fb.out.rule == Rule.VFF_UP
    assert fb.out.params.vel_ff_pct == pytest.approx(50.0)
    feed(fb, stroke(pos_err=2.0))                # the lag halves
    assert fb.out.rule_counts[Rule.TRIAL_KEPT] == 1
    assert fb.best_params.vel_ff_pct == pytest.approx(50.0)
