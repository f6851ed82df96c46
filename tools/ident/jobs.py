"""The identification jobs on a real or emulated drive: identify over CANopen, optimize on the model.

Each job writes its files into an output folder atomically and returns its document:

identify   sweep with the drive's generator and trace -> model.json, bode.png
optimize   Fibonacci tuning + Ziegler-Nichols + heuristic on model.json -> gains.json,
           tuning_rounds.png
validate   the gain sets on the drive over CANopen at the SYNC period (tools.master.cyclic): step
           response and tracking cost -> comparison.json, step_responses.png; the sets that did
           not settle are listed in it (``unsettled``), and the commands fail on them

The drive is left as found: the generator is stopped and the power stage switched off after the
sweep, also when the sweep fails or is interrupted.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from protocol.errors import ProtocolError
from protocol.od import DataType
from protocol.vendor import GENERATOR_INDEX, GeneratorSub
from tools.logs.atomic import atomic_write_json
from tools.model import IdentError
from tools.model.document import DriveSettings, identify_document, save_model
from tools.model.optimize import TuneConfig
from tools.model.pipeline import SweepConfig
from tools.model.simulate import PlantModel
from tools.ident.sweep_canopen import prepare_drive, sweep_over_canopen
from tools.model.tffit import Datasheet, TfFit
from tools.links.base import LinkError

__all__ = ["identify_job", "optimize_job", "validate_job"]

Progress = Callable[[str], None]


def _stop_drive(link) -> None:
    for action in (lambda: link.write_object(GENERATOR_INDEX, GeneratorSub.CONTROL, 0,
                                             DataType.UNSIGNED8),
                   lambda: link.write_object(0x60FF, 0, 0, DataType.INTEGER32),
                   link.disable):
        try:
            action()
        except (LinkError, ProtocolError, OSError):
            pass                  # the drive is gone or refuses: nothing more to do from here


def identify_job(link, out_dir: Path, cfg: SweepConfig, datasheet: Datasheet,
                 settings: DriveSettings, *, trace_rate_hz: int | None = None,
                 progress: Progress = lambda line: None) -> dict:
    """Sweep the drive behind ``link`` (connected), fit, write model.json and bode.png."""
    from tools.model import plots

    out_dir.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    try:
        prepare_drive(link)
        progress(f"{link.description} in OPERATION ENABLED, velocity mode: sweeping "
                 f"{cfg.f_min_hz:g}-{cfg.f_max_hz:g} Hz, {cfg.count} frequencies, "
                 f"{cfg.amplitude_radps:g} rad/s")
        sw, figures = sweep_over_canopen(link, cfg, trace_rate_hz, progress)
    finally:
        _stop_drive(link)
    doc = identify_document(sw, datasheet, settings, figures)
    doc["drive"] = {"description": link.description}
    doc["wall_s"] = time.perf_counter() - wall0
    save_model(out_dir / "model.json", doc)
    fit = TfFit(tuple(doc["model"]["num"]), tuple(doc["model"]["den"]),
                doc["fit"]["sk_iterations"], doc["fit"]["gn_iterations"],
                doc["fit"]["rel_rms_error"])
    plots.bode(out_dir / "bode.png", sw.freq_hz, sw.response, fit)
    doc["files"] = [str(out_dir / "model.json"), str(out_dir / "bode.png")]
    return doc


def optimize_job(plant: PlantModel, out_dir: Path, cfg: TuneConfig = TuneConfig(),
                 trajectories=None, progress: Progress = lambda line: None) -> dict:
    """Tune on the identified model; write gains.json and tuning_rounds.png."""
    from tools.model import plots
    from tools.model.flow import optimize_document

    out_dir.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    progress("Fibonacci search of Kp, then Kd, then Kaff on the identified model")
    try:
        doc, tuned = optimize_document(plant, cfg, trajectories)
    except (ValueError, ArithmeticError) as exc:
        raise IdentError(f"the tuning failed on this model ({exc})") from None
    doc["kind"] = "servotune.gains"
    doc["wall_s"] = time.perf_counter() - wall0
    atomic_write_json(out_dir / "gains.json", doc)
    plots.tuning_rounds(out_dir / "tuning_rounds.png", tuned)
    doc["files"] = [str(out_dir / "gains.json"), str(out_dir / "tuning_rounds.png")]
    progress(f"{tuned.evaluations} cost evaluations, cost {tuned.cost_rad2:.3e} rad^2")
    return doc


def validate_job(bus, node_id: int, out_dir: Path, gain_sets: dict, *, interface_desc: str,
                 lockstep: bool, trajectories=None, step_rad: float = 0.1,
                 settle_s: float = 0.3, period_s: float = 0.001,
                 progress: Progress = lambda line: None) -> dict:
    """Run every gain set on the drive (CSV over PDOs at the SYNC period) and compare them."""
    from tools.master.cyclic import CyclicCsvRuntime
    from tools.model.flow import reduction_vs_zn
    from tools.model.pipeline import default_trajectories
    from tools.ident.validate import unsettled, validate_over_canopen

    out_dir.mkdir(parents=True, exist_ok=True)
    trajs = trajectories if trajectories is not None else default_trajectories(period_s)
    wall0 = time.perf_counter()
    progress(f"validating {', '.join(gain_sets)} on node {node_id} over CANopen: CSV, "
             f"{period_s * 1e3:g} ms SYNC, step {step_rad:g} rad and {len(trajs)} moves each")
    with CyclicCsvRuntime(bus, node_id, period_s, lockstep=lockstep,
                          interface_desc=interface_desc) as rt:
        comparison = validate_over_canopen(rt, gain_sets, trajs, step_rad, settle_s,
                                           plot_path=out_dir / "step_responses.png")
        stats = rt.stats
    for c in comparison:
        progress(f"{c['name']}: settling {c['settling_ms']:.1f} ms, overshoot "
                 f"{c['overshoot_pct']:.1f} %, tracking MSE {c['tracking_mse']:.3e} rad^2")
    doc = {"kind": "servotune.validation", "comparison": comparison,
           "unsettled": unsettled(comparison),
           "reduction_vs_zn_pct": reduction_vs_zn(comparison),
           "step_rad": step_rad, "settle_s": settle_s, "period_s": period_s,
           "trajectories": [t.name for t in trajs],
           "last_run_cycles": {"cycles": stats.cycles, "tpdo_missing": stats.tpdo_missing,
                               "late_cycles": stats.late_cycles,
                               "compute_max_ms": stats.compute_max_s * 1e3,
                               "wall_s": stats.wall_s},
           "wall_s": time.perf_counter() - wall0,
           "files": [str(out_dir / "comparison.json"), str(out_dir / "step_responses.png")]}
    atomic_write_json(out_dir / "comparison.json", doc)
    return doc
