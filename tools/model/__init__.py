"""Model-based tuning numerics: no bus, no drive.

Modules: ``sinefit`` (one frequency point from a sine response), ``tffit`` (an invfreqs-like
transfer-function fit and the identifiable parameter groups), ``fibonacci`` (Fibonacci search),
``simulate`` (the identified model under the PD + feed-forward controller along trajectories, the
tracking cost), ``zn`` (Ziegler-Nichols baseline), ``optimize`` (Kp, then Kd, then Kaff),
``heuristic`` (the stiffness-table set), ``flow`` (the tuning flow on a model), ``document`` (the
identified model as a file), ``pipeline`` (sweep settings and trajectories) and ``plots``.
The bus work (sweep and validation over CANopen) is in ``tools.ident``.
"""

from tools.errors import ToolsError


class IdentError(ToolsError):
    """Root of the identification/tuning exceptions; the message says what to change."""
