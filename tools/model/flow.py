"""The model-based tuning steps as documents: optimize on an identified model, and the comparison table.

``optimize_document`` runs the Fibonacci tuning (``optimize.tune``) on the identified model along
the trajectories, finds the Ziegler-Nichols set on the same model (``zn``) and the heuristic
tuner's set (``heuristic``), and returns the three gain sets with how they were found, the
stability margins of each (``margins``; the baselines are reported even when they miss the
requirement, only the Fibonacci set is held to it) and a warning for every search that ended on
an end of its range. ``comparison_rows`` formats the validation table like the paper's section
5.3.
"""

from __future__ import annotations

import math

import numpy as np

from tools.model.heuristic import heuristic_gains
from tools.model.margins import LoopPlant, set_margins
from tools.model.optimize import TuneConfig, TuneResult, margin_loads, tune
from tools.model.pipeline import default_trajectories
from tools.model.simulate import Gains, PlantModel, Trajectory, stroke
from tools.model.zn import ultimate_gain, zn_pd

__all__ = ["SET_NAMES", "mean_load", "optimize_document", "gains_from_document", "bound_warnings",
           "comparison_rows", "reduction_vs_zn", "reduction_text", "tuning_trajectories",
           "trajectories_from_document"]

SET_NAMES = ("fibonacci", "ziegler_nichols", "heuristic")


def mean_load(trajectories: list[Trajectory]) -> float:
    """Mean load inertia over the trajectories' profiles [kg m^2] (0 when none has one)."""
    loads = [t.load_inertia_kgm2 for t in trajectories if t.load_inertia_kgm2 is not None]
    return float(np.mean(np.concatenate(loads))) if loads else 0.0


STROKE_PREFIX = "stroke_"


def tuning_trajectories(period_s: float = 0.001,
                        stroke_weight: float | None = None) -> list[Trajectory]:
    """The two 3-4-5 moves of ``pipeline.default_trajectories`` (weights 0.5, 0.5), plus the
    10,000 mm stroke of Karakaya et al.'s axis (20 mm lead, 600 mm/s peak, no load) with
    ``stroke_weight`` when given."""
    trajs = default_trajectories(period_s)
    if stroke_weight is not None:
        if not (math.isfinite(stroke_weight) and stroke_weight > 0):
            raise ValueError(f"stroke weight must be > 0, got {stroke_weight}")
        trajs.append(stroke(period_s=period_s, weight=stroke_weight))
    return trajs


def trajectories_from_document(doc: dict, period_s: float | None = None) -> list[Trajectory]:
    """The trajectory set a gains document was tuned on, rebuilt (at ``period_s`` if given)."""
    t = doc["tuning"]
    weights = [e["weight"] for e in t["trajectories"] if e["name"].startswith(STROKE_PREFIX)]
    return tuning_trajectories(period_s or float(t["period_s"]), weights[0] if weights else None)


def _g(g: Gains) -> dict:
    return {"kp_per_s": g.kp_per_s, "kd": g.kd, "kaff_s": g.kaff_s}


_PARAMS = {"kp": ("Kp", "--kp-range", 1.0, " /s"), "kd": ("Kd", "--kd-range", 1.0, ""),
           "kaff": ("Kaff", "--kaff-range", 1e3, " ms")}


def bound_warnings(tuned: TuneResult, cfg: TuneConfig) -> list[str]:
    """One sentence per search that ended on an end of its range."""
    ranges = {"kp": tuned.kp_range_per_s, "kd": tuned.kd_range, "kaff": cfg.kaff_range_s}
    values = {"kp": tuned.gains.kp_per_s, "kd": tuned.gains.kd, "kaff": tuned.gains.kaff_s}
    out = []
    for name, side in tuned.on_bound.items():
        label, option, scale, unit = _PARAMS[name]
        lo, hi = ranges[name]
        out.append(f"the {label} search ended on the {side} end of its range ({values[name] * scale:.4g}"
                   f" in {lo * scale:.4g}..{hi * scale:.4g}{unit}): the tracking cost was still "
                   f"falling there, so the range chose {label}; widen {option} to let the cost "
                   "and the margins decide")
    return out


def optimize_document(plant: PlantModel, cfg: TuneConfig = TuneConfig(),
                      trajectories: list[Trajectory] | None = None
                      ) -> tuple[dict, TuneResult]:
    """Tune, then the two baselines; (document, the TuneResult for the rounds plot)."""
    trajs = trajectories if trajectories is not None else default_trajectories(cfg.period_s)
    tuned = tune(plant, trajs, cfg)
    ult = ultimate_gain(plant, cfg.period_s, cfg.io_delay_cycles)
    zn = zn_pd(ult)
    load = mean_load(trajs)
    heur, heur_info = heuristic_gains(plant, load)
    loads = margin_loads(trajs)
    loops = [(v, LoopPlant(plant, cfg.period_s, cfg.io_delay_cycles,
                           1.0 + v / plant.rotor_inertia_kgm2)) for v in loads]
    sets = {"fibonacci": tuned.gains, "ziegler_nichols": zn, "heuristic": heur}
    warnings = bound_warnings(tuned, cfg)
    doc = {
        "gains": {"kp": tuned.gains.kp_per_s, "kd": tuned.gains.kd, "kaff": tuned.gains.kaff_s,
                  "units": {"kp": "1/s", "kd": "-", "kaff": "s"}},
        "sets": {"fibonacci": _g(tuned.gains), "ziegler_nichols": _g(zn),
                 "heuristic": _g(heur)},
        "tuning": {"cost_rad2": tuned.cost_rad2, "evaluations": tuned.evaluations,
                   "kp_range_per_s": list(tuned.kp_range_per_s), "kd_range": list(tuned.kd_range),
                   "kaff_range_s": list(cfg.kaff_range_s), "period_s": cfg.period_s,
                   "trajectories": [{"name": t.name, "weight": t.weight,
                                     "samples": int(t.pos_rad.size)} for t in trajs],
                   "rounds": [{"pass": r.pass_index, "parameter": r.parameter,
                               "evaluations": r.search.evaluations,
                               "bracket": [r.search.lo, r.search.hi]} for r in tuned.rounds],
                   "on_bound": dict(tuned.on_bound)},
        "margins": {"required": {"gain_margin_db": cfg.gain_margin_db,
                                 "phase_margin_deg": cfg.phase_margin_deg},
                    "period_s": cfg.period_s, "io_delay_cycles": cfg.io_delay_cycles,
                    "load_inertias_kgm2": loads,
                    "sets": {n: set_margins(loops, g, cfg.margin_spec) for n, g in sets.items()}},
        "warnings": warnings,
        "ziegler_nichols": {"ku_per_s": ult.ku_per_s, "tu_s": ult.tu_s,
                            "rule": "Kp = 0.8 Ku, Kd = Kp Tu / 8, Kaff = 0"},
        "heuristic": heur_info,
        "validation_load_inertia_kgm2": load,
    }
    return doc, tuned


def gains_from_document(doc: dict) -> dict[str, Gains]:
    """The gain sets of an optimize document, by name."""
    return {name: Gains(float(s["kp_per_s"]), float(s["kd"]), float(s["kaff_s"]))
            for name, s in doc["sets"].items()}


def reduction_vs_zn(comparison: list[dict]) -> dict:
    """Percent reduction of each figure of the Fibonacci set against Ziegler-Nichols."""
    by = {c["name"]: c for c in comparison}
    if "fibonacci" not in by or "ziegler_nichols" not in by:
        return {}
    out = {}
    for k in ("settling_ms", "overshoot_pct", "tracking_mse"):
        zn, fib = by["ziegler_nichols"][k], by["fibonacci"][k]
        ok = zn is not None and fib is not None and math.isfinite(zn) and zn > 0
        out[k] = 100.0 * (1.0 - fib / zn) if ok else None
    return out


def _fmt(v, spec: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec)


def comparison_rows(comparison: list[dict]) -> list[str]:
    """The comparison as an aligned text table (units in the header)."""
    lines = [f"{'set':<16} {'Kp [1/s]':>9} {'Kd [-]':>7} {'Kaff [ms]':>9} {'settling [ms]':>13} "
             f"{'overshoot [%]':>13} {'tracking MSE [rad^2]':>20}"]
    for c in comparison:
        lines.append(f"{c['name']:<16} {_fmt(c['kp_per_s'], '9.1f')} {_fmt(c['kd'], '7.3f')} "
                     f"{_fmt(c['kaff_s'] * 1e3, '9.2f')} {_fmt(c['settling_ms'], '13.1f')} "
                     f"{_fmt(c['overshoot_pct'], '13.1f')} {_fmt(c['tracking_mse'], '20.3e')}")
    return lines


_LABELS = {"settling_ms": "settling time", "overshoot_pct": "overshoot",
           "tracking_mse": "tracking error (MSE)"}


def reduction_text(reduction: dict) -> str:
    """One line: each figure of the Fibonacci set against Ziegler-Nichols, in percent."""
    parts = []
    for k, v in reduction.items():
        label = _LABELS.get(k, k)
        if v is None:
            parts.append(f"{label} -")
        else:
            parts.append(f"{label} {abs(v):.0f} % {'lower' if v >= 0 else 'higher'}")
    return "Fibonacci set against Ziegler-Nichols: " + ", ".join(parts)
