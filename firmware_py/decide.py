"""The tuner's decision (Karakaya et al., sections 3.2-3.6 and 4.3, eqs. 6-12, 14-18).

``decide(metrics, params, config, table)`` is the documented, allocating entry point; it
returns a frozen ``Decision``. The maths lives in ``decide_into``, which writes into a
preallocated mutable ``DecisionRecord`` without allocating and is what the function block
calls inside its cycle (the decision is scalar arithmetic, so one implementation serves both;
the array maths has two, see ``firmware_py.metrics``).

Rules, in the order they are applied:

0. non-finite window (``metrics.finite`` false): regime ERROR, error id NONFINITE_WINDOW,
   every parameter stays (rule ``s36_nonfinite``).
1. inertia (eq. 6): f = clamp(TorqueFactor, 0.5, 1.5) when TorqueFactor is defined
   (``eq6_inertia``; otherwise ``eq5_undefined`` and f = 1). If asymmetry > asym_threshold,
   f *= 1 + min(asym_max_boost, asym_gain (asymmetry - asym_threshold)) (``s43_asymmetry``).
   The product is clamped again to [0.5, 1.5], so one window never moves the inertia by more
   than the eq. 6 bounds. NewInertia = CurrentInertia x f.
2. regime: OSCILLATION if zcr > 0.10 (eq. 7, checked first): R -> R - 2,
   g = max(0.80, 1 - (zcr - 0.10) 1.0) (eq. 15), i = min(1.30, 1 + (zcr - 0.10) 2.0) (eq. 16).
   Else TRACKING if MAE_vel > 5.0 or MAE_pos > 2.0 (eq. 8): R -> R + 2, e = max(MAE_pos - 2.0,
   MAE_vel - 5.0), g = min(1.30, 1 + 0.02 e) (eq. 17), i = max(0.70, 1 - 0.02 e) (eq. 18).
   Else HOLD: R, g = i = 1 and all gains stay. R is clamped to [1, 20] (``level_saturated``).
3. gains 1 (OSCILLATION / TRACKING only):
   ``table`` strategy (eq. 9, ``eq9_table``): PosGain1, SpdGain1, SpdInt1 = F_table(R_new).
   ``proportional`` (section 4.3, ``s43_proportional``): PosGain1, SpdGain1 times g, SpdInt1
   times i, each clamped to the table's envelope (``s43_envelope`` when that bites).
4. gains 2 (section 3.5): PosGain2 times lambda_pos = PosGain1_new / PosGain1_old (eqs. 10-11),
   SpdGain2 times lambda_spd = SpdGain1_new / SpdGain1_old (``eq10_11_gain2``);
   SpdInt2 = 1.5 x SpdInt1_new (eq. 12, ``eq12_spd_int2``; the paper's Table 3 contradicts it).
5. torque filter 1: base = F_table(R_new) (table strategy, R moved) or the current value;
   +1 step in OSCILLATION (``s43_trq_filter_osc``), +1 step if sigma_trq > 3.0 (eq. 13,
   ``s36_sigma_trq``); never above F_table(R_new) + 2 steps (``s36_trq_filter_cap``).
   Torque filter 2 moves by the same amount as torque filter 1 (the paper gives no rule).
6. position command filter: +1 step if max |a| > 50 mm/s^2 (eq. 14, ``eq14_acc_limit``).
7. every output is clamped to the drive's limits (``s36_clamp``).

Calibration rules (ours, each a TunerConfig field whose default is off, i.e. the paper; see
docs/tuner.md for why and for the measured figures):

- ``severe_mae_vel_mm_s`` > 0: MAE_vel above it is OSCILLATION whatever the ZCR, with the
  strongest eq. 15-16 factors (g = osc_g_min, i = osc_i_max) when the ZCR is below its threshold,
  and no inertia update (``c_severe``).
- ``osc_inertia_update`` False: no eq. 6 / asymmetry update in an oscillation window
  (``c_osc_no_inertia``).
- ``inertia_settle_tol`` > 0: the decision's ``inertia_settled`` is true only when the factor
  was measured (eq. 5 defined, not vetoed) and |f - 1| <= tol; the block counts a HOLD towards
  convergence only when settled. With ``inertia_first`` a TRACKING window whose inertia is not
  settled keeps R and the gains (``c_inertia_first``).
- ``inertia_keeps_torque_gain``: with |f - 1| > inertia_settle_tol (and f != 1), R goes to
  floor(F_table^-1(G / (100 + J f)) + slack), G = ``trq_gain_ref`` or SpdGain1 x (100 + J)
  of the current set, slack = ``torque_gain_level_slack`` when f < 1, else 0: down when the
  inertia rises (any regime), up when it falls (not in OSCILLATION, and below the ceiling),
  so the drive's torque gain 2 pi SpdGain J_motor (1 + J/100) does not rise (``c_torque_gain``).
- ``osc_level_ceiling``: ``level_ceiling`` (the block's memory of the lowest level that
  oscillated in the run; 0 = none) caps tracking at ceiling - 1; a tracking window that cannot
  rise any more is a HOLD (``c_level_ceiling``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from firmware_py.config import TunerConfig
from firmware_py.errors import TunerError
from firmware_py.metrics import WindowMetrics
from firmware_py.params import PARAM_FIELDS, TunerParams
from firmware_py.tables import POS_GAIN, SPD_GAIN, SPD_INT, TRQ_FILT, StiffnessTable


class Regime(IntEnum):
    """What the window showed: HOLD (nothing to do), OSCILLATION (eq. 7), TRACKING (eq. 8),
    ERROR (the window was not usable; nothing changed)."""

    HOLD = 0
    OSCILLATION = 1
    TRACKING = 2
    ERROR = 9


# Rule ids; bit k of a rules mask is RULE_IDS[k].
RULE_IDS = (
    "s36_nonfinite",       # 0
    "eq6_inertia",         # 1
    "eq5_undefined",       # 2
    "s43_asymmetry",       # 3
    "eq7_oscillation",     # 4
    "eq8_tracking",        # 5
    "level_saturated",     # 6
    "eq9_table",           # 7
    "s43_proportional",    # 8
    "s43_envelope",        # 9
    "eq10_11_gain2",       # 10
    "eq12_spd_int2",       # 11
    "s43_trq_filter_osc",  # 12
    "s36_sigma_trq",       # 13
    "s36_trq_filter_cap",  # 14
    "eq14_acc_limit",      # 15
    "s36_clamp",           # 16
    "c_severe",            # 17
    "c_osc_no_inertia",    # 18
    "c_inertia_first",     # 19
    "c_level_ceiling",     # 20
    "c_torque_gain",       # 21
)
RULE_TEXT = {
    "s36_nonfinite": "the window held a NaN or an infinity: hold, nothing changed",
    "eq6_inertia": "inertia ratio scaled by the bounded torque factor (eq. 6)",
    "eq5_undefined": "torque factor undefined (too few high-acceleration samples): inertia kept",
    "s43_asymmetry": "sudden velocity sags against a high command: inertia scaled up (sec. 4.3)",
    "eq7_oscillation": "zero-crossing rate above threshold: oscillation, stiffness lowered (eq. 7)",
    "eq8_tracking": "tracking error above threshold: stiffness raised (eq. 8)",
    "level_saturated": "stiffness level held at its limit",
    "eq9_table": "gains 1 taken from the stiffness table at the new level (eq. 9)",
    "s43_proportional": "gains 1 scaled by g, integral time by i (eqs. 15-18)",
    "s43_envelope": "a scaled gain was clamped to the table's envelope",
    "eq10_11_gain2": "gains 2 scaled by the ratio of new to old gains 1 (eqs. 10-11)",
    "eq12_spd_int2": "velocity integral 2 = 1.5 x velocity integral 1 (eq. 12)",
    "s43_trq_filter_osc": "torque filter one step up against oscillation (sec. 4.3)",
    "s36_sigma_trq": "torque error spread above threshold: torque filter one step up (eq. 13)",
    "s36_trq_filter_cap": "torque filter held at the table value + 2 steps",
    "eq14_acc_limit": "peak acceleration above limit: position command filter one step up (eq. 14)",
    "s36_clamp": "a parameter was clamped to the drive's limits",
    "c_severe": "MAE_vel above the severe limit: oscillation whatever the ZCR, inertia kept",
    "c_osc_no_inertia": "oscillation window: its torques do not measure the inertia, inertia kept",
    "c_inertia_first": "inertia still moving: stiffness kept until it settles (tracking deferred)",
    "c_level_ceiling": "stiffness held below the lowest level that oscillated in this run",
    "c_torque_gain": "inertia moved: stiffness level moved so the loop's torque gain does not rise",
}
_BIT = {name: 1 << k for k, name in enumerate(RULE_IDS)}
B_NONFINITE, B_INERTIA, B_UNDEFINED, B_ASYM = 1, 2, 4, 8
B_OSC, B_TRACK, B_LEVEL_SAT, B_TABLE = 16, 32, 64, 128
B_PROP, B_ENVELOPE, B_GAIN2, B_SPDINT2 = 256, 512, 1024, 2048
B_TRQ_OSC, B_SIGMA, B_TRQ_CAP, B_ACC, B_CLAMP = 4096, 8192, 16384, 32768, 65536
B_SEVERE, B_OSC_NO_J, B_J_FIRST, B_CEILING = 1 << 17, 1 << 18, 1 << 19, 1 << 20
B_TRQ_GAIN = 1 << 21
assert _BIT["s36_clamp"] == B_CLAMP and _BIT["s43_trq_filter_osc"] == B_TRQ_OSC
assert _BIT["c_level_ceiling"] == B_CEILING


def rules_of_mask(mask: int) -> tuple[str, ...]:
    """The rule ids whose bits are set in ``mask``, in RULE_IDS order (allocates)."""
    return tuple(name for k, name in enumerate(RULE_IDS) if mask >> k & 1)


@dataclass(frozen=True)
class Decision:
    """Why the tuner did what it did in one window (a frozen, readable record)."""

    regime: Regime
    g_factor: float
    i_factor: float
    inertia_factor: float
    rules_fired: tuple[str, ...]
    error_id: TunerError
    params_before: TunerParams
    params_after: TunerParams
    metrics: WindowMetrics | None = None
    inertia_settled: bool = True


    @property
    def changed(self) -> bool:
        return not self.params_after.equals(self.params_before)

    def explain(self) -> str:
        """A few lines a person can read: regime, factors, rules, what changed."""
        lines = [f"regime {self.regime.name}: g = {self.g_factor:.3f}, i = {self.i_factor:.3f}, "
                 f"inertia factor = {self.inertia_factor:.3f}"]
        if self.error_id != TunerError.NONE:
            lines.append(f"error {self.error_id.name}")
        m = self.metrics
        if m is not None:
            lines.append(
                f"window: MAE_vel {m.mae_vel:.3f} mm/s, MAE_pos {m.mae_pos:.3f} mm, "
                f"ZCR {m.zcr:.3f}, TorqueFactor {m.torque_factor:.3f} ({m.high_count} samples), "
                f"sigma_trq {m.sigma_trq:.3f} %, max|a| {m.max_abs_acc:.1f} mm/s^2, "
                f"asymmetry {m.asymmetry:.3f}")
        for rule in self.rules_fired:
            lines.append(f"- {rule}: {RULE_TEXT[rule]}")
        before, after = self.params_before.as_dict(), self.params_after.as_dict()
        moved = [f"{k} {before[k]:g} -> {after[k]:g}"
                 for k in PARAM_FIELDS if before[k] != after[k]]
        lines.append("changed: " + (", ".join(moved) if moved else "nothing"))
        return "\n".join(lines)


class DecisionRecord:
    """Mutable, preallocated twin of Decision that ``decide_into`` writes (cycle-safe)."""

    __slots__ = ("regime", "g_factor", "i_factor", "inertia_factor", "rules_mask", "error_id",
                 "params_before", "params_after", "seq", "inertia_settled", "trq_gain_ref")

    def __init__(self) -> None:
        self.regime = Regime.HOLD
        self.g_factor = 1.0
        self.i_factor = 1.0
        self.inertia_factor = 1.0
        self.rules_mask = 0
        self.error_id = TunerError.NONE
        self.params_before = TunerParams()
        self.params_after = TunerParams()
        self.seq = 0                 # incremented by every decide_into
        self.inertia_settled = True  # the window's inertia factor within inertia_settle_tol
        self.trq_gain_ref = 0.0      # Hz x (100 + J %): the torque gain c_torque_gain kept

    def changed(self) -> bool:
        return not self.params_after.equals(self.params_before)

    def snapshot(self, metrics: WindowMetrics | None = None) -> Decision:
        """A frozen Decision with copies of the parameter sets (allocates; outside the cycle)."""
        return Decision(Regime(self.regime), self.g_factor, self.i_factor, self.inertia_factor,
                        rules_of_mask(self.rules_mask), TunerError(self.error_id),
                        self.params_before.copy(), self.params_after.copy(), metrics,
                        self.inertia_settled)


def _clamp(lo: float, x: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def decide_into(rec: DecisionRecord, m, p: TunerParams, cfg: TunerConfig,
                table: StiffnessTable, level_ceiling: int = 0,
                trq_gain_ref: float = 0.0) -> None:
    """Apply the rules (module docstring) to metrics ``m`` (a WindowMetrics or a
    MetricsRecord) and parameters ``p``; write the outcome into ``rec``. Allocates nothing.
    ``level_ceiling`` (0 = none) is the lowest level that oscillated earlier in the run; with
    ``cfg.osc_level_ceiling`` tracking never raises R to it or above. ``trq_gain_ref`` (0 = the
    current set's) is the torque gain SpdGain1 x (100 + J) that ``inertia_keeps_torque_gain``
    keeps; the block passes the one the rule last kept, so rounding down to whole levels does
    not accumulate over successive inertia steps (``rec.trq_gain_ref`` is the one used)."""
    rec.seq += 1
    before = rec.params_before
    out = rec.params_after
    before.copy_from(p)
    out.copy_from(p)
    rec.error_id = TunerError.NONE
    rec.g_factor = 1.0
    rec.i_factor = 1.0
    rec.inertia_factor = 1.0
    rec.inertia_settled = True
    rec.trq_gain_ref = 0.0
    if not m.finite:
        rec.regime = Regime.ERROR
        rec.rules_mask = B_NONFINITE
        rec.error_id = TunerError.NONFINITE_WINDOW
        return
    lim = cfg.limits
    mask = 0
    # 1. inertia (eq. 6, section 4.3); the calibration rules may veto the update
    severe = cfg.severe_mae_vel_mm_s > 0.0 and m.mae_vel > cfg.severe_mae_vel_mm_s
    oscillating = severe or m.zcr > cfg.zcr_threshold
    f = 1.0
    tf = m.torque_factor
    measured = False
    if severe:
        mask |= B_SEVERE
    elif oscillating and not cfg.osc_inertia_update:
        mask |= B_OSC_NO_J
    else:
        if tf == tf:                                    # defined (not NaN)
            f = _clamp(cfg.inertia_factor_min, tf, cfg.inertia_factor_max)
            mask |= B_INERTIA
            measured = True
        else:
            mask |= B_UNDEFINED
        if m.asymmetry > cfg.asym_threshold:
            boost = (m.asymmetry - cfg.asym_threshold) * cfg.asym_gain
            if boost > cfg.asym_max_boost:
                boost = cfg.asym_max_boost
            f = f * (1.0 + boost)
            mask |= B_ASYM
        f = _clamp(cfg.inertia_factor_min, f, cfg.inertia_factor_max)
    rec.inertia_factor = f
    out.inertia_ratio_pct = p.inertia_ratio_pct * f
    tol = cfg.inertia_settle_tol
    settled = tol == 0.0 or (measured and abs(f - 1.0) <= tol)
    rec.inertia_settled = settled
    # 2. regime (eqs. 7-8, 15-18)
    level = p.stiffness
    zcr = m.zcr
    if oscillating:
        regime = Regime.OSCILLATION
        # a severe window below the ZCR threshold takes the strongest eq. 15-16 factors
        x = zcr - cfg.zcr_threshold if zcr > cfg.zcr_threshold else 1.0
        g = 1.0 - x * cfg.osc_g_slope
        if g < cfg.osc_g_min:
            g = cfg.osc_g_min
        i = 1.0 + x * cfg.osc_i_slope
        if i > cfg.osc_i_max:
            i = cfg.osc_i_max
        new_level = level - cfg.osc_level_step
        if zcr > cfg.zcr_threshold:
            mask |= B_OSC
    elif m.mae_vel > cfg.mae_vel_threshold or m.mae_pos > cfg.mae_pos_threshold:
        regime = Regime.TRACKING
        e = m.mae_pos - cfg.mae_pos_threshold
        ev = m.mae_vel - cfg.mae_vel_threshold
        if ev > e:
            e = ev
        g = 1.0 + e * cfg.trk_g_slope
        if g > cfg.trk_g_max:
            g = cfg.trk_g_max
        i = 1.0 - e * cfg.trk_i_slope
        if i < cfg.trk_i_min:
            i = cfg.trk_i_min
        new_level = level + cfg.trk_level_step
        mask |= B_TRACK
        if cfg.inertia_first and not settled:
            g = 1.0
            i = 1.0
            new_level = level
            mask |= B_J_FIRST
        elif cfg.osc_level_ceiling and level_ceiling > 0 and new_level >= level_ceiling:
            new_level = level_ceiling - 1 if level_ceiling - 1 > level else level
            mask |= B_CEILING
            if new_level == level:             # nothing left to raise: the best level found
                regime = Regime.HOLD
                g = 1.0
                i = 1.0
    else:
        regime = Regime.HOLD
        g = 1.0
        i = 1.0
        new_level = level
    if cfg.inertia_keeps_torque_gain and abs(f - 1.0) > cfg.inertia_settle_tol and f != 1.0:
        # the drive's velocity loop torque gain is 2 pi SpdGain J_motor (1 + ratio / 100):
        # keep it where the last window measured it (above the resonance only J_motor answers,
        # so a rising setting would raise the gain there; a falling one would lose bandwidth)
        ref = trq_gain_ref if trq_gain_ref > 0.0 else p.spd_gain1 * (100.0 + p.inertia_ratio_pct)
        rec.trq_gain_ref = ref
        target = ref / (100.0 + p.inertia_ratio_pct * f)
        keep = target / p.spd_gain1
        slack = cfg.torque_gain_level_slack if f < 1.0 else 0.0   # never upwards when J rises
        cap = int(math.floor(table.level_of_spd_gain(target) + slack + 1e-9))
        if f > 1.0 and cap < new_level:
            new_level = cap
            mask |= B_TRQ_GAIN
            if keep < g:
                g = keep
        elif f < 1.0 and regime != Regime.OSCILLATION and cap > new_level:
            if cfg.osc_level_ceiling and level_ceiling > 0 and cap >= level_ceiling:
                cap = level_ceiling - 1
            if cap > new_level:
                new_level = cap
                mask |= B_TRQ_GAIN
                if keep > g:
                    g = keep
    if new_level < lim.stiffness_min:
        new_level = lim.stiffness_min
        mask |= B_LEVEL_SAT
    elif new_level > lim.stiffness_max:
        new_level = lim.stiffness_max
        mask |= B_LEVEL_SAT
    rec.regime = regime
    rec.g_factor = g
    rec.i_factor = i
    out.stiffness = new_level
    clamped = False
    # 3-4. gains 1 and 2 (a deferred or capped tracking window keeping its level keeps them)
    trq_base = p.trq_filt1
    if mask & B_TRQ_GAIN or (regime != Regime.HOLD and not (
            regime == Regime.TRACKING and new_level == level and mask & B_J_FIRST)):
        if cfg.strategy == "table":
            pg1 = table.value(POS_GAIN, new_level)
            sg1 = table.value(SPD_GAIN, new_level)
            si1 = table.value(SPD_INT, new_level)
            trq_base = table.value(TRQ_FILT, new_level)
            mask |= B_TABLE
        else:
            pg1 = _clamp(table.col_min[POS_GAIN], p.pos_gain1 * g, table.col_max[POS_GAIN])
            sg1 = _clamp(table.col_min[SPD_GAIN], p.spd_gain1 * g, table.col_max[SPD_GAIN])
            si1 = _clamp(table.col_min[SPD_INT], p.spd_int1 * i, table.col_max[SPD_INT])
            if (pg1 != p.pos_gain1 * g or sg1 != p.spd_gain1 * g or si1 != p.spd_int1 * i):
                mask |= B_ENVELOPE
            mask |= B_PROP
        x = _clamp(lim.pos_gain_min, pg1, lim.pos_gain_max)
        clamped = clamped or x != pg1
        pg1 = x
        x = _clamp(lim.spd_gain_min, sg1, lim.spd_gain_max)
        clamped = clamped or x != sg1
        sg1 = x
        x = _clamp(lim.spd_int_min, si1, lim.spd_int_max)
        clamped = clamped or x != si1
        si1 = x
        # eqs. 10-11; a zero old gain (only possible outside the limits) keeps gain 2
        pg2 = p.pos_gain2 * (pg1 / p.pos_gain1) if p.pos_gain1 > 0.0 else p.pos_gain2
        sg2 = p.spd_gain2 * (sg1 / p.spd_gain1) if p.spd_gain1 > 0.0 else p.spd_gain2
        si2 = cfg.spd_int2_ratio * si1
        mask |= B_GAIN2 | B_SPDINT2
        x = _clamp(lim.pos_gain_min, pg2, lim.pos_gain_max)
        clamped = clamped or x != pg2
        out.pos_gain2 = x
        x = _clamp(lim.spd_gain_min, sg2, lim.spd_gain_max)
        clamped = clamped or x != sg2
        out.spd_gain2 = x
        x = _clamp(lim.spd_int_min, si2, lim.spd_int_max)
        clamped = clamped or x != si2
        out.spd_int2 = x
        out.pos_gain1 = pg1
        out.spd_gain1 = sg1
        out.spd_int1 = si1
    # 5. torque filters (sections 3.6, 4.3)
    step = cfg.trq_filt_step_ms
    steps = 0
    if regime == Regime.OSCILLATION:
        steps += 1
        mask |= B_TRQ_OSC
    if m.sigma_trq > cfg.sigma_trq_limit_pct:
        steps += 1
        mask |= B_SIGMA
    trq = trq_base + steps * step
    cap = table.value(TRQ_FILT, new_level) + cfg.trq_filt_max_steps * step
    if trq > cap:
        trq = cap
        mask |= B_TRQ_CAP
    x = _clamp(lim.trq_filt_min, trq, lim.trq_filt_max)
    clamped = clamped or x != trq
    out.trq_filt1 = x
    trq2 = p.trq_filt2 + (x - p.trq_filt1)
    x = _clamp(lim.trq_filt_min, trq2, lim.trq_filt_max)
    clamped = clamped or x != trq2
    out.trq_filt2 = x
    # 6. position command filter (eq. 14)
    pcf = p.pos_cmd_filter
    if m.max_abs_acc > cfg.acc_limit_mm_s2:
        pcf = pcf + cfg.pos_cmd_filter_step_ms
        mask |= B_ACC
    x = _clamp(lim.pos_cmd_filter_min, pcf, lim.pos_cmd_filter_max)
    clamped = clamped or x != pcf
    out.pos_cmd_filter = x
    # 7. the inertia limit
    x = _clamp(lim.inertia_ratio_pct_min, out.inertia_ratio_pct, lim.inertia_ratio_pct_max)
    clamped = clamped or x != out.inertia_ratio_pct
    out.inertia_ratio_pct = x
    if clamped:
        mask |= B_CLAMP
    rec.rules_mask = mask


def decide(metrics: WindowMetrics, params: TunerParams, config: TunerConfig,
           table: StiffnessTable, level_ceiling: int = 0,
           trq_gain_ref: float = 0.0) -> Decision:
    """The decision for one window (reference entry point, allocates).

    ``params`` must be within ``config.limits`` (the gains 1 must be > 0); ``table`` is the
    stiffness table to decide with (``tools.stiffness.default_table()`` gives the packaged 400 W
    table). Returns a frozen Decision whose ``params_after`` is the new
    parameter set and whose ``rules_fired``/``explain()`` say why.
    """
    rec = DecisionRecord()
    decide_into(rec, metrics, params, config, table, level_ceiling, trq_gain_ref)
    return rec.snapshot(metrics)
