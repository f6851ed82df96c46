"""`servotune evaluate`: the shipped session and `optimum` on every plant of a seeded family.

For each plant of ``plant_family(n, seed)``: the shipped tuning session
(``tools.session.loop.TuningSession`` over a SimLink, the default profile and method, from the
factory set, as ``tools.emulated.evaluate.run_sim_session`` runs it) and the optimum search
(``tools.emulated.optimum.search``) on the same plant, program and noise seed (the plant's own
``[disturbance] seed``). One row per plant, then the summary. Definitions (docs/tuner.md,
"Evaluation on a plant family"):

- ``fault``: the drive faulted while the session's sets ran (a session that ended in
  ``drive_fault``, or any fault the session recorded) -- except a fault of the factory (start)
  set in the first seconds, which the session reports as ``start_set_faulted``: that one is the
  plant's, counted separately as ``start_set_faults``;
- ``worse``: MAE_vel or MAE_pos after > before + noise, the noise being the session's own
  figure where it reports one (``product.noise``: ``mae_vel_mm_s``, ``mae_pos_mm``), else the
  split-half difference of the before window (|first half - second half| of the 1000 records);
  ``noise_source`` says which; a session with no validation window (no ``after``) is worse when
  it faulted and not otherwise counted;
- ``after``: the validation window's figures on the set the session left on the drive; where the
  session restored the start set (status ``restored_start``), that set is the start set and
  ``after`` is the before window's figures (``after_measured`` keeps the rejected set's);
- ``improved_30pct``: after <= 0.7 x before in MAE_vel or in MAE_pos;
- ``inertia_within_10pct``: |estimate / true - 1| <= 0.10; for a true ratio of 0 %: |estimate -
  true| <= 10 percentage points (10 % of the rotor inertia);
- ``within_optimum``: after MAE_vel <= 1.3 x optimum MAE_vel and after MAE_pos <= 1.5 x optimum
  MAE_pos.

Design rules on seed 1 only; the slow test holds the thresholds on seed 2027.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from drive_emulator.plant import Plant
from tools.emulated.family import plant_family
from tools.emulated.optimum import DEFAULT_BUDGET, search
from tools.emulated.simlink import SimLink
from tools.profiles.profile import DriveProfile
from tools.session.loop import SessionOptions, TuningSession

IMPROVED_RATIO = 0.7           # a drop of 30 % or more
WITHIN_10PCT = 0.10
ZERO_RATIO_POINTS_PCT = 10.0   # true 0 %: within 10 points of the rotor inertia
OPTIMUM_VEL_RATIO = 1.3
OPTIMUM_POS_RATIO = 1.5


def _session_options(program: str, method: str | None, max_windows: int | None,
                     window: int | None = None) -> SessionOptions:
    kwargs: dict = {"name": f"eval-{program}", "program": program}
    if max_windows is not None:
        kwargs["max_windows"] = int(max_windows)
    if window is not None:
        kwargs["window"] = int(window)
    if method is not None:
        if "method" not in {f.name for f in dataclasses.fields(SessionOptions)}:
            raise ValueError(f"--method {method}: this build's session has one method only "
                             "(SessionOptions has no method field)")
        kwargs["method"] = method
    return SessionOptions(**kwargs)


def split_half_noise(cols: dict[str, np.ndarray] | None) -> tuple[float, float] | None:
    """(MAE_vel, MAE_pos) noise of a window: |metric of the first half - of the second half|."""
    if cols is None or len(cols["seq"]) < 20:
        return None
    n = len(cols["seq"]) // 2
    out = []
    for part in (slice(0, n), slice(n, 2 * n)):
        e_vel = np.asarray(cols["cmd_vel_mm_s"][part]) - np.asarray(cols["act_vel_mm_s"][part])
        e_pos = np.asarray(cols["cmd_pos_mm"][part]) - np.asarray(cols["act_pos_mm"][part])
        out.append((float(np.mean(np.abs(e_vel))), float(np.mean(np.abs(e_pos)))))
    return abs(out[0][0] - out[1][0]), abs(out[0][1] - out[1][1])


def run_session(plant: Plant, program: str = "constant", method: str | None = None,
                seed: int | None = None, max_windows: int | None = None,
                profile: DriveProfile | None = None,
                window: int | None = None) -> tuple[dict, dict]:
    """The shipped session on ``plant`` over SimLink from the factory set (as run_sim_session);
    returns (the session's result record, extras: drive time, split-half noise)."""
    profile = profile or DriveProfile.default()
    options = _session_options(program, method, max_windows, window)
    with tempfile.TemporaryDirectory(prefix="servotune-eval-") as tmp:
        link = SimLink(plant, seed=seed, profile=profile)
        session = TuningSession(link, profile, options, Path(tmp) / "session")
        try:
            result = session.run()
        finally:
            link.close()
    extras = {"link_drive_time_s": float(link.axis.t_s),
              "split_half": split_half_noise(session.before_cols)}
    return result, extras


def _pair(d: dict | None) -> dict:
    if d is None:
        return {"mae_vel": None, "mae_pos": None}
    return {"mae_vel": _num(d.get("mae_vel")), "mae_pos": _num(d.get("mae_pos"))}


def _num(x) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b <= 0 else a / b


def inertia_within(estimate: float | None, true: float) -> bool:
    """The inertia_within_10pct rule of the module docstring."""
    if estimate is None or not math.isfinite(estimate):
        return False
    if true == 0.0:
        return abs(estimate - true) <= ZERO_RATIO_POINTS_PCT
    return abs(estimate / true - 1.0) <= WITHIN_10PCT


def session_fault(result: dict) -> tuple[bool, bool]:
    """(fault while the session's sets ran, the start set faulted) of a session record."""
    before = result.get("before") or {}
    start = bool(before.get("start_set_faulted", False))
    product = result.get("product") or {}
    faults = list(product.get("faults") or [])
    if start and faults:
        faults = faults[1:]                      # the first one was the start set's
    return (result.get("status") == "drive_fault" or bool(faults)), start


def evaluate_plant(name: str, plant: Plant, *, program: str = "constant",
                   method: str | None = None, budget: int = DEFAULT_BUDGET,
                   max_windows: int | None = None, window: int | None = None,
                   optimum_kw: dict | None = None) -> dict:
    """One row of the evaluation (the JSON ``plants[]`` entry, and a few keys more)."""
    t0 = time.monotonic()
    result, extras = run_session(plant, program, method, max_windows=max_windows,
                                 window=window)
    t_session = time.monotonic() - t0
    opt = search(plant, program=program, budget=budget, **(optimum_kw or {}))
    before, after_measured = _pair(result.get("before")), _pair(result.get("after"))
    # A session that restored the start set left the start set on the drive: its final errors
    # are the start set's (the before window), whatever the rejected set measured.
    restored = result.get("status") == "restored_start"
    after = dict(before) if restored else after_measured
    optimum = {"mae_vel": _num(opt.best.mae_vel), "mae_pos": _num(opt.best.mae_pos)}
    fault, start_faulted = session_fault(result)
    noise = (result.get("product") or {}).get("noise")
    if noise and noise.get("mae_vel_mm_s") is not None:
        noise_vel, noise_pos = float(noise["mae_vel_mm_s"]), float(noise["mae_pos_mm"])
        noise_source = "session"
    elif extras["split_half"] is not None:
        noise_vel, noise_pos = extras["split_half"]
        noise_source = "split-half of the before window"
    else:
        noise_vel = noise_pos = 0.0
        noise_source = "none (no before window)"
    if after["mae_vel"] is None or before["mae_vel"] is None:
        worse = fault
        improved = within = False
    else:
        worse = (after["mae_vel"] > before["mae_vel"] + noise_vel
                 or after["mae_pos"] > before["mae_pos"] + noise_pos)
        improved = (after["mae_vel"] <= IMPROVED_RATIO * before["mae_vel"]
                    or after["mae_pos"] <= IMPROVED_RATIO * before["mae_pos"])
        within = (optimum["mae_vel"] is not None
                  and after["mae_vel"] <= OPTIMUM_VEL_RATIO * optimum["mae_vel"]
                  and after["mae_pos"] <= OPTIMUM_POS_RATIO * optimum["mae_pos"])
    est = result.get("inertia_estimate_pct")
    true = float(plant.load.inertia_ratio_pct)
    drive_time = result.get("drive_time_s")
    if drive_time is None:
        drive_time = extras["link_drive_time_s"]
    return {
        "name": name,
        "before": before,
        "after": after,
        "after_measured": after_measured,
        "restored_start": restored,
        "optimum": optimum,
        "ratio_after_before": {k: _ratio(after[k], before[k]) for k in ("mae_vel", "mae_pos")},
        "ratio_after_optimum": {k: _ratio(after[k], optimum[k]) for k in ("mae_vel", "mae_pos")},
        "inertia_estimate_pct": None if est is None else float(est),
        "true_inertia_ratio_pct": true,
        "fault": bool(fault),
        "start_set_faulted": bool(start_faulted),
        "drive_time_s": round(float(drive_time), 1),
        "status": result.get("status"),
        "windows": result.get("windows"),
        "noise": {"mae_vel": noise_vel, "mae_pos": noise_pos, "source": noise_source},
        "worse": bool(worse),
        "improved_30pct": bool(improved),
        "inertia_within_10pct": inertia_within(None if est is None else float(est), true),
        "within_optimum": bool(within),
        "optimum_params": opt.best.params,
        "optimum_sets_scored": opt.sets_scored,
        "session_wall_s": round(t_session, 2),
        "optimum_wall_s": round(opt.seconds, 2),
    }


def summarize_rows(rows: list[dict]) -> dict:
    """The summary counts (recomputable from the rows' own flags and figures)."""
    return {
        "n": len(rows),
        "faults": sum(r["fault"] for r in rows),
        "start_set_faults": sum(r["start_set_faulted"] for r in rows),
        "worse": sum(r["worse"] for r in rows),
        "improved_30pct": sum(r["improved_30pct"] for r in rows),
        "inertia_within_10pct": sum(r["inertia_within_10pct"] for r in rows),
        "within_optimum": sum(r["within_optimum"] for r in rows),
        "drive_time_s_median": (float(np.median([r["drive_time_s"] for r in rows]))
                                if rows else None),
    }


def _task(args: tuple) -> tuple[int, dict]:
    i, name, plant, kw = args
    return i, evaluate_plant(name, plant, **kw)


def evaluate_family(n: int, seed: int, *, workers: int = 1,
                    progress: Callable[[str], None] | None = None, **kw) -> dict:
    """Every plant of ``plant_family(n, seed)`` (keyword arguments: those of evaluate_plant);
    ``workers`` > 1 runs plants in that many processes. Returns {plants, summary, ...}."""
    t0 = time.monotonic()
    say = progress or (lambda line: None)
    family = plant_family(n, seed)
    tasks = [(i, name, plant, kw) for i, (name, plant) in enumerate(family)]
    rows: list[dict | None] = [None] * len(tasks)

    def done(i: int, row: dict, k: int) -> None:
        rows[i] = row
        say(f"evaluate: {k}/{len(tasks)} plants ({time.monotonic() - t0:.0f} s): "
            + row_text(row))

    if workers <= 1:
        for k, t in enumerate(tasks, 1):
            done(*_task(t), k)
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_task, t) for t in tasks]
            for k, fut in enumerate(as_completed(futures), 1):
                done(*fut.result(), k)
    plants = [r for r in rows if r is not None]
    return {"seed": seed, "plants": plants, "summary": summarize_rows(plants),
            "seconds": round(time.monotonic() - t0, 2)}


def _f(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def row_text(r: dict) -> str:
    """One line of a row, for progress."""
    return (f"{r['name'].split(':')[0]} vel {_f(r['before']['mae_vel'])}->"
            f"{_f(r['after']['mae_vel'])} (opt {_f(r['optimum']['mae_vel'])}) pos "
            f"{_f(r['before']['mae_pos'])}->{_f(r['after']['mae_pos'])} (opt "
            f"{_f(r['optimum']['mae_pos'], '.3f')}) J {_f(r['inertia_estimate_pct'], '.0f')}/"
            f"{r['true_inertia_ratio_pct']:.0f} %" + (" FAULT" if r["fault"] else ""))


TABLE_HEADER = ("| plant | MAE_vel before / after / optimum [mm/s] | MAE_pos before / after / "
                "optimum [mm] | after/before vel, pos | after/optimum vel, pos | inertia "
                "estimate / true [%] | fault | drive time [s] | flags |\n"
                "|---|---|---|---|---|---|---|---|---|")


def table_row(r: dict) -> str:
    b, a, o = r["before"], r["after"], r["optimum"]
    ab, ao = r["ratio_after_before"], r["ratio_after_optimum"]
    flags = " ".join(s for k, s in (("worse", "WORSE"), ("improved_30pct", "imp30"),
                                    ("inertia_within_10pct", "J10"),
                                    ("within_optimum", "opt")) if r[k]) or "-"
    return (f"| {r['name']} | {_f(b['mae_vel'])} / {_f(a['mae_vel'])} / {_f(o['mae_vel'])} | "
            f"{_f(b['mae_pos'], '.3f')} / {_f(a['mae_pos'], '.3f')} / {_f(o['mae_pos'], '.3f')} | "
            f"{_f(ab['mae_vel'])}, {_f(ab['mae_pos'])} | {_f(ao['mae_vel'])}, "
            f"{_f(ao['mae_pos'])} | {_f(r['inertia_estimate_pct'], '.0f')} / "
            f"{r['true_inertia_ratio_pct']:.0f} | {'yes' if r['fault'] else 'no'} | "
            f"{r['drive_time_s']:.0f} | {flags} |")


def summary_text(s: dict) -> str:
    n = s["n"]

    def pct(k: str) -> str:
        return f"{s[k]}/{n} ({100.0 * s[k] / n:.0f} %)" if n else "-"

    return (f"plants {n}: faults {s['faults']} (start set faulted {s['start_set_faults']}), "
            f"worse {s['worse']}, improved >= 30 % {pct('improved_30pct')}, inertia within "
            f"10 % {pct('inertia_within_10pct')}, within optimum (1.3x vel, 1.5x pos) "
            f"{pct('within_optimum')}, median drive time {_f(s['drive_time_s_median'], '.0f')} s")
