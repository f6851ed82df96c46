"""Validation of gain sets on a drive over CANopen, through tools.master.cyclic.

For each named gain set the PD + feed-forward block runs on the drive at the SYNC period:

* a position step of ``step_rad`` (``simulate.step_trajectory``, held for ``settle_s``), giving
  the 2 % settling time [ms] and the overshoot [%] (``simulate.step_metrics``);
* each trajectory, giving the eq. 18 tracking cost sum_i w_i mean_k e_ik^2 [rad^2].

Between runs the axis is not brought back: every run takes the position where the axis stands
as its origin (``CyclicCsvRuntime.run``), after ``rest_s`` of command 0 so that it starts from
rest. A move therefore ends where the next one starts; the axis walks along by the sum of the
moves (a screw axis needs room for it: a 1 rad move is 3.2 mm at a 20 mm lead).

The trajectories' load-inertia profiles are not applied: over the bus the load is whatever the
drive's plant has (``[zhao] load_inertia_kgm2`` for the zhao plant).

The result has the entries of ``pipeline.run_offline``'s comparison:
``{name, settling_ms, overshoot_pct, tracking_mse, kp_per_s, kd, kaff_s}``.

A set whose step response is still outside the 2 % band at the end of the hold did not settle
(``settling_ms`` is +inf): a sustained oscillation or a loop too slow for the hold. Such a set is
not fit to use, whatever its tracking figure; ``unsettled_message`` says so in one line, and the
commands turn it into a failed job.
"""

from __future__ import annotations

import math

import numpy as np

from tools.master.cyclic import CyclicCsvRuntime, check_gains
from tools.model import IdentError
from tools.model.simulate import Gains, SimResult, Trajectory, step_metrics, step_trajectory

__all__ = ["validate_over_canopen", "unsettled", "unsettled_message"]


def validate_over_canopen(runtime: CyclicCsvRuntime, gain_sets: dict[str, Gains],
                          trajectories: list[Trajectory], step_rad: float = 0.1,
                          settle_s: float = 0.3, *, rest_s: float = 0.05, plot_path=None,
                          responses: dict[str, SimResult] | None = None) -> list[dict]:
    """Step response and tracking cost of every gain set, measured on the drive.

    ``runtime`` must be set up (``setup()`` or inside its ``with`` block). ``responses``, when a
    dict is given, receives the step response of each set by name; ``plot_path`` writes them as
    a figure like the paper's Fig. 12 (``tools.model.plots.step_responses``).
    """
    if not gain_sets:
        raise IdentError("validation needs at least one gain set")
    if not (math.isfinite(step_rad) and step_rad > 0):
        raise IdentError(f"step_rad must be > 0 rad, got {step_rad}")
    if not (math.isfinite(settle_s) and settle_s > 0):
        raise IdentError(f"settle_s must be > 0 s, got {settle_s}")
    for name, g in gain_sets.items():
        try:
            check_gains(g)
        except ValueError as exc:
            raise IdentError(f"gain set {name}: {exc}") from None
    for t in trajectories:
        if abs(t.period_s - runtime.period_s) > 1e-12:
            raise IdentError(f"trajectory {t.name} has period {t.period_s} s, the runtime "
                             f"cycles at {runtime.period_s} s")
    step = step_trajectory(step_rad, settle_s, runtime.period_s)
    k0 = int(np.argmax(step.pos_rad != 0))
    out = []
    got: dict[str, SimResult] = {}
    for name, g in gain_sets.items():
        runtime.idle(rest_s)
        sr = runtime.run(step, g)
        m = step_metrics(sr, step_rad, k0)
        mse = 0.0
        for t in trajectories:
            runtime.idle(rest_s)
            mse += t.weight * runtime.run(t, g).mse_rad2
        got[name] = sr
        out.append({"name": name, "settling_ms": m.settling_ms, "overshoot_pct": m.overshoot_pct,
                    "tracking_mse": mse, "kp_per_s": g.kp_per_s, "kd": g.kd, "kaff_s": g.kaff_s})
    if responses is not None:
        responses.update(got)
    if plot_path is not None:
        from tools.model import plots
        plots.step_responses(plot_path, got, step_rad)
    return out


def unsettled(comparison: list[dict]) -> list[str]:
    """The names of the sets that did not settle, in the order they ran."""
    return [c["name"] for c in comparison if not math.isfinite(c["settling_ms"])]


def unsettled_message(comparison: list[dict], step_rad: float, settle_s: float) -> str | None:
    """One line naming every set that did not settle, or None when all did."""
    by = {c["name"]: c for c in comparison}
    names = unsettled(comparison)
    if not names:
        return None
    what = "; ".join(f"set {n} (Kp {by[n]['kp_per_s']:.1f} /s, Kd {by[n]['kd']:.3f}, Kaff "
                     f"{by[n]['kaff_s'] * 1e3:.2f} ms, overshoot {by[n]['overshoot_pct']:.1f} %)"
                     for n in names)
    return (f"{what} did not settle: still outside the 2 % band {settle_s:g} s after the "
            f"{step_rad:g} rad step; do not use {'it' if len(names) == 1 else 'them'} on this axis")
