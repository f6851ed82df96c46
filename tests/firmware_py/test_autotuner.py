"""The AutoTuner function block: states, PLCopen handshake on every cycle, sample handling,
agreement with the reference functions, and fixed memory."""

import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from firmware_py.autotuner import AutoTuner, TunerState
from firmware_py.config import TunerConfig
from firmware_py.decide import Regime, decide
from firmware_py.errors import ConfigError, TunerError
from firmware_py.metrics import preprocess, window_metrics
from firmware_py.params import TunerParams
from firmware_py.tables import SPD_GAIN

from .conftest import check_handshake, run_cycles

SIGNALS = ("cmd_vel", "act_vel", "cmd_pos", "act_pos", "cmd_trq", "act_trq")
QUIET = dict(cmd_vel=100.0, act_vel=100.0, cmd_pos=5.0, act_pos=5.0, cmd_trq=10.0, act_trq=10.0)


def feed(fb, rows, ack=True):
    """Feed samples (an iterable of 6-tuples) one per cycle, checking the handshake."""
    for sample in rows:
        for name, value in zip(SIGNALS, sample):
            setattr(fb.inp, name, float(value))
        if ack:
            fb.inp.applied = fb.out.update_ready
        fb.cycle()
        check_handshake(fb)


def oscillating(n, start=0):
    """Velocity error alternating +-3 mm/s every sample: zero-crossing rate 1.0."""
    return [(100.0, 100.0 + (3.0 if k % 2 else -3.0), 0.0, 0.0, 10.0, 10.0)
            for k in range(start, start + n)]


def test_idle_until_rising_edge_of_execute(make_tuner):
    fb = make_tuner(window_n=20)
    trace = run_cycles(fb, 5, execute=False, **QUIET)
    assert all(t["state"] == TunerState.IDLE and not t["busy"] for t in trace)
    run_cycles(fb, 1, execute=True)
    assert fb.out.busy and fb.out.state == TunerState.COLLECT


def test_execute_held_through_reset_needs_a_new_edge(make_tuner):
    fb = make_tuner(window_n=20)
    run_cycles(fb, 3, execute=True, **QUIET)
    run_cycles(fb, 2, reset=True)
    trace = run_cycles(fb, 3, reset=False)
    assert all(t["state"] == TunerState.IDLE for t in trace)


def test_quiet_signal_converges_after_two_holds_without_update(make_tuner):
    fb = make_tuner(window_n=20)
    # 20 samples fill the window, cycle 21 evaluates (hold) and stores its own sample, 19 more
    # samples make the next hop of 20, cycle 41 evaluates the second hold: converged.
    trace = run_cycles(fb, 40, execute=True, **QUIET)
    assert all(t["busy"] and not t["done"] for t in trace)
    assert fb.out.windows_evaluated == 1
    run_cycles(fb, 1)
    assert fb.out.done and fb.out.converged and not fb.out.busy
    assert fb.out.windows_evaluated == 2
    assert fb.out.decision.regime == Regime.HOLD
    assert fb.out.params == TunerParams()
    assert not any(t["update_ready"] for t in trace)
    # done stays while execute is high, clears when it falls
    assert all(t["done"] for t in run_cycles(fb, 5))
    trace = run_cycles(fb, 1, execute=False)
    assert trace[0]["state"] == TunerState.IDLE and not trace[0]["done"]


def test_update_ready_for_one_cycle_then_wait_apply_discards_samples(make_tuner):
    fb = make_tuner(window_n=20)
    fb.inp.execute = True
    feed(fb, oscillating(21), ack=False)
    assert fb.out.update_ready and fb.out.state == TunerState.WAIT_APPLY
    d = fb.out.decision
    assert d.regime == Regime.OSCILLATION
    assert fb.out.params == d.params_after and fb.out.params.stiffness == 8
    feed(fb, [(1.0, 2.0, 3.0, 4.0, 5.0, 6.0)] * 4, ack=False)   # not acknowledged yet
    assert not fb.out.update_ready and fb.out.state == TunerState.WAIT_APPLY
    fb.inp.applied = True
    feed(fb, [(1.0, 2.0, 3.0, 4.0, 5.0, 6.0)], ack=False)         # the acknowledging cycle
    fb.inp.applied = False
    assert fb.out.state == TunerState.COLLECT
    assert fb.window().shape == (6, 0)
    feed(fb, [(7.0, 7.5, 8.0, 8.5, 9.0, 9.5)] * 3, ack=False)
    w = fb.window()
    assert w.shape == (6, 3)
    assert np.all(w[:, 0] == [7.0, 7.5, 8.0, 8.5, 9.0, 9.5])


def test_rejected_samples_are_counted_and_never_stored(make_tuner):
    fb = make_tuner(window_n=20)
    fb.inp.execute = True
    feed(fb, [(1.0, 1.0, 0.0, 0.0, 0.0, 0.0)] * 3)
    bad = [(math.nan, 1, 0, 0, 0, 0), (1, math.inf, 0, 0, 0, 0), (1, 1, -math.inf, 0, 0, 0),
           (1, 1e6, 0, 0, 0, 0), (1, 1, 0, 2e7, 0, 0), (1, 1, 0, 0, 0, -5000.0)]
    feed(fb, bad)
    assert fb.out.samples_rejected == 6
    assert fb.window().shape == (6, 3)
    assert np.all(np.isfinite(fb.window()))
    assert fb.out.busy


def test_too_many_rejects_is_an_error_held_until_execute_falls(make_tuner):
    fb = make_tuner(window_n=20, max_consecutive_rejects=5)
    fb.inp.execute = True
    feed(fb, [(math.nan,) * 6] * 5)
    assert fb.out.error and fb.out.error_id == TunerError.SAMPLES_REJECTED
    trace = run_cycles(fb, 10, **QUIET)
    assert all(t["error"] and t["error_id"] == TunerError.SAMPLES_REJECTED
               and not t["done"] for t in trace)
    trace = run_cycles(fb, 1, execute=False)
    assert not trace[0]["error"] and trace[0]["error_id"] == TunerError.NONE


def test_apply_timeout_is_an_error(make_tuner):
    fb = make_tuner(window_n=20, apply_timeout_s=1.0)      # 10 cycles at 100 ms
    fb.inp.execute = True
    feed(fb, oscillating(21), ack=False)
    assert fb.out.state == TunerState.WAIT_APPLY
    feed(fb, oscillating(9), ack=False)
    assert fb.out.state == TunerState.WAIT_APPLY
    feed(fb, oscillating(1), ack=False)
    assert fb.out.error and fb.out.error_id == TunerError.APPLY_TIMEOUT


def test_max_windows_ends_done_but_not_converged(make_tuner):
    fb = make_tuner(window_n=20, max_windows=3)
    fb.inp.execute = True
    feed(fb, oscillating(200))
    assert fb.out.done and not fb.out.converged
    assert fb.out.windows_evaluated == 3
    assert fb.out.params.stiffness == 4            # 10 -> 8 -> 6 -> 4


def test_execute_falling_while_busy_aborts_to_idle(make_tuner):
    fb = make_tuner(window_n=20)
    run_cycles(fb, 10, execute=True, **QUIET)
    trace = run_cycles(fb, 1, execute=False)
    assert trace[0]["state"] == TunerState.IDLE and not trace[0]["busy"]
    assert not trace[0]["done"] and not trace[0]["error"]


def test_reset_restores_initial_params_and_clears_decision(make_tuner):
    fb = make_tuner(window_n=20)
    fb.inp.execute = True
    feed(fb, oscillating(22))
    assert fb.out.params.stiffness == 8
    run_cycles(fb, 1, reset=True)
    assert fb.out.params == TunerParams() and fb.out.decision is None
    assert fb.out.state == TunerState.IDLE and fb.out.windows_evaluated == 0


def test_hop_evaluates_sliding_window_every_hop_samples(make_tuner):
    fb = make_tuner(window_n=20, hop=5, hold_to_converge=1000, max_windows=1000,
                    zcr_deadband=0.1)          # the tiny noise must not read as oscillation
    rng = np.random.default_rng(7)
    raw = np.column_stack([np.full(100, 100.0), 100.0 + rng.uniform(-0.01, 0.01, 100),
                           np.zeros(100), np.zeros(100), np.full(100, 10.0), np.full(100, 10.0)])
    fb.inp.execute = True
    evaluated_at = []
    for k, sample in enumerate(raw):
        before = fb.out.windows_evaluated
        feed(fb, [sample])
        if fb.out.windows_evaluated > before:
            evaluated_at.append(k)
            # the evaluated window is the 20 samples before this cycle's own sample
            ref = window_metrics(*raw[k - 20:k].T, 0.1, fb.config)
            assert fb.last_metrics().mae_vel == pytest.approx(ref.mae_vel, rel=1e-12)
    # first evaluation at cycle index 20, then every 5 samples
    assert evaluated_at == list(range(20, 100, 5))


def test_invalid_initial_params_raise_config_error(table):
    with pytest.raises(ConfigError, match="spd_gain1"):
        AutoTuner(TunerConfig(), table, TunerParams(spd_gain1=0.0))


@settings(max_examples=60, deadline=None)
@given(n=st.integers(5, 30), seed=st.integers(0, 2**32 - 1),
       strategy=st.sampled_from(["table", "proportional"]),
       scale=st.sampled_from([0.5, 3.0, 30.0]))
def test_block_agrees_with_reference_functions(table, n, seed, strategy, scale):
    rng = np.random.default_rng(seed)
    raw = np.vstack([
        400.0 + rng.normal(0, 20, n),                  # cmd_vel
        400.0 + rng.normal(0, scale * 5, n),           # act_vel
        np.cumsum(rng.normal(0, 1, n)),                # cmd_pos
        np.cumsum(rng.normal(0, 1, n)) + rng.normal(0, scale, n),
        rng.normal(0, 30, n),                          # cmd_trq
        rng.normal(0, 30, n),                          # act_trq
    ])
    cfg = TunerConfig(window_n=n, strategy=strategy, min_high_count=1)
    fb = AutoTuner(cfg, table, TunerParams())
    fb.inp.execute = True
    feed(fb, raw.T, ack=False)
    assert fb.out.state == TunerState.EVALUATE
    feed(fb, [raw[:, -1]], ack=False)
    assert fb.out.windows_evaluated == 1
    ref_m = window_metrics(*raw, cfg.dt_s, cfg)
    got = fb.last_metrics()
    for name in ("mae_vel", "mae_pos", "zcr", "sigma_trq", "sigma_vel", "max_abs_acc",
                 "asymmetry", "torque_factor"):
        assert getattr(got, name) == pytest.approx(getattr(ref_m, name), rel=1e-9, abs=1e-12,
                                                   nan_ok=True), name
    # decisions can only differ where a metric sits within rounding of a threshold
    for value, edge in ((ref_m.zcr, cfg.zcr_threshold), (ref_m.mae_vel, 5.0),
                        (ref_m.mae_pos, 2.0), (ref_m.sigma_trq, 3.0), (ref_m.max_abs_acc, 50.0)):
        assume(abs(value - edge) > 1e-9)
    ref_d = decide(ref_m, TunerParams(), cfg, table)
    d = fb.out.decision
    assert d.regime == ref_d.regime and d.rules_fired == ref_d.rules_fired
    for key, value in ref_d.params_after.as_dict().items():
        assert getattr(d.params_after, key) == pytest.approx(value, rel=1e-9), key


def test_block_window_equals_reference_preprocess(make_tuner):
    cfg = dict(window_n=50, lowpass_tau_s=0.25, moving_average_n=4)
    fb = make_tuner(**cfg)
    rng = np.random.default_rng(3)
    raw = rng.normal(0, 50, (6, 37))
    fb.inp.execute = True
    feed(fb, raw.T)
    expected = np.vstack([preprocess(row, fb.config) for row in raw])
    assert np.allclose(fb.window(), expected, rtol=1e-12, atol=1e-9)


def test_cycle_allocates_nothing_over_200000_cycles(table):
    """200,000 cycles with evaluations, updates and acknowledgements, after a warm-up, under
    tracemalloc: traced memory must not grow. A leak of one object per evaluation (about 200
    evaluations) would add kilobytes; the bound leaves room for a few interned ints only."""
    cfg = TunerConfig(hold_to_converge=10**9, max_windows=10**9, lowpass_tau_s=0.2,
                      moving_average_n=3)
    fb = AutoTuner(cfg, table, TunerParams())
    rng = np.random.default_rng(0)
    period = 3000
    noise = rng.normal(0, 3, period).tolist()
    trq = rng.normal(10, 1, period).tolist()
    inp, out = fb.inp, fb.out
    inp.execute = True

    def run(cycles):
        for k in range(cycles):
            j = k % period
            inp.cmd_vel = 400.0
            inp.act_vel = 400.0 + noise[j]
            inp.cmd_pos = 0.0
            inp.act_pos = 0.0
            inp.cmd_trq = 10.0
            inp.act_trq = trq[j]
            inp.applied = out.update_ready
            fb.cycle()

    run(5000)
    evaluated = out.windows_evaluated
    tracemalloc.start()
    try:
        run(2000)
        before = tracemalloc.get_traced_memory()[0]
        run(200_000)
        after = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert out.windows_evaluated - evaluated >= 150
    assert out.busy
    assert after - before < 256


def test_overflowing_window_is_error_nonfinite_without_param_change(make_tuner):
    # plausibility limits opened wide: +-1e308 are stored, their difference overflows to inf
    fb = make_tuner(window_n=10, max_abs_vel_mm_s=1.5e308)
    fb.inp.execute = True
    feed(fb, [(1e308, -1e308, 0.0, 0.0, 10.0, 10.0)] * 11)
    assert fb.out.error and fb.out.error_id == TunerError.NONFINITE_WINDOW
    assert fb.out.decision.regime == Regime.ERROR
    assert fb.out.params == TunerParams() and fb.out.windows_evaluated == 1


def test_tuner_lowers_stiffness_until_a_fake_drive_stops_oscillating(table):
    """A stand-in drive whose velocity loop rings (error +-3 mm/s every sample) above 50 Hz
    velocity gain and tracks with a steady 1 mm/s error below. From level 10 (75 Hz) the tuner
    must go 10 -> 8 (60.6 Hz, still ringing) -> 6 (46.1 Hz, quiet), then hold twice: converged
    after 4 windows, acknowledging each update the way a session would."""
    fb = AutoTuner(TunerConfig(window_n=50), table, TunerParams())
    drive_gain = TunerParams().spd_gain1
    fb.inp.execute = True
    levels = []
    for k in range(1000):
        ringing = drive_gain > 50.0
        err = (3.0 if k % 2 else -3.0) if ringing else 1.0
        feed(fb, [(400.0, 400.0 - err, 0.1 * k, 0.1 * k, 10.0, 10.0)], ack=False)
        fb.inp.applied = False
        if fb.out.update_ready:
            drive_gain = fb.out.params.spd_gain1          # the session writes the drive ...
            levels.append(fb.out.params.stiffness)
            fb.inp.applied = True                         # ... and acknowledges next cycle
        if fb.out.done:
            break
    assert levels == [8, 6]
    assert fb.out.done and fb.out.converged and fb.out.windows_evaluated == 4
    assert fb.out.params.spd_gain1 == table.value(SPD_GAIN, 6) and drive_gain < 50.0
    assert fb.out.decision.regime == Regime.HOLD


def test_unsettled_inertia_never_counts_as_hold_so_run_ends_unconverged(make_tuner):
    # QUIET has no acceleration: the torque factor is undefined, so the inertia is not
    # measured and no hold counts; the run ends at max_windows (3), done but not converged.
    fb = make_tuner(window_n=20, inertia_settle_tol=0.05, max_windows=3)
    run_cycles(fb, 61, execute=True, ack=True, **QUIET)
    assert fb.out.windows_evaluated == 3
    assert fb.out.done and not fb.out.converged
    assert fb.out.decision.regime == Regime.HOLD and not fb.out.decision.inertia_settled


def _ceiling_run(make_tuner, **cfg):
    """Window 1 oscillates at R10 (-> R8); windows 2.. show a steady 8 mm/s tracking error."""
    fb = make_tuner(window_n=20, max_windows=6, **cfg)
    fb.inp.execute = True
    levels = []
    feed(fb, oscillating(21))
    levels.append(fb.out.params.stiffness)
    lagging = (100.0, 92.0, 0.0, 0.0, 10.0, 10.0)
    for _ in range(200):
        feed(fb, [lagging])
        if fb.out.update_ready:
            levels.append(fb.out.params.stiffness)
        if fb.out.done:
            break
    return fb, levels


def test_level_ceiling_remembers_oscillating_level_and_converges_below_it(make_tuner):
    # R10 oscillated: tracking from R8 may go to 9 (< 10) only; then tracking is held (hold
    # regime) twice: converged at R9.
    fb, levels = _ceiling_run(make_tuner, osc_level_ceiling=True)
    assert levels == [8, 9]
    assert fb.out.done and fb.out.converged and fb.out.params.stiffness == 9


def test_without_level_ceiling_tracking_returns_to_the_oscillating_level(make_tuner):
    fb, levels = _ceiling_run(make_tuner)
    assert levels[:3] == [8, 10, 12]


def test_torque_gain_kept_over_successive_inertia_steps_without_rounding_drift(make_tuner):
    # Every window: ramps with ActTrq = 1.5 x CmdTrq and no velocity error, so eq. 5 reads 1.5
    # and the regime holds; J 100 -> 150 -> 225 -> 337.5 -> 506.25. The kept torque gain is the
    # factory set's 75 Hz x (100 + 100) = 15000; the 400 W table (level: Hz 2: 17.2, 3: 24.4,
    # 4: 31.7, 6: 46.1, 7: 53.3, 8: 60.6):
    # 15000 / 250 = 60.0 -> 7; / 325 = 46.15 -> 6; / 437.5 = 34.3 -> 4; / 606.25 = 24.7 -> 3.
    # Rounding from each rounded set instead: 53.3 x 250 / 325 = 41.0 -> 5; 38.9 x 325 / 437.5
    # = 28.9 -> 3; 24.4 x 437.5 / 606.25 = 17.6 -> 2, i.e. 7, 5, 3, 2.
    fb = make_tuner(window_n=20, min_high_count=1, max_windows=4, inertia_settle_tol=0.05,
                    inertia_keeps_torque_gain=True)
    fb.inp.execute = True
    levels = []
    k = 0
    for _ in range(400):
        v = 100.0 if k % 10 in (1, 2, 3, 4, 5) else 0.0
        ramp = k % 10 in (1, 6)
        ct = (10.0 if k % 10 == 1 else -10.0) if ramp else 0.0
        feed(fb, [(v, v, 0.0, 0.0, ct, 1.5 * ct)])
        k += 1
        if fb.out.update_ready:
            assert fb.out.decision.metrics.torque_factor == pytest.approx(1.5)
            levels.append(fb.out.params.stiffness)
        if fb.out.done:
            break
    assert levels == [7, 6, 4, 3]
    assert fb.out.params.inertia_ratio_pct == pytest.approx(506.25)
