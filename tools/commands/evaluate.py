"""`servotune evaluate --plants N --seed S`: the shipped tuning session and `optimum` on every
plant of a seeded plant family (tools.emulated.evaluation), one row per plant and a summary."""

from __future__ import annotations

import json
import sys

from tools.commands.optimum import PROGRAMS, add_search_arguments, check_search_arguments
from tools.errors import UserError


def register(sub) -> None:
    p = sub.add_parser(
        "evaluate",
        help="tune every plant of a seeded plant family and compare with the optimum",
        description=(
            "For each plant of the seeded family (`servotune plants`): the shipped tuning "
            "session over an in-process emulated drive from the factory set, and the optimum "
            "search on the same plant. One row per plant (MAE_vel [mm/s] and MAE_pos [mm] "
            "before / after / optimum, inertia estimate against the truth [%], fault, drive "
            "time [s]) and the summary counts (faults, worse, improved >= 30 %, inertia within "
            "10 %, within 1.3x / 1.5x of the optimum); definitions in docs/tuner.md. Progress "
            "on stderr."),
    )
    p.add_argument("--plants", type=int, default=30, metavar="N",
                   help="number of plants of the family (default: %(default)s)")
    p.add_argument("--seed", type=int, default=1, metavar="S",
                   help="family seed (default: %(default)s; design rules on seed 1 only)")
    p.add_argument("--program", choices=PROGRAMS, default="constant",
                   help="test-run program of the sessions and the search (default: "
                        "%(default)s)")
    p.add_argument("--method", default=None,
                   help="tuning method passed to the session (default: the session's default)")
    p.add_argument("--max-windows", type=int, default=None,
                   help="session window limit (default: the session's default)")
    p.add_argument("--window", type=int, default=None,
                   help="session window, 100 ms records (default: the session's default)")
    p.add_argument("--workers", type=int, default=1, metavar="K",
                   help="plants evaluated in K processes at once (default: %(default)s)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON document on stdout and nothing else there")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines on stderr")
    add_search_arguments(p)
    p.set_defaults(func=run)


def json_doc(res: dict) -> dict:
    keys = ("name", "before", "after", "optimum", "inertia_estimate_pct",
            "true_inertia_ratio_pct", "fault", "drive_time_s")
    extra = ("after_measured", "restored_start", "start_set_faulted", "status", "windows", "noise", "worse", "improved_30pct",
             "inertia_within_10pct", "within_optimum", "ratio_after_before",
             "ratio_after_optimum", "optimum_params", "optimum_sets_scored")
    return {"seed": res["seed"],
            "plants": [{k: r[k] for k in keys + extra} for r in res["plants"]],
            "summary": res["summary"], "seconds": res["seconds"]}


def run(args) -> int:
    from tools.emulated.evaluation import (TABLE_HEADER, evaluate_family, summary_text,
                                           table_row)
    from tools.emulated.optimum import OptimumError

    check_search_arguments(args)
    if args.plants < 1:
        raise UserError(f"--plants must be >= 1 (got {args.plants})")
    if args.seed < 0:
        raise UserError(f"--seed must be >= 0 (got {args.seed})")
    if args.workers < 1:
        raise UserError(f"--workers must be >= 1 (got {args.workers})")
    if args.window is not None and args.window < 20:
        raise UserError(f"--window must be >= 20 records (got {args.window})")
    if args.max_windows is not None and args.max_windows < 1:
        raise UserError(f"--max-windows must be >= 1 (got {args.max_windows})")
    progress = None if args.quiet else (
        lambda line: print(line, file=sys.stderr, flush=True))
    try:
        res = evaluate_family(
            args.plants, args.seed, workers=args.workers, progress=progress,
            program=args.program, method=args.method, budget=args.budget,
            max_windows=args.max_windows, window=args.window,
            optimum_kw={"window_s": args.window_s, "settle_s": args.settle_s,
                        "report_s": args.report_s})
    except (OptimumError, ValueError) as exc:
        raise UserError(str(exc)) from None
    if args.json:
        print(json.dumps(json_doc(res), indent=2))
        return 0
    print(TABLE_HEADER)
    for r in res["plants"]:
        print(table_row(r))
    print()
    print(summary_text(res["summary"]))
    print(f"seed {res['seed']}, {res['seconds']:.0f} s")
    return 0
