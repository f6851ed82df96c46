"""Servo identification and model-based PD + acceleration feed-forward tuning (seed 000, issue 7).

Modules: ``sinefit`` (eqs. 12-15), ``tffit`` (invfreqs-like transfer-function fit and the
identifiable parameter groups), ``fibonacci`` (Fibonacci search), ``simulate`` (the identified
model under the PD + FF controller along trajectories, eq. 18 cost), ``zn`` (Ziegler-Nichols
baseline), ``optimize`` (Kp, then Kd, then Kaff), ``plots`` and ``pipeline`` (the offline flow).
"""


class IdentError(Exception):
    """Root of the identification/tuning exceptions; the message says what to change."""
