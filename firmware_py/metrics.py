"""Window metrics of the tuner (Karakaya et al., sections 2.2-3.6, eqs. 1-5, 7, 13, 14).

Two implementations of the same maths:

* ``preprocess`` and ``window_metrics``: plain, allocating numpy functions. They are the
  readable specification.
* ``WindowEvaluator``: the fixed-memory form used inside ``AutoTuner.cycle()``. Every work
  buffer is allocated in ``__init__``; ``evaluate`` only runs numpy ufuncs with ``out=``
  over views made at construction. Tests check both agree.

Definitions (N samples, t = 0..N-1; velocity error e_t = CmdVel_t - ActVel_t):

* ``mae_vel`` = mean |e_t| [mm/s] (eq. 1); ``mae_pos`` = mean |CmdPos_t - ActPos_t| [mm] (eq. 2).
* acceleration a_t = (ActVel_t - ActVel_{t-1}) / dt [mm/s^2] for t = 1..N-1 (eq. 4); a_t belongs
  to sample t (its torques are CmdTrq_t, ActTrq_t).
* A_high = {t : |a_t| > percentile_80(|a|) and |CmdTrq_t| >= min_cmd_trq_pct}. Decelerations
  count (|a|). The percentile is numpy's default (linear interpolation).
* ``torque_factor`` = sum_{A_high} |ActTrq| / sum_{A_high} |CmdTrq| (= ratio of the means, eq. 5);
  NaN ("undefined") when |A_high| < min_high_count. The sums run over A_high widened by the
  ``torque_factor_lag_samples`` samples after each member. With ``torque_factor_friction``
  ActTrq_t is replaced by ActTrq_t - F sign(CmdVel_t), F = ``plateau_friction`` (the mean
  ActTrq sign(CmdVel) over samples at speed without command torque), so a lag sample taken at
  speed adds its lagging torque but not the friction.
* ``high_count`` = |A_high|.
* ``zcr`` = (number of sign changes of e) / (N - 1) (eq. 7). A sample's state is +1 if
  e_t > zcr_deadband, -1 if e_t < -zcr_deadband, otherwise it keeps the previous state
  (hysteresis); a sign change is a switch between +1 and -1. With deadband 0 this is the plain
  count of sign changes, exact zeros skipped.
* ``sigma_trq`` = population standard deviation of CmdTrq - ActTrq [% rated] (eq. 13).
* ``sigma_vel`` = population standard deviation of e [mm/s] (section 5.2).
* ``max_abs_acc`` = max |a_t| [mm/s^2] (eq. 14).
* ``asymmetry`` (section 4.3, "the actual velocity experiences a sudden drop while the
  commanded velocity remains high"): with V = max |CmdVel| over the window and s_t =
  sign(CmdVel_t), the sag at sample t is d_t = s_t (ActVel_{t-1} - ActVel_t), counted only where
  the command is high (|CmdVel_t| >= asym_cmd_frac V) and not falling (s_t (CmdVel_t -
  CmdVel_{t-1}) >= 0). asymmetry = max(0, max d_t) / V: the largest one-sample drop of the
  actual speed against a steady or rising command, as a fraction of the window's peak command
  speed (dimensionless; 0 when V = 0 or nothing qualifies).
* ``finite``: every input sample and every metric is finite (``torque_factor`` may be NaN
  only when it is undefined by the count rule).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_py.config import TunerConfig

METRIC_FIELDS = ("mae_vel", "mae_pos", "torque_factor", "high_count", "zcr", "sigma_trq",
                 "sigma_vel", "max_abs_acc", "asymmetry", "finite")


@dataclass(frozen=True, slots=True)
class WindowMetrics:
    """Metrics of one window (units: mm/s, mm, % rated, mm/s^2; see the module docstring)."""

    mae_vel: float
    mae_pos: float
    torque_factor: float
    high_count: int
    zcr: float
    sigma_trq: float
    sigma_vel: float
    max_abs_acc: float
    asymmetry: float
    finite: bool


@dataclass(slots=True)
class MetricsRecord:
    """Mutable, preallocated twin of WindowMetrics written by WindowEvaluator in the cycle."""

    mae_vel: float = 0.0
    mae_pos: float = 0.0
    torque_factor: float = math.nan
    high_count: int = 0
    zcr: float = 0.0
    sigma_trq: float = 0.0
    sigma_vel: float = 0.0
    max_abs_acc: float = 0.0
    asymmetry: float = 0.0
    finite: bool = True

    def snapshot(self) -> WindowMetrics:
        """A frozen copy (allocates; call outside the cycle)."""
        return WindowMetrics(self.mae_vel, self.mae_pos, self.torque_factor, self.high_count,
                             self.zcr, self.sigma_trq, self.sigma_vel, self.max_abs_acc,
                             self.asymmetry, self.finite)


# ---- reference implementation ---------------------------------------------------------------

def preprocess(x: np.ndarray, config: TunerConfig) -> np.ndarray:
    """Section 2.2 preprocessing of one signal, causal, from the first sample of a collection.

    1. first-order low-pass, backward Euler: y_0 = x_0, y_t = y_{t-1} + alpha (x_t - y_{t-1})
       with alpha = dt / (lowpass_tau_s + dt) (tau = 0: y = x);
    2. moving average of length L = moving_average_n over y: z_t = mean(y_{max(0, t-L+1)..t})
       (a growing average over the first L-1 samples; L = 1: z = y).

    Returns a new float64 array the length of ``x``. The function block applies the same
    filters sample by sample, restarting them whenever it restarts a collection.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.empty_like(x)
    if x.size == 0:
        return y
    alpha = config.lowpass_alpha
    if config.lowpass_tau_s == 0.0:
        y[:] = x
    else:
        acc = x[0]
        for t in range(x.size):
            acc = acc + alpha * (x[t] - acc)
            y[t] = acc
    n_ma = config.moving_average_n
    if n_ma <= 1:
        return y
    c = np.cumsum(y)
    z = np.empty_like(y)
    head = min(n_ma, y.size)
    z[:head] = c[:head] / np.arange(1, head + 1)          # growing average at the start
    z[head:] = (c[head:] - c[:-head]) / n_ma              # empty when y.size <= n_ma
    return z


def plateau_friction(cmd_vel, cmd_trq, act_trq, config: TunerConfig) -> float:
    """The window's friction torque F [% rated] for ``torque_factor_friction`` (reference).

    Plateau samples t = 1..N-1: |CmdTrq_t| < min_cmd_trq_pct (no commanded acceleration),
    |CmdVel_t| >= asym_cmd_frac x max |CmdVel| and CmdVel_t != 0. F = mean over them of
    ActTrq_t sign(CmdVel_t), the torque the motor spends against friction at speed; 0 when no
    sample qualifies.
    """
    cv = np.asarray(cmd_vel, dtype=np.float64)
    ct = np.asarray(cmd_trq, dtype=np.float64)
    at = np.asarray(act_trq, dtype=np.float64)
    peak = float(np.max(np.abs(cv)))
    s = np.sign(cv[1:])
    plateau = ((np.abs(ct[1:]) < config.min_cmd_trq_pct)
               & (np.abs(cv[1:]) >= config.asym_cmd_frac * peak) & (s != 0.0))
    if not plateau.any():
        return 0.0
    return float(np.mean(at[1:][plateau] * s[plateau]))


def window_metrics(cmd_vel, act_vel, cmd_pos, act_pos, cmd_trq, act_trq, dt: float,
                   config: TunerConfig) -> WindowMetrics:
    """The metrics of one window of already-preprocessed samples (reference, allocating).

    All six arrays have the same length N >= 3: velocities [mm/s], positions [mm], torques
    [% rated]; ``dt`` is the sample period [s]. See the module docstring for definitions.
    """
    cv, av, cp, ap, ct, at = (np.asarray(v, dtype=np.float64)
                              for v in (cmd_vel, act_vel, cmd_pos, act_pos, cmd_trq, act_trq))
    n = cv.size
    if n < 3 or any(v.shape != (n,) for v in (av, cp, ap, ct, at)):
        raise ValueError("window_metrics needs six 1-D arrays of one length >= 3")
    inputs_finite = all(bool(np.isfinite(v).all()) for v in (cv, av, cp, ap, ct, at))
    with np.errstate(all="ignore"):
        e = cv - av
        mae_vel = float(np.mean(np.abs(e)))
        mae_pos = float(np.mean(np.abs(cp - ap)))
        a = np.diff(av) / dt
        abs_a = np.abs(a)
        p_high = np.percentile(abs_a, config.high_acc_percentile)
        high = (abs_a > p_high) & (np.abs(ct[1:]) >= config.min_cmd_trq_pct)
        count = int(np.count_nonzero(high))
        torque_factor = math.nan
        if count >= config.min_high_count:
            # The set whose torques are compared: A_high, widened by the samples that follow
            # each member (torque_factor_lag_samples; 0 = eq. 5 as printed).
            used = high.copy()
            for k in range(1, config.torque_factor_lag_samples + 1):
                used[k:] |= high[:-k]
            act = at[1:]
            if config.torque_factor_friction:
                act = act - plateau_friction(cv, ct, at, config) * np.sign(cv[1:])
            den = float(np.mean(np.abs(ct[1:][used])))
            if den > 0.0:
                torque_factor = float(np.mean(np.abs(act[used]))) / den
        d = config.zcr_deadband
        states = np.where(e > d, 1, np.where(e < -d, -1, 0))
        held = states[states != 0]
        zcr = float(np.count_nonzero(np.diff(held))) / (n - 1)
        sigma_trq = float(np.std(ct - at))
        sigma_vel = float(np.std(e))
        max_abs_acc = float(np.max(abs_a))
        peak = float(np.max(np.abs(cv)))
        asymmetry = 0.0
        if peak > 0.0:
            s = np.sign(cv[1:])
            sag = s * (av[:-1] - av[1:])
            ok = (np.abs(cv[1:]) >= config.asym_cmd_frac * peak) & (s * np.diff(cv) >= 0.0)
            if ok.any():
                asymmetry = max(0.0, float(sag[ok].max())) / peak
    values = (mae_vel, mae_pos, zcr, sigma_trq, sigma_vel, max_abs_acc, asymmetry)
    finite = (inputs_finite and all(math.isfinite(v) for v in values)
              and (count < config.min_high_count or math.isfinite(torque_factor)))
    return WindowMetrics(mae_vel, mae_pos, torque_factor, count, zcr, sigma_trq, sigma_vel,
                         max_abs_acc, asymmetry, finite)


# ---- fixed-memory implementation ------------------------------------------------------------

class WindowEvaluator:
    """Fixed-memory evaluation of ``window_metrics`` over six arrays of length ``window_n``.

    Construction allocates every buffer and every view; ``evaluate`` allocates no arrays
    (numpy returns scalars that are freed at once). The inputs are the evaluator's own
    ``signals`` buffers (cmd_vel, act_vel, cmd_pos, act_pos, cmd_trq, act_trq), which the
    caller fills in time order before calling ``evaluate``.
    """

    def __init__(self, config: TunerConfig) -> None:
        n = config.window_n
        self._n = n
        self._cfg = config
        self._dt = config.dt_s
        self._q = np.true_divide(config.high_acc_percentile, 100.0)
        self._vi = float((n - 1 - 1) * self._q)        # virtual index into the N-1 sorted |a|
        self._lo = int(math.floor(self._vi))
        self._gamma = self._vi - self._lo
        self.signals = np.zeros((6, n))
        s = self.signals
        self.cv, self.av, self.cp, self.ap, self.ct, self.at = s[0], s[1], s[2], s[3], s[4], s[5]
        m = n - 1
        self._e = np.empty(n)
        self._tmp = np.empty(n)
        self._acc = np.empty(m)
        self._abs_a = np.empty(m)
        self._sorted = np.empty(m)
        self._tmp_m = np.empty(m)
        self._tmp_m2 = np.empty(m)
        self._sign = np.empty(m)
        self._mask = np.empty(m, dtype=bool)
        self._mask2 = np.empty(m, dtype=bool)
        self._used = np.empty(m, dtype=bool)
        self._plat = np.empty(m, dtype=bool)
        self._tmp_m3 = np.empty(m)
        lag = min(config.torque_factor_lag_samples, m - 1)
        self._lag_views = tuple((self._used[k:], self._mask[:-k]) for k in range(1, lag + 1))
        self._bpos = np.empty(n, dtype=bool)
        self._bneg = np.empty(n, dtype=bool)
        self._state = np.empty(n, dtype=np.int8)
        self._nz = np.empty(n, dtype=bool)
        self._idx = np.empty(n, dtype=np.intp)
        self._arange = np.arange(n, dtype=np.intp)
        self._held = np.empty(n, dtype=np.int8)
        self._isfin = np.empty((6, n), dtype=bool)
        # views made once (slicing inside evaluate would create view objects)
        self._av1, self._av0 = self.av[1:], self.av[:-1]
        self._cv1, self._cv0 = self.cv[1:], self.cv[:-1]
        self._ct1, self._at1 = self.ct[1:], self.at[1:]
        self._held1, self._held0 = self._held[1:], self._held[:-1]
        self._bm1 = self._bpos[:-1]
        self._bm2 = self._bneg[:-1]

    def evaluate(self, rec: MetricsRecord) -> None:
        """Compute the metrics of ``signals`` into ``rec`` (no array allocation)."""
        cfg = self._cfg
        n = self._n
        e, tmp = self._e, self._tmp
        with np.errstate(all="ignore"):
            np.isfinite(self.signals, out=self._isfin)
            inputs_finite = bool(self._isfin.all())
            np.subtract(self.cv, self.av, out=e)
            np.abs(e, out=tmp)
            mae_vel = float(tmp.sum()) / n
            mean_e = float(e.sum()) / n
            np.subtract(e, mean_e, out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            sigma_vel = math.sqrt(float(tmp.sum()) / n) if inputs_finite else math.nan
            np.subtract(self.cp, self.ap, out=tmp)
            np.abs(tmp, out=tmp)
            mae_pos = float(tmp.sum()) / n
            np.subtract(self.ct, self.at, out=tmp)
            mean_t = float(tmp.sum()) / n
            np.subtract(tmp, mean_t, out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            sigma_trq = math.sqrt(float(tmp.sum()) / n) if inputs_finite else math.nan
            # eq. 4 and the A_high set
            acc, abs_a, srt = self._acc, self._abs_a, self._sorted
            np.subtract(self._av1, self._av0, out=acc)
            np.divide(acc, self._dt, out=acc)
            np.abs(acc, out=abs_a)
            max_abs_acc = float(abs_a.max())
            np.copyto(srt, abs_a)
            srt.sort()
            p_high = self._percentile_sorted(srt)
            mask, mask2 = self._mask, self._mask2
            np.greater(abs_a, p_high, out=mask)
            np.abs(self._ct1, out=self._tmp_m)
            np.greater_equal(self._tmp_m, cfg.min_cmd_trq_pct, out=mask2)
            np.logical_and(mask, mask2, out=mask)
            count = int(np.count_nonzero(mask))
            torque_factor = math.nan
            if count >= cfg.min_high_count:
                used = self._used
                np.copyto(used, mask)
                for dst, src in self._lag_views:          # widen A_high by the lag samples
                    np.logical_or(dst, src, out=dst)
                den = float(np.add.reduce(self._tmp_m, where=used))
                if cfg.torque_factor_friction:
                    self._friction_corrected(self._tmp_m2)
                else:
                    np.copyto(self._tmp_m2, self._at1)
                np.abs(self._tmp_m2, out=self._tmp_m2)
                if den > 0.0:
                    torque_factor = float(np.add.reduce(self._tmp_m2, where=used)) / den
            # eq. 7: sign changes with hysteresis, by forward-filling the last non-zero state
            d = cfg.zcr_deadband
            state = self._state
            np.greater(e, d, out=self._bpos)
            np.less(e, -d, out=self._bneg)
            np.copyto(state, self._bpos, casting="unsafe")
            np.subtract(state, self._bneg, out=state, casting="unsafe")
            np.not_equal(state, 0, out=self._nz)
            np.multiply(self._arange, self._nz, out=self._idx)
            np.maximum.accumulate(self._idx, out=self._idx)
            state.take(self._idx, out=self._held)
            np.not_equal(self._held1, self._held0, out=self._bm1)
            np.not_equal(self._held0, 0, out=self._bm2)
            np.logical_and(self._bm1, self._bm2, out=self._bm1)
            zcr = float(np.count_nonzero(self._bm1)) / (n - 1)
            # section 4.3 asymmetry
            np.abs(self.cv, out=tmp)
            peak = float(tmp.max())
            asymmetry = 0.0
            if peak > 0.0:
                sg = self._sign
                np.sign(self._cv1, out=sg)
                np.subtract(self._av0, self._av1, out=self._tmp_m)
                np.multiply(self._tmp_m, sg, out=self._tmp_m)              # sag d_t
                np.abs(self._cv1, out=self._tmp_m2)
                np.greater_equal(self._tmp_m2, cfg.asym_cmd_frac * peak, out=mask)
                np.subtract(self._cv1, self._cv0, out=self._tmp_m2)
                np.multiply(self._tmp_m2, sg, out=self._tmp_m2)
                np.greater_equal(self._tmp_m2, 0.0, out=mask2)
                np.logical_and(mask, mask2, out=mask)
                if mask.any():
                    worst = float(np.maximum.reduce(self._tmp_m, where=mask,
                                                    initial=-math.inf))
                    asymmetry = max(0.0, worst) / peak
        finite = (inputs_finite and math.isfinite(mae_vel) and math.isfinite(mae_pos)
                  and math.isfinite(zcr) and math.isfinite(sigma_trq) and math.isfinite(sigma_vel)
                  and math.isfinite(max_abs_acc) and math.isfinite(asymmetry)
                  and (count < cfg.min_high_count or math.isfinite(torque_factor)))
        rec.mae_vel = mae_vel
        rec.mae_pos = mae_pos
        rec.torque_factor = torque_factor
        rec.high_count = count
        rec.zcr = zcr
        rec.sigma_trq = sigma_trq
        rec.sigma_vel = sigma_vel
        rec.max_abs_acc = max_abs_acc
        rec.asymmetry = asymmetry
        rec.finite = finite

    def _friction_corrected(self, dst: np.ndarray) -> None:
        """dst = ActTrq_t - F sign(CmdVel_t), t = 1..N-1 (``plateau_friction``); needs
        ``_tmp_m`` = |CmdTrq_t| and leaves it alone."""
        cfg = self._cfg
        sg, plat, tmp = self._sign, self._plat, self._tmp_m3
        np.abs(self.cv, out=self._tmp)
        peak = float(self._tmp.max())
        np.sign(self._cv1, out=sg)
        np.abs(self._cv1, out=tmp)
        np.greater_equal(tmp, cfg.asym_cmd_frac * peak, out=plat)
        np.less(self._tmp_m, cfg.min_cmd_trq_pct, out=self._mask2)
        np.logical_and(plat, self._mask2, out=plat)
        np.not_equal(sg, 0.0, out=self._mask2)
        np.logical_and(plat, self._mask2, out=plat)
        k = int(np.count_nonzero(plat))
        friction = 0.0
        if k > 0:
            np.multiply(self._at1, sg, out=tmp)
            friction = float(np.add.reduce(tmp, where=plat)) / k
        np.multiply(sg, friction, out=tmp)
        np.subtract(self._at1, tmp, out=dst)

    def _percentile_sorted(self, srt: np.ndarray) -> float:
        """numpy's default ('linear') percentile of an already sorted array, same rounding."""
        m = srt.shape[0]
        if self._vi >= m - 1:
            return float(srt[m - 1])
        a = float(srt[self._lo])
        b = float(srt[self._lo + 1])
        diff = b - a
        g = self._gamma
        if g >= 0.5:
            return b - diff * (1.0 - g)
        return a + diff * g
