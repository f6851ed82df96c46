"""The load inertia on the Delta robot's motor shafts (eq. 19) over the workspace's mid-plane and
along the Extended Adept Cycles of Table 4: the figure like Zhao et al.'s Fig. 8, and its figures.

    python -m tools.emulated.delta_inertia --out docs/img/delta_inertia.png [--json]

Left: I_L(1, 1) of motor 1 over the mid-plane disc (radius a_R = 350 mm, z = the pick depth),
with the two paths drawn on it. Right: I_L(i, i) of the three motors against time along each
cycle, beside the rotor inertia J' of Table 3. Prints one line per cycle and motor (min, max,
mean in 1e-4 kg m^2), or one JSON document with ``--json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from drive_emulator.delta import DeltaRobot
from tools.model.adept import PICK_DEPTH_M, WORKSPACE_RADIUS_M, AdeptCycle, table4_cycles

__all__ = ["cycle_inertia", "mid_plane_inertia", "write_figure", "main"]

ROTOR_INERTIA_KGM2 = 10e-4          # J' of Table 3 (the Panasonic MDME202S1H)
E4 = 1e4                            # kg m^2 -> 1e-4 kg m^2, the paper's unit


def cycle_inertia(robot: DeltaRobot, cycle: AdeptCycle) -> np.ndarray:
    """I_L(i, i) along the cycle [kg m^2], shape (n, 3)."""
    return robot.motor_load_inertia(cycle.position_m)


def mid_plane_inertia(robot: DeltaRobot, radius_m: float = WORKSPACE_RADIUS_M,
                      depth_m: float = PICK_DEPTH_M, points: int = 121):
    """Motor 1's I_L(1, 1) on a grid over the disc of ``radius_m`` at ``depth_m``: (x, y, I) with
    NaN outside the disc."""
    x = np.linspace(-radius_m, radius_m, points)
    xx, yy = np.meshgrid(x, x)
    inside = np.hypot(xx, yy) <= radius_m * (1 + 1e-12)
    inertia = np.full(xx.shape, np.nan)
    pts = np.stack([xx[inside], yy[inside], np.full(int(inside.sum()), depth_m)], axis=1)
    inertia[inside] = robot.motor_load_inertia(pts)[:, 0]
    return xx, yy, inertia


def summary(robot: DeltaRobot, cycles: list[AdeptCycle]) -> dict:
    out = {"rotor_inertia_kgm2": ROTOR_INERTIA_KGM2,
           "pose_independent_kgm2": robot.link_inertia_kgm2 / robot.inertia.reduction ** 2,
           "cycles": []}
    for c in cycles:
        il = cycle_inertia(robot, c)
        out["cycles"].append({"name": c.name, "weight": c.weight, "motors": [
            {"motor": i + 1, "min_kgm2": float(il[:, i].min()), "max_kgm2": float(il[:, i].max()),
             "mean_kgm2": float(il[:, i].mean())} for i in range(3)]})
    return out


def write_figure(path: Path, robot: DeltaRobot, cycles: list[AdeptCycle], grid: int = 121) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tools.logs.atomic import atomic_output

    xx, yy, inertia = mid_plane_inertia(robot, points=grid)
    fig = plt.figure(figsize=(12, 5.5))
    ax = fig.add_subplot(1, 2, 1)
    cs = ax.contourf(xx * 1e3, yy * 1e3, inertia * E4, levels=20, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="I_L(1,1) of motor 1 [1e-4 kg m^2]")
    for c, style in zip(cycles, ("w-", "r-")):
        ax.plot(c.position_m[:, 0] * 1e3, c.position_m[:, 1] * 1e3, style, lw=2.5,
                label=f"{c.name} (z {PICK_DEPTH_M * 1e3:.0f} to {PICK_DEPTH_M * 1e3 + 25:.0f} mm)")
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title(f"mid-plane z = {PICK_DEPTH_M * 1e3:.0f} mm, radius a_R = "
                 f"{WORKSPACE_RADIUS_M * 1e3:.0f} mm")
    ax.legend(loc="lower right", fontsize=8)
    for k, c in enumerate(cycles):
        axc = fig.add_subplot(len(cycles), 2, 2 * k + 2)
        il = cycle_inertia(robot, c)
        for i in range(3):
            axc.plot(c.t_s * 1e3, il[:, i] * E4, label=f"motor {i + 1}")
        axc.axhline(ROTOR_INERTIA_KGM2 * E4, color="k", ls="--", lw=1, label="rotor J' (Table 3)")
        axc.set_ylabel("I_L(i,i) [1e-4 kg m^2]")
        axc.set_title(f"{c.name}, weight {c.weight:g}", fontsize=10)
        axc.grid(True)
        if k == len(cycles) - 1:
            axc.set_xlabel("time [ms]")
            axc.legend(fontsize=8, ncol=2)
    fig.suptitle("Load inertia on the motor shafts of the Delta robot (eq. 19), like Zhao et al. Fig. 8")
    fig.tight_layout()
    with atomic_output(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.emulated.delta_inertia",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None,
                        help="PNG file to write (left out: no figure, figures only)")
    parser.add_argument("--json", action="store_true", help="one JSON document on stdout")
    parser.add_argument("--grid", type=int, default=121,
                        help="points per side of the mid-plane map (default 121, at least 11)")
    args = parser.parse_args(argv)
    if args.grid < 11:
        print("error: --grid must be at least 11 points", file=sys.stderr)
        return 2
    robot = DeltaRobot()
    cycles = table4_cycles()
    data = summary(robot, cycles)
    if args.out is not None:
        if not args.out.parent.is_dir():
            print(f"error: the folder {args.out.parent} does not exist", file=sys.stderr)
            return 2
        write_figure(args.out, robot, cycles, args.grid)
        data["figure"] = str(args.out)
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    print(f"pose-independent part I_A / j^2: {data['pose_independent_kgm2'] * E4:.2f} e-4 kg m^2; "
          f"rotor J' {ROTOR_INERTIA_KGM2 * E4:.2f} e-4 kg m^2")
    for c in data["cycles"]:
        for m in c["motors"]:
            print(f"{c['name']:12s} motor {m['motor']}: I_L min {m['min_kgm2'] * E4:6.2f}  max "
                  f"{m['max_kgm2'] * E4:6.2f}  mean {m['mean_kgm2'] * E4:6.2f}  [1e-4 kg m^2]")
    if args.out is not None:
        print(f"figure: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
