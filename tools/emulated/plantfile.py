"""A plant TOML file named on the command line (`emulate --plant`, `demo --plant`).

The plant's own checks (drive_emulator.plant.PlantError) name the key but not the file; every
mistake here is one line that names the file once and then what is wrong in it.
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
