"""`servotune bench --part tuner`: the cost of the auto-tuner function block.

Figures (medians of many repetitions, time.perf_counter):
  cycle_us                           one sample cycle (COLLECT scan) of AutoTuner
  evaluation_us_n1000                one EVALUATE scan, N = 1000 window (metrics + decision)
  reference_window_metrics_us_n1000  the allocating reference window_metrics, N = 1000
  reference_decide_us                the allocating reference decide()
Signals: 400 mm/s with 3 mm/s velocity noise, so every window is decided and most change
the parameters (the worst case: an update, WAIT_APPLY, and a fresh window each time).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from firmware_py.autotuner import AutoTuner, TunerState
from firmware_py.config import TunerConfig
from firmware_py.decide import decide
from firmware_py.metrics import window_metrics
from firmware_py.params import TunerParams
from firmware_py.tables import StiffnessTable
from tools.stiffness import default_table


def _measure_block(cfg: TunerConfig, table: StiffnessTable, evaluations: int):
    """Median seconds of a COLLECT scan and of an EVALUATE scan, timed one scan at a time."""
    fb = AutoTuner(cfg, table, TunerParams())
    rng = np.random.default_rng(1)
    period = 5000
    noise = rng.normal(0.0, 3.0, period).tolist()
    trq = rng.normal(10.0, 1.0, period).tolist()
    inp, out = fb.inp, fb.out
    inp.execute = True
    clock = time.perf_counter
    collect_s: list[float] = []
    evaluate_s: list[float] = []
    k = 0
    while len(evaluate_s) < evaluations:
        j = k % period
        inp.cmd_vel = 400.0
        inp.act_vel = 400.0 + noise[j]
        inp.cmd_pos = 0.1 * k
        inp.act_pos = 0.1 * k
        inp.cmd_trq = 10.0
        inp.act_trq = trq[j]
        inp.applied = out.update_ready
        state = out.state
        t0 = clock()
        fb.cycle()
        t1 = clock()
        if state == TunerState.EVALUATE:
            evaluate_s.append(t1 - t0)
        elif state == TunerState.COLLECT and out.state == TunerState.COLLECT:
            collect_s.append(t1 - t0)
        k += 1
    return (statistics.median(collect_s), statistics.median(evaluate_s),
            len(collect_s), len(evaluate_s))


def run(quick: bool) -> dict:
    evaluations = 20 if quick else 150
    ref_reps = 30 if quick else 300
    decide_reps = 2000 if quick else 20000
    table = default_table()
    cfg = TunerConfig(hold_to_converge=10**9, max_windows=10**9)
    rng = np.random.default_rng(2)
    collect, evaluate, n_collect, n_eval = _measure_block(cfg, table, evaluations)
    pre_cfg = TunerConfig(hold_to_converge=10**9, max_windows=10**9, lowpass_tau_s=0.3,
                          moving_average_n=5)
    collect_pre, _, _, _ = _measure_block(pre_cfg, table, max(2, evaluations // 10))
    clock = time.perf_counter
    n = cfg.window_n
    t = np.arange(n) * cfg.dt_s
    window = (np.full(n, 400.0), 400.0 + rng.normal(0, 3, n), 40.0 * t,
              40.0 * t + rng.normal(0, 1, n), rng.normal(0, 30, n), rng.normal(0, 30, n))
    ref_s = []
    for _ in range(ref_reps):
        t0 = clock()
        m = window_metrics(*window, cfg.dt_s, cfg)
        ref_s.append(clock() - t0)
    params = TunerParams()
    batch = 100
    dec_s = []
    for _ in range(decide_reps // batch):
        t0 = clock()
        for _ in range(batch):
            decide(m, params, cfg, table)
        dec_s.append((clock() - t0) / batch)
    us = 1e6
    return {
        "cycle_us": collect * us,
        "cycle_us_with_lowpass_and_moving_average": collect_pre * us,
        "evaluation_us_n1000": evaluate * us,
        "reference_window_metrics_us_n1000": statistics.median(ref_s) * us,
        "reference_decide_us": statistics.median(dec_s) * us,
        "evaluations_measured": n_eval,
        "cycles_measured": n_collect,
    }
