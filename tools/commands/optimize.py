"""`servotune optimize`: model-based PD + acceleration feed-forward tuning (Zhao et al. 2015)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from tools.errors import UserError


def _range(text: str) -> tuple[float, float]:
    import argparse
    import math

    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI (two numbers), got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
        raise argparse.ArgumentTypeError(f"need 0 <= LO < HI, got {text!r}")
    return lo, hi


def add_tuning_arguments(p) -> None:
    g = p.add_argument_group("tuning (Fibonacci search, one gain at a time: Kp, Kd, Kaff)")
    g.add_argument("--kp-range", type=_range, metavar="LO,HI",
                   help="Kp search range [1/s] (default: 1 to the model's ultimate gain)")
    g.add_argument("--kd-range", type=_range, metavar="LO,HI",
                   help="Kd search range [-] (default: 0 to the model's ultimate Kd)")
    g.add_argument("--kaff-range", type=_range, metavar="LO,HI", default=(0.0, 50.0),
                   help="Kaff search range [ms] (default: 0,50)")
    g.add_argument("--passes", type=int, default=1,
                   help="repeat Kp, Kd, Kaff this many times (default: 1, as the seed)")
    g.add_argument("--gain-margin", type=float, default=6.0, metavar="DB",
                   help="gain margin the recommended set keeps on the identified model at every "
                        "checked inertia [dB] (default: %(default)s)")
    g.add_argument("--phase-margin", type=float, default=30.0, metavar="DEG",
                   help="phase margin it keeps [deg] (default: %(default)s)")
    g.add_argument("--period-ms", type=float, default=1.0,
                   help="controller (SYNC) period [ms] (default: 1)")
    g.add_argument("--stroke", type=float, metavar="WEIGHT",
                   help="add the 10,000 mm stroke (20 mm lead, 600 mm/s peak, 31 s) to the cost "
                        "with this weight (the two moves weigh 0.5 each); tuning takes about "
                        "35 x 0.1 s more")


def tune_config(args):
    from tools.model import IdentError
    from tools.model.optimize import TuneConfig

    if args.passes < 1:
        raise UserError(f"--passes must be at least 1 (got {args.passes})")
    if not 0.1 <= args.period_ms <= 100:
        raise UserError(f"--period-ms must be within 0.1..100 ms (got {args.period_ms})")
    try:
        return TuneConfig(kp_range_per_s=args.kp_range, kd_range=args.kd_range,
                          kaff_range_s=(args.kaff_range[0] / 1e3, args.kaff_range[1] / 1e3),
                          passes=args.passes, period_s=args.period_ms / 1e3,
                          gain_margin_db=args.gain_margin, phase_margin_deg=args.phase_margin)
    except IdentError as exc:
        raise UserError(str(exc)) from None


def register(sub) -> None:
    p = sub.add_parser(
        "optimize",
        help="tune PD + feed-forward gains on an identified model (Zhao et al. 2015)",
        description=(
            "Simulate the identified model (model.json from `servotune identify`) under the PD + "
            "acceleration feed-forward position controller along 3-4-5 point-to-point moves with "
            "a varying load inertia, and minimise the weighted mean-square following error "
            "(Zhao et al. 2015, eq. 18) by Fibonacci search of Kp, then Kd, then Kaff. Also gives the "
            "Ziegler-Nichols set found on the same model and the heuristic tuner's set. The tuned set "
            "must keep --gain-margin and --phase-margin on the identified model (sampled loop, "
            "one-cycle delay) at the bare and the loaded inertia; every set's margins are "
            "printed, and a search that ends on its range is warned about. Writes "
            "gains.json (input of `servotune validate`) and tuning_rounds.png."))
    p.add_argument("--model", type=Path, required=True, help="model.json from servotune identify")
    add_tuning_arguments(p)
    p.add_argument("--out", type=Path,
                   help="output folder (default: the model file's folder)")
    p.add_argument("--json", action="store_true", help="print the gains document as JSON")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def gains_lines(doc: dict) -> list[str]:
    m = doc["margins"]
    req = m["required"]
    need = f"{req['gain_margin_db']:g} dB, {req['phase_margin_deg']:g} deg"
    lines = [f"{'set':<16} {'Kp [1/s]':>9} {'Kd [-]':>7} {'Kaff [ms]':>9} {'GM [dB]':>8} "
             f"{'PM [deg]':>8}  keeps {need}"]
    for name, s in doc["sets"].items():
        sm = m["sets"][name]
        verdict = "yes" if sm["meets"] else f"no ({sm['shortfall']})"
        lines.append(f"{name:<16} {s['kp_per_s']:9.1f} {s['kd']:7.3f} {s['kaff_s'] * 1e3:9.2f} "
                     f"{sm['gain_margin_db']:8.1f} {sm['phase_margin_deg']:8.1f}  {verdict}")
    loads = m["load_inertias_kgm2"]
    lines.append(f"margins: the worst on the identified model at the identification inertia and "
                 f"the load inertias {min(loads[1:], default=0) * 1e3:.2f}e-3..{max(loads) * 1e3:.2f}e-3"
                 f" kg m^2, sampled at {m['period_s'] * 1e3:g} ms with a {m['io_delay_cycles']}-cycle"
                 " delay; only the fibonacci set is held to them, the others are baselines")
    t = doc["tuning"]
    lines.append(f"Fibonacci: {t['evaluations']} evaluations, cost {t['cost_rad2']:.3e} rad^2; "
                 f"Ziegler-Nichols: Ku {doc['ziegler_nichols']['ku_per_s']:.1f} /s, "
                 f"Tu {doc['ziegler_nichols']['tu_s'] * 1e3:.2f} ms; heuristic: stiffness level "
                 f"{doc['heuristic']['stiffness_level']:.2f} for a "
                 f"{doc['heuristic']['velocity_bandwidth_hz']:.1f} Hz velocity loop")
    return lines


def run(args) -> int:
    from tools.model import IdentError
    from tools.ident.jobs import optimize_job
    from tools.model.document import load_model

    cfg = tune_config(args)
    try:
        plant, _ = load_model(args.model)
    except IdentError as exc:
        raise UserError(str(exc)) from None
    out = args.out or args.model.parent

    def progress(line: str) -> None:
        if not (args.quiet or args.json):
            print(f"[optimize] {line}", file=sys.stderr, flush=True)

    from tools.model.flow import tuning_trajectories

    if args.stroke is not None and not args.stroke > 0:
        raise UserError(f"--stroke weight must be > 0 (got {args.stroke})")
    trajs = tuning_trajectories(cfg.period_s, args.stroke)
    try:
        doc = optimize_job(plant, out, cfg, trajectories=trajs, progress=progress)
    except IdentError as exc:
        raise UserError(str(exc)) from None
    for w in doc["warnings"]:
        print(f"warning: {w}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(doc, indent=2))
    elif not args.quiet:
        print("\n".join(gains_lines(doc)))
        print(f"\ngains and tuning plot: {out}")
    return 0
