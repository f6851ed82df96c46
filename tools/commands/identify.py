"""`servotune identify`: sine-sweep identification of a drive's velocity loop over CANopen."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from tools.commands.busargs import add_bus_arguments, describe, open_bus
from tools.errors import JobError, UserError


def add_sweep_arguments(p) -> None:
    g = p.add_argument_group("sweep (the drive's signal generator and trace)")
    g.add_argument("--f-min", type=float, default=1.0, help="lowest frequency [Hz] (default: 1)")
    g.add_argument("--f-max", type=float, default=50.0,
                   help="highest frequency [Hz], below the trace's Nyquist limit (default: 50)")
    g.add_argument("--count", type=int, default=20,
                   help="frequencies, log-spaced (default: %(default)s)")
    g.add_argument("--amplitude", type=float, default=5.0,
                   help="sine amplitude of the velocity command [rad/s at the motor] "
                        "(default: %(default)s)")
    g.add_argument("--record", type=float, default=0.5,
                   help="recorded time per frequency [s], whole periods, at least 2 "
                        "(default: %(default)s)")
    g.add_argument("--trace-rate", type=int, default=None,
                   help="trace sample rate [Hz]; must divide the drive's servo rate "
                        "(default: the drive's setting, 2000 on the emulated drive)")
    g.add_argument("--datasheet", type=Path,
                   help="TOML with the values you know ([datasheet]) and the velocity PI you set "
                        "([drive]); default: the emulated zhao drive's "
                        "(tools/profiles/zhao_datasheet.toml)")


def sweep_config(args):
    from tools.model.pipeline import SweepConfig

    if not 0 < args.f_min < args.f_max:
        raise UserError(f"need 0 < --f-min < --f-max (got {args.f_min}, {args.f_max})")
    if args.count < 2:
        raise UserError(f"--count must be at least 2 (got {args.count})")
    if not args.amplitude > 0:
        raise UserError(f"--amplitude must be > 0 rad/s (got {args.amplitude})")
    if not args.record > 0:
        raise UserError(f"--record must be > 0 s (got {args.record})")
    return SweepConfig(f_min_hz=args.f_min, f_max_hz=args.f_max, count=args.count,
                       amplitude_radps=args.amplitude, record_s=args.record)


def datasheet_from_args(args):
    from tools.model import IdentError
    from tools.model.document import default_datasheet, load_datasheet

    try:
        return load_datasheet(args.datasheet) if args.datasheet else default_datasheet()
    except IdentError as exc:
        raise UserError(str(exc)) from None


def register(sub) -> None:
    p = sub.add_parser(
        "identify",
        help="identify the drive's velocity loop by a sine sweep (Zhao et al. 2015)",
        description=(
            "Sweep the drive's velocity loop with its own signal generator (1-50 Hz, log-spaced), "
            "upload each trace (commanded and actual velocity) over SDO block upload, estimate "
            "amplitude and phase by least squares (Zhao et al. 2015, eqs. 12-15), fit the transfer "
            "function omega/command = (b1 s + b0)/(s^3 + a2 s^2 + a1 s + a0) and solve the "
            "physical parameters the datasheet leaves open. Writes model.json (input of "
            "`servotune optimize`) and bode.png. The drive must be free to move; it is switched "
            "off at the end."))
    add_bus_arguments(p)
    p.add_argument("--lockstep", action="store_true",
                   help="the drive runs in lockstep with SYNC (emulator --timing sync)")
    add_sweep_arguments(p)
    p.add_argument("--out", type=Path, help="output folder (default: servotune_out/identify-<timestamp>)")
    p.add_argument("--json", action="store_true", help="print the model document as JSON")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    p.set_defaults(func=run, defer_interrupt=True)


GROUP_MEANING = {
    "alpha_ratio": "alpha_T / c          (a0 / b0)",
    "drive_gain_per_v_s3": "Kpi K_T / (J' L)     (b0 / (c Kiv)) [rad/(V s^3)]",
    "emf_gain_per_s2": "K_E K_T / (J' L)     (a1 - alpha_ratio b1) [1/s^2]",
    "elec_pole_per_s": "(R + Kpi Kii) / L    (a2) [1/s]",
    "drive_gain_mismatch": "b1- vs b0-based drive_gain, relative (model check)",
}


def summary_lines(doc: dict) -> list[str]:
    m, f = doc["model"], doc["fit"]
    num = " ".join(f"{v:.4g}" for v in m["num"])
    den = " ".join(f"{v:.4g}" for v in m["den"])
    lines = [
        "identified velocity loop  omega / command = num(s) / den(s), highest power first",
        f"  num: [{num}]",
        f"  den: [{den}]",
        f"  fit: worst amplitude error {f['max_amp_err_db']:.3f} dB, worst phase error "
        f"{f['max_phase_err_deg']:.2f} deg over {doc['sweep']['frequencies']} frequencies "
        "(Zhao et al. 2015: < 0.5 dB, < 6 deg)",
        "  parameter groups:",
    ]
    for k, v in doc["groups"].items():
        lines.append(f"    {k:<24} {v:<12.5g} {GROUP_MEANING.get(k, '')}")
    solved = doc["physical"]["solved"]
    if solved:
        lines.append("  solved from the groups and the datasheet:")
        for k, v in solved.items():
            lines.append(f"    {k:<28} {v:.5g}")
    if doc["physical"]["unresolved"]:
        lines.append("  not identifiable with this datasheet: "
                     + ", ".join(doc["physical"]["unresolved"]))
    sw = doc["sweep"]
    if "wall_s" in sw:
        lines.append(f"  sweep: {sw['samples']} samples at {sw['trace_rate_hz']} Hz, "
                     f"{sw['simulated_s']:.1f} s of drive time, {sw['wall_s']:.1f} s wall")
    return lines


def run(args) -> int:
    from protocol.errors import ProtocolError
    from tools.model import IdentError
    from tools.ident.jobs import identify_job
    from tools.links.base import LinkError
    from tools.links.canopen import CanopenLink
    from tools.profiles.profile import DriveProfile
    from tools.session.runner import default_out_dir

    cfg = sweep_config(args)
    datasheet, settings = datasheet_from_args(args)
    out = args.out or default_out_dir("identify")

    def progress(line: str) -> None:
        if not (args.quiet or args.json):
            print(f"[identify] {line}", file=sys.stderr, flush=True)

    bus = open_bus(args, receive_own_messages=True)
    link = CanopenLink(bus, args.node_id, DriveProfile.default(), interface_desc=describe(args),
                       lockstep=args.lockstep)
    try:
        link.connect()
        doc = identify_job(link, out, cfg, datasheet, settings, trace_rate_hz=args.trace_rate,
                           progress=progress)
    except IdentError as exc:
        raise UserError(str(exc)) from None
    except (LinkError, ProtocolError) as exc:
        raise JobError(str(exc)) from None
    finally:
        link.close()
        bus.shutdown()
    if args.json:
        print(json.dumps(doc, indent=2))
    elif not args.quiet:
        print("\n".join(summary_lines(doc)))
        print(f"\nmodel and Bode plot: {out}")
    return 0
