"""`servotune validate`: compare PD + feed-forward gain sets on the drive over CANopen."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from tools.commands.busargs import add_bus_arguments, describe, open_bus
from tools.errors import JobError, UserError


def add_validation_arguments(p) -> None:
    g = p.add_argument_group("validation (the drive in CSV, the PD + FF block at the SYNC period)")
    g.add_argument("--step", type=float, default=0.1,
                   help="position step for settling time and overshoot [rad at the motor] "
                        "(default: %(default)s)")
    g.add_argument("--settle", type=float, default=0.3,
                   help="time the step is held and measured [s] (default: %(default)s)")


def register(sub) -> None:
    p = sub.add_parser(
        "validate",
        help="measure PD + feed-forward gain sets on the drive over CANopen (Zhao et al. 2015)",
        description=(
            "Drive the axis in cyclic synchronous velocity mode (CSV) from the PD + acceleration "
            "feed-forward block at the SYNC period: position feedback by TPDO4 (0x6063), velocity "
            "command by RPDO3 (0x60FF). For each gain set of gains.json (from `servotune "
            "optimize`: fibonacci, ziegler_nichols, heuristic) measure the step response (2 % "
            "settling time, overshoot) and the tracking error along the tuning moves (Zhao et al. 2015, "
            "eq. 18; the same moves as the tuning, the 10,000 mm stroke too if it was tuned with it). Prints the comparison table (Zhao et al. 2015, section 5.3), writes comparison.json "
            "and step_responses.png (like its Fig. 12). A set that does not settle within --settle "
            "after the step fails the command (exit 1, one line naming it). The axis moves: give "
            "it room (each set moves it by about 1.6 rad)."))
    add_bus_arguments(p)
    p.add_argument("--lockstep", action="store_true",
                   help="the drive runs in lockstep with SYNC (emulator --timing sync); otherwise "
                        "SYNC goes out on the wall clock")
    p.add_argument("--gains", type=Path, required=True, help="gains.json from servotune optimize")
    p.add_argument("--sets", default="fibonacci,ziegler_nichols,heuristic",
                   help="comma-separated names of the sets to run (default: %(default)s)")
    p.add_argument("--period-ms", type=float, default=None,
                   help="SYNC period [ms] (default: the period the gains were tuned for, 1 ms "
                        "by default)")
    add_validation_arguments(p)
    p.add_argument("--out", type=Path, help="output folder (default: the gains file's folder)")
    p.add_argument("--json", action="store_true", help="print the comparison document as JSON")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    p.set_defaults(func=run, defer_interrupt=True)


def load_gain_sets(path: Path, names: str) -> tuple[dict, dict]:
    from tools.model.flow import gains_from_document

    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UserError(f"{path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: not JSON ({exc}); give the gains.json that "
                        "`servotune optimize` wrote") from None
    if not isinstance(doc, dict) or doc.get("kind") != "servotune.gains":
        raise UserError(f"{path}: not a gains file; give the gains.json that "
                        "`servotune optimize` wrote")
    try:
        sets = gains_from_document(doc)
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{path}: the sets section is incomplete ({exc})") from None
    wanted = [n.strip() for n in names.split(",") if n.strip()]
    missing = [n for n in wanted if n not in sets]
    if missing or not wanted:
        raise UserError(f"--sets {names!r}: {path} has the sets {', '.join(sets)}")
    return {n: sets[n] for n in wanted}, doc


def run(args) -> int:
    from protocol.errors import ProtocolError
    from tools.master.cyclic import CyclicError
    from tools.model import IdentError
    from tools.model.flow import comparison_rows, reduction_text
    from tools.ident.jobs import validate_job
    from tools.ident.validate import unsettled_message
    from tools.links.base import LinkError

    from tools.model.flow import trajectories_from_document

    sets, gains_doc = load_gain_sets(args.gains, args.sets)
    if args.period_ms is not None and not 0.1 <= args.period_ms <= 100:
        raise UserError(f"--period-ms must be within 0.1..100 ms (got {args.period_ms})")
    try:
        trajs = trajectories_from_document(
            gains_doc, args.period_ms / 1e3 if args.period_ms is not None else None)
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{args.gains}: the tuning section is incomplete ({exc})") from None
    period_s = trajs[0].period_s
    if not (args.step > 0 and args.settle > 0):
        raise UserError("--step and --settle must be > 0")
    out = args.out or args.gains.parent

    def progress(line: str) -> None:
        if not (args.quiet or args.json):
            print(f"[validate] {line}", file=sys.stderr, flush=True)

    bus = open_bus(args)
    try:
        doc = validate_job(bus, args.node_id, out, sets, interface_desc=describe(args),
                           lockstep=args.lockstep, trajectories=trajs, step_rad=args.step,
                           settle_s=args.settle, period_s=period_s, progress=progress)
    except IdentError as exc:
        raise UserError(str(exc)) from None
    except (CyclicError, LinkError, ProtocolError) as exc:
        raise JobError(str(exc)) from None
    finally:
        bus.shutdown()
    failure = unsettled_message(doc["comparison"], args.step, args.settle)
    if args.json:
        print(json.dumps(doc, indent=2))
    elif not args.quiet:
        print("\n".join(comparison_rows(doc["comparison"])))
        if doc["reduction_vs_zn_pct"] and failure is None:
            print(reduction_text(doc["reduction_vs_zn_pct"]) + " (Zhao et al. 2015: >= 50 % on tracking)")
        print(f"\ncomparison and step plot: {out}")
    if failure is not None:
        raise JobError(failure)
    return 0
