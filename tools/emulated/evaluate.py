"""The shipped tuning session on an emulated plant, in this process: for tests and calibration.

``run_sim_session(plant, program, overrides, max_windows, seed, out_dir)`` runs
``tools.session.loop.TuningSession`` (the loop ``servotune tune`` runs, guard and validation
included) over a :class:`tools.emulated.simlink.SimLink`, from the drive's factory set, and
returns the session's result record (the JSON schema of ``servotune demo --json``) with one key
more, ``decisions``: the entries of the session's ``decisions.jsonl``, one per window.

``python -m tools.emulated.evaluate`` prints the calibration grid of docs/tuner.md ("The grid")
as a Markdown table (about 2 s of wall time per plant).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
from pathlib import Path

from drive_emulator.plant import Plant
from tools.emulated.simlink import SimLink
from tools.profiles.profile import DriveProfile
from tools.session.loop import SessionOptions, TuningSession

# docs/tuner.md's grid: (true inertia ratio %, resonance Hz, test-run program)
GRID = [(50, 80, "constant"), (50, 175, "constant"), (50, 400, "constant"),
        (90, 80, "constant"), (90, 175, "constant"), (90, 175, "variable"),
        (90, 400, "constant"), (300, 80, "constant"), (300, 175, "constant"),
        (300, 400, "constant"), (1000, 80, "constant"), (1000, 175, "constant"),
        (1000, 400, "constant")]


def plant_with(ratio_pct: float | None = None, resonance_hz: float | None = None,
               base: Plant | None = None) -> Plant:
    """The default plant (or ``base``) with another true inertia ratio [%] / resonance [Hz]."""
    plant = base or Plant.default()
    changes = {}
    if ratio_pct is not None:
        changes["inertia_ratio_pct"] = float(ratio_pct)
    if resonance_hz is not None:
        changes["resonance_hz"] = float(resonance_hz)
    if not changes:
        return plant
    return dataclasses.replace(plant, load=dataclasses.replace(plant.load, **changes))


def run_sim_session(plant: Plant, program: str = "constant", overrides: dict | None = None,
                    max_windows: int | None = None, seed: int = 1,
                    out_dir: str | Path | None = None,
                    *, window: int = 1000, profile: DriveProfile | None = None,
                    method: str = "paper") -> dict:
    """Tune ``plant`` with the test-run ``program`` (a name of the profile: constant, variable,
    steps) in ``window``-record windows (100 ms records), at most ``max_windows`` of them (None:
    the method's default, 12 for the paper's, 40 stroke windows for the product's).

    ``method``: "paper" (the calibration grid of docs/tuner.md) or "product".
    ``overrides``: TunerConfig fields over the profile's ``[tuner]`` table; ``seed``: the axis'
    noise seed; ``out_dir``: where the session's files go (None: a temporary folder, removed
    afterwards). Returns the result record plus ``decisions`` (see the module docstring).
    """
    profile = profile or DriveProfile.default()
    options = SessionOptions(name=f"sim-{program}", program=program, max_windows=max_windows,
                             window=window, tuner_overrides=dict(overrides or {}),
                             method=method)
    with tempfile.TemporaryDirectory(prefix="servotune-sim-") as tmp:
        out = Path(out_dir) if out_dir is not None else Path(tmp) / "session"
        link = SimLink(plant, seed=seed, profile=profile)
        try:
            result = TuningSession(link, profile, options, out).run()
        finally:
            link.close()
        result["true_inertia_ratio_pct"] = float(plant.load.inertia_ratio_pct)
        result["decisions"] = [json.loads(line) for line in
                               (out / "decisions.jsonl").read_text(encoding="utf-8").splitlines()]
    return result


def worst_mae_vel(result: dict) -> float:
    """The largest MAE_vel [mm/s] of any window of the session, the validation window's too."""
    scores = [d["score"] for d in result["decisions"]]
    if result["after"] is not None:
        scores.append(result["after"]["mae_vel"])
    return max(scores, default=float("nan"))


def grid_row(ratio: float, resonance: float, program: str, result: dict) -> str:
    """One Markdown row of docs/tuner.md's grid."""
    def mae(part: str) -> float:
        return result[part]["mae_vel"] if result[part] is not None else float("nan")

    est = result["inertia_estimate_pct"]
    est = float("nan") if est is None else est
    left = result["params_after"]
    label = f"{ratio:g} % / {resonance:g} Hz" + (f", {program}" if program != "constant" else "")
    return (f"| {label} | {mae('before'):.3g} | {mae('after'):.3g} | "
            f"{worst_mae_vel(result):.3g} | {est:.1f} ({100 * (est / ratio - 1):+.1f} %) | "
            f"{len(result['decisions'])} | {result['status']} | R{left['stiffness']}, "
            f"{left['inertia_ratio_pct']:g} % |")


GRID_HEADER = ("| true ratio / resonance | before MAE_vel | after MAE_vel | worst window | "
               "inertia estimate (error) | windows | status | set left on the drive |\n"
               "|---|---|---|---|---|---|---|---|")


def main() -> int:
    print(GRID_HEADER)
    for ratio, resonance, program in GRID:
        res = run_sim_session(plant_with(ratio, resonance), program)
        print(grid_row(ratio, resonance, program, res), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
