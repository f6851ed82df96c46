"""A bus-free tuning session: the emulated axis fed straight into the AutoTuner.

The same loop as the tuning session of ``tools.session.loop`` (each 100 ms log record taken under the
current parameter set goes into ``AutoTuner.cycle()``, each new set is applied to the drive),
without CANopen, files or the session's guard, so that the tuner's own behaviour can be measured
on many plants quickly (about 1 s of wall time per 100 s window). Used by
``tests/tools/test_tuner_plants.py`` and for the calibration figures in ``docs/tuner.md``.

``simulate_session(plant, program, overrides, max_windows)`` returns a dict:

| key | unit | meaning |
|---|---|---|
| before_mae_vel | mm/s | MAE_vel of the first window (the starting, factory set) |
| after_mae_vel | mm/s | MAE_vel of a fresh validation window on the final set |
| after_mae_pos, after_zcr | mm, - | the validation window's MAE_pos and zero-crossing rate |
| worst_mae_vel | mm/s | the largest MAE_vel of any window, validation included |
| guard_would_fire | bool | a window worse than 1.25 x the best so far + 0.5 mm/s (guard) |
| peak_act_trq_pct | % rated | the largest |ActTrq| of any 100 ms log record |
| faulted | bool | the drive flagged overspeed or a following-error fault (no window is set) |
| true_inertia_ratio_pct | % | the plant's true inertia ratio |
| inertia_ratio_pct | % | the tuner's final inertia setting |
| inertia_error | - | final setting / true - 1 |
| windows | windows | windows the tuner evaluated |
| converged, error_id | bool, str | the tuner's outcome |
| params_after | dict | the final TunerParams |
| trace | list of dict | per window: metrics, regime, new stiffness and inertia |
"""

from __future__ import annotations

import dataclasses

import numpy as np

from drive_emulator.axis import ServoAxis
from drive_emulator.params import DriveParams
from drive_emulator.plant import Plant
from drive_emulator.programs import TestRunConfig
from firmware_py.autotuner import AutoTuner
from firmware_py.config import TunerConfig
from firmware_py.metrics import window_metrics
from firmware_py.params import TunerParams
from firmware_py.tables import StiffnessTable

SIGNALS = ("cmd_vel", "act_vel", "cmd_pos", "act_pos", "cmd_trq", "act_trq")
GUARD_RATIO = 1.25          # as tools.session.loop.SessionOptions.guard_ratio
GUARD_MARGIN_MM_S = 0.5     # as tools.session.loop.GUARD_MARGIN_MM_S


def plant_with(ratio_pct: float | None = None, resonance_hz: float | None = None,
               base: Plant | None = None) -> Plant:
    """The default plant (or ``base``) with another true inertia ratio [%] / resonance [Hz]."""
    plant = base or Plant.default()
    changes = {}
    if ratio_pct is not None:
        changes["inertia_ratio_pct"] = float(ratio_pct)
    if resonance_hz is not None:
        changes["resonance_hz"] = float(resonance_hz)
    if not changes:
        return plant
    return dataclasses.replace(plant, load=dataclasses.replace(plant.load, **changes))


def to_drive(tp: TunerParams, base: DriveParams) -> DriveParams:
    """The tuner's set in the drive's raw resolution (as the session writes it over the bus)."""
    return dataclasses.replace(
        base, stiffness=int(tp.stiffness), inertia_ratio_pct=round(tp.inertia_ratio_pct),
        pos_gain1_per_s=round(tp.pos_gain1, 1), spd_gain1_hz=round(tp.spd_gain1, 1),
        spd_int1_ms=round(tp.spd_int1, 1), trq_filt1_ms=round(tp.trq_filt1, 2),
        pos_gain2_per_s=round(tp.pos_gain2, 1), spd_gain2_hz=round(tp.spd_gain2, 1),
        spd_int2_ms=round(tp.spd_int2, 1), trq_filt2_ms=round(tp.trq_filt2, 2),
        pos_cmd_filter_ms=round(tp.pos_cmd_filter, 1))


def simulate_session(plant: Plant, program: int, overrides: dict | None = None,
                     max_windows: int = 12, seed: int = 1) -> dict:
    """Tune ``plant`` from the factory set (Table 2) with test-run ``program`` (1 constant,
    2 variable) and ``TunerConfig(**overrides)``; at most ``max_windows`` windows, then one
    100 s validation window on the final set. Returns the dict of the module docstring."""
    cfg_kw = dict(overrides or {})
    cfg_kw.setdefault("max_windows", max_windows)
    cfg = TunerConfig(**cfg_kw)
    axis = ServoAxis(plant, DriveParams(), seed=seed)
    axis.set_enabled(True)
    axis.start_program(TestRunConfig(program=program))
    tuner = AutoTuner(cfg, StiffnessTable.load_default(), TunerParams())
    tuner.inp.execute = True
    tuner.cycle()
    dp = DriveParams()
    cur_set = axis.param_set
    next_seq = 0
    trace: list[dict] = []
    best = float("inf")
    guard = False
    peak_trq = 0.0
    finished = False
    t_end_s = (cfg.max_windows + 2) * cfg.window_n * cfg.dt_s * 1.5   # a stuck run ends too
    while not finished and axis.t_s < t_end_s:
        axis.run(10.0)
        recs = axis.log.records(next_seq, axis.log.newest_seq - next_seq + 1)
        next_seq = axis.log.newest_seq + 1
        if len(recs):
            peak_trq = max(peak_trq, float(np.max(np.abs(recs["act_trq"]))))
        for r in recs:
            if r["param_set"] != cur_set:
                continue
            i = tuner.inp
            (i.cmd_vel, i.act_vel, i.cmd_pos, i.act_pos,
             i.cmd_trq, i.act_trq) = (float(r[k]) for k in SIGNALS)
            ev = tuner.out.windows_evaluated
            tuner.cycle()
            o = tuner.out
            if o.windows_evaluated != ev:
                m = tuner.last_metrics()
                d = o.decision
                trace.append({"mae_vel": m.mae_vel, "mae_pos": m.mae_pos, "zcr": m.zcr,
                              "torque_factor": m.torque_factor, "high_count": m.high_count,
                              "regime": d.regime.name, "stiffness": d.params_after.stiffness,
                              "inertia": d.params_after.inertia_ratio_pct,
                              "inertia_factor": d.inertia_factor})
                if len(trace) > 1 and m.mae_vel > GUARD_RATIO * best + GUARD_MARGIN_MM_S:
                    guard = True
                best = min(best, m.mae_vel)
                if o.update_ready:
                    dp = to_drive(o.params, dp)
                    axis.set_params(dp)
                    cur_set = (axis.param_set + 1) & 0xFFFF
                    tuner.inp.applied = True
                    tuner.cycle()
                    tuner.inp.applied = False
            if o.done or o.error:
                finished = True
                break
    # validation: settle 1 s on the final set, then one full window
    axis.run(1.0)
    start = axis.log.newest_seq + 1
    axis.run(cfg.window_n * cfg.dt_s)
    r = axis.log.records(start, cfg.window_n)
    peak_trq = max(peak_trq, float(np.max(np.abs(r["act_trq"]))))
    m = window_metrics(*(r[k].astype(np.float64) for k in SIGNALS), cfg.dt_s, cfg)
    p = tuner.out.params
    true_ratio = float(plant.load.inertia_ratio_pct)
    before = trace[0]["mae_vel"] if trace else float("nan")
    worst = max([t["mae_vel"] for t in trace] + [m.mae_vel])
    if trace and m.mae_vel > GUARD_RATIO * best + GUARD_MARGIN_MM_S:
        guard = True
    return {
        "before_mae_vel": before,
        "after_mae_vel": m.mae_vel,
        "after_mae_pos": m.mae_pos,
        "after_zcr": m.zcr,
        "worst_mae_vel": worst,
        "guard_would_fire": guard,
        "peak_act_trq_pct": peak_trq,
        "faulted": bool(axis.following_error_fault or axis.overspeed),
        "true_inertia_ratio_pct": true_ratio,
        "inertia_ratio_pct": float(p.inertia_ratio_pct),
        "inertia_error": float(p.inertia_ratio_pct) / true_ratio - 1.0 if true_ratio else
        float("nan"),
        "windows": tuner.out.windows_evaluated,
        "converged": bool(tuner.out.converged),
        "error_id": tuner.out.error_id.name,
        "params_after": p.as_dict(),
        "trace": trace,
    }


def format_row(name: str, res: dict) -> str:
    """One line of the calibration table (allocates; for people)."""
    return (f"{name:<18} before {res['before_mae_vel']:6.2f} after {res['after_mae_vel']:6.2f} "
            f"worst {res['worst_mae_vel']:7.2f} J {res['inertia_ratio_pct']:7.1f}/"
            f"{res['true_inertia_ratio_pct']:.0f} ({100 * res['inertia_error']:+.1f} %) "
            f"w {res['windows']:2d} conv {res['converged']!s:<5} "
            f"guard {res['guard_would_fire']!s:<5} "
            f"R {res['params_after']['stiffness']} pk {res['peak_act_trq_pct']:.0f}%")
