"""`servotune plants --n N --seed S --out DIR`: write a seeded plant family as plant files.

The family is ``tools.emulated.family.plant_family(N, S)`` (member 0: the default plant); each
file is headed by the member's name and runs as ``servotune emulate --plant FILE`` (or
``demo --plant``, ``optimum --plant``).
"""

from __future__ import annotations

from pathlib import Path

from tools.errors import UserError


def register(sub) -> None:
    p = sub.add_parser(
        "plants",
        help="write a seeded family of emulated plants (plant files) across the tuner's envelope",
        description=(
            "Write N plant files of the seeded plant family that `servotune evaluate` tunes "
            "(inertia ratio 0-3000 %, resonance none or 60-600 Hz with damping 0.005-0.1, "
            "Coulomb friction up to 8 % rated, viscous friction, noise up to 2 % rated, "
            "friction bumps up to 25 % rated, cogging). Member 0 is the default plant. Each "
            "file runs as `servotune emulate --plant FILE`."),
    )
    p.add_argument("--n", type=int, default=30, metavar="N",
                   help="number of plants (default: %(default)s)")
    p.add_argument("--seed", type=int, default=1, metavar="S",
                   help="family seed (default: %(default)s)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="folder to write the plant files into (created)")
    p.set_defaults(func=run)


def run(args) -> int:
    from tools.emulated.family import plant_family, write_family

    if args.n < 1:
        raise UserError(f"--n must be >= 1 (got {args.n})")
    if args.seed < 0:
        raise UserError(f"--seed must be >= 0 (got {args.seed})")
    if args.out.exists() and not args.out.is_dir():
        raise UserError(f"{args.out}: exists and is not a folder")
    family = plant_family(args.n, args.seed)
    try:
        paths = write_family(args.out, family, args.seed)
    except OSError as exc:
        raise UserError(f"{args.out}: cannot write the plant files ({exc.strerror})") from None
    for path, (name, _plant) in zip(paths, family):
        print(f"{path}  {name}")
    return 0
