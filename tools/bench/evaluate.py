"""`servotune bench --part evaluate`: plants per minute of `servotune evaluate` (the shipped
session over SimLink and the optimum search, default settings) on the first plants of seed 1."""

from __future__ import annotations

from tools.emulated.evaluation import evaluate_family


def run(quick: bool) -> dict:
    n = 2 if quick else 4
    kw = {"max_windows": 3, "budget": 10} if quick else {}
    res = evaluate_family(n, 1, **kw)
    rows = res["plants"]
    return {
        "plants": n,
        "wall_s": res["seconds"],
        "plants_per_minute": 60.0 * n / res["seconds"],
        "session_wall_s_mean": sum(r["session_wall_s"] for r in rows) / n,
        "optimum_wall_s_mean": sum(r["optimum_wall_s"] for r in rows) / n,
        "settings": "quick: 3 session windows, budget 10" if quick else "defaults",
    }
