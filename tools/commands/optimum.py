"""`servotune optimum --plant FILE`: the best parameter set for a plant, by search on the
emulated axis (tools.emulated.optimum): a limit to measure the tuner against, and offline
tuning on a plant model."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from tools.errors import UserError

PROGRAMS = ("constant", "variable", "steps")
# The search's defaults, written out so that registering the parser loads no emulator
# (tests/vcan/test_cli_start.py pins them to tools.emulated.optimum).
DEFAULT_BUDGET = 40
DEFAULT_WINDOW_S = 26.0
DEFAULT_SETTLE_S = 1.0
DEFAULT_REPORT_S = 100.0


def add_search_arguments(p) -> None:
    """The search's options (shared with `servotune evaluate`)."""
    o = sys.modules[__name__]
    g = p.add_argument_group("optimum search")
    g.add_argument("--budget", type=int, default=o.DEFAULT_BUDGET, metavar="SETS",
                   help="most parameter sets scored per search (default: %(default)s)")
    g.add_argument("--window-s", type=float, default=o.DEFAULT_WINDOW_S, metavar="S",
                   help="drive time scored per set [s] (default: %(default)s, one forward stroke "
                        "of the constant program)")
    g.add_argument("--settle-s", type=float, default=o.DEFAULT_SETTLE_S, metavar="S",
                   help="drive time discarded after the set is written [s] (default: "
                        "%(default)s)")
    g.add_argument("--report-s", type=float, default=o.DEFAULT_REPORT_S, metavar="S",
                   help="window the best and factory sets are measured on at the end [s] "
                        "(default: %(default)s, the session's 1000 records; 0: the search "
                        "window's figures)")


def check_search_arguments(args) -> None:
    if args.budget < 2:
        raise UserError(f"--budget must be >= 2 sets (got {args.budget})")
    if not args.window_s >= 1.0:
        raise UserError(f"--window-s must be >= 1 s (got {args.window_s:g})")
    if not args.settle_s >= 0.0:
        raise UserError(f"--settle-s must be >= 0 s (got {args.settle_s:g})")
    if not args.report_s >= 0.0:
        raise UserError(f"--report-s must be >= 0 s (got {args.report_s:g})")


def register(sub) -> None:
    p = sub.add_parser(
        "optimum",
        help="search the best parameter set for a plant on the emulated axis (offline tuning)",
        description=(
            "Search the parameter space the tuner uses (stiffness level, inertia ratio setting "
            "[%], position-gain scale over the table's position gain, velocity feed-forward "
            "[%]) for the set with the lowest objective J = sqrt(MAE_vel/MAE_vel_factory x "
            "MAE_pos/MAE_pos_factory) on the emulated axis running a test-run program; a set "
            "that faults the drive is infeasible. Progress on stderr; the best and the factory "
            "sets as a table (or --json)."),
    )
    p.add_argument("--plant", type=Path, metavar="FILE",
                   help="plant TOML file (default: the built-in default plant)")
    p.add_argument("--program", choices=PROGRAMS, default="constant",
                   help="test-run program the sets are scored on (default: %(default)s)")
    p.add_argument("--seed", type=int, default=None,
                   help="emulator noise seed (default: the plant file's [disturbance] seed)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON document on stdout and nothing else there")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines on stderr")
    add_search_arguments(p)
    p.set_defaults(func=run)


def result_json(result, seed_used: int, program: str) -> dict:
    """The JSON document of `servotune optimum --json`."""
    doc = result.as_json()
    return {"best": {k: doc["best"][k] for k in ("params", "mae_vel", "mae_pos", "fault")},
            "factory": {k: doc["factory"][k] for k in ("params", "mae_vel", "mae_pos", "fault")},
            "sets_scored": doc["sets_scored"], "seconds": doc["seconds"],
            "budget": doc["budget"], "objective": doc["objective"],
            "best_candidate": doc["best_candidate"], "drive_time_s": doc["drive_time_s"],
            "program": program, "seed": seed_used}


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, int):
        return str(v)
    return f"{v:.4g}"


def text_table(doc: dict) -> str:
    best, fac = doc["best"], doc["factory"]
    rows = [(name, _fmt(fac["params"].get(name)), _fmt(best["params"].get(name)))
            for name in best["params"]]
    rows += [("MAE_vel [mm/s]", "fault" if fac["fault"] else _fmt(fac["mae_vel"]),
              _fmt(best["mae_vel"])),
             ("MAE_pos [mm]", "fault" if fac["fault"] else _fmt(fac["mae_pos"]),
              _fmt(best["mae_pos"]))]
    w = max(len(r[0]) for r in rows)
    lines = [f"{'parameter':<{w}}  {'factory':>9}  {'best':>9}", f"{'-' * w}  {'-' * 9}  {'-' * 9}"]
    lines += [f"{a:<{w}}  {b:>9}  {c:>9}" for a, b, c in rows]
    lines.append(f"{doc['sets_scored']} sets scored (budget {doc['budget']}), objective J "
                 f"{_fmt(doc['objective'])}, program {doc['program']}, seed {doc['seed']}, "
                 f"{doc['drive_time_s']:.0f} s of drive time in {doc['seconds']:.1f} s")
    return "\n".join(lines)


def run(args) -> int:
    from tools.emulated.optimum import OptimumError, search
    from tools.emulated.plantfile import load_plant

    check_search_arguments(args)
    if args.plant is not None:
        plant = load_plant(args.plant)
    else:
        from tools.emulated.family import plant_family
        plant = plant_family(1, 0)[0][1]          # member 0 of any family: the default plant
    seed = plant.disturbance.seed if args.seed is None else args.seed
    progress = None if args.quiet else (
        lambda line: print(line, file=sys.stderr, flush=True))
    try:
        result = search(plant, program=args.program, budget=args.budget,
                        window_s=args.window_s, settle_s=args.settle_s,
                        report_s=args.report_s, seed=seed, progress=progress)
    except OptimumError as exc:
        raise UserError(str(exc)) from None
    doc = result_json(result, seed, args.program)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        print(text_table(doc))
    return 0
