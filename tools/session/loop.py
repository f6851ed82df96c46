"""The tuning session: the tuner of firmware_py tuning one drive through a DriveLink.

This is the only place that wires a drive and the tuner together, over any DriveLink
(tools.links: CANopen, Modbus; tools.emulated.simlink: an emulated axis in this process, no bus),
so the loop that tunes a drive is the loop every evaluation measures. ``TuningSession.run``
takes these steps, each a method below:

1. ``_start``: snapshot every tuning parameter (the rollback point) to ``params_before.json``
   first;
2. start the chosen test-run program and enable the drive (CiA 402);
3. ``_tune`` / ``_feed``: read the drive's 100 ms log losslessly by sequence number and feed
   every record taken under the current parameter set to the ``AutoTuner`` cycle; gaps are
   counted (``lost_records``); ``_on_window`` / ``_evaluate``: each evaluated window is an entry
   of ``decisions.jsonl`` and may become the best so far;
4. ``_apply_update``: on ``update_ready``, apply the new set transactionally (stage, write,
   commit, read back); any failure restores the snapshot and stops with a clear error;
5. ``_guard``: a window clearly worse than the best so far sends the drive back to the best
   set seen and ends the session there; ``_recover_from_fault``: so does a drive fault;
6. the ends: ``_keep_best`` on done / max windows, ``_interrupted`` on Ctrl-C (roll back, or
   keep the best with keep_best); then ``_validate``: one validation window on the final set,
   and a final set measured worse than the starting one is never left on the axis (the
   snapshot is restored); ``_finish``: drive off, ``params_after.json``, the result record.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from protocol.vendor import LOG_DTYPE
from firmware_py.autotuner import AutoTuner
from firmware_py.config import TunerConfig
from firmware_py.metrics import preprocess, window_metrics
from firmware_py.params import TunerParams
from firmware_py.product import Phase, ProductConfig, ProductTuner, Rule, RULE_TEXT
from firmware_py.tables import StiffnessTable
from tools import interrupt
from tools.stiffness import default_table
from tools.errors import ToolsError
from tools.logs.atomic import atomic_write_json, atomic_write_text
from tools.links.base import ApplyError, DriveLink, DriveLost, LinkError, LogOverrun
from tools.links.base import FAULT_STATES, state_name
from tools.logs.table import COLUMNS, records_to_columns
from tools.profiles.profile import DriveProfile


GUARD_MARGIN_MM_S = 0.5  # a window must be worse by this much too before the guard fires
VIOLENT_RATIO = 3.0  # while the inertia estimate moves: a window 3x worse than the best ...
VIOLENT_MARGIN_MM_S = 20.0  # ... and at least 20 mm/s worse is violent
# Stall detection: the 100 ms log gives 10 records per s of drive time while the program runs.
STALL_DRIVE_S = 10.0    # no new log record for this much drive time (the advances) is a stall
STALL_WALL_S = 60.0     # ... or for this much wall time (a drive that answers but never logs)
STALL_RECORDS = 100     # this many records in a row (10 s of log) with no command, or all
                        # taken under another parameter set, is a stall too


def guard_limit(best_score: float, settled: bool, guard_ratio: float) -> float:
    """The score [mm/s] above which a window ends the session, given the best score so far.

    Settled inertia: ``guard_ratio`` x best + GUARD_MARGIN_MM_S. While the inertia estimate
    still moves, only a violent window: VIOLENT_RATIO x best, and at least VIOLENT_MARGIN_MM_S
    above it.
    """
    if settled:
        return guard_ratio * best_score + GUARD_MARGIN_MM_S
    return max(VIOLENT_RATIO * best_score, best_score + VIOLENT_MARGIN_MM_S)


class _Best(NamedTuple):
    """The best window so far: its score [mm/s], the raw set it ran on, its number."""

    score: float
    raw: dict[str, int]
    window: int


class SessionError(ToolsError):
    """The session stopped on an error; the drive was left on a measured set (see message)."""


class _Stall(Exception):
    """No usable data comes (the message says why); the session rolls back and ends."""


@dataclass
class SessionOptions:
    """What a user chooses for one session (units in the names)."""

    name: str = "constant"
    program: str = "constant"
    max_windows: int | None = None  # None: 12 (paper), PRODUCT_MAX_WINDOWS (product)
    window: int = 1000
    hop: int | None = None
    strategy: str | None = None
    keep_best: bool = False
    guard_ratio: float = 1.25  # a window this much worse (score) than the best ends the session
    poll_s: float = 5.0  # drive time between log reads [s]
    validate: bool = True
    tuner_overrides: dict = field(default_factory=dict)
    method: str = "product"  # "product" (firmware_py.product) or "paper" (firmware_py.autotuner)


METHODS = ("product", "paper")
PAPER_MAX_WINDOWS = 12    # the paper's 100 s windows
PRODUCT_MAX_WINDOWS = 40  # the product's stroke windows (a run takes 11-20 of them)
PRODUCT_POLL_S = 0.1  # product: log read every record, so a write lands in the stroke's dwell
FAST_LOOK_S = 0.5     # product: drive time of the one fast look per window [s]
FAST_LOOK_AFTER = 30  # ... taken this many samples into the window (at speed: a ramp's own
                      # error would read as a swing); a violent swing is caught earlier from the
                      # 100 ms samples by the block itself


def tuner_config(profile: DriveProfile, options: SessionOptions) -> TunerConfig:
    """The tuner's configuration of a session: the profile's ``[tuner]`` section, then the
    user's overrides and the session options. Checked before anything touches the bus; a bad
    field -> SessionError naming where it came from (the profile file and section, or --tuner).
    """
    import dataclasses

    known = {f.name for f in dataclasses.fields(TunerConfig)}
    unknown = sorted(set(profile.tuner) - known)
    if unknown:
        raise SessionError(
            f"profile {profile.path}, section [tuner]: unknown field"
            f"{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} (known: "
            f"{', '.join(sorted(known - {'limits'}))})")
    overrides = dict(profile.tuner)
    overrides.update(options.tuner_overrides)
    overrides["window_n"] = options.window
    if options.hop is not None:
        overrides["hop"] = options.hop
    if options.strategy is not None:
        overrides["strategy"] = options.strategy
    overrides.setdefault("max_windows", options.max_windows or PAPER_MAX_WINDOWS)
    try:
        return TunerConfig(**overrides)
    except (TypeError, ValueError) as exc:
        raise SessionError(f"bad tuner configuration (profile {profile.path} [tuner] and "
                           f"--tuner): {exc}") from None


def product_config(profile: DriveProfile, options: SessionOptions) -> ProductConfig:
    """The product method's configuration: its defaults, with the facts of the drive from the
    profile's [tuner] section that it shares with the paper's (the 100 ms velocity noise
    ``zcr_deadband``, the smallest ramp torque ``min_cmd_trq_pct``, the torque lag
    ``torque_factor_lag_samples``) and the drive's limits."""
    t = dict(profile.tuner)
    t.update(options.tuner_overrides)
    kw = {}
    if "zcr_deadband" in t:
        kw["zcr_deadband_mm_s"] = float(t["zcr_deadband"])
    if "min_cmd_trq_pct" in t:
        kw["min_cmd_trq_pct"] = float(t["min_cmd_trq_pct"])
    if "torque_factor_lag_samples" in t:
        kw["lag_samples"] = int(t["torque_factor_lag_samples"])
    kw["vff_available"] = "vel_ff_pct" in profile.params
    kw["max_windows"] = int(options.max_windows or PRODUCT_MAX_WINDOWS)
    try:
        return ProductConfig(**kw)
    except (TypeError, ValueError) as exc:
        raise SessionError(f"bad product-method configuration: {exc}") from None


def score(m) -> float:
    """One number per window, lower is better: MAE_vel [mm/s], the paper's result metric.

    (MAE_pos is reported but not scored: with velocity feed-forward below 100 % it is mostly the
    steady following error v (1 - vff) / Kp, a lag rather than a fault of the tuning.)
    """
    return float(m.mae_vel)


def vel_band(cols: dict[str, np.ndarray]) -> float:
    """Velocity band around the plateaus [mm/s]: max |ActVel - CmdVel| where CmdVel is steady.

    A sample is on a plateau when the commanded velocity is nonzero and equal (within 0.5 mm/s)
    to both neighbours. This is the paper's "band of approximately +/- 5 units" around 400 mm/s.
    """
    cmd = cols["cmd_vel_mm_s"]
    act = cols["act_vel_mm_s"]
    if len(cmd) < 3:
        return float("nan")
    steady = np.zeros(len(cmd), dtype=bool)
    steady[1:-1] = (np.abs(cmd[1:-1]) > 5.0) & (np.abs(cmd[1:-1] - cmd[:-2]) < 0.5) & (
        np.abs(cmd[1:-1] - cmd[2:]) < 0.5)
    if not steady.any():
        return float("nan")
    return float(np.max(np.abs(act[steady] - cmd[steady])))


def summarize(cols: dict[str, np.ndarray], config: TunerConfig) -> dict:
    """The before/after figures of one window: mae_vel, mae_pos, zcr, vel_band, and more."""
    sig = [preprocess(np.asarray(cols[c], dtype=np.float64), config) for c in (
        "cmd_vel_mm_s", "act_vel_mm_s", "cmd_pos_mm", "act_pos_mm", "cmd_trq_pct", "act_trq_pct")]
    m = window_metrics(*sig, config.dt_s, config)
    return {
        "mae_vel": float(m.mae_vel),
        "mae_pos": float(m.mae_pos),
        "zcr": float(m.zcr),
        "vel_band": vel_band(cols),
        "torque_factor": None if not np.isfinite(m.torque_factor) else float(m.torque_factor),
        "sigma_trq": float(m.sigma_trq),
        "samples": int(len(cols["seq"])),
    }


def _metrics_dict(m) -> dict:
    out = {}
    for name in ("mae_vel", "mae_pos", "torque_factor", "high_count", "zcr", "sigma_trq",
                 "sigma_vel", "max_abs_acc", "asymmetry"):
        v = getattr(m, name, None)
        if v is None:
            continue
        v = float(v)
        out[name] = v if np.isfinite(v) else None
    return out


class TuningSession:
    """One tuning session on one drive (one ``run()`` per instance; it returns the scenario's
    JSON record)."""

    def __init__(
        self,
        link: DriveLink,
        profile: DriveProfile,
        options: SessionOptions,
        out_dir: str | Path,
        *,
        progress: Callable[[str], None] | None = None,
        table: StiffnessTable | None = None,
        observer: Callable[[str, dict], None] | None = None,
    ) -> None:
        self.link = link
        # Told what happens (_emit); it must return at once (tools.live.hub queues and drops).
        self.observer = observer
        self.profile = profile
        self.opt = options
        self.out = Path(out_dir)
        self.progress = progress or (lambda line: None)
        self.table = table or default_table()
        if options.method not in METHODS:
            raise SessionError(f"unknown tuning method {options.method!r} "
                               f"(known: {', '.join(METHODS)})")
        if options.max_windows is None:
            import dataclasses
            options = dataclasses.replace(options, max_windows=(
                PRODUCT_MAX_WINDOWS if options.method == "product" else PAPER_MAX_WINDOWS))
        self.opt = options
        self.config = tuner_config(profile, options)
        self.product_config = product_config(profile, options)
        self.drive_time_s = 0.0                    # drive time of the session [s]
        self.converged_drive_time_s: float | None = None
        self.product: dict = {}                    # what the product method found
        self.settle_tol = float(getattr(self.config, "inertia_settle_tol", 0.0) or 0.05)
        self.lost_records = 0
        self.discarded_records = 0
        self.inertia_estimate: float | None = None  # the tuner's last estimate [%]
        self.windows: list[dict] = []
        self._counter = 0
        self._next_seq = 0
        self._log_fh = None
        self._log_writer = None
        self._decisions_fh = None
        # what one run finds out, step by step
        self.status = "converged"
        self.error: str | None = None
        self.best: _Best | None = None
        self.before: dict | None = None            # summary of the first window
        self.before_cols: dict[str, np.ndarray] | None = None
        self.after: dict | None = None             # summary of the validation window
        self.after_cols: dict[str, np.ndarray] | None = None
        self._prev_factor: float | None = None     # inertia factor of the decision before
        self._window_recs: list[np.ndarray] = []   # records of the window being collected
        self.result: dict | None = None            # the record, once finished or interrupted
        self._quiet_drive_s = 0.0                  # drive time since the last new record [s]
        self._last_record_wall = time.monotonic()  # when the last new record came
        self._foreign_run = 0                      # records in a row under another set
        self._still_run = 0                        # records in a row with no command

    # -- parameters ----------------------------------------------------------------------------
    def _eng(self, raw: dict[str, int]) -> dict[str, float]:
        out = {}
        for name in self.profile.params:
            pm = self.profile.params[name]
            v = pm.to_eng(raw[name])
            out[name] = int(v) if name == "stiffness" else round(v, 6)
        return out

    def _raw_from_tuner(self, p: TunerParams) -> dict[str, int]:
        return {name: self.profile.params[name].to_raw(float(getattr(p, name)))
                for name in self.profile.params}

    def _apply(self, raw: dict[str, int]) -> None:
        self._counter = self.link.apply_raw(raw)
        self.current_raw = dict(raw)
        self._emit("applied", params=self._eng(raw), param_set=int(self._counter))

    def _emit(self, kind: str, **data) -> None:
        """Tell the observer (if any) an event: started, samples, applied, window, state,
        finished. An observer's error never reaches the session."""
        if self.observer is not None:
            try:
                self.observer(kind, data)
            except Exception:       # noqa: BLE001 - a view must not end a tuning session
                pass

    def _restore(self, raw: dict[str, int], why: str) -> None:
        """Put a known set back; raises SessionError when even that fails."""
        try:
            self._apply(raw)
        except (LinkError, DriveLost) as exc:
            raise SessionError(f"{why}; restoring the parameters also failed: {exc}") from None

    # -- log -----------------------------------------------------------------------------------
    def _open_log(self) -> None:
        self._log_fh = open(self.out / "log.csv", "w", newline="", encoding="utf-8")
        self._log_writer = csv.writer(self._log_fh, lineterminator="\n")
        self._log_writer.writerow(COLUMNS)

    def _write_log(self, cols: dict[str, np.ndarray]) -> None:
        n = len(cols["seq"])
        arrays = [cols[c] for c in COLUMNS]
        for i in range(n):
            self._log_writer.writerow(
                [str(int(a[i])) if c == "seq" else repr(float(a[i])) for c, a in zip(COLUMNS, arrays)])

    def _fetch(self) -> np.ndarray:
        """All records newer than the last one read; counts gaps as lost records.

        A drive that overwrites records before they are read (its log ring is faster than
        the link) costs those records, counted in ``lost_records``; the session goes on from
        the oldest record the drive still holds.
        """
        chunks = []
        for _attempt in range(6):
            try:
                oldest, newest = self.link.log_bounds()
                if newest < self._next_seq:
                    break
                if self._next_seq < oldest:
                    self.lost_records += oldest - self._next_seq
                    self._next_seq = oldest
                while self._next_seq <= newest:
                    recs = self.link.read_log(self._next_seq, newest - self._next_seq + 1)
                    if len(recs) == 0:
                        break
                    first = int(recs["seq"][0])
                    if first > self._next_seq:
                        self.lost_records += first - self._next_seq
                    chunks.append(recs)
                    self._next_seq = int(recs["seq"][-1]) + 1
                break
            except LogOverrun:
                continue  # re-read the bounds: the gap is counted above
        if not chunks:
            return np.zeros(0, dtype=LOG_DTYPE)
        recs = np.concatenate(chunks)
        cols = records_to_columns(recs)
        self._write_log(cols)
        self._emit("samples", cols=cols)
        return recs

    def _collect_validation(self, n: int) -> dict[str, np.ndarray]:
        got = []
        count = 0
        while count < n:
            self.link.advance(self.opt.poll_s)
            self._check_fault()
            recs = self._fetch()
            self._check_stall(recs)
            recs = recs[recs["param_set"] == (self._counter & 0xFFFF)]
            got.append(recs)
            count += len(recs)
        return records_to_columns(np.concatenate(got)[:n])

    def _check_fault(self) -> None:
        """A fault -> _DriveFault; not enabled (another master, the drive) -> _Stall."""
        sw = self.link.statusword()
        if state_name(sw) in FAULT_STATES:
            raise _DriveFault(sw)
        if state_name(sw) != "OPERATION ENABLED":
            raise _Stall(f"the drive is not enabled (statusword 0x{sw:04X}, {state_name(sw)}): "
                         "another master or the drive switched it off")

    def _check_stall(self, recs: np.ndarray) -> None:
        """After one poll: raise _Stall when no usable data has come for too long (module
        constants STALL_*)."""
        now = time.monotonic()
        if len(recs) == 0:
            self._quiet_drive_s += self.opt.poll_s
            if (self._quiet_drive_s >= STALL_DRIVE_S
                    or now - self._last_record_wall >= STALL_WALL_S):
                raise _Stall(
                    f"no new log records for {self._quiet_drive_s:.1f} s of drive time "
                    f"({now - self._last_record_wall:.1f} s wall time): the drive's clock does "
                    "not run (a drive in sync timing needs SYNC, which only --lockstep over "
                    "CANopen sends) or its log is off")
            return
        self._quiet_drive_s = 0.0
        self._last_record_wall = now
        ours = recs["param_set"] == (self._counter & 0xFFFF)
        self._foreign_run = 0 if ours[-1] else self._foreign_run + len(recs)
        if self._foreign_run >= STALL_RECORDS:
            raise _Stall(f"{self._foreign_run} log records in a row carry parameter set "
                         f"{int(recs['param_set'][-1])}, not this session's "
                         f"{self._counter & 0xFFFF}: another master applies parameters")
        still = np.abs(recs["cmd_vel"]) < 1e-9
        moving = np.flatnonzero(~still)
        self._still_run = (self._still_run + len(recs) if len(moving) == 0
                           else len(recs) - 1 - int(moving[-1]))
        if self._still_run >= STALL_RECORDS:
            raise _Stall(f"test-run program not running: no velocity command in the last "
                         f"{self._still_run} log records ({self._still_run / 10:.0f} s)")

    # -- the session ---------------------------------------------------------------------------
    def run(self) -> dict:
        """The whole session (steps 1-6 of the module docstring); returns the result record."""
        t0 = time.monotonic()
        tuner = self._start()
        try:
            if self.opt.method == "product":
                self.link.start_program(self.opt.program)
                self.link.enable()
                self._emit("state", state="tuning")
                self._tune_product(tuner)
            else:
                try:
                    self.link.start_program(self.opt.program)
                    self.link.enable()
                    self._emit("state", state="tuning")
                    self._tune(tuner)
                    self._keep_best()
                except _DriveFault as exc:
                    self._recover_from_fault(exc)
                # The validation window moves the axis on the final set: a signal there rolls
                # back like one during the windows.
                self._validate()
        except KeyboardInterrupt:
            self._interrupted(time.monotonic() - t0)
            raise
        except _Stall as exc:
            what = self._roll_back("stalled", str(exc), time.monotonic() - t0)
            raise SessionError(f"{exc}; {what}") from None
        except BaseException as exc:
            self._close_files()
            self._emit("finished", result=None, status="error", error=str(exc))
            raise
        return self._finish(time.monotonic() - t0)

    # -- step 1: snapshot and start ------------------------------------------------------------
    def _start(self) -> AutoTuner:
        """Snapshot the drive's set (params_before.json), open the files, make the tuner."""
        self.out.mkdir(parents=True, exist_ok=True)
        link = self.link
        start_raw = {name: link.read_raw(self.profile.params[name])
                     for name in self.profile.params}
        interrupt.pause_at("snapshot")
        atomic_write_json(self.out / "params_before.json", {
            "drive": link.description, "profile": self.profile.path,
            "engineering": self._eng(start_raw), "raw": start_raw})
        self.start_raw = dict(start_raw)
        self.current_raw = dict(start_raw)
        self._counter = link.param_set_counter()
        self._decisions_fh = open(self.out / "decisions.jsonl", "w", encoding="utf-8")
        self._open_log()
        self._emit("started", name=self.opt.name, program=self.opt.program,
                   drive=link.description, params=self._eng(start_raw),
                   max_windows=int(self.opt.max_windows), window_n=int(self.config.window_n),
                   validate=bool(self.opt.validate))
        if self.opt.method == "product":
            return ProductTuner(self.product_config, self.table,
                                TunerParams(**self._eng(start_raw)))
        return AutoTuner(self.config, self.table, TunerParams(**self._eng(start_raw)))

    # -- steps 3-5: the tuning loop --------------------------------------------------------------
    def _tune(self, tuner: AutoTuner) -> None:
        """Feed the drive's log to the tuner, poll by poll, until the session is finished."""
        _, newest = self.link.log_bounds()
        self._next_seq = newest + 1
        tuner.inp.execute = True
        tuner.cycle()
        self._last_record_wall = time.monotonic()
        while True:
            self.link.advance(self.opt.poll_s)
            self._check_fault()
            recs = self._fetch()
            self._check_stall(recs)
            for rec in recs:
                if self._feed(tuner, rec):
                    return
            if tuner.out.windows_evaluated >= self.opt.max_windows:
                self.status = "max_windows"
                return

    def _feed(self, tuner: AutoTuner, rec) -> bool:
        """One log record into one tuner cycle; True when the session is finished."""
        if int(rec["param_set"]) != (self._counter & 0xFFFF):
            self.discarded_records += 1     # taken under the set before the last apply
            return False
        self._window_recs.append(rec)
        inp = tuner.inp
        inp.cmd_vel = float(rec["cmd_vel"])
        inp.act_vel = float(rec["act_vel"])
        inp.cmd_pos = float(rec["cmd_pos"])
        inp.act_pos = float(rec["act_pos"])
        inp.cmd_trq = float(rec["cmd_trq"])
        inp.act_trq = float(rec["act_trq"])
        evaluated = tuner.out.windows_evaluated
        tuner.cycle()
        out = tuner.out
        if out.windows_evaluated != evaluated and self._on_window(tuner):
            return True
        if out.done:
            self.status = "converged" if out.converged else "max_windows"
            return True
        if out.error:
            self.status = "tuner_error"
            self.error = f"the tuner stopped with error {out.error_id.name}"
            return True
        return out.windows_evaluated >= self.opt.max_windows and not out.busy

    def _on_window(self, tuner: AutoTuner) -> bool:
        """The tuner evaluated a window: record it, guard, apply its new set; True = guard fired."""
        out = tuner.out
        entry, s = self._evaluate(tuner)
        why = self._guard(out, s)
        if why is not None:
            entry["guard"] = why
            self.windows[-1]["guard_fired"] = True
            self.progress(self._progress_line(entry))
            self.progress("guard: " + why)
            self._write_entry(entry)
            self._restore(self.best.raw, "the guard fired")
            self.status = "guard"
            return True
        if out.update_ready:
            self._apply_update(tuner, entry)
        self.progress(self._progress_line(entry))
        self._write_entry(entry)
        interrupt.pause_at("window")
        return False

    def _evaluate(self, tuner: AutoTuner) -> tuple[dict, float]:
        """The window's entry and score; the first window is the 'before'; the best so far."""
        out = tuner.out
        m = tuner.last_metrics()
        s = score(m)
        wcols = records_to_columns(np.array(self._window_recs[-self.config.window_n:]))
        self._window_recs = []
        if self.before is None:
            self.before = summarize(wcols, self.config)
            self.before_cols = wcols
        entry = self._window_entry(out, m, s)
        self.inertia_estimate = float(out.params.inertia_ratio_pct)
        if self.best is None or s < self.best.score:
            self.best = _Best(s, dict(self.current_raw), int(out.windows_evaluated))
        return entry, s

    def _guard(self, out, s: float) -> str | None:
        """Why the guard fires on a window of score ``s`` (None: it does not).

        While the tuner still moves its inertia estimate, windows are expected to vary (each new
        setting changes the real loop gain); the guard then fires only on a violent window.
        Settled means: the decision that set up this window moved the inertia by at most
        ``inertia_settle_tol``.
        """
        prev, d = self._prev_factor, out.decision
        self._prev_factor = float(d.inertia_factor) if d is not None else None
        settled = prev is not None and abs(prev - 1.0) <= self.settle_tol
        limit = guard_limit(self.best.score, settled, self.opt.guard_ratio)
        if out.windows_evaluated > 1:
            self.windows[-1]["guard_limit"] = limit        # for the per-window plot
        if out.windows_evaluated <= 1 or s <= limit:
            return None
        return (f"window MAE_vel {s:.2f} mm/s > {limit:.2f} mm/s (best {self.best.score:.2f} "
                f"mm/s, inertia {'settled' if settled else 'still moving'}): back to the set of "
                f"window {self.best.window}")

    def _apply_update(self, tuner: AutoTuner, entry: dict) -> None:
        """Write the tuner's new set (transactional); a refused set restores the snapshot."""
        new_raw = self._raw_from_tuner(tuner.out.params)
        entry["params_next"] = self._eng(new_raw)
        entry["changed"] = {
            k: [self._eng(self.current_raw)[k], self._eng(new_raw)[k]]
            for k in self.profile.params if new_raw[k] != self.current_raw[k]}
        interrupt.pause_at("apply")
        try:
            self._apply(new_raw)
        except ApplyError as exc:
            self._decisions_fh.write(json.dumps(entry) + "\n")
            self._restore(self.start_raw, str(exc))
            raise SessionError(f"{exc}; the starting parameters were restored") from None
        tuner.inp.applied = True
        tuner.cycle()
        tuner.inp.applied = False

    def _write_entry(self, entry: dict) -> None:
        self._decisions_fh.write(json.dumps(entry) + "\n")
        self._decisions_fh.flush()
        self._emit("window", entry=entry)

    # -- the product method (firmware_py.product): the same loop, its own block ------------------
    def _tune_product(self, tuner: ProductTuner) -> None:
        """Feed every log record to the product block, one record per cycle; apply its sets;
        on a drive fault tell the block (it backs off), reset the fault and go on; one fast
        look per window where the link has one. Ends when the block is done (its validation
        window measured) or failed; then the final set is compared with the start set."""
        _, newest = self.link.log_bounds()
        self._next_seq = newest + 1
        tuner.inp.execute = True
        tuner.cycle()
        self._last_record_wall = time.monotonic()
        fast = getattr(self.link, "fast_look", None)
        self._fast_taken = -1
        poll = min(self.opt.poll_s, PRODUCT_POLL_S)
        while True:
            self.link.advance(poll)
            self.drive_time_s += poll
            try:
                self._check_fault()
            except _DriveFault as exc:
                self._product_fault(tuner, exc)
                if tuner.out.error:
                    break
                continue
            recs = self._fetch()
            self._check_stall(recs)
            for rec in recs:
                if int(rec["param_set"]) != (self._counter & 0xFFFF):
                    self.discarded_records += 1
                    continue
                self._product_cycle(tuner, rec)
                if tuner.out.done or tuner.out.error:
                    break
            if tuner.out.done or tuner.out.error:
                break
            if fast is not None and tuner.out.window_open \
                    and self._fast_taken != tuner.out.windows_evaluated \
                    and self._window_samples >= FAST_LOOK_AFTER:
                self._fast_taken = tuner.out.windows_evaluated
                try:
                    look = fast(FAST_LOOK_S)
                except DriveLost:
                    raise
                except LinkError as exc:
                    # the fast look is optional: a refused capture costs this window's look,
                    # the rules use the 100 ms data (counted and reported)
                    look = None
                    self.product["fast_look_errors"] = self.product.get(
                        "fast_look_errors", 0) + 1
                    self.progress(f"fast look failed ({exc}): this window uses the 100 ms log")
                if look is not None:
                    self.drive_time_s += FAST_LOOK_S
                    tuner.inp.fast_valid = True
                    tuner.inp.fast_vel_err_rms = float(look.vel_err_rms_mm_s)
                    tuner.inp.fast_dominant_hz = float(look.dominant_hz)
        out = tuner.out
        if out.error:
            self.status = "tuner_error"
            self.error = f"the product tuner stopped with error {out.error_id.name}"
            self._restore(self.start_raw, self.error)
            return
        self.status = "max_windows" if out.rule_counts[Rule.WINDOW_LIMIT] else "converged"
        self._product_validate(tuner)

    _window_samples = 0

    def _product_cycle(self, tuner: ProductTuner, rec) -> None:
        inp = tuner.inp
        inp.cmd_vel = float(rec["cmd_vel"])
        inp.act_vel = float(rec["act_vel"])
        inp.cmd_pos = float(rec["cmd_pos"])
        inp.act_pos = float(rec["act_pos"])
        inp.cmd_trq = float(rec["cmd_trq"])
        inp.act_trq = float(rec["act_trq"])
        n = tuner.out.windows_evaluated
        measured_in = tuner.out.phase             # the phase the window was measured in
        tuner.cycle()
        out = tuner.out
        self._window_samples = self._window_samples + 1 if out.window_open else 0
        if out.windows_evaluated != n:
            inp.fast_valid = False
            self._product_window(tuner, measured_in)
        if out.update_ready:
            self._product_apply(tuner)

    def _product_apply(self, tuner: ProductTuner) -> None:
        new_raw = self._raw_from_tuner(tuner.out.params)
        validating = tuner.out.phase == Phase.VALIDATE
        if validating and self.converged_drive_time_s is None:
            self.converged_drive_time_s = self.drive_time_s
        interrupt.pause_at("apply")
        try:
            self._apply(new_raw)
        except ApplyError as exc:
            self._restore(self.start_raw, str(exc))
            raise SessionError(f"{exc}; the starting parameters were restored") from None
        tuner.inp.applied = True
        tuner.cycle()
        tuner.inp.applied = False
        if validating:
            # the validation window runs on the final set: a signal there rolls back too
            self._emit("state", state="validating")
            interrupt.pause_at("validation")

    def _product_fault(self, tuner: ProductTuner, exc: "_DriveFault") -> None:
        """A drive fault: the block backs off; fault reset, its set applied, enabled again."""
        self.progress(f"drive fault (statusword 0x{exc.statusword:04X}) at level "
                      f"{tuner.out.params.stiffness}: backing off")
        self.product.setdefault("faults", []).append(
            {"drive_time_s": round(self.drive_time_s, 1), "statusword": exc.statusword,
             "stiffness": int(tuner.out.params.stiffness)})
        for _ in range(300):              # the fault reaction ends in FAULT (at most ~1 s)
            if state_name(self.link.statusword()) == "FAULT":
                break
            self.link.advance(0.01)
            self.drive_time_s += 0.01
        self.link.fault_reset()
        tuner.inp.fault = True
        tuner.cycle()
        tuner.inp.fault = False
        if tuner.out.error:
            return
        self._write_entry({"window": None, "event": "drive_fault",
                           "rule": tuner.out.rule.name.lower(),
                           "why": RULE_TEXT.get(tuner.out.rule, ""),
                           "params_next": self._eng(self._raw_from_tuner(tuner.out.params))})
        if tuner.out.update_ready:
            self._product_apply(tuner)
        self.link.enable()

    def _product_cols(self, tuner: ProductTuner) -> dict[str, np.ndarray]:
        w = tuner.window()
        cols = {c: w[k] for k, c in enumerate(("cmd_vel_mm_s", "act_vel_mm_s", "cmd_pos_mm",
                                                "act_pos_mm", "cmd_trq_pct", "act_trq_pct"))}
        cols["seq"] = np.arange(w.shape[1])
        return cols

    def _product_window(self, tuner: ProductTuner, measured_in: Phase) -> None:
        out = tuner.out
        cols = self._product_cols(tuner)
        if out.phase == Phase.DONE and out.validated:
            self.after_cols = cols
            self.after = summarize(cols, self.config)
        elif self.before is None:
            self.before_cols = cols
            self.before = summarize(cols, self.config)
            self.before["start_set_faulted"] = bool(out.faults)
        tf = out.torque_factor
        entry = {
            "window": int(out.windows_evaluated),
            "param_set": int(self._counter),
            "phase": Phase(measured_in).name,
            "phase_next": Phase(out.phase).name,
            "rule": out.rule.name.lower(),
            "why": RULE_TEXT.get(out.rule, ""),
            "metrics": {"mae_vel": out.mae_vel, "mae_pos": out.mae_pos, "zcr": out.zcr,
                        "torque_factor": tf if tf == tf else None, "samples": out.window_n,
                        "peak_pos_err_mm": out.peak_pos_err_mm,
                        "peak_vel_mm_s": out.peak_vel_mm_s, "peak_trq_pct": out.peak_trq_pct,
                        "oscillating": out.oscillating},
            "score": out.score,
            "fast_look": ({"vel_err_rms_mm_s": tuner.inp.fast_vel_err_rms,
                           "dominant_hz": tuner.inp.fast_dominant_hz}
                          if self._fast_taken == out.windows_evaluated - 1 else None),
            "params": self._eng(self.current_raw),
            "drive_time_s": round(self.drive_time_s, 1),
            "samples_skipped": int(out.samples_skipped),
            "lost_records": int(self.lost_records),
        }
        if out.update_ready:
            nxt = self._eng(self._raw_from_tuner(out.params))
            entry["params_next"] = nxt
            entry["changed"] = {k: [entry["params"][k], nxt[k]] for k in nxt
                                if nxt[k] != entry["params"][k]}
        # the best measured set so far (lowest window score), for --keep-best and Keep best
        if out.score == out.score and (self.best is None or out.score < self.best.score):
            self.best = _Best(float(out.score), dict(self.current_raw), int(out.windows_evaluated))
        flat = dict(entry["metrics"])
        flat["inertia_ratio_pct"] = entry["params"]["inertia_ratio_pct"]
        flat["stiffness"] = entry["params"]["stiffness"]
        flat["phase"] = entry["phase"]
        self.windows.append(flat)
        if out.inertia_estimate_pct == out.inertia_estimate_pct:
            self.inertia_estimate = float(out.inertia_estimate_pct)
        self.progress(f"window {entry['window']:>2} {entry['phase']:<10} MAE_vel "
                      f"{out.mae_vel:6.2f} mm/s  MAE_pos {out.mae_pos:6.2f} mm  R "
                      f"{entry['params']['stiffness']}  inertia "
                      f"{entry['params']['inertia_ratio_pct']:.0f} %  {entry['rule']}"
                      + ("" if entry["fast_look"] is None else
                         f"  fast {entry['fast_look']['vel_err_rms_mm_s']:.1f} mm/s at "
                         f"{entry['fast_look']['dominant_hz']:.0f} Hz"))
        self._write_entry(entry)
        interrupt.pause_at("window")

    def _product_validate(self, tuner: ProductTuner) -> None:
        """The block's validation window against the start set's window: worse beyond the
        noise in either error (and no start-set fault) -> the snapshot goes back."""
        out = tuner.out
        k = 1.0    # the final set against the start set: worse beyond one noise figure
        rv = out.noise_vel_rel if out.noise_vel_rel == out.noise_vel_rel else 0.0
        rp = out.noise_pos_rel if out.noise_pos_rel == out.noise_pos_rel else 0.0
        nv = rv * self.before["mae_vel"] if self.before else 0.0
        npos = rp * self.before["mae_pos"] if self.before else 0.0
        self.product.update({
            "noise": {"method": "repeated windows (the settled inertia set measured twice), "
                                "relative, at least 5 %",
                      "mae_vel_rel": round(rv, 4), "mae_pos_rel": round(rp, 4),
                      "mae_vel_mm_s": round(nv, 4), "mae_pos_mm": round(npos, 4),
                      "worse_means": f"above the reference by more than {k:g} x the noise"},
            "samples_skipped": int(out.samples_skipped),
            "pos_scale": round(out.pos_scale, 4),
            "highest_stable_level": int(out.highest_stable_level),
            "rules": {r.name.lower(): int(out.rule_counts[r]) for r in Rule
                      if out.rule_counts[r]},
        })
        if self.after is None or self.before is None:
            return
        if self.before.get("start_set_faulted"):
            return
        worse = (self.after["mae_vel"] > self.before["mae_vel"] + k * nv
                 or self.after["mae_pos"] > self.before["mae_pos"] + k * npos)
        if worse and self.current_raw != self.start_raw:
            self._restore(self.start_raw, "validation")
            self.status = "restored_start"
            self.error = (f"the final set measured worse than the starting set beyond the noise "
                          f"(MAE_vel {self.after['mae_vel']:.2f} vs {self.before['mae_vel']:.2f} "
                          f"mm/s, MAE_pos {self.after['mae_pos']:.2f} vs "
                          f"{self.before['mae_pos']:.2f} mm): the starting set was restored")

    # -- step 6: the ends ------------------------------------------------------------------------
    def _keep_best(self) -> None:
        """With keep_best, a session that ended normally goes back to its best measured set."""
        if self.status in ("converged", "max_windows") and self.opt.keep_best and self.best:
            if self.best.raw != self.current_raw:
                self._restore(self.best.raw, "keeping the best set")

    def _interrupted(self, seconds: float) -> None:
        """A signal (Ctrl-C, SIGTERM, SIGHUP): roll back, drive off, params_after.json."""
        self.progress(self._roll_back("interrupted", "interrupted", seconds))

    def _roll_back(self, status: str, why: str, seconds: float) -> str:
        """Back to the starting set (the best set with keep_best), drive off, params_after.json
        read back from the drive; ``self.result`` for the report. Returns what was done."""
        link = self.link
        keep = self.opt.keep_best and self.best is not None
        what = "the best set" if keep else "the starting set"
        self._close_files()
        try:
            self._restore(self.best.raw if keep else self.start_raw, why)
        finally:
            link.disable()      # whatever the restore did, the axis stops
        # What the drive holds now, read back from it (not what we think we wrote).
        held = {name: link.read_raw(self.profile.params[name]) for name in self.profile.params}
        self.current_raw = dict(held)
        statusword = link.statusword()
        atomic_write_json(self.out / "params_after.json", {
            "drive": link.description, "profile": self.profile.path,
            "interrupted": status == "interrupted", "status": status, "restored": what,
            "statusword": statusword, "engineering": self._eng(held), "raw": held})
        done = f"{what} restored on the drive, drive off ({state_name(statusword)})"
        self.status = status
        self.error = f"{why}: {done}"
        self.result = self._record(seconds)
        self._emit("finished", result=self.result, status=status, error=self.error)
        return self.error if status == "interrupted" else done

    def _recover_from_fault(self, exc: "_DriveFault") -> None:
        """A drive fault: reset it, put the best set (or the snapshot) back, enable again."""
        self.status = "drive_fault"
        self.error = f"the drive faulted (statusword 0x{exc.statusword:04X})"
        self.link.fault_reset()
        self._restore(self.best.raw if self.best else self.start_raw, self.error)
        self.link.enable()

    def _validate(self) -> None:
        """One window on the final set; worse than the starting set -> the snapshot goes back."""
        if not (self.opt.validate and self.before is not None):
            return
        self.progress("validation window on the final set ...")
        self._emit("state", state="validating")
        interrupt.pause_at("validation")
        self.after_cols = self._collect_validation(self.config.window_n)
        self.after = summarize(self.after_cols, self.config)
        if score(_Ns(self.after)) > score(_Ns(self.before)) and self.current_raw != self.start_raw:
            self._restore(self.start_raw, "validation")
            self.status = "restored_start"
            self.error = (f"the final set measured worse than the starting set "
                          f"(MAE_vel {self.after['mae_vel']:.2f} > {self.before['mae_vel']:.2f} "
                          "mm/s): the starting set was restored")

    def _finish(self, seconds: float) -> dict:
        """Drive off, files closed, params_after.json; the result record."""
        link = self.link
        link.disable()
        self._close_files()
        # what the drive holds and its state, read back from it (as after a rollback)
        held = {name: link.read_raw(self.profile.params[name]) for name in self.profile.params}
        atomic_write_json(self.out / "params_after.json", {
            "drive": link.description, "profile": self.profile.path,
            "status": self.status, "statusword": link.statusword(),
            "engineering": self._eng(held), "raw": held})
        self.result = self._record(seconds)
        self._emit("finished", result=self.result, status=self.status, error=self.error)
        return self.result

    def _record(self, seconds: float) -> dict:
        """The result record (the JSON schema's scenario entry) of the session as it stands."""
        params_after = self._eng(self.current_raw)
        return {
            "name": self.opt.name,
            "program": self.opt.program,
            "windows": len(self.windows),
            "converged": self.status == "converged",
            "status": self.status,
            "error": self.error,
            "lost_records": int(self.lost_records),
            "discarded_records": int(self.discarded_records),
            "before": self.before,
            "after": self.after,
            "params_before": self._eng(self.start_raw),
            "params_after": params_after,
            "inertia_estimate_pct": (None if self.inertia_estimate is None
                                     else round(self.inertia_estimate, 1)),
            "true_inertia_ratio_pct": None,
            "method": self.opt.method,
            "inertia_setting_pct": params_after["inertia_ratio_pct"],
            "drive_time_s": round(self.converged_drive_time_s
                                  if self.converged_drive_time_s is not None
                                  else self.drive_time_s, 1),
            "product": self.product or None,
            "seconds": round(seconds, 3),
            "out_dir": str(self.out),
        }

    def _close_files(self) -> None:
        if self._decisions_fh is not None:
            self._decisions_fh.close()
            self._decisions_fh = None
        if self._log_fh is not None:
            self._log_fh.close()
            self._log_fh = None

    def _window_entry(self, out, m, s: float) -> dict:
        d = out.decision
        entry = {
            "window": int(out.windows_evaluated),
            "param_set": int(self._counter),
            "metrics": _metrics_dict(m),
            "score": s,
            "regime": d.regime.name if d is not None else None,
            "g_factor": float(d.g_factor) if d is not None else None,
            "i_factor": float(d.i_factor) if d is not None else None,
            "inertia_factor": float(d.inertia_factor) if d is not None else None,
            "rules_fired": list(d.rules_fired) if d is not None else [],
            "why": d.explain() if d is not None else "",
            "params": self._eng(self.current_raw),
            "changed": {},
            "lost_records": int(self.lost_records),
        }
        flat = dict(entry["metrics"])
        flat["inertia_ratio_pct"] = entry["params"]["inertia_ratio_pct"]
        flat["stiffness"] = entry["params"]["stiffness"]
        self.windows.append(flat)
        return entry

    def _progress_line(self, e: dict) -> str:
        m = e["metrics"]
        tf = m.get("torque_factor")
        nxt = e.get("params_next", e["params"])
        return (f"window {e['window']:>2}: MAE_vel {m['mae_vel']:6.2f} mm/s  MAE_pos "
                f"{m['mae_pos']:6.2f} mm  ZCR {m['zcr']:.3f}  TF "
                f"{'  -  ' if tf is None else f'{tf:5.2f}'}  {e['regime']:<11} "
                f"R {e['params']['stiffness']}->{nxt['stiffness']}  inertia "
                f"{e['params']['inertia_ratio_pct']:.0f}->{nxt['inertia_ratio_pct']:.0f} %")


class _DriveFault(Exception):
    def __init__(self, statusword: int) -> None:
        super().__init__(f"drive fault, statusword 0x{statusword:04X}")
        self.statusword = statusword


class _Ns:
    """Attribute view of a summary dict (for score())."""

    def __init__(self, d: dict) -> None:
        self.mae_vel = d["mae_vel"]
        self.mae_pos = d["mae_pos"]
