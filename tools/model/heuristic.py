"""The heuristic tuner's position gain for the PD + FF comparison (its second baseline).

The tuner of Karakaya et al. does not tune an external PD + feed-forward controller: it picks a stiffness
level and sets the drive's own cascade from the stiffness table, where the position loop gain
follows the velocity loop gain (2/3 of it, tables/stiffness_400w.csv). Its result applies to
this comparison as the position-loop gain it would give the axis: the table level whose velocity
gain equals the identified velocity-loop bandwidth (the -3 dB frequency of omega / vel_cmd of the
identified model at the validation load), and the table's position gain at that level as Kp.
The cascade of Karakaya et al. has no velocity or acceleration feed-forward, so Kd = 0 and Kaff = 0: a
proportional position loop around the drive's velocity loop, as the heuristic tuner leaves it.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_py.tables import StiffnessTable
from tools.stiffness import default_table
from tools.model import IdentError
from tools.model.simulate import Gains, PlantModel

__all__ = ["velocity_bandwidth_hz", "heuristic_gains"]


def _response(plant: PlantModel, freq_hz: np.ndarray, load_inertia_kgm2: float) -> np.ndarray:
    rho = 1.0 + load_inertia_kgm2 / plant.rotor_inertia_kgm2
    _, a2, a1, a0 = plant.den
    s = 2j * np.pi * np.asarray(freq_hz, dtype=float)
    return np.polyval(np.asarray(plant.num), s) / (rho * s ** 3 + rho * a2 * s ** 2 + a1 * s + a0)


def velocity_bandwidth_hz(plant: PlantModel, load_inertia_kgm2: float = 0.0) -> float:
    """The first frequency where |omega / vel_cmd| falls 3 dB below its DC value [Hz]."""
    f = np.logspace(-1, 4, 5001)
    mag = np.abs(_response(plant, f, load_inertia_kgm2))
    ref = mag[0] / math.sqrt(2.0)
    below = np.nonzero(mag < ref)[0]
    if below.size == 0:
        raise IdentError("the identified velocity loop has no -3 dB point below 10 kHz")
    k = int(below[0])
    # log-linear interpolation between the two grid points around the crossing
    m0, m1 = math.log(mag[k - 1]), math.log(mag[k])
    x = (math.log(ref) - m0) / (m1 - m0)
    return float(math.exp(math.log(f[k - 1]) + x * (math.log(f[k]) - math.log(f[k - 1]))))


def heuristic_gains(plant: PlantModel, load_inertia_kgm2: float = 0.0,
                    table: StiffnessTable | None = None) -> tuple[Gains, dict]:
    """(Gains, how they were chosen): Kp from the stiffness table at the bandwidth's level."""
    table = table if table is not None else default_table()
    bw = velocity_bandwidth_hz(plant, load_inertia_kgm2)
    level = table.level_of_spd_gain(bw)
    pos_gain, spd_gain, _, _ = table.lookup(level)
    info = {"velocity_bandwidth_hz": bw, "stiffness_level": level,
            "table_spd_gain_hz": spd_gain, "table_pos_gain_per_s": pos_gain,
            "rule": "Kp = table position gain at the level whose velocity gain equals the "
                    "identified velocity-loop bandwidth; Kd = Kaff = 0 (no feed-forward in the "
                    "Karakaya et al. cascade)"}
    return Gains(pos_gain, 0.0, 0.0), info
