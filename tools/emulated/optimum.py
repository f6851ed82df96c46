"""The best parameter set for a plant, by search on the emulated axis (`servotune optimum`).

A limit to measure the tuner against (issue 13, item 7), and offline tuning on a plant model.
The search runs over the parameter space the tuner uses:

- stiffness level R (the stiffness table's rows: position gain, velocity gain, integral time,
  torque filter of that level);
- inertia ratio setting [%] (it scales the drive's velocity-loop gain, Kv = 2 pi f J_m (1 + ratio));
- position-gain scale s: pos_gain1 = s x the table's position gain at R, the velocity gain
  unchanged (0.5-5);
- velocity feed-forward [%] (0x3110, the profile's optional ``vel_ff_pct``);
- gain set 2 follows set 1 as the tuner's eqs. 10-12 do: the factory set's set-2/set-1 ratios
  of position and velocity gain, SpdInt2 = spd_int2_ratio x SpdInt1, TrqFilt2 = TrqFilt1.

- notch 1: off, or at the frequency a drive can measure: the dominant frequency of the servo-band
  velocity error in a fast look (``DriveLink.fast_look``, the last ``FAST_LOOK_S`` of every
  scored window) on the scored set that rings most (the highest servo-band RMS, if it is above
  ``OSC_RMS_RATIO`` x the lowest 100 ms MAE_vel scored or above ``RING_SPEED_FRACTION`` x the
  commanded peak speed, and its dominant line lies at or above ``NOTCH_MIN_HZ``); never the
  plant file's resonance. Width and depth stay the factory set's (1/Q = 1, full depth); notch 2
  stays off.

**Scoring** (``score_set``). Each set is written to a fresh emulated drive (SimLink: the same
physics, parameter resolution, range checks and supervision as the device) before the test-run
program starts, as the session's first window starts; after ``settle_s`` of drive time (records
discarded) the next ``window_s`` of 100 ms records give MAE_vel and MAE_pos by the session's own
``summarize`` (firmware_py.metrics, the profile's tuner configuration). A set whose drive faults
(following error, over-speed) is infeasible. Every set of one search runs with the same noise
seed (common random numbers), so two sets differ by their parameters, not by their noise draw.

**Objective** (lower is better): with r_vel = MAE_vel / MAE_vel,ref and r_pos = MAE_pos /
MAE_pos,ref, J = max(r_vel, r_pos) + TIE_WEIGHT x min(r_vel, r_pos): the worse of the two errors
normalised by the reference set's, the better one only breaking ties. The reference is the
factory set (J = 1.001: as good as the factory), or where that faults the first feasible set
scored. A geometric mean of the two was tried first and rejected: with feed-forward in the space
MAE_pos falls to a few um, and the mean then bought that with a MAE_vel worse than the factory
set's (5.0 against 4.2 mm/s on one plant of seed 1).

**Search** (deterministic for a plant, program and seed; at most ``budget`` sets scored):
1. the factory set;
2. a screen of the inertia setting at the factory level (0-4500 %, 8 values), and, if every one
   of them faults or the best of them rings, at level 3, then at level 1;
3. pattern search from the best so far: each dimension in turn (level, inertia, position scale,
   feed-forward, notch) tries one step up and down on its grid and keeps going while it
   improves; when a whole round improves nothing the steps halve; it ends when steps of one
   improve nothing or the budget is spent;
4. the notch: if a scored set oscillated (see above) -- else after one probe, the best set four
   levels higher -- the notch grid becomes (off, the measured frequency); a pattern search with
   the notch held on starts from the best set with the notch, then one over every dimension
   from the best set, with the budget left.
Then the best set and the factory set are measured again on a report window of ``report_s``
(100 s: the session's 1000-record window); those are the figures reported. A best set that
faults on the longer window is replaced by the next best that does not.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from drive_emulator.plant import Plant
from firmware_py.config import TunerConfig
from tools.emulated.simlink import SimLink
from tools.links.base import FAULT_STATES, state_name
from tools.logs.table import records_to_columns
from tools.profiles.profile import LOGICAL_PARAMS, DriveProfile
from tools.session.loop import SessionOptions, summarize, tuner_config
from tools.stiffness import default_table

# The grids of the search (indices move along them).
INERTIA_GRID_PCT = (0.0, 10.0, 25.0, 50.0, 75.0, 100.0, 150.0, 200.0, 300.0, 450.0, 650.0,
                    1000.0, 1500.0, 2200.0, 3200.0, 4500.0, 6500.0)
POS_SCALES = (0.5, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0, 5.0)
VFF_GRID_PCT = (0.0, 30.0, 50.0, 70.0, 85.0, 100.0)
SCREEN_INERTIA_PCT = (0.0, 50.0, 100.0, 200.0, 450.0, 1000.0, 2200.0, 4500.0)
FALLBACK_LEVELS = (3, 1)
DIMENSIONS = ("level", "inertia", "pos_scale", "vff", "notch")
NOTCH_OFF_HZ = 5000.0        # the drive's "off" frequency (drive_emulator/params.py, MINAS)
FAST_LOOK_S = 0.5            # the fast look at the end of every scored window [s]
OSC_RMS_RATIO = 3.0          # servo-band RMS this much above the calmest MAE_vel: oscillation
NOTCH_MIN_HZ = 50.0          # a line below this is a loop or program effect, not a mode to notch
PROBE_LEVELS = 4             # the probe for a resonance: the best set this many levels higher
RING_SPEED_FRACTION = 0.25   # servo-band RMS above this x the commanded peak speed: a ring
TIE_WEIGHT = 1e-3            # the objective's weight of the better normalised error

DEFAULT_BUDGET = 40
DEFAULT_WINDOW_S = 26.0      # one forward stroke of the constant program (10 m at 400 mm/s) + dwell
DEFAULT_SETTLE_S = 1.0
DEFAULT_REPORT_S = 100.0     # the session's window: 1000 records of 100 ms
ADVANCE_CHUNK_S = 1.0        # fault checks this often while a set runs


class OptimumError(ValueError):
    """A search that cannot run (bad program, budget, window); the message says what."""


@dataclass(frozen=True, slots=True)
class Candidate:
    """One point of the search space (engineering units)."""

    level: int
    inertia_pct: float
    pos_scale: float
    vff_pct: float
    notch_hz: float = 0.0         # 0 = off

    def label(self) -> str:
        return (f"R {self.level}, inertia {self.inertia_pct:g} %, pos x{self.pos_scale:g}, "
                f"vff {self.vff_pct:g} %" + (f", notch {self.notch_hz:.0f} Hz"
                                             if self.notch_hz > 0 else ""))


@dataclass(slots=True)
class Scored:
    """A scored set: its parameters, both errors and whether the drive faulted."""

    params: dict[str, float]
    mae_vel: float
    mae_pos: float
    fault: bool
    drive_s: float
    candidate: Candidate | None = None
    look_rms_mm_s: float = math.nan      # fast look: servo-band velocity-error RMS [mm/s]
    look_hz: float = 0.0                 # fast look: its dominant line [Hz] (0: none)
    cmd_peak_mm_s: float = math.nan      # the window's peak |commanded velocity| [mm/s]

    def rings(self, calm_mm_s: float = math.inf) -> bool:
        """A servo-band ring: a dominant line at or above NOTCH_MIN_HZ with an RMS above
        OSC_RMS_RATIO x ``calm_mm_s`` or above RING_SPEED_FRACTION x the commanded peak."""
        if self.fault or not math.isfinite(self.look_rms_mm_s) or self.look_hz < NOTCH_MIN_HZ:
            return False
        return (self.look_rms_mm_s > OSC_RMS_RATIO * calm_mm_s
                or self.look_rms_mm_s > RING_SPEED_FRACTION * self.cmd_peak_mm_s)

    def as_json(self) -> dict:
        return {"params": dict(self.params), "mae_vel": _num(self.mae_vel),
                "mae_pos": _num(self.mae_pos), "fault": bool(self.fault)}


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


@dataclass
class Space:
    """The grids searched; the defaults are the module's grids, the levels the table's rows."""

    levels: tuple[int, ...] = ()
    inertia_pct: tuple[float, ...] = INERTIA_GRID_PCT
    pos_scales: tuple[float, ...] = POS_SCALES
    vff_pct: tuple[float, ...] = VFF_GRID_PCT
    notch_hz: tuple[float, ...] = (0.0,)       # (off,) until a resonance is measured

    def grids(self) -> tuple[tuple, ...]:
        return (self.levels, self.inertia_pct, self.pos_scales, self.vff_pct, self.notch_hz)


@dataclass
class Scorer:
    """Scores parameter sets on one plant with one program, window and noise seed."""

    plant: Plant
    program: str = "constant"
    window_s: float = DEFAULT_WINDOW_S
    settle_s: float = DEFAULT_SETTLE_S
    seed: int | None = None
    profile: DriveProfile = field(default_factory=DriveProfile.default)
    drive_s: float = 0.0          # drive time simulated so far [s]

    def __post_init__(self) -> None:
        if self.program not in self.profile.test_run.get("programs", {}):
            known = ", ".join(self.profile.test_run.get("programs", {}))
            raise OptimumError(f"unknown test-run program {self.program!r} (known: {known})")
        if not (self.window_s >= 1.0 and self.settle_s >= 0.0):
            raise OptimumError(f"window must be >= 1 s and settle >= 0 s (got "
                               f"{self.window_s:g} s, {self.settle_s:g} s)")
        self.table = default_table()
        # every parameter the profile maps: the session's and the searched-only ones
        self.pmap = dict(self.profile.params)
        records = int(round(self.window_s * 10))
        self.config: TunerConfig = tuner_config(self.profile, SessionOptions(window=records))
        self.factory = self._factory_params()

    # -- parameter sets ---------------------------------------------------------------------
    def _factory_params(self) -> dict[str, float]:
        link = SimLink(self.plant, seed=self.seed, profile=self.profile)
        try:
            return {name: pm.to_eng(link.read_raw(pm)) for name, pm in self.pmap.items()}
        finally:
            link.close()

    def params_of(self, c: Candidate) -> dict[str, float]:
        """The complete engineering set of candidate ``c`` (see the module docstring)."""
        pg, sg, si, tf = self.table.lookup(c.level)
        f = self.factory
        pg1 = pg * c.pos_scale
        out = {
            "inertia_ratio_pct": float(c.inertia_pct),
            "pos_gain1": pg1,
            "spd_gain1": sg,
            "spd_int1": si,
            "trq_filt1": tf,
            "pos_gain2": pg1 * f["pos_gain2"] / f["pos_gain1"],
            "spd_gain2": sg * f["spd_gain2"] / f["spd_gain1"],
            "spd_int2": self.config.spd_int2_ratio * si,
            "trq_filt2": tf,
            "pos_cmd_filter": 0.0,
            "stiffness": int(c.level),
        }
        if "vel_ff_pct" in self.pmap:
            out["vel_ff_pct"] = float(c.vff_pct)
        if c.notch_hz > 0 and "notch1_hz" in self.pmap:
            out["notch1_hz"] = float(c.notch_hz)
        for name in LOGICAL_PARAMS:            # the rest (notch 2, widths, depths): the factory's
            if name in f:
                out.setdefault(name, f[name])
            else:
                out.pop(name, None)            # not mapped by this profile
        return out

    def raw_of(self, params: dict[str, float]) -> dict[int, int]:
        """{object index: raw value} of an engineering set (the drive's resolution)."""
        return {self.pmap[n].index: self.pmap[n].to_raw(v) for n, v in params.items()}

    def rounded(self, params: dict[str, float]) -> dict[str, float]:
        """The set as the drive holds it (raw steps), engineering units, in report order."""
        out = {}
        for name in tuple(n for n in LOGICAL_PARAMS if n in params) + tuple(
                n for n in params if n not in LOGICAL_PARAMS):
            pm = self.pmap[name]
            v = pm.to_eng(pm.to_raw(params[name]))
            out[name] = int(v) if name == "stiffness" else round(v, 6)
        return out

    # -- one run -----------------------------------------------------------------------------
    def score(self, params: dict[str, float], window_s: float | None = None,
              candidate: Candidate | None = None) -> Scored:
        """Run the set from a fresh start of the program; MAE_vel, MAE_pos of the window."""
        window_s = self.window_s if window_s is None else float(window_s)
        link = SimLink(self.plant, seed=self.seed, profile=self.profile,
                       params_raw=self.raw_of(params))
        t_end = self.settle_s + window_s
        fault = False
        look = None
        try:
            link.start_program(self.program)
            link.enable()
            t = 0.0
            t_look = t_end - min(FAST_LOOK_S, window_s)
            while t < t_end - 1e-9:
                if t >= t_look - 1e-9:         # the last FAST_LOOK_S: a fast look, same physics
                    look = link.fast_look(t_end - t)
                    t = t_end
                else:
                    step = min(ADVANCE_CHUNK_S, t_look - t)
                    link.advance(step)
                    t += step
                if state_name(link.statusword()) in FAULT_STATES:
                    fault = True
                    break
            drive_s = link.axis.t_s
            if not fault:
                oldest, newest = link.log_bounds()
                recs = link.read_log(max(0, oldest), newest - max(0, oldest) + 1)
        finally:
            link.close()
        self.drive_s += drive_s
        rounded = self.rounded(params)
        if fault:
            return Scored(rounded, math.inf, math.inf, True, drive_s, candidate)
        first = int(round(self.settle_s * 10))      # 100 ms records: record k ends at (k+1)/10 s
        recs = recs[(recs["seq"] >= first)]
        n = int(round(window_s * 10))
        cols = records_to_columns(recs[:n])
        s = summarize(cols, self.config)
        mae_vel, mae_pos = s["mae_vel"], s["mae_pos"]
        if not (math.isfinite(mae_vel) and math.isfinite(mae_pos)):
            return Scored(rounded, math.inf, math.inf, True, drive_s, candidate)
        rms, hz = ((look.vel_err_rms_mm_s, look.dominant_hz) if look is not None
                   and look.n_samples > 16 else (math.nan, 0.0))
        peak = float(np.max(np.abs(cols["cmd_vel_mm_s"]))) if len(cols["seq"]) else math.nan
        return Scored(rounded, float(mae_vel), float(mae_pos), False, drive_s, candidate,
                      float(rms), float(hz), peak)


def objective(s: Scored, ref: Scored | None) -> float:
    """J of the module docstring (inf for a fault): the worse of the two errors normalised by
    the reference set's, the better one as a tie-breaker (weight TIE_WEIGHT)."""
    if s.fault:
        return math.inf
    if ref is None or ref.fault:
        ref = s
    rv = s.mae_vel / max(ref.mae_vel, 1e-12)
    rp = s.mae_pos / max(ref.mae_pos, 1e-12)
    return max(rv, rp) + TIE_WEIGHT * min(rv, rp)


@dataclass
class OptimumResult:
    best: Scored
    factory: Scored
    best_objective: float
    sets_scored: int
    seconds: float
    drive_s: float
    budget: int
    history: list[tuple[Candidate, float]]
    notch_measured_hz: float | None = None

    def as_json(self) -> dict:
        return {"best": self.best.as_json(), "factory": self.factory.as_json(),
                "best_candidate": None if self.best.candidate is None else {
                    "stiffness": self.best.candidate.level,
                    "inertia_ratio_pct": self.best.candidate.inertia_pct,
                    "pos_gain_scale": self.best.candidate.pos_scale,
                    "vel_ff_pct": self.best.candidate.vff_pct,
                    "notch1_hz": self.best.candidate.notch_hz or None},
                "notch_measured_hz": self.notch_measured_hz,
                "objective": _num(self.best_objective),
                "sets_scored": self.sets_scored, "budget": self.budget,
                "seconds": round(self.seconds, 3), "drive_time_s": round(self.drive_s, 1)}


def _nearest(grid: tuple, value: float) -> int:
    return int(np.argmin([abs(float(g) - float(value)) for g in grid]))


def search(plant: Plant, *, program: str = "constant", budget: int = DEFAULT_BUDGET,
           window_s: float = DEFAULT_WINDOW_S, settle_s: float = DEFAULT_SETTLE_S,
           report_s: float = DEFAULT_REPORT_S, seed: int | None = None,
           profile: DriveProfile | None = None, space: Space | None = None,
           progress: Callable[[str], None] | None = None) -> OptimumResult:
    """The best set for ``plant`` within ``budget`` scored sets (see the module docstring).

    ``seed``: the axis' noise seed (None: the plant's own ``[disturbance] seed``);
    ``report_s``: the window the best and factory sets are measured on at the end (0: the
    search window's figures are reported).
    """
    t0 = time.monotonic()
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 2:
        raise OptimumError(f"budget must be an integer >= 2 sets (got {budget!r})")
    scorer = Scorer(plant, program=program, window_s=window_s, settle_s=settle_s, seed=seed,
                    profile=profile or DriveProfile.default())
    space = space or Space()
    if not space.levels:
        space.levels = tuple(int(v) for v in scorer.table.levels)
    grids = list(space.grids())
    say = progress or (lambda line: None)
    cache: dict[tuple[int, ...], float] = {}
    scored: dict[tuple[int, ...], Scored] = {}
    history: list[tuple[Candidate, float]] = []

    factory = scorer.score(scorer.factory)
    ref = factory if not factory.fault else None      # else: the first feasible set scored
    count = 1
    say(f"optimum: 1/{budget} sets, factory set " + (
        "faults" if factory.fault else
        f"MAE_vel {factory.mae_vel:.2f} mm/s, MAE_pos {factory.mae_pos:.2f} mm"))
    best_key: tuple[int, ...] | None = None

    def cand(key: tuple[int, ...]) -> Candidate:
        return Candidate(int(grids[0][key[0]]), float(grids[1][key[1]]),
                         float(grids[2][key[2]]), float(grids[3][key[3]]),
                         float(grids[4][key[4]]))

    def evaluate(key: tuple[int, ...]) -> float:
        nonlocal count, best_key, ref
        if key in cache:
            return cache[key]
        if count >= budget:
            return math.inf
        c = cand(key)
        s = scorer.score(scorer.params_of(c), candidate=c)
        if ref is None and not s.fault:
            ref = s
        j = objective(s, ref)
        count += 1
        cache[key], scored[key] = j, s
        history.append((c, j))
        if best_key is None or j < cache[best_key]:
            best_key = key
        b = scored[best_key]
        say(f"optimum: {count}/{budget} sets, best J {cache[best_key]:.3f} (MAE_vel "
            f"{b.mae_vel:.2f} mm/s, MAE_pos {b.mae_pos:.2f} mm; {cand(best_key).label()})"
            if math.isfinite(cache[best_key]) else
            f"optimum: {count}/{budget} sets, every set so far faulted")
        return j

    # 2. the inertia screen at the factory level (the fallback level when all fault)
    f_level = _nearest(grids[0], scorer.factory["stiffness"])
    f_pos = _nearest(grids[2], scorer.factory["pos_gain1"] / scorer.table.lookup(
        scorer.factory["stiffness"])[0])
    f_vff = _nearest(grids[3], scorer.factory.get("vel_ff_pct", 0.0))
    for level in dict.fromkeys((f_level,) + tuple(_nearest(grids[0], v)
                                                  for v in FALLBACK_LEVELS)):
        for inertia in SCREEN_INERTIA_PCT:
            evaluate((level, _nearest(grids[1], inertia), f_pos, f_vff, 0))
        if best_key is not None and math.isfinite(cache[best_key]) \
                and not scored[best_key].rings():
            break                      # a calm feasible set: no lower screen needed

    def feasible() -> bool:
        return best_key is not None and math.isfinite(cache[best_key])

    def pattern_search(start: tuple[int, ...], frozen: tuple[int, ...] = ()) -> None:
        """3. from ``start`` (dimensions ``frozen`` held), moving to each better set, until
        steps of one improve nothing or the budget ends."""
        cur = start
        evaluate(cur)
        steps = [max(1, len(g) // 4) for g in grids]
        while count < budget:
            improved = False
            for d in range(len(grids)):
                if d in frozen:
                    continue
                for direction in (1, -1):
                    while count < budget:
                        key = list(cur)
                        key[d] += direction * steps[d]
                        if not 0 <= key[d] < len(grids[d]):
                            break
                        if evaluate(tuple(key)) < cache[cur]:
                            cur = tuple(key)
                            improved = True
                            continue        # keep going in this direction
                        break
            if not improved:
                if all(s == 1 for s in steps):
                    break
                steps = [max(1, s // 2) for s in steps]

    def measured_notch_hz() -> float | None:
        """The dominant line of the scored set that oscillates most (module docstring)."""
        looks = [sc for sc in list(scored.values()) + [factory]
                 if not sc.fault and math.isfinite(sc.look_rms_mm_s)]
        if not looks:
            return None
        calm = min(sc.mae_vel for sc in looks)
        worst = max(looks, key=lambda sc: sc.look_rms_mm_s)
        return worst.look_hz if worst.rings(calm) else None

    if feasible():
        pattern_search(best_key)
    # 4. the notch at a measured resonance (a probe four levels up when nothing oscillated yet)
    notch_hz = None
    if feasible() and "notch1_hz" in scorer.pmap and len(grids[4]) == 1:
        notch_hz = measured_notch_hz()
        if notch_hz is None and count < budget:
            probe = list(best_key)
            probe[0] = min(len(grids[0]) - 1, probe[0] + PROBE_LEVELS)
            evaluate(tuple(probe))
            notch_hz = measured_notch_hz()
        if notch_hz is not None:
            spec_hz = scorer.pmap["notch1_hz"]
            notch_hz = float(spec_hz.to_eng(spec_hz.to_raw(notch_hz)))
            say(f"optimum: a resonance measured at {notch_hz:.0f} Hz (fast look): notch 1 "
                "joins the search")
            grids[4] = (0.0, notch_hz)
            # the notch lets the levels go higher: search with it held on, then everything
            pattern_search(tuple(best_key[:4]) + (1,), frozen=(4,))
            pattern_search(best_key)

    # the report: best (the next best if it faults on the longer window) and factory
    ranked = sorted((k for k in cache if math.isfinite(cache[k])), key=lambda k: cache[k])
    best: Scored | None = None
    best_j = math.inf
    if report_s > 0:
        factory_r = scorer.score(scorer.factory, window_s=report_s)
        for key in ranked[:3]:
            c = cand(key)
            s = scorer.score(scorer.params_of(c), window_s=report_s, candidate=c)
            if not s.fault:
                best, best_j = s, cache[key]
                break
    else:
        factory_r = factory
        if ranked:
            best, best_j = scored[ranked[0]], cache[ranked[0]]
    if best is None or (not factory_r.fault
                        and objective(factory_r, factory_r) <= objective(best, factory_r)):
        # nothing beat the factory set (or every set faulted): the factory set is the best
        best, best_j = factory_r, objective(factory, ref)
    return OptimumResult(best=best, factory=factory_r, best_objective=best_j, sets_scored=count,
                         seconds=time.monotonic() - t0, drive_s=scorer.drive_s, budget=budget,
                         history=history, notch_measured_hz=notch_hz)
