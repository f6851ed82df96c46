"""A plant TOML file named on the command line (`emulate --plant`, `demo --plant`), and the
noise seed a command runs it with.

The plant's own checks (drive_emulator.plant.PlantError) name the key but not the file; every
mistake here is one line that names the file once and then what is wrong in it.

The seed: a plant file's ``[disturbance] seed`` is the plant's own (the built-in plants have
one too); ``--seed`` overrides it. ``plant_seed`` says which was used and where it came from,
so the report can say it.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

from tools.errors import UserError

if TYPE_CHECKING:          # annotations only; imported where used
    from drive_emulator.plant import Plant


def load_plant(path: Path) -> Plant:
    """The plant of the TOML file ``path``; UserError naming the file for any mistake."""
    from drive_emulator.plant import Plant, PlantError

    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"{path}: no such plant file") from None
    except UnicodeDecodeError:
        raise UserError(f"{path}: not a text file (UTF-8 TOML expected)") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read the plant file ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML ({exc})") from None
    try:
        return Plant.from_dict(data)
    except PlantError as exc:
        raise UserError(f"{path}: {exc}") from None


#: where a run's noise seed came from (reports and JSON say it)
SEED_FROM_PLANT = "plant file"
SEED_FROM_OPTION = "--seed"


def plant_seed(plant: Plant, option: int | None) -> tuple[int, str]:
    """(seed, source): ``option`` (a --seed given on the command line) if not None, else the
    plant's ``[disturbance] seed``."""
    if option is not None:
        return int(option), SEED_FROM_OPTION
    return int(plant.disturbance.seed), SEED_FROM_PLANT
