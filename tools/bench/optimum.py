"""`servotune bench --part optimum`: parameter sets scored per second by the optimum search
(tools.emulated.optimum) on the default plant, constant program, 26 s windows."""

from __future__ import annotations

from drive_emulator.plant import Plant
from tools.emulated.optimum import DEFAULT_WINDOW_S, search


def run(quick: bool) -> dict:
    budget = 8 if quick else 30
    r = search(Plant.default(), budget=budget, report_s=0.0)
    return {
        "sets_scored": r.sets_scored,
        "window_s": DEFAULT_WINDOW_S,
        "search_wall_s": round(r.seconds, 2),
        "sets_per_s": r.sets_scored / r.seconds,
        "drive_s_per_wall_s": r.drive_s / r.seconds,
    }
