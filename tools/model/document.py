"""The identified model as a document: datasheet input, the identify result, and its JSON file.

``identify_document`` turns a sweep into the identification result (fit, errors,
parameter groups, physical values); ``save_model``/``load_model`` write and read it atomically as
JSON, the hand-over from ``servotune identify`` to ``optimize`` and ``validate``. The datasheet
file (TOML, example ``tools/profiles/zhao_datasheet.toml``) says what the user knows.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from tools.logs.atomic import atomic_write_json
from tools.model import IdentError
from tools.model.pipeline import Sweep
from tools.model.simulate import PlantModel
from tools.model.tffit import Datasheet, fit_errors, fit_tf, freqresp, groups, physical_values

__all__ = ["DriveSettings", "load_datasheet", "default_datasheet", "identify_document",
           "save_model", "load_model", "MODEL_KIND"]

MODEL_KIND = "servotune.identified_model"
DEFAULT_DATASHEET = "zhao_datasheet.toml"


@dataclass(frozen=True)
class DriveSettings:
    """What the user set on the amplifier: velocity PI and command scale (Zhao et al. 2015, section 3)."""

    speed_gain_kpv: float
    speed_integral_kiv: float
    command_v_per_radps: float

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise IdentError(f"[drive] {f.name} must be a number > 0, got {v!r}")


def _parse_datasheet(data: dict, origin: str) -> tuple[Datasheet, DriveSettings]:
    unknown = set(data) - {"datasheet", "drive"}
    if unknown:
        raise IdentError(f"{origin}: unknown section(s) {', '.join(sorted(unknown))} "
                         "(expected [datasheet] and [drive])")
    ds_fields = {f.name for f in dataclasses.fields(Datasheet)}
    ds = data.get("datasheet", {})
    for k, v in ds.items():
        if k not in ds_fields:
            raise IdentError(f"{origin}: [datasheet] {k} is not a known value "
                             f"(known: {', '.join(sorted(ds_fields))})")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            raise IdentError(f"{origin}: [datasheet] {k} must be a number > 0, got {v!r}")
    drive = data.get("drive")
    if drive is None:
        raise IdentError(f"{origin}: the [drive] section (speed_gain_kpv, speed_integral_kiv, "
                         "command_v_per_radps) is required")
    dr_fields = {f.name for f in dataclasses.fields(DriveSettings)}
    for k in drive:
        if k not in dr_fields:
            raise IdentError(f"{origin}: [drive] {k} is not a known setting "
                             f"(known: {', '.join(sorted(dr_fields))})")
    missing = dr_fields - set(drive)
    if missing:
        raise IdentError(f"{origin}: [drive] needs {', '.join(sorted(missing))}")
    try:
        settings = DriveSettings(**{k: float(v) for k, v in drive.items()})
    except (TypeError, ValueError) as exc:
        raise IdentError(f"{origin}: {exc}") from None
    return Datasheet(**{k: float(v) for k, v in ds.items()}), settings


def load_datasheet(path: str | Path) -> tuple[Datasheet, DriveSettings]:
    """Read a datasheet TOML file; IdentError naming the file and the key on any problem."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise IdentError(f"{path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise IdentError(f"{path}: not valid TOML ({exc})") from None
    return _parse_datasheet(data, str(path))


def default_datasheet() -> tuple[Datasheet, DriveSettings]:
    """The packaged datasheet of the emulated zhao drive (Table 3 values, Kpv 2, Kiv 200 /s)."""
    text = resources.files("tools.profiles").joinpath(f"{DEFAULT_DATASHEET}").read_text("utf-8")
    return _parse_datasheet(tomllib.loads(text), f"tools/profiles/{DEFAULT_DATASHEET}")


def identify_document(sw: Sweep, datasheet: Datasheet, settings: DriveSettings,
                      sweep_figures: dict | None = None) -> dict:
    """Fit the sweep and derive groups and physical values: the identify result (JSON-able)."""
    if datasheet.rotor_inertia_kgm2 is None:
        raise IdentError("the datasheet must give rotor_inertia_kgm2 (J'): optimize scales load "
                         "inertias with it")
    fit = fit_tf(sw.freq_hz, sw.response, nb=1, na=3)
    hf = freqresp(fit.num, fit.den, sw.freq_hz)
    amp_err, ph_err = fit_errors(sw.response, hf)
    grp = groups(fit, settings.speed_gain_kpv, settings.speed_integral_kiv,
                 settings.command_v_per_radps)
    phys = physical_values(grp, datasheet, settings.command_v_per_radps)
    return {
        "kind": MODEL_KIND,
        "version": 1,
        "model": {"num": [float(v) for v in fit.num], "den": [float(v) for v in fit.den],
                  "input": "velocity command [rad/s]", "output": "motor velocity [rad/s]",
                  "rotor_inertia_kgm2": datasheet.rotor_inertia_kgm2},
        "fit": {"max_amp_err_db": amp_err, "max_phase_err_deg": ph_err,
                "rel_rms_error": fit.rel_rms_error, "sk_iterations": fit.sk_iterations,
                "gn_iterations": fit.gn_iterations},
        "points": [{"freq_hz": float(f), "amp_db": float(20 * np.log10(abs(h))),
                    "phase_deg": float(np.degrees(np.angle(h))),
                    "re": float(h.real), "im": float(h.imag)}
                   for f, h in zip(sw.freq_hz, sw.response)],
        "groups": {"alpha_ratio": grp.alpha_ratio, "drive_gain_per_v_s3": grp.drive_gain_per_v_s3,
                   "emf_gain_per_s2": grp.emf_gain_per_s2, "elec_pole_per_s": grp.elec_pole_per_s,
                   "drive_gain_mismatch": grp.drive_gain_mismatch},
        "physical": {"solved": {n: getattr(phys.values, n) for n in phys.solved},
                     "given": {k: v for k, v in dataclasses.asdict(datasheet).items()
                               if v is not None},
                     "unresolved": list(phys.unresolved),
                     "consistency": dict(phys.consistency)},
        "drive_settings": dataclasses.asdict(settings),
        "sweep": dict(sweep_figures or {}, frequencies=int(sw.freq_hz.size), samples=sw.samples),
    }


def save_model(path: str | Path, doc: dict) -> None:
    atomic_write_json(path, doc)


def load_model(path: str | Path) -> tuple[PlantModel, dict]:
    """The model file written by identify -> (PlantModel for the simulator, the document)."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise IdentError(f"{path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise IdentError(f"{path}: not JSON ({exc}); give the model.json that "
                         "`servotune identify` wrote") from None
    if not isinstance(doc, dict) or doc.get("kind") != MODEL_KIND:
        raise IdentError(f"{path}: not an identified model (kind {MODEL_KIND!r} expected); give "
                         "the model.json that `servotune identify` wrote")
    try:
        m = doc["model"]
        plant = PlantModel(tuple(float(v) for v in m["num"]), tuple(float(v) for v in m["den"]),
                           float(m["rotor_inertia_kgm2"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise IdentError(f"{path}: the model section is incomplete ({exc})") from None
    return plant, doc
