"""The tuner's configuration: every threshold, factor and step of the method.

Defaults are the paper's values (Karakaya et al., equation numbers
in the comments). Where the paper gives no number the default is ours and the
comment says so. Units are in the field names or comments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from firmware_py.errors import ConfigError
from firmware_py.params import ParamLimits

STRATEGIES = ("table", "proportional")


@dataclass(frozen=True, slots=True)
class TunerConfig:
    # --- sampling and the window (section 2.2) ---
    dt_s: float = 0.1                   # sample period [s] (paper: 100 ms)
    window_n: int = 1000                # window length N [samples] (paper: 1000); buffer capacity
    hop: int | None = None              # samples between evaluations; None -> window_n
    # --- preprocessing (section 2.2; the paper names the filters but gives no settings) ---
    lowpass_tau_s: float = 0.0          # first-order low-pass time constant [s]; 0 = off (ours)
    moving_average_n: int = 1           # moving-average length [samples]; 1 = off (ours)
    # --- sample plausibility (ours): beyond these a sample is rejected and counted ---
    max_abs_vel_mm_s: float = 1.0e5
    max_abs_pos_mm: float = 1.0e7
    max_abs_trq_pct: float = 1000.0
    max_consecutive_rejects: int = 100  # this many rejects in a row -> error SAMPLES_REJECTED
    # --- inertia estimation (section 3.2, eqs. 4-6) ---
    high_acc_percentile: float = 80.0   # A_high: |a| above this percentile of |a|
    min_cmd_trq_pct: float = 5.0        # A_high also needs |CmdTrq| >= this [% rated] (ours)
    min_high_count: int = 10            # fewer A_high samples -> TorqueFactor undefined (ours)
    torque_factor_lag_samples: int = 0  # eq. 5 sums also over this many samples after each
                                        # A_high sample (torque lagging a ramp); 0 = paper (ours)
    torque_factor_friction: bool = False  # eq. 5 compares |ActTrq - F sign(CmdVel)| with
                                        # |CmdTrq|, F = the window's plateau friction torque
                                        # (so lag samples add no friction); False = paper (ours)
    inertia_factor_min: float = 0.5     # eq. 6 lower bound
    inertia_factor_max: float = 1.5     # eq. 6 upper bound
    # --- calibration rules (ours; every default reproduces the paper's method) ---
    inertia_settle_tol: float = 0.0     # |inertia factor - 1| above this: the inertia is still
                                        # moving; such a window is no hold for convergence, and
                                        # an undefined factor is not settled; 0 = off (paper)
    inertia_first: bool = False         # while the inertia moves (inertia_settle_tol), a
                                        # tracking window keeps the stiffness (vendors estimate
                                        # inertia before raising rigidity); False = paper
    osc_inertia_update: bool = True     # False: no eq. 5/6 or asymmetry update in an oscillation
                                        # window (its torques are not a ramp's); True = paper
    severe_mae_vel_mm_s: float = 0.0    # [mm/s] MAE_vel above this is oscillation whatever the
                                        # ZCR (100 ms samples alias a violent resonance swing),
                                        # without inertia update; 0 = off (paper)
    inertia_keeps_torque_gain: bool = False  # True: when the inertia setting moves by f
                                        # (|f - 1| > inertia_settle_tol), R
                                        # goes to the highest table level whose SpdGain x
                                        # (1 + J/100) does not exceed the old one (down when J
                                        # rises; up, outside oscillation, when J falls); False =
                                        # paper
    torque_gain_level_slack: float = 0.0  # [levels] when the inertia falls,
                                        # inertia_keeps_torque_gain adds this to the fractional
                                        # level before rounding down (0 = floor); a rising
                                        # inertia always rounds down
    osc_level_ceiling: bool = False     # True: tracking never raises R to a level that has
                                        # oscillated earlier in the run (no ping-pong); False =
                                        # paper
    # --- asymmetry (section 4.3; the paper gives no numbers: ours) ---
    asym_cmd_frac: float = 0.5          # "CmdVel stays high": |CmdVel| >= this x peak |CmdVel|
    asym_threshold: float = 0.05        # sag (fraction of peak |CmdVel| in one sample) to react on
    asym_gain: float = 2.0              # inertia boost per unit of asymmetry above threshold
    asym_max_boost: float = 0.20        # at most +20 % (section 4.3)
    # --- oscillation regime (eqs. 7, 15, 16) ---
    zcr_threshold: float = 0.10         # eq. 7
    zcr_deadband: float = 0.0           # [mm/s] hysteresis on the velocity error; 0 = plain
    osc_level_step: int = 2             # R -> R - 2 (section 3.3)
    osc_g_min: float = 0.80             # eq. 15
    osc_g_slope: float = 1.0            # eq. 15
    osc_i_max: float = 1.30             # eq. 16
    osc_i_slope: float = 2.0            # eq. 16
    # --- tracking regime (eqs. 3/8, 17, 18) ---
    mae_vel_threshold: float = 5.0      # [mm/s] eq. 8
    mae_pos_threshold: float = 2.0      # [mm] eq. 8
    trk_level_step: int = 2             # R -> R + 2 (section 3.3)
    trk_g_max: float = 1.30             # eq. 17
    trk_g_slope: float = 0.02           # eq. 17
    trk_i_min: float = 0.70             # eq. 18
    trk_i_slope: float = 0.02           # eq. 18
    # --- gains ---
    strategy: str = "table"             # "table" (eq. 9) or "proportional" (section 4.3)
    spd_int2_ratio: float = 1.5         # eq. 12: SpdInt2 = 1.5 x SpdInt1
    # --- safety (section 3.6) ---
    sigma_trq_limit_pct: float = 3.0    # eq. 13 threshold [% rated]
    acc_limit_mm_s2: float = 50.0       # eq. 14 threshold on max |a| [mm/s^2] (unit: ours)
    trq_filt_step_ms: float = 0.1       # one torque filter step [ms] (paper: units of 0.1 ms)
    trq_filt_max_steps: int = 2         # at most +2 steps above the table value (section 4.3)
    pos_cmd_filter_step_ms: float = 1.0 # one position command filter step [ms] (unit: ours)
    limits: ParamLimits = field(default_factory=ParamLimits)
    # --- the function block ---
    hold_to_converge: int = 2           # K consecutive hold decisions -> converged (ours)
    max_windows: int = 20               # stop (done, not converged) after this many windows (ours)
    apply_timeout_s: float = 30.0       # WAIT_APPLY longer than this -> error APPLY_TIMEOUT (ours)

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"TunerConfig.{name} = {getattr(self, name)!r}: {why}")

        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise bad(f.name, "must be finite")
        if self.hop is None:
            object.__setattr__(self, "hop", self.window_n)
        if self.dt_s <= 0.0:
            raise bad("dt_s", "must be > 0 s")
        if self.window_n < 3:
            raise bad("window_n", "must be >= 3 samples")
        if not 1 <= self.hop <= self.window_n:
            raise bad("hop", f"must be in 1..window_n ({self.window_n})")
        if self.lowpass_tau_s < 0.0:
            raise bad("lowpass_tau_s", "must be >= 0 s (0 = off)")
        if self.moving_average_n < 1 or self.moving_average_n > self.window_n:
            raise bad("moving_average_n", "must be in 1..window_n (1 = off)")
        for name in ("max_abs_vel_mm_s", "max_abs_pos_mm", "max_abs_trq_pct"):
            if getattr(self, name) <= 0.0:
                raise bad(name, "must be > 0")
        if self.max_consecutive_rejects < 1:
            raise bad("max_consecutive_rejects", "must be >= 1")
        if not 0.0 < self.high_acc_percentile < 100.0:
            raise bad("high_acc_percentile", "must be strictly between 0 and 100")
        if self.min_cmd_trq_pct < 0.0:
            raise bad("min_cmd_trq_pct", "must be >= 0 %")
        if self.min_high_count < 1:
            raise bad("min_high_count", "must be >= 1")
        if not 0 <= self.torque_factor_lag_samples <= 5:
            raise bad("torque_factor_lag_samples", "must be in 0..5 samples")
        if not 0.0 < self.inertia_factor_min <= 1.0 <= self.inertia_factor_max:
            raise bad("inertia_factor_min",
                      "need 0 < inertia_factor_min <= 1 <= inertia_factor_max")
        if not 0.0 < self.asym_cmd_frac <= 1.0:
            raise bad("asym_cmd_frac", "must be in (0, 1]")
        if not 0.0 <= self.torque_gain_level_slack < 1.0:
            raise bad("torque_gain_level_slack", "must be in [0, 1) levels")
        for name in ("asym_threshold", "asym_gain", "asym_max_boost", "zcr_deadband",
                     "osc_g_slope", "osc_i_slope", "trk_g_slope", "trk_i_slope",
                     "mae_vel_threshold", "mae_pos_threshold", "sigma_trq_limit_pct",
                     "acc_limit_mm_s2", "trq_filt_step_ms", "pos_cmd_filter_step_ms",
                     "inertia_settle_tol", "severe_mae_vel_mm_s"):
            if getattr(self, name) < 0.0:
                raise bad(name, "must be >= 0")
        if not 0.0 <= self.zcr_threshold < 1.0:
            raise bad("zcr_threshold", "must be in [0, 1)")
        if not 0.0 < self.osc_g_min <= 1.0:
            raise bad("osc_g_min", "must be in (0, 1]")
        if self.osc_i_max < 1.0:
            raise bad("osc_i_max", "must be >= 1")
        if self.trk_g_max < 1.0:
            raise bad("trk_g_max", "must be >= 1")
        if not 0.0 < self.trk_i_min <= 1.0:
            raise bad("trk_i_min", "must be in (0, 1]")
        for name in ("osc_level_step", "trk_level_step", "trq_filt_max_steps"):
            if getattr(self, name) < 0:
                raise bad(name, "must be >= 0")
        if self.strategy not in STRATEGIES:
            raise bad("strategy", f"must be one of {', '.join(STRATEGIES)}")
        if self.spd_int2_ratio <= 0.0:
            raise bad("spd_int2_ratio", "must be > 0")
        for name in ("inertia_first", "osc_inertia_update", "osc_level_ceiling",
                     "torque_factor_friction",
                     "inertia_keeps_torque_gain"):
            if not isinstance(getattr(self, name), bool):
                raise bad(name, "must be true or false")
        if not isinstance(self.limits, ParamLimits):
            raise bad("limits", "must be a ParamLimits")
        if self.hold_to_converge < 1:
            raise bad("hold_to_converge", "must be >= 1")
        if self.max_windows < 1:
            raise bad("max_windows", "must be >= 1")
        if self.apply_timeout_s <= 0.0:
            raise bad("apply_timeout_s", "must be > 0 s")

    @property
    def lowpass_alpha(self) -> float:
        """Smoothing factor of the low-pass, alpha = dt / (tau + dt) (1.0 = off)."""
        return self.dt_s / (self.lowpass_tau_s + self.dt_s)

    @property
    def apply_timeout_cycles(self) -> int:
        """The apply timeout in cycles (time comes from dt_s, never from a clock)."""
        return max(1, math.ceil(self.apply_timeout_s / self.dt_s - 1e-9))
