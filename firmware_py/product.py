"""The product's tuning method: one named rule set as a function block (IEC 61131-3 style).

``ProductTuner(config, table, initial_params)`` is stepped once per 100 ms log record like
``AutoTuner``: write ``inp``, call ``cycle()``, read ``out``. It builds on the paper's pieces
(Karakaya et al.: eq. 5/6 inertia estimate with bounded steps, the stiffness table with
piecewise-linear interpolation (eq. 9), gains 2 scaled with gains 1 (eqs. 10-12), the score of
eq. 8 with both errors) and adds what real drives' auto-tuners do (docs/tuner.md, "The product
method", cites /work/shared/reference for each rule).

Windows are one stroke of the test-run program: a window opens at the first settled sample at
rest and closes when the commanded motion has come back to rest, so every window holds the same
ramps and plateaus and two windows compare like with like. After every parameter write the
block discards ``settle_samples`` records (counted in ``out.samples_skipped``) and then waits for
rest before the next window opens. Memory is fixed at construction (``array('d')`` buffers of
``capacity`` samples); ``cycle()`` builds no list, dict, string or array.

Phases (``Phase``, PLC step numbers)::

    IDLE --execute rising--> SAFE_START: one window on the start set
    SAFE_START --swings / trips / near supervision--> INERTIA at safe_level   (safe_start_drop)
    SAFE_START --fine--> INERTIA at min(level, inertia_level)                  (safe_start_ok)
    INERTIA: eq. 5 torque factor per window, total inertia x clamp(f) (inertia_step), until
             |f - 1| <= inertia_tol (inertia_settled) or inertia_max_steps (inertia_step_limit);
             the settled window is repeated once: the two give the noise figure (noise_repeat)
    LEVEL:   level + 1 per window (level_up) while the score falls beyond the noise; an
             oscillation (fast look or 100 ms ZCR) sets notch 1 at the measured frequency once
             (notch_set) where the drive has notches, else ends the search (osc_back_off,
             margin_levels below the highest stable level); peaks near the drive's supervision
             end it too (supervision_margin); no gain beyond noise twice ends it (level_plateau)
    REFINE:  position-gain scale x pos_scale_step (pos_gain_up), velocity feed-forward
             + vff_step_pct (vff_up) where the drive has it, a lower inertia setting
             (inertia_setting_lower); a trial is kept (trial_kept) only when the score falls
             beyond the noise and neither MAE_vel nor MAE_pos rises beyond it, else the best set
             goes back (trial_rejected)
    VALIDATE: one window on the final set (validate) --> DONE
    a fault reported by the caller (inp.fault): back to the best set with the level two below
             the one that tripped (fault_back_off), or to safe_level from the start (safe_start_drop)

Handshake (PLCopen): work starts on the rising edge of ``execute``; ``busy`` while working;
``done`` and ``error`` are never both true; ``update_ready`` is true for one cycle when
``out.params`` holds a set to write; the caller writes it and sets ``inp.applied``. Every
decision is ``out.rule`` (a ``Rule``) with the window's metrics in ``out``; ``rule_counts``
counts how often each rule fired.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from enum import IntEnum

from firmware_py.errors import ConfigError
from firmware_py.params import PARAM_FIELDS, ParamLimits, TunerParams
from firmware_py.tables import POS_GAIN, SPD_GAIN, SPD_INT, TRQ_FILT, StiffnessTable

__all__ = ["ProductConfig", "ProductTuner", "ProductIn", "ProductOut", "Phase", "Rule",
           "ProductError", "stroke_metrics", "HAS_NOTCH"]

HAS_NOTCH = "notch1_hz" in PARAM_FIELDS      # the drive family's parameter set has notches


class Phase(IntEnum):
    IDLE = 0
    SAFE_START = 10
    INERTIA = 20
    INERTIA_SET = 25
    LEVEL = 30
    REFINE = 40
    VALIDATE = 50
    DONE = 90
    ERROR = 99


class Rule(IntEnum):
    """Every decision the block takes; the reason of each is in docs/tuner.md."""

    NONE = 0
    SAFE_START_OK = 1
    SAFE_START_DROP = 2
    INERTIA_STEP = 3
    INERTIA_SETTLED = 4
    INERTIA_UNDEFINED = 5
    INERTIA_STEP_LIMIT = 6
    NOISE_REPEAT = 7
    LEVEL_UP = 8
    LEVEL_PLATEAU = 9
    OSC_BACK_OFF = 10
    NOTCH_SET = 11
    SUPERVISION_MARGIN = 12
    LEVEL_MAX = 13
    POS_GAIN_UP = 14
    VFF_UP = 15
    INERTIA_SETTING_LOWER = 16
    TRIAL_KEPT = 17
    TRIAL_REJECTED = 18
    VALIDATE = 19
    FAULT_BACK_OFF = 20
    NONFINITE = 21
    WINDOW_LIMIT = 22
    ZCR_IS_NOISE = 23
    INERTIA_SETTING_START = 24
    INERTIA_CAP = 25
    NOTCH_REMOVED = 26


RULE_TEXT = {
    Rule.SAFE_START_OK: "start set runs without swings: inertia estimation at a conservative level",
    Rule.SAFE_START_DROP: "start set swings, trips or nears the supervision: begin at the safe level",
    Rule.INERTIA_STEP: "inertia setting scaled by the bounded torque factor (eqs. 5-6)",
    Rule.INERTIA_SETTLED: "torque factor within the inertia tolerance: estimate settled",
    Rule.INERTIA_UNDEFINED: "too few ramp samples for eq. 5: window repeated",
    Rule.INERTIA_STEP_LIMIT: "inertia still moving after the step limit: level search begins",
    Rule.NOISE_REPEAT: "same set measured twice: window-to-window noise figure",
    Rule.LEVEL_UP: "stiffness level one up (eq. 9 gains, eqs. 10-12 gains 2)",
    Rule.LEVEL_PLATEAU: "no gain beyond the noise: level search ends at the best level",
    Rule.OSC_BACK_OFF: "oscillation: level set margin_levels below the highest stable one",
    Rule.NOTCH_SET: "oscillation at a servo-band frequency: notch 1 set there, level retried",
    Rule.SUPERVISION_MARGIN: "peaks near the following-error / over-speed / torque limits: back off",
    Rule.LEVEL_MAX: "stiffness level at its limit",
    Rule.POS_GAIN_UP: "trial: position gains scaled up (off-table)",
    Rule.VFF_UP: "trial: velocity feed-forward up",
    Rule.INERTIA_SETTING_LOWER: "trial: inertia setting below the estimate (two-mass loads)",
    Rule.TRIAL_KEPT: "trial better beyond the noise, neither error worse: kept",
    Rule.TRIAL_REJECTED: "trial not better beyond the noise or an error worse: best set back",
    Rule.VALIDATE: "validation window on the final set",
    Rule.FAULT_BACK_OFF: "drive fault: best set back, level capped two below the faulted one",
    Rule.NONFINITE: "window with a NaN or an infinity: not used, window repeated",
    Rule.WINDOW_LIMIT: "window limit reached: the best set measured is validated",
    Rule.INERTIA_SETTING_START: "trial: the start inertia setting at the same real torque gain",
    Rule.INERTIA_CAP: "inertia setting capped where the lowest level keeps the torque gain",
    Rule.NOTCH_REMOVED: "a trip with a notch placed: the notch is taken off and not retried",
    Rule.ZCR_IS_NOISE: "ZCR above threshold even at the lowest level: it is the plant's noise",
}


class ProductError(IntEnum):
    NONE = 0
    APPLY_TIMEOUT = 1       # the caller did not acknowledge a set within apply_timeout_s
    REPEATED_FAULTS = 2     # the drive faulted even at the safe level


@dataclass(frozen=True, slots=True)
class ProductConfig:
    """Every number of the product method (units in the names; reasons in docs/tuner.md)."""

    dt_s: float = 0.1                   # log period [s]
    capacity: int = 1200                # longest window [samples] (120 s of stroke)
    min_window_n: int = 20              # a shorter "stroke" is no window [samples]
    motion_mm_s: float = 1.0            # |CmdVel| above this is motion [mm/s]
    settle_samples: int = 2             # discarded after every write [samples]
    safe_level: int = 2                 # where a start set that swings begins
    inertia_level: int = 6              # conservative level of the inertia phase
    inertia_step_max: float = 2.0       # one window scales the total inertia by at most this
    inertia_tol: float = 0.05           # |f - 1| at or below this: the estimate has settled
    inertia_max_steps: int = 10
    lag_samples: int = 2                # eq. 5 sums over this many samples after a ramp sample
    min_ramp_samples: int = 4           # fewer ramp samples: eq. 5 undefined
    min_cmd_trq_pct: float = 1.0        # a ramp sample needs |CmdTrq| >= this [% rated]
    score_vel_mm_s: float = 5.0         # eq. 8 thresholds as the scales of the score
    score_pos_mm: float = 2.0
    noise_floor_rel: float = 0.05       # the noise figure is at least 5 % of the metric
    noise_k: float = 2.0                # "worse" = beyond noise_k x the noise figure
    zcr_deadband_mm_s: float = 3.0      # the 100 ms ZCR's hysteresis (the drive's velocity noise)
    zcr_threshold: float = 0.10         # eq. 7
    osc_rms_ratio: float = 2.0          # fast-look RMS above this x the 100 ms RMS: oscillation
    servo_band_hz: float = 15.0         # a dominant fast-look frequency above this is no motion
    margin_levels: int = 1              # below the highest stable level
    level_step: int = 2                 # levels per step of the search (Fuji: "about 2 points")
    max_level_windows: int = 14
    max_windows: int = 40               # the run validates its best set after this many
    pos_scale_step: float = 1.5
    pos_scale_max: float = 4.0
    vff_step_pct: float = 20.0
    vff_max_pct: float = 100.0              # the whole command velocity fed forward
    inertia_lower_factor: float = 0.7
    following_window_mm: float = math.inf   # the drive's 0x6065 [mm]; inf = not known
    overspeed_mm_s: float = math.inf        # the drive's over-speed limit [mm/s]
    torque_limit_pct: float = math.inf      # the drive's torque limit [% rated]
    supervision_frac: float = 0.6           # peaks above this fraction of a limit: back off
    violent_ratio: float = 5.0              # fast-look RMS above this x the best MAE_vel ...
    violent_mm_s: float = 20.0              # ... + this [mm/s], or two 100 ms samples beyond twice
                                            # the best window's peak error + this: closed at once
    apply_timeout_s: float = 30.0
    max_faults: int = 3
    notch_width: float = 0.5                # -3 dB bandwidth / centre of a placed notch (Q = 2)
    notch_min_hz: float = 50.0              # the drive's notch range [Hz]
    notch_max_hz: float = 4999.0
    vff_available: bool = False             # the drive profile maps vel_ff_pct
    notch_available: bool = HAS_NOTCH       # the drive profile maps notch 1
    limits: ParamLimits = field(default_factory=ParamLimits)

    def __post_init__(self) -> None:
        for name in ("dt_s", "motion_mm_s", "inertia_step_max", "score_vel_mm_s",
                     "score_pos_mm", "osc_rms_ratio", "servo_band_hz", "pos_scale_step",
                     "pos_scale_max", "supervision_frac", "apply_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and not math.isnan(v)):
                raise ConfigError(f"ProductConfig.{name} = {v!r}: must be > 0")
        if self.inertia_step_max < 1.0 or self.pos_scale_step <= 1.0:
            raise ConfigError("ProductConfig: inertia_step_max >= 1 and pos_scale_step > 1")
        if not 3 <= self.min_window_n < self.capacity:
            raise ConfigError("ProductConfig.min_window_n must be in 3..capacity-1")
        if not 1 <= self.safe_level <= self.inertia_level:
            raise ConfigError("ProductConfig: need 1 <= safe_level <= inertia_level")
        if not 0.0 < self.inertia_lower_factor < 1.0:
            raise ConfigError("ProductConfig.inertia_lower_factor must be in (0, 1)")
        for name in ("settle_samples", "lag_samples", "min_ramp_samples", "margin_levels",
                     "inertia_max_steps", "max_level_windows", "max_faults"):
            if getattr(self, name) < 0:
                raise ConfigError(f"ProductConfig.{name} must be >= 0")


@dataclass(slots=True)
class ProductIn:
    """VAR_INPUT (velocities mm/s, positions mm, torques % rated, frequency Hz)."""

    execute: bool = False
    applied: bool = False
    fault: bool = False             # the drive faulted (the caller resets it and applies params)
    cmd_vel: float = 0.0
    act_vel: float = 0.0
    cmd_pos: float = 0.0
    act_pos: float = 0.0
    cmd_trq: float = 0.0
    act_trq: float = 0.0
    fast_valid: bool = False        # the fast look of this window (once, before it closes)
    fast_vel_err_rms: float = 0.0   # [mm/s] at the servo rate
    fast_dominant_hz: float = 0.0   # [Hz] the FFT's dominant frequency of the velocity error


@dataclass(slots=True)
class ProductOut:
    """VAR_OUTPUT."""

    busy: bool = False
    done: bool = False
    error: bool = False
    error_id: ProductError = ProductError.NONE
    update_ready: bool = False
    params: TunerParams = field(default_factory=TunerParams)
    phase: Phase = Phase.IDLE
    rule: Rule = Rule.NONE           # the decision of the last window
    windows_evaluated: int = 0
    window_open: bool = False        # a window is collecting (the caller may take a fast look)
    samples_skipped: int = 0         # discarded after writes and while waiting for rest
    samples_rejected: int = 0        # non-finite samples
    faults: int = 0
    # the last window
    mae_vel: float = 0.0
    mae_pos: float = 0.0
    score: float = 0.0
    torque_factor: float = math.nan
    zcr: float = 0.0
    oscillating: bool = False
    peak_pos_err_mm: float = 0.0
    peak_vel_mm_s: float = 0.0
    peak_trq_pct: float = 0.0
    window_n: int = 0
    # what the run found
    inertia_estimate_pct: float = math.nan
    noise_vel_rel: float = math.nan  # window-to-window noise of MAE_vel, relative (repeat)
    noise_pos_rel: float = math.nan
    noise_vel_mm_s: float = math.nan # the same at the best set's values
    noise_pos_mm: float = math.nan
    best_score: float = math.inf
    highest_stable_level: int = 0
    pos_scale: float = 1.0
    converged: bool = False
    validated: bool = False
    rule_counts: array = field(default_factory=lambda: array("l", [0] * (max(Rule) + 1)))


def stroke_metrics(cmd_vel, act_vel, cmd_pos, act_pos, cmd_trq, act_trq,
                   cfg: ProductConfig) -> dict:
    """The reference (readable, allocating) form of one window's metrics; the block computes
    the same in fixed memory. Inputs: equal-length sequences of one window.

    mae_vel, mae_pos (eqs. 1-2); zcr (eq. 7 with the deadband hysteresis); torque_factor
    (eq. 5 on the ramps, see ``ProductTuner._torque_factor``); the peaks |CmdPos - ActPos|, |ActVel|, |ActTrq|;
    rms_vel = RMS of CmdVel - ActVel.
    """
    import numpy as np

    cv, av, cp, ap, ct, at = (np.asarray(x, dtype=float) for x in
                              (cmd_vel, act_vel, cmd_pos, act_pos, cmd_trq, act_trq))
    n = cv.size
    e = cv - av
    peak_ct = float(np.max(np.abs(ct)))
    thr = max(cfg.min_cmd_trq_pct, 0.5 * peak_ct)
    ramp = np.abs(ct) >= thr
    peak_cv = float(np.max(np.abs(cv)))
    plateau = (np.abs(ct) < cfg.min_cmd_trq_pct) & (np.abs(cv) >= 0.5 * peak_cv) \
        & (np.abs(cv) > cfg.motion_mm_s)
    fric = float(np.mean(at[plateau] * np.sign(cv[plateau]))) if plateau.any() else 0.0
    used = ramp.copy()
    for k in range(1, cfg.lag_samples + 1):
        used[k:] |= ramp[:-k]
    tf = math.nan
    den = float(np.sum(np.abs(ct[used])))
    if int(ramp.sum()) >= cfg.min_ramp_samples and den > 0:
        tf = float(np.sum(np.abs(at[used] - fric * np.sign(cv[used])))) / den
    state, changes = 0, 0
    for x in e:
        s = 1 if x > cfg.zcr_deadband_mm_s else -1 if x < -cfg.zcr_deadband_mm_s else 0
        if s != 0:
            if state != 0 and s != state:
                changes += 1
            state = s
    return {"mae_vel": float(np.mean(np.abs(e))), "mae_pos": float(np.mean(np.abs(cp - ap))),
            "zcr": changes / (n - 1), "torque_factor": tf,
            "peak_pos_err_mm": float(np.max(np.abs(cp - ap))),
            "peak_vel_mm_s": float(np.max(np.abs(av))), "peak_trq_pct": float(np.max(np.abs(at))),
            "rms_vel": float(np.sqrt(np.mean(e * e)))}


def _clamp(lo: float, x: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class ProductTuner:
    """The product method's function block; see the module docstring."""

    def __init__(self, config: ProductConfig, table: StiffnessTable,
                 initial_params: TunerParams) -> None:
        if not isinstance(config, ProductConfig):
            raise ConfigError("ProductTuner needs a ProductConfig")
        if not isinstance(table, StiffnessTable):
            raise ConfigError("ProductTuner needs a StiffnessTable")
        bad = config.limits.violations(initial_params)
        if bad:
            raise ConfigError("initial parameters outside the drive limits: " + ", ".join(bad))
        self._cfg = config
        self._table = table
        self._initial = initial_params.copy()
        self._p = initial_params.copy()       # the set the drive runs (or is about to)
        self._best = initial_params.copy()    # the best measured set
        self._trial = initial_params.copy()   # scratch
        self.inp = ProductIn()
        self.out = ProductOut(params=initial_params.copy())
        cap = config.capacity
        self._buf = [array("d", bytes(8 * cap)) for _ in range(6)]
        self._timeout_cycles = max(1, math.ceil(config.apply_timeout_s / config.dt_s - 1e-9))
        self._state = Phase.IDLE
        self._ex_prev = False
        self._clear_run()

    # ---- run state ------------------------------------------------------------------------
    def _clear_run(self) -> None:
        self._n = 0
        self._last_n = 0             # samples of the last closed window
        self._moved = False          # the open window has seen motion
        self._still = 0              # rest samples in a row
        self._settle = 0             # samples still to discard after a write
        self._wait_rest = True       # a window opens only at rest
        self._waiting = False        # update announced, not yet applied
        self._wait_cycles = 0
        self._next_phase = Phase.SAFE_START
        self._fast_valid = False
        self._fast_rms = 0.0
        self._fast_hz = 0.0
        self._j_steps = 0
        self._trq_gain = 0.0          # SpdGain x (100 + J) kept in the inertia phase
        self._prev_total = math.nan   # total inertia (100 + J) % the last window implied
        self._sum_total = 0.0         # sum and count of the implied totals (the estimate)
        self._n_total = 0
        self._sum_all = 0.0           # ... of every window, swinging and start ones too
        self._n_all = 0
        self._settled_once = False
        self._prev_vel = math.nan
        self._prev_pos = math.nan
        self._best_vel = math.inf
        self._best_pos = math.inf
        self._no_gain = 0
        self._level_windows = 0
        self._notch_tried = False
        self._notch_unverified = False   # the notched best set has not been measured yet
        self._ceiling = 0             # lowest level known unstable (0 = none)
        self._trial_kind = Rule.NONE
        self._vff_done = not self._cfg.vff_available
        self._pos_done = False
        self._jlow_done = False
        self._zcr_noise = False       # the 100 ms ZCR is the plant's noise, not a swing
        self._fast_osc = False        # the fast look saw a servo-band swing in this window
        self._force_osc = False       # ... so violent that the window closed at once
        self._violent = 0             # samples in a row beyond the violent limit
        self._violent_lim = math.inf  # [mm/s] 2 x the best window's peak |velocity error| + 20
        self._last_peak_e = 0.0       # [mm/s] the last window's peak |velocity error|
        self._osc_drop_vel = math.nan # MAE_vel of the window that made the inertia phase drop
        self._error_id = ProductError.NONE

    # ---- the scan -------------------------------------------------------------------------
    def cycle(self) -> None:
        inp, out = self.inp, self.out
        out.update_ready = False
        ex = inp.execute
        rising = ex and not self._ex_prev
        self._ex_prev = ex
        st = self._state
        if st == Phase.IDLE:
            if rising:
                self._start()
        elif not ex:
            self._state = Phase.IDLE
            self._error_id = ProductError.NONE
        elif st == Phase.DONE or st == Phase.ERROR:
            pass
        elif inp.fault:
            self._on_fault()
        elif self._waiting:
            if inp.applied:
                self._waiting = False
                self._settle = self._cfg.settle_samples
                self._wait_rest = True
                self._n = 0
                if self._finish_after_apply:
                    self._state = Phase.DONE
            else:
                self._wait_cycles += 1
                if self._wait_cycles >= self._timeout_cycles:
                    self._fail(ProductError.APPLY_TIMEOUT)
        else:
            self._collect()
        self._write_status()

    def _start(self) -> None:
        self._clear_run()
        out = self.out
        out.windows_evaluated = out.samples_skipped = out.samples_rejected = out.faults = 0
        out.converged = out.validated = False
        out.inertia_estimate_pct = out.noise_vel_mm_s = out.noise_pos_mm = math.nan
        out.noise_vel_rel = out.noise_pos_rel = math.nan
        out.best_score = math.inf
        out.highest_stable_level = 0
        out.pos_scale = 1.0
        out.rule = Rule.NONE
        counts = out.rule_counts
        for k in range(len(counts)):
            counts[k] = 0
        self._p.copy_from(self._initial)
        self._best.copy_from(self._initial)
        out.params.copy_from(self._initial)
        self._finish_after_apply = False
        self._state = Phase.SAFE_START

    # ---- collection -----------------------------------------------------------------------
    def _collect(self) -> None:
        inp, cfg, out = self.inp, self._cfg, self.out
        cv, av, cp, ap, ct, at = (inp.cmd_vel, inp.act_vel, inp.cmd_pos, inp.act_pos,
                                  inp.cmd_trq, inp.act_trq)
        if not (math.isfinite(cv) and math.isfinite(av) and math.isfinite(cp)
                and math.isfinite(ap) and math.isfinite(ct) and math.isfinite(at)):
            out.samples_rejected += 1
            return
        moving = cv > cfg.motion_mm_s or cv < -cfg.motion_mm_s
        if self._settle > 0:
            self._settle -= 1
            out.samples_skipped += 1
            return
        if self._wait_rest:
            if moving:
                out.samples_skipped += 1
                return
            self._wait_rest = False
            self._n = 0
            self._moved = False
            self._fast_valid = False
        if inp.fast_valid and not self._fast_valid:
            self._fast_valid = True
            self._fast_rms = inp.fast_vel_err_rms
            self._fast_hz = inp.fast_dominant_hz
            # a violent swing is not sat out to the stroke's end: the window closes now
            if self._best_vel != math.inf and self._n >= 3 \
                    and self._fast_rms > cfg.violent_ratio * self._best_vel + cfg.violent_mm_s:
                self._force_osc = True
                self._close_window()
                return
        n = self._n
        if n >= cfg.capacity:          # a stroke longer than the buffer: close it here
            self._close_window()
            return
        b = self._buf
        b[0][n] = cv
        b[1][n] = av
        b[2][n] = cp
        b[3][n] = ap
        b[4][n] = ct
        b[5][n] = at
        self._n = n + 1
        # a violent swing is not sat out to the stroke's end: two samples in a row whose
        # velocity error exceeds twice the best window's peak (+ violent_mm_s) close it now
        e = cv - av
        if self._best_vel != math.inf and (e > self._violent_lim or e < -self._violent_lim):
            self._violent += 1
            if self._violent >= 2:
                self._force_osc = True
                self._close_window()
                return
        else:
            self._violent = 0
        if moving:
            self._moved = True
            self._still = 0
        elif self._moved:
            self._still += 1
            if self._still >= 1 and self._n >= cfg.min_window_n:
                self._close_window()

    # ---- one window's metrics (the same maths as stroke_metrics) --------------------------
    def _metrics(self) -> float:
        cfg, out = self._cfg, self.out
        n = self._n
        cv, av, cp, ap, ct, at = self._buf
        sa = sp = se2 = 0.0
        pk_ct = pk_cv = pk_pe = pk_v = pk_t = pk_e = 0.0
        ok = True
        for k in range(n):
            e = cv[k] - av[k]
            pe = cp[k] - ap[k]
            sa += abs(e)
            sp += abs(pe)
            se2 += e * e
            if abs(ct[k]) > pk_ct:
                pk_ct = abs(ct[k])
            if abs(cv[k]) > pk_cv:
                pk_cv = abs(cv[k])
            if abs(pe) > pk_pe:
                pk_pe = abs(pe)
            if abs(e) > pk_e:
                pk_e = abs(e)
            if abs(av[k]) > pk_v:
                pk_v = abs(av[k])
            if abs(at[k]) > pk_t:
                pk_t = abs(at[k])
        tf = self._torque_factor(n)
        # ZCR with hysteresis (eq. 7)
        d = cfg.zcr_deadband_mm_s
        state = 0
        changes = 0
        for k in range(n):
            x = cv[k] - av[k]
            s = 1 if x > d else -1 if x < -d else 0
            if s != 0:
                if state != 0 and s != state:
                    changes += 1
                state = s
        out.window_n = n
        # the reported estimate: the mean total inertia every usable window implied
        if tf == tf and self._state != Phase.SAFE_START:
            self._sum_total += (100.0 + self._p.inertia_ratio_pct) * tf
            self._n_total += 1
        if tf == tf:                 # every window: the provisional estimate of a short run
            self._sum_all += (100.0 + self._p.inertia_ratio_pct) * tf
            self._n_all += 1
        out.mae_vel = sa / n
        out.mae_pos = sp / n
        out.zcr = changes / (n - 1)
        out.torque_factor = tf
        out.peak_pos_err_mm = pk_pe
        self._last_peak_e = pk_e
        out.peak_vel_mm_s = pk_v
        out.peak_trq_pct = pk_t
        out.score = out.mae_vel / cfg.score_vel_mm_s + out.mae_pos / cfg.score_pos_mm
        rms = math.sqrt(se2 / n)
        # oscillation: the fast look where the link has one; the 100 ms ZCR unless the run has
        # shown that its ZCR is the plant's noise (it stayed at the lowest level: zcr_is_noise);
        # against a best set (level search, trials) a ZCR swing counts only when MAE_vel rose
        # beyond the noise too (a
        # resonance woken by a higher gain raises the error; noise and bumps do not)
        osc = out.zcr > cfg.zcr_threshold and not self._zcr_noise
        self._fast_osc = (self._fast_valid and self._fast_hz >= cfg.servo_band_hz
                          and self._fast_rms > cfg.osc_rms_ratio * rms) or self._force_osc
        self._force_osc = False
        if osc and self._state in (Phase.LEVEL, Phase.INERTIA_SET, Phase.REFINE) \
                and self._best_vel != math.inf \
                and not out.mae_vel > self._best_vel * (1.0 + cfg.noise_k * out.noise_vel_rel):
            osc = False
        if self._fast_osc:
            osc = True
        out.oscillating = osc
        if osc and tf == tf and self._state != Phase.SAFE_START:
            self._sum_total -= (100.0 + self._p.inertia_ratio_pct) * tf   # not a ramp's torques
            self._n_total -= 1
        if self._n_total:
            out.inertia_estimate_pct = self._sum_total / self._n_total - 100.0
        elif self._n_all:
            out.inertia_estimate_pct = self._sum_all / self._n_all - 100.0
        if not (math.isfinite(out.mae_vel) and math.isfinite(out.mae_pos)):
            ok = False
        return 1.0 if ok else 0.0

    def _torque_factor(self, n: int) -> float:
        """Eq. 5 on the ramps of the window: TF = sum |ActTrq - F sign(CmdVel)| / sum |CmdTrq|
        over the ramp samples (|CmdTrq| >= max(min_cmd_trq_pct, half the window's peak))
        widened by the lag_samples after each (the actual torque lags the command), F = the
        plateau friction (mean ActTrq sign(CmdVel) at speed without command torque), so the
        lag samples add no friction. NaN with fewer than min_ramp_samples ramp samples."""
        cfg = self._cfg
        cv, _, _, _, ct, at = self._buf
        pk_ct = pk_cv = 0.0
        for k in range(n):
            if abs(ct[k]) > pk_ct:
                pk_ct = abs(ct[k])
            if abs(cv[k]) > pk_cv:
                pk_cv = abs(cv[k])
        thr = 0.5 * pk_ct
        if thr < cfg.min_cmd_trq_pct:
            thr = cfg.min_cmd_trq_pct
        fs = 0.0
        fc = 0
        for k in range(n):
            v = cv[k]
            if abs(ct[k]) < cfg.min_cmd_trq_pct and abs(v) >= 0.5 * pk_cv \
                    and abs(v) > cfg.motion_mm_s:
                fs += at[k] if v > 0 else -at[k]
                fc += 1
        fric = fs / fc if fc else 0.0
        num = den = 0.0
        ramps = 0
        last = -1000
        lag = cfg.lag_samples
        for k in range(n):
            if abs(ct[k]) >= thr:
                ramps += 1
                last = k
            if k - last <= lag:
                v = cv[k]
                sg = 1.0 if v > 0 else -1.0 if v < 0 else 0.0
                num += abs(at[k] - fric * sg)
                den += abs(ct[k])
        return num / den if ramps >= cfg.min_ramp_samples and den > 0.0 else math.nan

    def _near_supervision(self) -> bool:
        cfg, out = self._cfg, self.out
        f = cfg.supervision_frac
        return (out.peak_pos_err_mm > f * cfg.following_window_mm
                or out.peak_vel_mm_s > f * cfg.overspeed_mm_s
                or out.peak_trq_pct > f * cfg.torque_limit_pct)

    # ---- decisions ------------------------------------------------------------------------
    def _close_window(self) -> None:
        out = self.out
        finite = self._metrics() > 0.5
        self._last_n = self._n
        self._wait_rest = True
        out.windows_evaluated += 1
        if not finite:
            self._fire(Rule.NONFINITE)
        elif out.windows_evaluated >= self._cfg.max_windows and self._state != Phase.VALIDATE:
            self._fire(Rule.WINDOW_LIMIT)
            self._finish()
            return
        if not finite:
            return
        match self._state:
            case Phase.SAFE_START:
                self._decide_safe_start()
            case Phase.INERTIA:
                self._decide_inertia()
            case Phase.INERTIA_SET:
                self._decide_inertia_set()
            case Phase.LEVEL:
                self._decide_level()
            case Phase.REFINE:
                self._decide_refine()
            case Phase.VALIDATE:
                out.validated = True
                out.converged = True
                self._fire(Rule.VALIDATE)
                self._state = Phase.DONE
            case _:
                pass

    def _fire(self, rule: Rule) -> None:
        self.out.rule = rule
        self.out.rule_counts[rule] += 1

    def _decide_safe_start(self) -> None:
        out, cfg = self.out, self._cfg
        level = self._p.stiffness
        if self._near_supervision():
            self._fire(Rule.SAFE_START_DROP)
            self._set_level(self._p, cfg.safe_level)
        elif out.oscillating:
            # swings below the supervision: the paper's step down by 2, at most inertia_level
            self._fire(Rule.SAFE_START_DROP)
            low = level - 2 if level - 2 < cfg.inertia_level else cfg.inertia_level
            self._set_level(self._p, low if low > cfg.safe_level else cfg.safe_level)
        else:
            self._fire(Rule.SAFE_START_OK)
            self._set_level(self._p, level if level < cfg.inertia_level else cfg.inertia_level)
        self._state = Phase.INERTIA
        self._keep_trq_gain()
        self._announce()

    def _keep_trq_gain(self) -> None:
        """Remember the real velocity-loop torque gain of the set in self._p: SpdGain x
        (100 + J) (the drive computes Kv = 2 pi SpdGain J_motor (1 + J/100))."""
        self._trq_gain = self._p.spd_gain1 * (100.0 + self._p.inertia_ratio_pct)

    def _level_for_trq_gain(self) -> None:
        """While the inertia setting moves, the level that keeps the real torque gain at most
        the remembered one (a rising setting would otherwise raise the real loop gain and can
        wake a resonance): floor of the table's inverse at G / (100 + J)."""
        p = self._p
        lv = self._table.level_of_spd_gain(self._trq_gain / (100.0 + p.inertia_ratio_pct))
        level = int(lv + 1e-9)
        top = self._cfg.inertia_level
        lo = self._cfg.limits.stiffness_min
        self._set_level(p, lo if level < lo else top if level > top else level)

    def _decide_inertia(self) -> None:
        out, cfg = self.out, self._cfg
        tf = out.torque_factor
        far = tf == tf and (tf > cfg.inertia_step_max or tf * cfg.inertia_step_max < 1.0)
        if out.oscillating and not far and self._p.stiffness <= self._cfg.limits.stiffness_min:
            self._fire(Rule.ZCR_IS_NOISE)      # nothing lower to go to: not a gain's swing
            self._zcr_noise = True
        elif out.oscillating and not far and self._osc_drop_vel == self._osc_drop_vel \
                and out.mae_vel > 0.9 * self._osc_drop_vel:
            # two levels down did not calm it (neither ZCR nor MAE_vel fell): not a gain's swing
            self._fire(Rule.ZCR_IS_NOISE)
            self._zcr_noise = True
        elif out.oscillating and not far:
            self._osc_drop_vel = out.mae_vel
            # its torques are no ramp's: no inertia update; the level two down (eq. 7). A
            # factor beyond the step bound is no resonance but a setting far off: a sluggish
            # loop swings slowly, and the update (torque gain kept) is what cures it.
            self._fire(Rule.OSC_BACK_OFF)
            lo = self._cfg.limits.stiffness_min
            level = self._p.stiffness - 2
            self._set_level(self._p, level if level > lo else lo)
            self._keep_trq_gain()
            self._j_steps += 1
            self._prev_total = math.nan
            self._settled_once = False          # the noise figure needs one set twice
            if self._j_steps >= cfg.inertia_max_steps:
                self._begin_level(Rule.INERTIA_STEP_LIMIT)
                return
            self._announce()
            return
        if tf != tf:
            self._fire(Rule.INERTIA_UNDEFINED)
            self._j_steps += 1
            if self._j_steps >= cfg.inertia_max_steps:
                self._begin_level(Rule.INERTIA_STEP_LIMIT)
            return                      # same set: the next window repeats it
        # The total inertia this window implies, averaged with the window before (the other
        # direction of the stroke): friction and bumps differ by direction, their mean does not.
        total = (100.0 + self._p.inertia_ratio_pct) * tf
        mean_total = total if self._prev_total != self._prev_total \
            else 0.5 * (total + self._prev_total)
        self._prev_total = total
        f = _clamp(1.0 / cfg.inertia_step_max, mean_total / (100.0 + self._p.inertia_ratio_pct),
                   cfg.inertia_step_max)
        if self._settled_once:
            # the repeat of the settled set: the noise figure of two windows on one set
            dv = abs(out.mae_vel - self._prev_vel)
            dp = abs(out.mae_pos - self._prev_pos)
            mv = 0.5 * (out.mae_vel + self._prev_vel)
            mp = 0.5 * (out.mae_pos + self._prev_pos)
            rv = dv / mv if mv > 0.0 else 0.0
            rp = dp / mp if mp > 0.0 else 0.0
            out.noise_vel_rel = rv if rv > cfg.noise_floor_rel else cfg.noise_floor_rel
            out.noise_pos_rel = rp if rp > cfg.noise_floor_rel else cfg.noise_floor_rel
            self._fire(Rule.NOISE_REPEAT)
            self._remember_best()
            self._begin_level(Rule.NOISE_REPEAT)
            return
        p = self._p
        if abs(f - 1.0) <= cfg.inertia_tol:
            self._fire(Rule.INERTIA_SETTLED)
            self._settled_once = True
            self._prev_vel = out.mae_vel
            self._prev_pos = out.mae_pos
            return                      # same set once more: the noise figure
        self._j_steps += 1
        lim = cfg.limits
        j = (100.0 + p.inertia_ratio_pct) * f - 100.0
        # the setting rises only as far as the lowest level still keeps the real torque gain
        # (below it the gain would rise with the setting): beyond, only the estimate moves
        j_cap = self._trq_gain / self._table.value(SPD_GAIN, float(lim.stiffness_min)) - 100.0
        if j > j_cap:
            j = j_cap if j_cap > p.inertia_ratio_pct else p.inertia_ratio_pct
            self._fire(Rule.INERTIA_CAP)
            if j == p.inertia_ratio_pct:        # capped already: the same set once more
                self._settled_once = True
                self._prev_vel = out.mae_vel
                self._prev_pos = out.mae_pos
                return
        p.inertia_ratio_pct = _clamp(lim.inertia_ratio_pct_min, j, lim.inertia_ratio_pct_max)
        self._level_for_trq_gain()
        self._fire(Rule.INERTIA_STEP)
        if self._j_steps >= cfg.inertia_max_steps:
            self._fire(Rule.INERTIA_STEP_LIMIT)
            out.noise_vel_rel = out.noise_pos_rel = 2.0 * cfg.noise_floor_rel   # not measured
            self._state = Phase.LEVEL
            self._best_vel = math.inf      # the next window (new inertia) is the reference
            self._level_windows = 0
            self._best.copy_from(p)
        self._announce()

    def _remember_best(self) -> None:
        out = self.out
        self._best.copy_from(self._p)
        self._best_vel = out.mae_vel
        self._best_pos = out.mae_pos
        out.best_score = out.score
        self._violent_lim = 2.0 * self._last_peak_e + self._cfg.violent_mm_s
        out.noise_vel_mm_s = out.noise_vel_rel * out.mae_vel
        out.noise_pos_mm = out.noise_pos_rel * out.mae_pos
        if self._p.stiffness > out.highest_stable_level:
            out.highest_stable_level = self._p.stiffness

    def _begin_level(self, why: Rule) -> None:
        if why == Rule.INERTIA_STEP_LIMIT:
            self._fire(why)
            self.out.noise_vel_rel = self.out.noise_pos_rel = 2.0 * self._cfg.noise_floor_rel
            self._remember_best()
        # The setting used for gain scaling is chosen by measurement: on two-mass loads the
        # motor alone carries the loop above the anti-resonance, so a setting below the
        # estimate (with a higher level at the same real torque gain) can be better.
        start_j = self._initial.inertia_ratio_pct
        j = self._best.inertia_ratio_pct
        if abs((100.0 + start_j) / (100.0 + j) - 1.0) > 0.2:
            p = self._p
            p.copy_from(self._best)
            g = p.spd_gain1 * (100.0 + j)
            p.inertia_ratio_pct = start_j
            self._level_at_gain(p, g, self._cfg.limits.stiffness_max)
            self._state = Phase.INERTIA_SET
            self._trial_kind = Rule.INERTIA_SETTING_START
            self._fire(Rule.INERTIA_SETTING_START)
            self._announce()
            return
        self._state = Phase.LEVEL
        self._level_windows = 0
        self._level_up(self._best.stiffness)

    def _decide_inertia_set(self) -> None:
        out = self.out
        if (not out.oscillating) and (not self._near_supervision()) and self._better():
            self._fire(Rule.TRIAL_KEPT)
            self._remember_best()
        else:
            self._fire(Rule.TRIAL_REJECTED)
        self._state = Phase.LEVEL
        self._level_windows = 0
        self._level_up(self._best.stiffness)

    def _level_at_gain(self, p: TunerParams, g: float, top: int) -> None:
        """The level whose table velocity gain x (100 + J) is at most ``g`` (floor), <= top."""
        lv = self._table.level_of_spd_gain(g / (100.0 + p.inertia_ratio_pct))
        level = int(lv + 1e-9)
        lo = self._cfg.limits.stiffness_min
        if self._ceiling and top >= self._ceiling:
            top = self._ceiling - 1
        self._set_level(p, lo if level < lo else top if level > top else level)

    def _level_up(self, level: int) -> None:
        """The best set one level above ``level`` (the last level measured)."""
        cfg = self._cfg
        top = cfg.limits.stiffness_max
        if self._ceiling:
            top = min(top, self._ceiling - 1 - cfg.margin_levels)
        if level >= top:
            self._fire(Rule.LEVEL_MAX)
            self._begin_refine()
            return
        self._p.copy_from(self._best)
        up = level + cfg.level_step
        self._set_level(self._p, up if up < top else top)
        self._fire(Rule.LEVEL_UP)
        self._level_windows += 1
        self._announce()

    def _worse(self) -> bool:
        """Either error above the best beyond noise_k x its noise figure."""
        out, cfg = self.out, self._cfg
        return (out.mae_vel > self._best_vel * (1.0 + cfg.noise_k * out.noise_vel_rel)
                or out.mae_pos > self._best_pos * (1.0 + cfg.noise_k * out.noise_pos_rel))

    def _better(self, both: bool = True) -> bool:
        """The score below the best by more than the noise, and (``both``) neither error worse
        beyond its noise."""
        out, cfg = self.out, self._cfg
        if self._best_vel == math.inf:
            return True
        s_noise = (out.noise_vel_rel * self._best_vel / cfg.score_vel_mm_s
                   + out.noise_pos_rel * self._best_pos / cfg.score_pos_mm)
        return out.score < out.best_score - s_noise and not (both and self._worse())

    def _decide_level(self) -> None:
        out, cfg = self.out, self._cfg
        level = self._p.stiffness
        if out.oscillating or self._near_supervision():
            if self._notch_unverified:
                self._remove_notch()          # the notch's own window swings: not the cure
            elif out.oscillating and cfg.notch_available and not self._notch_tried \
                    and self._fast_osc and self._fast_valid:
                # the notch goes onto the best (stable) set, never onto the swinging one:
                # measured there first, then the search climbs on with it (vendors verify a
                # placed notch by measurement: the closed loop's line is not the plant's)
                self._notch_tried = True
                self._notch_unverified = True
                self._set_notch(self._best, self._fast_hz)
                self._p.copy_from(self._best)
                self._best_vel = math.inf       # the notched best set is the new reference
                self._ceiling = 0
                self._no_gain = 0
                self._fire(Rule.NOTCH_SET)
                self._announce()
                return
            self._ceiling = level if self._ceiling == 0 or level < self._ceiling else self._ceiling
            self._fire(Rule.OSC_BACK_OFF if out.oscillating else Rule.SUPERVISION_MARGIN)
            cap = level - 1 - cfg.margin_levels
            if self._best.stiffness > cap:
                self._set_level(self._best, cap if cap >= 1 else 1)
                self._best_vel = math.inf       # to be measured again in REFINE
            self._begin_refine()
            return
        self._notch_unverified = False
        if self._better(both=False):       # the level search scores the sum of both errors
            self._remember_best()
            self._no_gain = 0
        else:
            self._no_gain += 1
            if self._no_gain >= 2:
                self._fire(Rule.LEVEL_PLATEAU)
                if level > out.highest_stable_level:
                    out.highest_stable_level = level
                self._begin_refine()
                return
        if level > out.highest_stable_level:
            out.highest_stable_level = level
        if self._level_windows >= cfg.max_level_windows:
            self._fire(Rule.LEVEL_PLATEAU)
            self._begin_refine()
            return
        self._level_up(level)        # on from the level just measured

    # ---- refinement -----------------------------------------------------------------------
    def _begin_refine(self) -> None:
        self._state = Phase.REFINE
        self._next_trial()

    def _next_trial(self) -> None:
        cfg = self._cfg
        p = self._p
        p.copy_from(self._best)
        if self._best_vel == math.inf:     # the best set was moved (back-off): measure it
            self._trial_kind = Rule.NONE
            self._announce()
            return
        # feed-forward first: the steady lag v (1 - vff) / Kp falls without touching the loop
        if not self._vff_done and p.vel_ff_pct < cfg.vff_max_pct:
            up = p.vel_ff_pct + cfg.vff_step_pct
            p.vel_ff_pct = up if up < cfg.vff_max_pct else cfg.vff_max_pct
            self._trial_kind = Rule.VFF_UP
        elif not self._pos_done and self.out.pos_scale * cfg.pos_scale_step <= cfg.pos_scale_max:
            s = cfg.pos_scale_step
            lim = cfg.limits
            p.pos_gain1 = _clamp(lim.pos_gain_min, p.pos_gain1 * s, lim.pos_gain_max)
            p.pos_gain2 = _clamp(lim.pos_gain_min, p.pos_gain2 * s, lim.pos_gain_max)
            self._trial_kind = Rule.POS_GAIN_UP
        elif not self._jlow_done:
            self._jlow_done = True
            p.inertia_ratio_pct = p.inertia_ratio_pct * cfg.inertia_lower_factor
            self._trial_kind = Rule.INERTIA_SETTING_LOWER
        else:
            self._finish()
            return
        self._fire(self._trial_kind)
        self._announce()

    def _decide_refine(self) -> None:
        out, cfg = self.out, self._cfg
        kind = self._trial_kind
        if kind == Rule.NONE:              # the re-measured best set after a back-off
            self._remember_best()
            self._next_trial()
            return
        good = (not out.oscillating) and (not self._near_supervision()) and self._better()
        if good:
            self._fire(Rule.TRIAL_KEPT)
            if kind == Rule.POS_GAIN_UP:
                out.pos_scale *= cfg.pos_scale_step
            self._remember_best()
        else:
            self._fire(Rule.TRIAL_REJECTED)
            if kind == Rule.POS_GAIN_UP:
                self._pos_done = True
            elif kind == Rule.VFF_UP:
                self._vff_done = True
        self._next_trial()

    def _finish(self) -> None:
        self._p.copy_from(self._best)
        self._state = Phase.VALIDATE
        self._announce()

    # ---- faults ---------------------------------------------------------------------------
    def _on_fault(self) -> None:
        out, cfg = self.out, self._cfg
        out.faults += 1
        if out.faults > cfg.max_faults:
            self._fail(ProductError.REPEATED_FAULTS)
            return
        if self._p.notch1_hz < cfg.notch_max_hz or self._best.notch1_hz < cfg.notch_max_hz:
            self._remove_notch()
        level = self._p.stiffness
        self._ceiling = level if self._ceiling == 0 or level < self._ceiling else self._ceiling
        if self._state == Phase.SAFE_START or self._best_vel == math.inf:
            self._fire(Rule.SAFE_START_DROP)
            # the inertia setting measured so far stays: only the level drops
            # a trip says nothing but "too much": begin at the bottom of the table
            self._set_level(self._p, cfg.limits.stiffness_min)
            if self._state == Phase.SAFE_START:
                self._state = Phase.INERTIA
            self._best.copy_from(self._p)
        else:
            self._fire(Rule.FAULT_BACK_OFF)
            # two below the level that tripped, and one below the best set: the trip may have
            # left the best set's margin thinner than its window showed
            cap = level - 2 if level - 2 < self._best.stiffness - 1 else self._best.stiffness - 1
            cap = cap if cap > 1 else 1
            if self._best.stiffness > cap:
                self._set_level(self._best, cap)
                self._best_vel = math.inf
            self._p.copy_from(self._best)
            if self._state == Phase.LEVEL or self._state == Phase.VALIDATE:
                self._state = Phase.REFINE
                self._trial_kind = Rule.NONE
            elif self._state == Phase.REFINE:
                self._trial_kind = Rule.TRIAL_REJECTED
                self._pos_done = self._pos_done or self._trial_kind == Rule.POS_GAIN_UP
        self._n = 0
        self._waiting = False
        self._announce()

    # ---- parameter helpers ----------------------------------------------------------------
    def _set_level(self, p: TunerParams, level: int) -> None:
        """Gains 1 from the table at ``level`` (eq. 9), gains 2 scaled with them (eqs. 10-12),
        position gains kept at the run's off-table scale."""
        lim = self._cfg.limits
        level = int(_clamp(lim.stiffness_min, level, lim.stiffness_max))
        t = self._table
        lv = float(level)
        old_kp, old_kv = p.pos_gain1, p.spd_gain1
        scale = self.out.pos_scale
        p.stiffness = level
        p.pos_gain1 = _clamp(lim.pos_gain_min, t.value(POS_GAIN, lv) * scale, lim.pos_gain_max)
        p.spd_gain1 = _clamp(lim.spd_gain_min, t.value(SPD_GAIN, lv), lim.spd_gain_max)
        p.spd_int1 = _clamp(lim.spd_int_min, t.value(SPD_INT, lv), lim.spd_int_max)
        p.trq_filt1 = _clamp(lim.trq_filt_min, t.value(TRQ_FILT, lv), lim.trq_filt_max)
        p.pos_gain2 = _clamp(lim.pos_gain_min, p.pos_gain2 * p.pos_gain1 / old_kp,
                             lim.pos_gain_max)
        p.spd_gain2 = _clamp(lim.spd_gain_min, p.spd_gain2 * p.spd_gain1 / old_kv,
                             lim.spd_gain_max)
        p.spd_int2 = _clamp(lim.spd_int_min, 1.5 * p.spd_int1, lim.spd_int_max)
        p.trq_filt2 = p.trq_filt1

    def _remove_notch(self) -> None:
        """A placed notch that swings or trips is not the cure (its phase lag below the centre
        can destabilise a mode just under it; the closed loop's line is not the plant's): off
        again on the best and the current set, and not retried."""
        off = self._initial.notch1_hz
        self._p.notch1_hz = off
        self._best.notch1_hz = off
        self._notch_unverified = False
        self._fire(Rule.NOTCH_REMOVED)

    def _set_notch(self, p: TunerParams, hz: float) -> None:
        """Notch 1 at the measured frequency: full depth, width notch_width (-3 dB band /
        centre), the frequency clamped to the drive's notch range."""
        cfg = self._cfg
        p.notch1_hz = _clamp(cfg.notch_min_hz, hz, cfg.notch_max_hz)
        p.notch1_width = cfg.notch_width
        p.notch1_depth = 0.0

    def _announce(self) -> None:
        """Hand the set in self._p to the caller (update_ready for one cycle)."""
        out = self.out
        out.params.copy_from(self._p)
        out.update_ready = True
        self._waiting = True
        self._wait_cycles = 0
        self._finish_after_apply = False
        self._n = 0
        self._wait_rest = True

    def _fail(self, error_id: ProductError) -> None:
        self._error_id = error_id
        self._state = Phase.ERROR

    def _write_status(self) -> None:
        st = self._state
        out = self.out
        out.phase = st
        out.busy = st not in (Phase.IDLE, Phase.DONE, Phase.ERROR)
        out.done = st == Phase.DONE
        out.error = st == Phase.ERROR
        out.error_id = self._error_id
        out.window_open = out.busy and not self._waiting and not self._wait_rest \
            and self._settle == 0

    # ---- outside the cycle ----------------------------------------------------------------
    def window(self):
        """A copy of the last closed window's samples (6 rows: cmd_vel, act_vel, cmd_pos,
        act_pos, cmd_trq, act_trq; allocates). Valid in the cycle that closed the window."""
        import numpy as np
        n = self._last_n
        return np.array([b[:n] for b in self._buf]) if n else np.zeros((6, 0))

    @property
    def config(self) -> ProductConfig:
        return self._cfg

    @property
    def best_params(self) -> TunerParams:
        return self._best.copy()
