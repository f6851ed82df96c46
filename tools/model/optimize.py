"""Model-based tuning of the PD + acceleration feed-forward gains (Zhao et al. 2015, section 4-5.2).

One parameter at a time in the paper's order, Kp, then Kd, then Kaff, each minimised over its
range by Fibonacci search of the eq. 18 cost (``simulate.tracking_cost``), the other
two held at their latest values. The first search starts from the midpoints of the ranges
(``start="mid"``), Kp and Kd moved toward their lower ends until the start keeps the margins
(below); from the lower ends (``start="low"``) the coordinate search stops at a corner
of the admissible region far from the best admissible set (measured: 3x the cost).
``passes`` repeats the sequence; the seed does one pass, and with this plant a second pass
lowers the cost by 4 % (measured), so the default is one.

Ranges: the paper's ranges ([1, 30], [1, 60], [1, 60]) are in the NI PCI-7354's own units and do not
carry over. By default Kp runs from 1 /s to the model's ultimate gain Ku and Kd from 0 to the
model's ultimate derivative gain (``zn.ultimate_gain``), both at the identification inertia; Kaff
from 0 to 0.05 s. The tolerance of each search is its range width / ``kp_steps`` (``kd_steps``),
``kaff_tol_s`` for Kaff, and the number of Fibonacci evaluations follows from it.

Robustness constraint: a gain set is admissible only if the sampled loop keeps a gain margin of
``gain_margin_db`` (6 dB) and a phase margin of ``phase_margin_deg`` (30 degrees) on the
identified model (``margins``: discrete, at the controller period, with the one-cycle I/O delay)
at the identification inertia and at every load inertia the trajectories visit (checked at the
minimum, the mean and the maximum). 6 dB and 30 degrees are the minimum figures control texts and
drive vendors give for a robust servo loop; the identification inertia counts because the axis
runs without its load too, and a set tuned for the loaded axis alone can oscillate when the load
comes off (it happens with this plant). Inadmissible sets cost +inf. Without the constraint the
mean-square error keeps falling up to the stability limit, because the model has no noise and no
torque limit: the search then recommends a set with no margin at all. When no set in the ranges
is admissible, ``tune`` raises instead of recommending one.

A search whose best point lies on an end of its range (within its final bracket) is recorded in
``TuneResult.on_bound``: the cost was still falling there, so the optimum of the cost lies at or
beyond the bound, and the range, not the cost, chose the value.

Gain units: Kp [1/s], Kd [-], Kaff [s] (see firmware_py.pdff).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.model import IdentError
from tools.model.fibonacci import FibResult, evaluations_for, fibonacci_search
from tools.model.margins import LoopPlant, MarginSpec
from tools.model.simulate import Gains, PlantModel, Trajectory, tracking_cost
from tools.model.zn import ultimate_gain

__all__ = ["TuneConfig", "TuneRound", "TuneResult", "admissible", "margin_loads", "model_ranges",
           "tune"]


@dataclass(frozen=True)
class TuneConfig:
    kp_range_per_s: tuple[float, float] | None = None    # None: (1, Ku of the model)
    kd_range: tuple[float, float] | None = None          # None: (0, ultimate Kd of the model)
    kaff_range_s: tuple[float, float] = (0.0, 0.05)
    kp_steps: int = 200            # Kp tolerance = range width / kp_steps
    kd_steps: int = 150
    kaff_tol_s: float = 0.0005
    passes: int = 1
    gain_margin_db: float = 6.0    # required on the identified model at every checked inertia
    phase_margin_deg: float = 30.0
    start: str = "mid"             # "low": start from the lower ends of the ranges; "mid": midpoints
    period_s: float = 0.001
    io_delay_cycles: int = 1
    vel_limit_radps: float = 300.0

    def __post_init__(self) -> None:
        for name in ("kp_range_per_s", "kd_range", "kaff_range_s"):
            if getattr(self, name) is None:
                continue
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
                raise IdentError(f"{name} must satisfy 0 <= lo < hi, got ({lo}, {hi})")
        if self.passes < 1:
            raise IdentError(f"passes must be >= 1, got {self.passes}")
        MarginSpec(self.gain_margin_db, self.phase_margin_deg)      # raises on nonsense

    @property
    def margin_spec(self) -> MarginSpec:
        return MarginSpec(self.gain_margin_db, self.phase_margin_deg)


@dataclass(frozen=True)
class TuneRound:
    pass_index: int
    parameter: str          # "kp", "kd" or "kaff"
    search: FibResult       # every evaluation of this search, in order


@dataclass(frozen=True)
class TuneResult:
    gains: Gains
    cost_rad2: float
    rounds: tuple[TuneRound, ...]
    evaluations: int
    kp_range_per_s: tuple[float, float]
    kd_range: tuple[float, float]
    on_bound: dict[str, str]        # parameter -> "lower" / "upper": its search ended on that end


_START_HALVINGS = 12     # (Kp, Kd) to 1/4096 of the way from the lower ends at most


def margin_loads(trajectories: list[Trajectory]) -> list[float]:
    """The load inertias [kg m^2] the margins are checked at: 0 (the identification inertia),
    then the minimum, mean and maximum of the trajectories' profiles."""
    loads = [t.load_inertia_kgm2 for t in trajectories if t.load_inertia_kgm2 is not None]
    if not loads:
        return [0.0]
    allv = np.concatenate(loads)
    return [0.0] + [float(v) for v in (allv.min(), allv.mean(), allv.max())]


def _loops(plant: PlantModel, ratios: list[float], cfg: TuneConfig) -> list[LoopPlant]:
    return [LoopPlant(plant, cfg.period_s, cfg.io_delay_cycles, r) for r in ratios]


def admissible(plant: PlantModel, gains: Gains, ratios: list[float], cfg: TuneConfig,
               loops: list[LoopPlant] | None = None) -> bool:
    """Stable with the configured gain and phase margins at every listed inertia ratio and at
    the identification inertia (ratio 1). ``loops`` (the ``LoopPlant`` of each ratio, 1 first)
    saves rebuilding them."""
    if loops is None:
        loops = _loops(plant, [1.0] + [r for r in ratios if r != 1.0], cfg)
    spec = cfg.margin_spec
    return all(lp.margins(gains).meets(spec) for lp in loops)


def _bound(res: FibResult, lo: float, hi: float, x: float) -> str | None:
    """The end ("upper" / "lower") of the range that the final bracket still touches while the
    accepted value ``x`` lies in it: the search never found the cost rising toward that end."""
    if res.hi >= hi and x >= res.lo:
        return "upper"
    if res.lo <= lo and x <= res.hi:
        return "lower"
    return None


def tune(plant: PlantModel, trajectories: list[Trajectory],
         cfg: TuneConfig = TuneConfig()) -> TuneResult:
    if not trajectories:
        raise IdentError("tuning needs at least one trajectory")
    for t in trajectories:
        if abs(t.period_s - cfg.period_s) > 1e-12:
            raise IdentError(f"trajectory {t.name} is sampled at {t.period_s} s, the controller "
                             f"runs at {cfg.period_s} s")
    loops = _loops(plant, [1.0 + v / plant.rotor_inertia_kgm2 for v in margin_loads(trajectories)],
                   cfg)
    kp_range, kd_range = model_ranges(plant, cfg)
    if cfg.start == "low":
        x = [kp_range[0], kd_range[0], cfg.kaff_range_s[0]]
    elif cfg.start == "mid":
        x = [0.5 * (r[0] + r[1]) for r in (kp_range, kd_range, cfg.kaff_range_s)]
    else:
        raise IdentError(f"start must be 'low' or 'mid', got {cfg.start!r}")
    specs = (("kp", kp_range, (kp_range[1] - kp_range[0]) / cfg.kp_steps),
             ("kd", kd_range, (kd_range[1] - kd_range[0]) / cfg.kd_steps),
             ("kaff", cfg.kaff_range_s, cfg.kaff_tol_s))
    rounds: list[TuneRound] = []
    evaluations = 0

    def cost(vals: list[float]) -> float:
        g = Gains(*vals)
        if not admissible(plant, g, [], cfg, loops):
            return math.inf
        return tracking_cost(plant, g, trajectories, cfg.vel_limit_radps, cfg.io_delay_cycles)

    best = cost(x)
    # a start outside the admissible region leaves every one-parameter search on +inf when the
    # other gains alone already use up the margin (Kd at the middle of 0..Kd_u keeps only
    # 6 dB by itself): move Kp and Kd halfway toward their lower ends until the start is admissible
    for _ in range(_START_HALVINGS):
        if math.isfinite(best):
            break
        x[0] = 0.5 * (kp_range[0] + x[0])
        x[1] = 0.5 * (kd_range[0] + x[1])
        best = cost(x)
    on_bound: dict[str, str] = {}
    for p in range(cfg.passes):
        for i, (name, (lo, hi), tol) in enumerate(specs):
            def f(v: float, i=i) -> float:
                trial = list(x)
                trial[i] = v
                return cost(trial)
            res = fibonacci_search(f, lo, hi, evaluations_for(hi - lo, tol))
            evaluations += res.evaluations
            rounds.append(TuneRound(p + 1, name, res))
            if res.f_best <= best:
                x[i] = res.x_best
                best = res.f_best
            side = _bound(res, lo, hi, x[i])
            if side is None:
                on_bound.pop(name, None)
            else:
                on_bound[name] = side
    if not math.isfinite(best):
        raise IdentError(
            f"no gain set within Kp {kp_range[0]:g}..{kp_range[1]:g} /s, Kd {kd_range[0]:g}.."
            f"{kd_range[1]:g}, Kaff {cfg.kaff_range_s[0] * 1e3:g}..{cfg.kaff_range_s[1] * 1e3:g} ms "
            f"keeps {cfg.gain_margin_db:g} dB of gain margin and {cfg.phase_margin_deg:g} deg of "
            "phase margin on the identified model: widen the ranges toward lower gains")
    return TuneResult(gains=Gains(*x), cost_rad2=best, rounds=tuple(rounds), evaluations=evaluations,
                      kp_range_per_s=kp_range, kd_range=kd_range, on_bound=on_bound)


def model_ranges(plant: PlantModel, cfg: TuneConfig) -> tuple[tuple[float, float], tuple[float, float]]:
    """The configured Kp and Kd ranges, or the model's: up to the ultimate P gain and the
    ultimate D gain (each alone makes the loop oscillate; larger values are never useful)."""
    kp = cfg.kp_range_per_s
    if kp is None:
        kp = (1.0, ultimate_gain(plant, cfg.period_s, cfg.io_delay_cycles).ku_per_s)
    kd = cfg.kd_range
    if kd is None:
        kd = (0.0, ultimate_gain(plant, cfg.period_s, cfg.io_delay_cycles, derivative=True).ku_per_s)
    return kp, kd
