"""The auto-tuner function block (IEC 61131-3 style; Karakaya et al. sections 2-4).

``AutoTuner(config, table, initial_params)`` is stepped once per 100 ms sample by the caller:
write ``inp``, call ``cycle()``, read ``out``. Memory is fixed at construction; ``cycle()``
builds no lists, dicts, strings or arrays (tests run it under tracemalloc).

States (``TunerState``, PLC step numbers)::

    IDLE --execute rising--> COLLECT --window full & hop reached--> EVALUATE
    EVALUATE --params unchanged--> COLLECT (window slides on) | DONE (converged / max windows)
    EVALUATE --params changed: update_ready for one cycle--> WAIT_APPLY
    WAIT_APPLY --applied--> COLLECT (from an empty window) | DONE
    any busy state --execute falls--> IDLE (abort; params keep the last set)
    COLLECT / EVALUATE / WAIT_APPLY --problem--> ERROR (error_id) --execute falls--> IDLE
    reset (level) --> IDLE, params back to initial_params, counters cleared

Handshake (PLCopen): work starts on the rising edge of ``execute``; ``busy`` while working;
``done`` and ``error`` are never both true and stay until ``execute`` falls; ``update_ready``
is true for exactly one cycle when ``out.params`` holds a new set. The caller then writes the
set to the drive and sets ``inp.applied`` (read from the next cycle on, as a level); every
sample up to and including the acknowledging cycle is discarded, so a window never mixes two
parameter sets.

Samples: a sample with any non-finite value, or a value beyond the configured plausibility
limits, is rejected, counted in ``samples_rejected`` and never stored (the window simply
does not advance). Stored samples go through the section 2.2 preprocessing (low-pass, then
moving average) sample by sample; the filters restart with every new collection, so the
block's window equals ``preprocess`` applied to the raw samples since that restart.
Evaluation: when the window holds ``window_n`` samples and ``hop`` samples have arrived
since the last evaluation (the first evaluation after ``window_n`` samples), the next cycle
is an EVALUATE scan: the window is evaluated (its own sample is stored after the evaluation).
Converged: ``hold_to_converge`` consecutive HOLD decisions whose inertia has settled
(``inertia_settle_tol``; always, when that is 0); the run also ends (done, not converged) after
``max_windows`` evaluations. The block remembers the lowest stiffness level that oscillated in
the run (for ``osc_level_ceiling``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from firmware_py.config import TunerConfig
from firmware_py.decide import B_TRQ_GAIN, Decision, DecisionRecord, Regime, decide_into
from firmware_py.errors import ConfigError, TunerError
from firmware_py.metrics import MetricsRecord, WindowEvaluator, WindowMetrics
from firmware_py.params import TunerParams
from firmware_py.tables import StiffnessTable

__all__ = ["AutoTuner", "TunerState", "TunerError", "TunerIn", "TunerOut"]


class TunerState(IntEnum):
    IDLE = 0
    COLLECT = 10
    EVALUATE = 20
    WAIT_APPLY = 30
    DONE = 90
    ERROR = 99


@dataclass(slots=True)
class TunerIn:
    """VAR_INPUT: written by the caller before each cycle, never by the block.
    Velocities [mm/s], positions [mm], torques [% rated torque]."""

    execute: bool = False
    reset: bool = False
    applied: bool = False      # the drive took the set announced by update_ready
    cmd_vel: float = 0.0
    act_vel: float = 0.0
    cmd_pos: float = 0.0
    act_pos: float = 0.0
    cmd_trq: float = 0.0
    act_trq: float = 0.0


@dataclass(slots=True)
class TunerOut:
    """VAR_OUTPUT: written by the block, read by the caller."""

    busy: bool = False
    done: bool = False
    error: bool = False
    error_id: TunerError = TunerError.NONE
    update_ready: bool = False
    params: TunerParams = field(default_factory=TunerParams)
    windows_evaluated: int = 0
    samples_rejected: int = 0
    converged: bool = False
    state: TunerState = TunerState.IDLE
    decision_record: DecisionRecord | None = None   # preallocated, reused; None before the first
    metrics_record: MetricsRecord | None = None
    _cache: Decision | None = field(default=None, init=False, repr=False)
    _cache_seq: int = field(default=-1, init=False, repr=False)

    @property
    def decision(self) -> Decision | None:
        """The last Decision as a frozen snapshot (built on first read after an evaluation;
        allocates, so read it outside the cycle). None before the first evaluation."""
        rec = self.decision_record
        if rec is None:
            return None
        if self._cache_seq != rec.seq:
            metrics = self.metrics_record.snapshot() if self.metrics_record is not None else None
            self._cache = rec.snapshot(metrics)
            self._cache_seq = rec.seq
        return self._cache


class AutoTuner:
    """The tuner function block. See the module docstring for states and handshake."""

    def __init__(self, config: TunerConfig, table: StiffnessTable,
                 initial_params: TunerParams) -> None:
        if not isinstance(config, TunerConfig):
            raise ConfigError("AutoTuner needs a TunerConfig")
        if not isinstance(table, StiffnessTable):
            raise ConfigError("AutoTuner needs a StiffnessTable")
        bad = config.limits.violations(initial_params)
        if bad:
            raise ConfigError("initial parameters outside the drive limits: " + ", ".join(bad))
        self._cfg = config
        self._table = table
        self._initial = initial_params.copy()
        self._params = initial_params.copy()          # the set the drive runs now
        self.inp = TunerIn()
        self.out = TunerOut(params=initial_params.copy())
        n = config.window_n
        self._n = n
        self._hop = config.hop
        self._ring = np.zeros((6, n))
        self._rows = [self._ring[k] for k in range(6)]
        self._roll = np.empty(n, dtype=np.intp)
        self._arange = np.arange(n, dtype=np.intp)
        self._eval = WindowEvaluator(config)
        self._mrec = MetricsRecord()
        self._drec = DecisionRecord()
        # preprocessing state
        self._lp_on = config.lowpass_tau_s > 0.0
        self._alpha = config.lowpass_alpha
        self._lp = np.zeros(6).tolist()                   # a list of 6 floats, reused
        self._ma_n = config.moving_average_n
        self._ma = [[0.0] * self._ma_n for _ in range(6)]
        self._ma_sum = [0.0] * 6
        self._ma_pos = 0
        self._ma_count = 0
        self._fresh = True
        # collection and run state
        self._head = 0
        self._count = 0
        self._since_eval = 0
        self._rejects_in_row = 0
        self._holds = 0
        self._ceiling = 0                 # lowest level that oscillated in this run; 0 = none
        self._trq_gain_ref = 0.0          # torque gain kept by c_torque_gain; 0 = none
        self._finish_after_apply = False
        self._wait_cycles = 0
        self._timeout_cycles = config.apply_timeout_cycles
        self._state = TunerState.IDLE
        self._error_id = TunerError.NONE
        self._ex_prev = False

    # ---- the scan ------------------------------------------------------------------------
    def cycle(self) -> None:
        """One scan: read ``inp``, step the state machine, write ``out``."""
        inp = self.inp
        out = self.out
        out.update_ready = False
        ex = inp.execute
        rising = ex and not self._ex_prev
        self._ex_prev = ex
        if inp.reset:
            self._reset()
            self._write_status()
            return
        st = self._state
        if st == TunerState.IDLE:
            if not rising:
                self._write_status()
                return
            self._start()
            st = TunerState.COLLECT
        elif not ex:
            self._state = TunerState.IDLE           # abort, or leave DONE / ERROR
            self._error_id = TunerError.NONE
            self._write_status()
            return
        match st:
            case TunerState.COLLECT:
                self._collect()
            case TunerState.EVALUATE:
                self._evaluate()
                if self._state == TunerState.COLLECT:
                    self._collect()                  # this scan's sample starts the next hop
            case TunerState.WAIT_APPLY:
                if inp.applied:
                    self._restart_collection()
                    self._state = (TunerState.DONE if self._finish_after_apply
                                   else TunerState.COLLECT)
                else:
                    self._wait_cycles += 1
                    if self._wait_cycles >= self._timeout_cycles:
                        self._fail(TunerError.APPLY_TIMEOUT)
            case _:
                pass                                 # DONE, ERROR: hold outputs
        self._write_status()

    # ---- steps ---------------------------------------------------------------------------
    def _collect(self) -> None:
        inp = self.inp
        cfg = self._cfg
        lv, lp, lt = cfg.max_abs_vel_mm_s, cfg.max_abs_pos_mm, cfg.max_abs_trq_pct
        cv, av, cp = inp.cmd_vel, inp.act_vel, inp.cmd_pos
        ap, ct, at = inp.act_pos, inp.cmd_trq, inp.act_trq
        # comparisons are false for NaN, so NaN and +-inf fail here
        if not (-lv <= cv <= lv and -lv <= av <= lv and -lp <= cp <= lp and -lp <= ap <= lp
                and -lt <= ct <= lt and -lt <= at <= lt):
            self.out.samples_rejected += 1
            self._rejects_in_row += 1
            if self._rejects_in_row >= cfg.max_consecutive_rejects:
                self._fail(TunerError.SAMPLES_REJECTED)
            return
        self._rejects_in_row = 0
        h = self._head
        rows = self._rows
        rows[0][h] = self._filter(0, cv)
        rows[1][h] = self._filter(1, av)
        rows[2][h] = self._filter(2, cp)
        rows[3][h] = self._filter(3, ap)
        rows[4][h] = self._filter(4, ct)
        rows[5][h] = self._filter(5, at)
        self._fresh = False
        if self._ma_n > 1:
            self._ma_pos = (self._ma_pos + 1) % self._ma_n
            if self._ma_count < self._ma_n:
                self._ma_count += 1
        h += 1
        self._head = 0 if h == self._n else h
        if self._count < self._n:
            self._count += 1
        self._since_eval += 1
        if self._count == self._n and self._since_eval >= self._hop:
            self._state = TunerState.EVALUATE

    def _filter(self, k: int, x: float) -> float:
        """Section 2.2 preprocessing of one sample of signal k (same maths as preprocess)."""
        if self._lp_on:
            if self._fresh:
                y = x
            else:
                prev = self._lp[k]
                y = prev + self._alpha * (x - prev)
            self._lp[k] = y
        else:
            y = x
        n_ma = self._ma_n
        if n_ma > 1:
            ring = self._ma[k]
            j = self._ma_pos
            s = self._ma_sum[k]
            if self._ma_count == n_ma:
                s -= ring[j]
            ring[j] = y
            s += y
            self._ma_sum[k] = s
            c = self._ma_count + 1 if self._ma_count < n_ma else n_ma
            y = s / c
        return y

    def _evaluate(self) -> None:
        # oldest sample sits at head once the ring is full: roll it into time order
        np.add(self._arange, self._head, out=self._roll)
        np.remainder(self._roll, self._n, out=self._roll)
        self._ring.take(self._roll, axis=1, out=self._eval.signals)
        self._eval.evaluate(self._mrec)
        rec = self._drec
        level = self._params.stiffness
        decide_into(rec, self._mrec, self._params, self._cfg, self._table, self._ceiling,
                    self._trq_gain_ref)
        if rec.regime == Regime.OSCILLATION and (self._ceiling == 0 or level < self._ceiling):
            self._ceiling = level
        if rec.regime == Regime.OSCILLATION:
            self._trq_gain_ref = 0.0                  # that gain was too high: start afresh
        elif rec.rules_mask & B_TRQ_GAIN:
            self._trq_gain_ref = rec.trq_gain_ref     # keep the target, not the rounded set
        elif rec.params_after.stiffness != level:
            self._trq_gain_ref = 0.0                  # tracking moved R: start afresh
        out = self.out
        out.windows_evaluated += 1
        out.decision_record = rec
        out.metrics_record = self._mrec
        self._since_eval = 0
        if rec.regime == Regime.ERROR:
            self._fail(rec.error_id)
            return
        if rec.regime == Regime.HOLD and rec.inertia_settled:
            self._holds += 1
        else:
            self._holds = 0
        converged = self._holds >= self._cfg.hold_to_converge
        out.converged = converged
        finished = converged or out.windows_evaluated >= self._cfg.max_windows
        if rec.changed():
            self._params.copy_from(rec.params_after)
            out.params.copy_from(rec.params_after)
            out.update_ready = True
            self._finish_after_apply = finished
            self._wait_cycles = 0
            self._state = TunerState.WAIT_APPLY
        else:
            self._state = TunerState.DONE if finished else TunerState.COLLECT

    def _fail(self, error_id: TunerError) -> None:
        self._error_id = error_id
        self._state = TunerState.ERROR

    def _restart_collection(self) -> None:
        self._head = 0
        self._count = 0
        self._since_eval = 0
        self._fresh = True
        self._ma_pos = 0
        self._ma_count = 0
        sums = self._ma_sum
        sums[0] = sums[1] = sums[2] = sums[3] = sums[4] = sums[5] = 0.0

    def _start(self) -> None:
        out = self.out
        out.windows_evaluated = 0
        out.samples_rejected = 0
        out.converged = False
        self._error_id = TunerError.NONE
        self._holds = 0
        self._ceiling = 0
        self._trq_gain_ref = 0.0
        self._rejects_in_row = 0
        self._restart_collection()
        self._state = TunerState.COLLECT

    def _reset(self) -> None:
        self._state = TunerState.IDLE
        self._error_id = TunerError.NONE
        self._params.copy_from(self._initial)
        out = self.out
        out.params.copy_from(self._initial)
        out.windows_evaluated = 0
        out.samples_rejected = 0
        out.converged = False
        out.decision_record = None
        out.metrics_record = None
        self._restart_collection()

    def _write_status(self) -> None:
        st = self._state
        out = self.out
        out.state = st
        out.busy = (st == TunerState.COLLECT or st == TunerState.EVALUATE
                    or st == TunerState.WAIT_APPLY)
        out.done = st == TunerState.DONE
        out.error = st == TunerState.ERROR
        out.error_id = self._error_id

    # ---- outside the cycle ---------------------------------------------------------------
    def last_metrics(self) -> WindowMetrics | None:
        """The metrics of the last evaluated window (a new frozen record; None before any)."""
        if self.out.metrics_record is None:
            return None
        return self._mrec.snapshot()

    def window(self) -> np.ndarray:
        """A copy of the stored (preprocessed) samples in time order, shape (6, count):
        rows cmd_vel, act_vel, cmd_pos, act_pos, cmd_trq, act_trq. Allocates."""
        if self._count < self._n:
            return self._ring[:, :self._count].copy()
        return np.roll(self._ring, -self._head, axis=1)

    @property
    def config(self) -> TunerConfig:
        return self._cfg

    @property
    def table(self) -> StiffnessTable:
        return self._table
