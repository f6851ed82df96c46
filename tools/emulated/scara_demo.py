"""`servotune demo --scenario scara`: the experiment of Kato et al. (1991) with its report.

Runs ``tools.emulated.scara_run.run_experiment`` on the SCARA plant, writes the plots in the shape
of the paper's Figs. 5-6 (motor-angle tracking error; the arm's vibration around the goal, PD
servo alone against the adaptive compensation) and ``scara.json`` into the output folder, and
checks the issue's thresholds (residual vibration -70 % p-p, tracking RMS -50 % on both joints,
the identifiable phi's within 10 %).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from drive_emulator.scara import ScaraPlant, load_scara_plant
from tools.emulated.scara_run import ExperimentConfig, run_experiment

__all__ = ["scara_document", "threshold_failures", "summary_lines", "write_plots"]

RESIDUAL_REDUCTION = 0.70
TRACKING_REDUCTION = 0.50
PHI_TOLERANCE = 0.10


def scara_document(plant: ScaraPlant, seed: int, cfg: ExperimentConfig | None = None,
                   progress=None, transport=None) -> tuple[dict, dict]:
    """(the JSON document, the recorded series) of one run."""
    t0 = time.perf_counter()
    res = run_experiment(plant, cfg, seed=seed, progress=progress, transport=transport)
    doc = {
        "scenario": "scara",
        "seed": seed,
        "joints": res["joints"],
        "phi": [{k: p[k] for k in ("name", "estimate", "true", "identifiable", "rel_std",
                                   "catalogue")} for p in res["phi"]],
        "estimator_updates": res["updates"],
        "simulated_s": res["simulated_s"],
        "seconds": time.perf_counter() - t0,
    }
    doc["reductions_pct"] = [{
        "joint": j["joint"],
        "tracking_rms": 100.0 * (1 - j["adaptive"]["tracking_rms_deg"] / j["pd"]["tracking_rms_deg"]),
        "residual_pp": 100.0 * (1 - j["adaptive"]["residual_pp_deg"] / j["pd"]["residual_pp_deg"]),
    } for j in res["joints"]]
    doc["failures"] = threshold_failures(doc)
    return doc, res["series"]


def threshold_failures(doc: dict) -> list[str]:
    out = []
    for j in doc["joints"]:
        pd, ad = j["pd"], j["adaptive"]
        if not ad["residual_pp_deg"] <= (1 - RESIDUAL_REDUCTION) * pd["residual_pp_deg"]:
            out.append(f"joint {j['joint']}: residual vibration {ad['residual_pp_deg']:.4f} deg "
                       f"p-p is not 70 % below the PD servo's {pd['residual_pp_deg']:.4f} deg")
        if not ad["tracking_rms_deg"] <= (1 - TRACKING_REDUCTION) * pd["tracking_rms_deg"]:
            out.append(f"joint {j['joint']}: tracking RMS {ad['tracking_rms_deg']:.4f} deg is "
                       f"not 50 % below the PD servo's {pd['tracking_rms_deg']:.4f} deg")
    for p in doc["phi"]:
        if p["identifiable"] and not abs(p["estimate"] / p["true"] - 1) <= PHI_TOLERANCE:
            out.append(f"phi {p['name']}: estimate {p['estimate']:.4g} not within 10 % of "
                       f"{p['true']:.4g}")
    return out


def summary_lines(doc: dict) -> list[str]:
    lines = ["SCARA with flexible joints (Kato, Fujii, Hayakawa 1991): both joints 30 -> 0 deg "
             "in 0.4 s",
             f"{'joint':>5} {'controller':>10} {'track RMS deg':>14} {'track max deg':>14} "
             f"{'resid p-p deg':>14} {'decay ms':>9}"]
    for j in doc["joints"]:
        for name in ("pd", "adaptive"):
            m = j[name]
            lines.append(f"{j['joint']:>5} {name:>10} {m['tracking_rms_deg']:>14.4f} "
                         f"{m['tracking_max_deg']:>14.4f} {m['residual_pp_deg']:>14.4f} "
                         f"{m['residual_decay_ms']:>9.0f}")
    lines.append("")
    lines.append(f"{'phi':>9} {'catalogue':>11} {'estimate':>11} {'true':>11} {'error %':>8} "
                 f"{'rel std %':>9} identifiable")
    for p in doc["phi"]:
        lines.append(f"{p['name']:>9} {p['catalogue']:>11.4g} {p['estimate']:>11.4g} "
                     f"{p['true']:>11.4g} {100 * (p['estimate'] / p['true'] - 1):>+8.2f} "
                     f"{100 * p['rel_std']:>9.2f} {'yes' if p['identifiable'] else 'no'}")
    return lines


def write_plots(series: dict, out: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for name, title in (("pd", "PD servo alone (cf. Fig. 5)"),
                        ("adaptive", "adaptive compensation (cf. Fig. 6)")):
        s = series[name]
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6))
        for j in range(2):
            ax1.plot(s["t_s"], s["error_deg"][j], label=f"joint {j + 1}")
            ax2.plot(s["t_s"], s["arm_deg"][j], label=f"joint {j + 1}")
        ax1.set_xlabel("time [s]")
        ax1.set_ylabel("motor-angle error [deg]")
        ax1.set_title(f"{title}: (a) error of motor angles")
        ax2.set_xlabel("time [s]")
        ax2.set_ylabel("arm angle - goal [deg]")
        ax2.set_title("(b) arm around the goal (arm-side scale)")
        lim = max(0.05, 1.2 * max(np.max(np.abs(np.asarray(a)[np.asarray(s["t_s"]) >= 0.4]))
                                  for a in s["arm_deg"]))
        ax2.set_ylim(-lim, lim)
        for ax in (ax1, ax2):
            ax.axvline(0.4, color="grey", lw=0.8, ls=":")
            ax.grid(True, alpha=0.3)
            ax.legend()
        fig.tight_layout()
        path = out / f"scara_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(str(path))
    return files


def _counts(plant: ScaraPlant):
    kc = tuple(j.encoder_counts_per_rev * j.gear_ratio / (2 * math.pi) for j in plant.joints)
    ka = tuple(j.arm_encoder_counts_per_rev / (2 * math.pi) for j in plant.joints)
    return kc, ka


def run_over_bus(plant: ScaraPlant, seed: int, cfg, progress, bus, lockstep: bool,
                 desc: str) -> tuple[dict, dict]:
    """The experiment through the multi-axis master on ``bus`` (the machine's nodes answer
    there: an emulator in this process or another)."""
    from tools.master.multi import MultiCspMaster, ScaraBusTransport

    master = MultiCspMaster(bus, plant.node_ids, cfg.period_s if cfg else 0.002,
                            lockstep=lockstep, interface_desc=desc)
    try:
        master.setup()
        kc, ka = _counts(plant)
        transport = ScaraBusTransport(master, kc, ka)
        doc, series = scara_document(plant, seed, cfg, progress=progress, transport=transport)
        doc["bus"] = {"interface": desc, "timing": "lockstep" if lockstep else "periodic",
                      **master.stats.as_dict()}
    finally:
        master.close()
    return doc, series


def run_demo(plant_path: Path | None, seed: int, out: Path, cfg: ExperimentConfig | None = None,
             progress=None, bus_mode: str = "none", interface: str | None = None,
             channel: str | None = None, node_id: int | None = None,
             lockstep: bool = True) -> dict:
    """``bus_mode``: "none" (the machine in this process, no bus), "virtual" (the machine
    emulator on a python-can virtual bus in this process, the master in lockstep), "external"
    (an emulator in another process on ``interface``:``channel``, nodes from ``node_id``)."""
    plant = load_scara_plant(plant_path)
    cfg = cfg or ExperimentConfig()
    if bus_mode == "none":
        doc, series = scara_document(plant, seed, cfg, progress=progress)
    elif bus_mode == "virtual":
        import uuid

        import can

        from drive_emulator.machine import MachineEmulator

        ch = f"servotune-scara-{uuid.uuid4().hex[:8]}"
        drive_bus = can.Bus(interface="virtual", channel=ch)
        master_bus = can.Bus(interface="virtual", channel=ch)
        emulator = MachineEmulator(drive_bus, plant).start()
        try:
            doc, series = run_over_bus(plant, seed, cfg, progress, master_bus, True,
                                       f"virtual:{ch}")
        finally:
            emulator.stop()
            master_bus.shutdown()
            drive_bus.shutdown()
    else:
        import dataclasses

        import can

        if node_id is not None:
            plant = dataclasses.replace(plant, joints=tuple(
                dataclasses.replace(j, node_id=node_id + k) for k, j in enumerate(plant.joints)))
        bus = can.Bus(interface=interface, channel=channel)
        try:
            doc, series = run_over_bus(plant, seed, cfg, progress, bus, lockstep,
                                       f"{interface}:{channel}")
        finally:
            bus.shutdown()
    out.mkdir(parents=True, exist_ok=True)
    doc["files"] = write_plots(series, out)
    path = out / "scara.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2), encoding="utf-8")
    tmp.replace(path)
    doc["files"].append(str(path))
    return doc
