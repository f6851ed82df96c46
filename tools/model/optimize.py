"""Model-based tuning of the PD + acceleration feed-forward gains (Zhao et al. 2015, section 4-5.2).

One parameter at a time in the paper's order, Kp, then Kd, then Kaff, each minimised over its
range by Fibonacci search of the eq. 18 cost (``simulate.tracking_cost``), the other
two held at their latest values. The first search starts from the midpoints of the ranges
(``start="mid"``): from the lower ends (``start="low"``) the coordinate search stops at a corner
of the stability boundary far from the best admissible set (measured: 7x the cost).
``passes`` repeats the sequence; the seed does one pass, and with this plant a second pass
changes nothing (measured), so the default is one.

Ranges: the paper's ranges ([1, 30], [1, 60], [1, 60]) are in the NI PCI-7354's own units and do not
carry over. By default Kp runs from 1 /s to the model's ultimate gain Ku and Kd from 0 to the
model's ultimate derivative gain (``zn.ultimate_gain``), both at the identification inertia; Kaff
from 0 to 0.05 s. The tolerance of each search is its range width / ``kp_steps`` (``kd_steps``),
``kaff_tol_s`` for Kaff, and the number of Fibonacci evaluations follows from it.

Robustness constraint: a gain set is admissible only if the linear closed loop stays stable with
Kp and Kd multiplied by ``gain_margin`` at every load inertia the trajectories visit (checked at
the minimum, the mean and the maximum) and, with ``check_unloaded`` (default), the loop must at
least be stable on the bare motor: a set tuned for the loaded axis alone can be unstable when the
load comes off (it happens with this plant: the best loaded set oscillates unloaded). The
default margin 1.25 is the one the Ziegler-Nichols rule itself keeps (Kp = 0.8 Ku);
inadmissible sets cost +inf. Without it the mean-square error keeps
falling toward the stability limit, because the model has no noise and no torque limit.

Gain units: Kp [1/s], Kd [-], Kaff [s] (see firmware_py.pdff).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.model import IdentError
from tools.model.fibonacci import FibResult, evaluations_for, fibonacci_search
from tools.model.simulate import Gains, PlantModel, Trajectory, closed_loop_poles, tracking_cost
from tools.model.zn import ultimate_gain

__all__ = ["TuneConfig", "TuneRound", "TuneResult", "admissible", "model_ranges", "tune"]


@dataclass(frozen=True)
class TuneConfig:
    kp_range_per_s: tuple[float, float] | None = None    # None: (1, Ku of the model)
    kd_range: tuple[float, float] | None = None          # None: (0, ultimate Kd of the model)
    kaff_range_s: tuple[float, float] = (0.0, 0.05)
    kp_steps: int = 200            # Kp tolerance = range width / kp_steps
    kd_steps: int = 150
    kaff_tol_s: float = 0.0005
    passes: int = 1
    gain_margin: float = 1.25
    check_unloaded: bool = True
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
        if not self.gain_margin >= 1.0:
            raise IdentError(f"gain_margin must be >= 1, got {self.gain_margin}")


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


def _inertia_ratios(plant: PlantModel, trajectories: list[Trajectory]) -> list[float]:
    loads = [t.load_inertia_kgm2 for t in trajectories if t.load_inertia_kgm2 is not None]
    if not loads:
        return [1.0]
    allv = np.concatenate(loads)
    return [1.0 + float(v) / plant.rotor_inertia_kgm2 for v in (allv.min(), allv.mean(), allv.max())]


def _stable(plant: PlantModel, g: Gains, rho: float, cfg: TuneConfig) -> bool:
    poles = closed_loop_poles(plant, g, cfg.period_s, cfg.io_delay_cycles, rho)
    return bool(np.max(np.abs(poles)) < 1.0)


def admissible(plant: PlantModel, gains: Gains, ratios: list[float], cfg: TuneConfig) -> bool:
    """Stable with Kp, Kd scaled by the gain margin at every listed inertia ratio, and (with
    ``check_unloaded``) stable on the bare motor."""
    g = Gains(gains.kp_per_s * cfg.gain_margin, gains.kd * cfg.gain_margin, gains.kaff_s)
    if cfg.check_unloaded and not _stable(plant, gains, 1.0, cfg):
        return False
    return all(_stable(plant, g, r, cfg) for r in ratios)


def tune(plant: PlantModel, trajectories: list[Trajectory],
         cfg: TuneConfig = TuneConfig()) -> TuneResult:
    if not trajectories:
        raise IdentError("tuning needs at least one trajectory")
    for t in trajectories:
        if abs(t.period_s - cfg.period_s) > 1e-12:
            raise IdentError(f"trajectory {t.name} is sampled at {t.period_s} s, the controller "
                             f"runs at {cfg.period_s} s")
    ratios = _inertia_ratios(plant, trajectories)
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
        if not admissible(plant, g, ratios, cfg):
            return math.inf
        return tracking_cost(plant, g, trajectories, cfg.vel_limit_radps, cfg.io_delay_cycles)

    best = cost(x)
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
    return TuneResult(gains=Gains(*x), cost_rad2=best, rounds=tuple(rounds), evaluations=evaluations,
                      kp_range_per_s=kp_range, kd_range=kd_range)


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
