"""Which axis runs a plant: the plant file's ``[model] kind`` names the axis class.

``"cascade"``: :class:`drive_emulator.axis.ServoAxis` (the 400 W cascade on the two-mass plant);
``"zhao"``: :class:`drive_emulator.zhao_axis.ZhaoAxis` (the velocity-mode drive of Zhao et al.
2015, section 3). Both offer the interface of :class:`drive_emulator.axis.AxisBase`, so the
CANopen device runs either without knowing which.
"""

from __future__ import annotations

from drive_emulator.axis import AxisBase, ServoAxis
from drive_emulator.params import DriveParams
from drive_emulator.plant import Plant
from drive_emulator.zhao_axis import ZhaoAxis

__all__ = ["AXIS_KINDS", "make_axis"]

AXIS_KINDS: dict[str, type[AxisBase]] = {"cascade": ServoAxis, "zhao": ZhaoAxis}


def make_axis(plant: Plant, params: DriveParams, seed: int | None,
              log_capacity: int) -> AxisBase:
    """The axis of ``plant``'s kind with ``params``, the noise ``seed`` and a log of
    ``log_capacity`` records."""
    return AXIS_KINDS[plant.model.kind](plant, params, seed=seed, log_capacity=log_capacity)
