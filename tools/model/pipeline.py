"""Sweep settings, the sweep result and the default tuning trajectories (Zhao et al. 2015).

Shared by the identification over the bus (``tools.ident``) and the offline flow on an
in-process drive model (``tools.emulated.offline``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tools.model.simulate import Trajectory, move_345

__all__ = ["SweepConfig", "Sweep", "default_trajectories"]


@dataclass(frozen=True)
class SweepConfig:
    f_min_hz: float = 1.0
    f_max_hz: float = 50.0
    count: int = 20
    amplitude_radps: float = 5.0
    settle_periods: float = 3.0
    min_settle_s: float = 0.1
    record_s: float = 0.5          # at least this long, whole periods, at least 2 periods


@dataclass(frozen=True)
class Sweep:
    freq_hz: np.ndarray
    response: np.ndarray           # complex omega / vel_cmd
    samples: int
    simulated_s: float


def default_trajectories(period_s: float = 0.001) -> list[Trajectory]:
    """Two representative joint moves with equal weights (Zhao et al. Table 4: 0 and 30 degrees).

    The load inertia on the motor shaft varies along each move between 1.2e-3 and 2.0e-3 kg m^2,
    the order of magnitude eq. 19 gives with Table 2 (I_A / j^2 with j = 14 is about 1.2e-3 kg m^2,
    the travelling plate adds up to about 0.8e-3); the Delta kinematics come with a later issue.
    """
    return [
        move_345("adept_0deg", 1.0, 0.15, period_s, load_inertia_kgm2=(1.2e-3, 2.0e-3), weight=0.5),
        move_345("adept_30deg", 0.5, 0.10, period_s, load_inertia_kgm2=(1.2e-3, 1.8e-3), weight=0.5),
    ]
