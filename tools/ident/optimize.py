"""Model-based tuning of the PD + acceleration feed-forward gains (seed 000, section 4-5.2).

One parameter at a time in the seed's order, Kp, then Kd, then Kaff, each minimised over its
configured range by Fibonacci search of the eq. 18 cost (``simulate.tracking_cost``), the other
two held at their latest values (the first pass starts from the lower ends of the ranges).
``passes`` repeats the sequence; the seed does one pass, this plant needs two (the best Kp with
Kd at its lower bound is far from the best Kp once Kd is tuned).

Robustness constraint: a gain set is admissible only if the linear closed loop stays stable with
Kp and Kd multiplied by ``gain_margin`` at every load inertia the trajectories visit (checked at
the minimum, the mean and the maximum). The default 1.25 is the margin the Ziegler-Nichols rule
itself keeps (Kp = 0.8 Ku); inadmissible sets cost +inf. Without it the mean-square error keeps
falling toward the stability limit, because the model has no noise and no torque limit.

Gain units: Kp [1/s], Kd [-], Kaff [s] (see firmware_py.pdff).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tools.ident import IdentError
from tools.ident.fibonacci import FibResult, evaluations_for, fibonacci_search
from tools.ident.simulate import Gains, PlantModel, Trajectory, closed_loop_poles, tracking_cost

__all__ = ["TuneConfig", "TuneRound", "TuneResult", "admissible", "tune"]


@dataclass(frozen=True)
class TuneConfig:
    kp_range_per_s: tuple[float, float] = (1.0, 400.0)
    kd_range: tuple[float, float] = (0.0, 3.0)
    kaff_range_s: tuple[float, float] = (0.0, 0.05)
    kp_tol_per_s: float = 2.0
    kd_tol: float = 0.02
    kaff_tol_s: float = 0.0005
    passes: int = 2
    gain_margin: float = 1.25
    period_s: float = 0.001
    io_delay_cycles: int = 1
    vel_limit_radps: float = 300.0

    def __post_init__(self) -> None:
        for name in ("kp_range_per_s", "kd_range", "kaff_range_s"):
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


def _inertia_ratios(plant: PlantModel, trajectories: list[Trajectory]) -> list[float]:
    loads = [t.load_inertia_kgm2 for t in trajectories if t.load_inertia_kgm2 is not None]
    if not loads:
        return [1.0]
    allv = np.concatenate(loads)
    return [1.0 + float(v) / plant.rotor_inertia_kgm2 for v in (allv.min(), allv.mean(), allv.max())]


def admissible(plant: PlantModel, gains: Gains, ratios: list[float], cfg: TuneConfig) -> bool:
    """Stable with Kp, Kd scaled by the gain margin at every listed inertia ratio."""
    g = Gains(gains.kp_per_s * cfg.gain_margin, gains.kd * cfg.gain_margin, gains.kaff_s)
    return all(np.max(np.abs(closed_loop_poles(plant, g, cfg.period_s, cfg.io_delay_cycles, r))) < 1.0
               for r in ratios)


def tune(plant: PlantModel, trajectories: list[Trajectory], cfg: TuneConfig = TuneConfig()) -> TuneResult:
    if not trajectories:
        raise IdentError("tuning needs at least one trajectory")
    for t in trajectories:
        if abs(t.period_s - cfg.period_s) > 1e-12:
            raise IdentError(f"trajectory {t.name} is sampled at {t.period_s} s, the controller "
                             f"runs at {cfg.period_s} s")
    ratios = _inertia_ratios(plant, trajectories)
    x = [cfg.kp_range_per_s[0], cfg.kd_range[0], cfg.kaff_range_s[0]]
    specs = (("kp", cfg.kp_range_per_s, cfg.kp_tol_per_s), ("kd", cfg.kd_range, cfg.kd_tol),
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
    return TuneResult(gains=Gains(*x), cost_rad2=best, rounds=tuple(rounds), evaluations=evaluations)
