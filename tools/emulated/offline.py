"""The whole offline flow of Zhao et al. (2015) on an in-process ``drive_emulator.zhao`` model.

sweep (the drive's sine generator, 1-50 Hz log-spaced) -> eqs. 12-15 per frequency -> transfer
function fit -> parameter groups and physical values -> Fibonacci tuning of Kp, Kd, Kaff on the
identified model along the trajectories (eq. 18) -> Ziegler-Nichols on the identified model ->
validation of both sets on the drive model itself, closed through the real
``firmware_py.pdff.PdffController`` block at the controller period (position sampled, command
applied one cycle later, as over CANopen with SYNC): step response (2 % settling, overshoot) and
the eq. 18 tracking cost. The same flow over the bus is ``tools.ident``; this module starts the
emulated drive in-process and calls it directly.
"""

from __future__ import annotations

import math
import time

import numpy as np

from drive_emulator.zhao import ZhaoDrive
from firmware_py.pdff import PdffConfig, PdffController
from tools.model import IdentError
from tools.model.optimize import TuneConfig, tune
from tools.model.pipeline import Sweep, SweepConfig, default_trajectories
from tools.model.simulate import (Gains, PlantModel, SimResult, Trajectory, step_metrics,
                                  step_trajectory, stroke)
from tools.model.sinefit import frequency_point
from tools.model.tffit import (Datasheet, fit_errors, fit_tf, freqresp, groups,
                               physical_values)
from tools.model.zn import ultimate_gain, zn_pd

__all__ = ["sweep", "run_on_drive", "run_offline"]


def sweep(drive: ZhaoDrive, cfg: SweepConfig = SweepConfig()) -> Sweep:
    """Excite the drive at each frequency from rest and estimate the response (eqs. 12-15)."""
    if cfg.f_max_hz >= drive.rate_hz / 2:
        raise IdentError(f"sweep top {cfg.f_max_hz} Hz is at or above the trace's Nyquist limit "
                         f"{drive.rate_hz / 2:g} Hz: raise the trace rate or lower the top")
    if not (0 < cfg.f_min_hz < cfg.f_max_hz and cfg.count >= 2):
        raise IdentError("sweep needs 0 < f_min < f_max and at least 2 frequencies")
    freqs = np.logspace(math.log10(cfg.f_min_hz), math.log10(cfg.f_max_hz), cfg.count)
    h = np.empty(cfg.count, dtype=complex)
    samples = 0
    sim_s = 0.0
    for i, f in enumerate(freqs):
        drive.reset()
        periods = max(2, math.ceil(cfg.record_s * f))
        n = int(round(periods * drive.rate_hz / f))
        settle = max(cfg.settle_periods / f, cfg.min_settle_s)
        t, u, y = drive.run_sine(cfg.amplitude_radps, float(f), n, settle_s=settle)
        h[i] = frequency_point(t, u, y, float(f))
        samples += n
        sim_s += settle + n / drive.rate_hz
    return Sweep(freqs, h, samples, sim_s)


def run_on_drive(drive: ZhaoDrive, gains: Gains, traj: Trajectory,
                 cfg: TuneConfig = TuneConfig()) -> SimResult:
    """Close the loop through the PdffController block on the drive model (rate = 1 / period).

    The drive must step at the controller period. The command computed from the position sampled
    at cycle k is applied during cycle k+1 (``io_delay_cycles`` = 1), like an RPDO after SYNC.
    """
    if abs(drive.period_s - traj.period_s) > 1e-12:
        raise IdentError("the drive must step at the controller period for closed-loop runs")
    drive.reset()
    block = PdffController(PdffConfig(period_s=traj.period_s, vel_limit_radps=cfg.vel_limit_radps))
    n = traj.pos_rad.size
    act = np.empty(n)
    ucmd = np.empty(n)
    pending = 0.0
    sat = 0
    load_now = drive.load_inertia_kgm2
    block.inp.kp, block.inp.kd, block.inp.kaff = gains.kp_per_s, gains.kd, gains.kaff_s
    block.inp.execute = True
    for k in range(n):
        if traj.load_inertia_kgm2 is not None:
            want = float(traj.load_inertia_kgm2[k])
            if abs(want - load_now) > 0.002 * (drive.params.rotor_inertia_kgm2 + load_now):
                drive.set_load_inertia(want)
                load_now = want
        act[k] = drive.position_rad
        block.inp.cmd_pos = float(traj.pos_rad[k])
        block.inp.cmd_vel = float(traj.vel_radps[k])
        block.inp.cmd_acc = float(traj.acc_radps2[k])
        block.inp.act_pos = act[k]
        block.cycle()
        if block.out.error:
            raise IdentError(f"the controller block stopped with {block.out.error_id.name}")
        ucmd[k] = block.out.vel_cmd
        sat += block.out.saturated
        if cfg.io_delay_cycles:
            applied, pending = pending, block.out.vel_cmd
        else:
            applied = block.out.vel_cmd
        drive.step(applied)
    return SimResult(np.arange(n) * traj.period_s, traj.pos_rad, act, ucmd, traj.pos_rad - act, sat)


def run_offline(drive: ZhaoDrive | None = None, sweep_cfg: SweepConfig = SweepConfig(),
                tune_cfg: TuneConfig = TuneConfig(), datasheet: Datasheet | None = None,
                trajectories: list[Trajectory] | None = None, step_rad: float = 0.1,
                include_stroke: bool = True, plot_dir=None) -> dict:
    """Identify, tune, compare. Returns the document described in issue 7 (plus details).

    ``include_stroke`` adds, per parameter set, the mean-square following error along the
    10,000 mm stroke (no load, 20 mm lead, 600 mm/s peak) run on the drive model: a validation
    figure only, the stroke is not part of the tuning cost unless passed in ``trajectories``.
    """
    wall0 = time.perf_counter()
    drive = drive if drive is not None else ZhaoDrive(rate_hz=2000.0, noise_radps=0.05, seed=7)
    p = drive.params
    if datasheet is None:
        datasheet = Datasheet(torque_constant_nm_per_a=p.torque_constant_nm_per_a,
                              back_emf_v_s_per_rad=p.back_emf_v_s_per_rad,
                              rotor_inertia_kgm2=p.rotor_inertia_kgm2,
                              stator_resistance_ohm=p.stator_resistance_ohm,
                              current_feedback_v_per_a=p.current_feedback_v_per_a)
    if datasheet.rotor_inertia_kgm2 is None:
        raise IdentError("the datasheet must give the rotor inertia (J') to scale load inertias")
    t_sweep = time.perf_counter()
    sw = sweep(drive, sweep_cfg)
    sweep_wall_s = time.perf_counter() - t_sweep
    fit = fit_tf(sw.freq_hz, sw.response, nb=1, na=3)
    hf = freqresp(fit.num, fit.den, sw.freq_hz)
    amp_err, ph_err = fit_errors(sw.response, hf)
    dense = np.logspace(math.log10(sweep_cfg.f_min_hz), math.log10(sweep_cfg.f_max_hz), 200)
    true_amp_err, true_ph_err = fit_errors(drive.frequency_response(dense),
                                           freqresp(fit.num, fit.den, dense))
    grp = groups(fit, p.speed_gain_kpv, p.speed_integral_kiv, p.command_v_per_radps)
    phys = physical_values(grp, datasheet, p.command_v_per_radps)
    plant = PlantModel(fit.num, fit.den, datasheet.rotor_inertia_kgm2)
    trajs = trajectories if trajectories is not None else default_trajectories(tune_cfg.period_s)
    tuned = tune(plant, trajs, tune_cfg)
    ult = ultimate_gain(plant, tune_cfg.period_s, tune_cfg.io_delay_cycles)
    zn = zn_pd(ult)

    # validation on the drive model itself at the controller period
    vdrive = ZhaoDrive(p, rate_hz=1.0 / tune_cfg.period_s, noise_radps=drive.noise_radps, seed=11)
    loads = [t.load_inertia_kgm2 for t in trajs if t.load_inertia_kgm2 is not None]
    mid_load = float(np.mean(np.concatenate(loads))) if loads else 0.0
    st = step_trajectory(step_rad, 0.3, tune_cfg.period_s)
    st = Trajectory("step", st.period_s, st.pos_rad, st.vel_radps, st.acc_radps2,
                    np.full(st.pos_rad.shape, mid_load))
    k0 = int(np.argmax(st.pos_rad > 0))
    comparison = []
    responses = {}
    for name, g in (("fibonacci", tuned.gains), ("ziegler_nichols", zn)):
        sr = run_on_drive(vdrive, g, st, tune_cfg)
        m = step_metrics(sr, step_rad, k0)
        mse = sum(t.weight * run_on_drive(vdrive, g, t, tune_cfg).mse_rad2 for t in trajs)
        responses[name] = sr
        entry = {"name": name, "settling_ms": m.settling_ms, "overshoot_pct": m.overshoot_pct,
                 "tracking_mse": mse, "kp_per_s": g.kp_per_s, "kd": g.kd, "kaff_s": g.kaff_s}
        if include_stroke:
            sk = run_on_drive(vdrive, g, stroke(period_s=tune_cfg.period_s), tune_cfg)
            entry["stroke_mse_rad2"] = sk.mse_rad2
            entry["stroke_max_error_rad"] = float(np.max(np.abs(sk.error_rad)))
        comparison.append(entry)
    by = {c["name"]: c for c in comparison}
    reduction = {k: 100.0 * (1.0 - by["fibonacci"][k] / by["ziegler_nichols"][k])
                 if by["ziegler_nichols"][k] not in (0.0, math.inf) else None
                 for k in ("settling_ms", "overshoot_pct", "tracking_mse")}
    doc = {
        "fit.max_amp_err_db": amp_err,
        "fit.max_phase_err_deg": ph_err,
        "fit.true_max_amp_err_db": true_amp_err,
        "fit.true_max_phase_err_deg": true_ph_err,
        "model": {"num": list(fit.num), "den": list(fit.den)},
        "groups": {"alpha_ratio": grp.alpha_ratio, "drive_gain_per_v_s3": grp.drive_gain_per_v_s3,
                   "emf_gain_per_s2": grp.emf_gain_per_s2, "elec_pole_per_s": grp.elec_pole_per_s,
                   "drive_gain_mismatch": grp.drive_gain_mismatch},
        "physical": {"solved": {n: getattr(phys.values, n) for n in phys.solved},
                     "unresolved": list(phys.unresolved),
                     "consistency": dict(phys.consistency)},
        "gains.kp": tuned.gains.kp_per_s,
        "gains.kd": tuned.gains.kd,
        "gains.kaff": tuned.gains.kaff_s,
        "gains.units": {"kp": "1/s", "kd": "-", "kaff": "s"},
        "tuning": {"cost_rad2": tuned.cost_rad2, "evaluations": tuned.evaluations,
                   "kp_range_per_s": list(tuned.kp_range_per_s), "kd_range": list(tuned.kd_range),
                   "kaff_range_s": list(tune_cfg.kaff_range_s),
                   "rounds": [{"pass": r.pass_index, "parameter": r.parameter,
                               "evaluations": r.search.evaluations,
                               "bracket": [r.search.lo, r.search.hi]} for r in tuned.rounds]},
        "ziegler_nichols": {"ku_per_s": ult.ku_per_s, "tu_s": ult.tu_s},
        "validation_load_inertia_kgm2": mid_load,
        "comparison": comparison,
        "reduction_vs_zn_pct": reduction,
        "sweep": {"frequencies": int(sw.freq_hz.size), "samples": sw.samples,
                  "simulated_s": sw.simulated_s, "wall_s": sweep_wall_s},
        "wall_s": time.perf_counter() - wall0,
    }
    if plot_dir is not None:
        from pathlib import Path
        from tools.model import plots
        d = Path(plot_dir)
        plots.bode(d / "bode.png", sw.freq_hz, sw.response, fit)
        plots.tuning_rounds(d / "tuning_rounds.png", tuned)
        plots.step_responses(d / "step_responses.png", responses, step_rad)
        doc["plots"] = [str(d / n) for n in ("bode.png", "tuning_rounds.png", "step_responses.png")]
    return doc
