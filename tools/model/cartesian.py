"""The Cartesian tracking cost of Zhao, Wang, Mei (2015), eqs. 17-18, for a Delta robot.

For each sample j of a trajectory, the actual plate position A_j is the forward kinematics of the
actual link angles, and e_j = |A_j - A'_j| its distance from the theoretical point A'_j (eq. 17).
Over m trajectories with weights w_i (Table 4: 0 and 30 deg, 0.5 each), eq. 18:

    E = sum_i w_i (1 / n_i) sum_j e_ij^2          [mm^2]

The weights are used as given (Table 4's sum to 1), not normalised. Motor encoder angles are
link angles times the reduction ratio: divide them by j before calling (``motor_to_link``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from numerics.delta import DeltaGeometry, KinematicsError, forward_kinematics
from tools.model import IdentError
from tools.model.adept import AdeptCycle

__all__ = ["cartesian_errors_mm", "cartesian_mse_mm2", "weighted_cartesian_cost_mm2",
           "motor_to_link"]


def motor_to_link(motor_angle_rad: np.ndarray, reduction: float) -> np.ndarray:
    """Motor shaft angles [rad] -> proximal link angles [rad] through the reducer j."""
    if not (math.isfinite(reduction) and reduction > 0):
        raise IdentError(f"the reduction ratio must be finite and > 0, got {reduction!r}")
    return np.asarray(motor_angle_rad, dtype=float) / reduction


def cartesian_errors_mm(geometry: DeltaGeometry, cycle: AdeptCycle,
                        actual_link_angle_rad: np.ndarray) -> np.ndarray:
    """e_j of eq. 17 [mm], one per sample, for the actual link angles (n, 3) [rad]."""
    actual = np.asarray(actual_link_angle_rad, dtype=float)
    if actual.shape != cycle.link_angle_rad.shape:
        raise IdentError(f"{cycle.name}: actual angles of shape {actual.shape}, the trajectory has "
                         f"{cycle.link_angle_rad.shape}")
    if not np.all(np.isfinite(actual)):
        raise IdentError(f"{cycle.name}: the actual angles must be finite (a diverged simulation?)")
    try:
        plate = forward_kinematics(geometry, actual)
    except KinematicsError as exc:
        raise IdentError(f"{cycle.name}: {exc}") from exc
    return 1e3 * np.linalg.norm(plate - cycle.position_m, axis=-1)


def cartesian_mse_mm2(geometry: DeltaGeometry, cycle: AdeptCycle,
                      actual_link_angle_rad: np.ndarray) -> float:
    """(1 / n) sum_j e_j^2 [mm^2] along one trajectory."""
    e = cartesian_errors_mm(geometry, cycle, actual_link_angle_rad)
    return float(np.mean(e * e))


def weighted_cartesian_cost_mm2(geometry: DeltaGeometry, cycles: Sequence[AdeptCycle],
                                actual_link_angles_rad: Sequence[np.ndarray]) -> float:
    """E of eq. 18 [mm^2]: sum_i w_i MSE_i over the trajectories and their actual angles."""
    if len(cycles) != len(actual_link_angles_rad) or not cycles:
        raise IdentError(f"eq. 18 needs one actual-angle array per trajectory: {len(cycles)} "
                         f"trajectories, {len(actual_link_angles_rad)} arrays")
    return float(sum(c.weight * cartesian_mse_mm2(geometry, c, a)
                     for c, a in zip(cycles, actual_link_angles_rad)))
