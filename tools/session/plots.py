"""Plots of a tuning session (matplotlib, no display needed).

- velocity against position before and after tuning, in the style of the paper's Figs. 2-5
  (Karakaya et al.): commanded and actual velocity [mm/s] over the actual position [mm]; the
  same for a whole exported log, in one panel;
- velocity error (ActVel - CmdVel) and following error (CmdPos - ActPos) against time, the
  before and the after (validation) window overlaid: what an engineer reads a loop by;
- the metrics per window: MAE_vel, MAE_pos, zero-crossing rate, inertia ratio, stiffness level,
  with the tuner's thresholds (eqs. 7-8), the guard's limit per window, the window where the
  guard fired and the validation window's figures.

``*_figure`` functions build a figure and return it (the tests read what was drawn); the
``plot_*`` functions save one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tools.logs.atomic import atomic_output  # noqa: E402


def _save(fig, path: str | Path) -> None:
    with atomic_output(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)


def plot_velocity_vs_position(
    path: str | Path,
    before: dict[str, np.ndarray],
    after: dict[str, np.ndarray] | None,
    title: str,
) -> None:
    """Two panels (before, after): CmdVel and ActVel [mm/s] against ActPos [mm]."""
    panels = [(f"{title}: before (starting parameters)", before)]
    if after is not None:
        panels.append((f"{title}: after (tuned parameters)", after))
    _velocity_panels(path, panels)


def plot_log_velocity_vs_position(path: str | Path, cols: dict[str, np.ndarray],
                                  title: str) -> None:
    """One panel titled ``title``: CmdVel and ActVel [mm/s] against ActPos [mm] of a whole log
    (an export, which knows nothing of before and after)."""
    _velocity_panels(path, [(title, cols)])


def _velocity_panels(path: str | Path, panels: list[tuple[str, dict[str, np.ndarray]]]) -> None:
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 3.6 * len(panels)), squeeze=False)
    for ax, (label, cols) in zip(axes[:, 0], panels):
        # Only the moving samples are shown, as in the paper's figures (|v| above 5 mm/s).
        moving = np.abs(cols["cmd_vel_mm_s"]) > 5.0
        ax.plot(cols["act_pos_mm"][moving], np.abs(cols["act_vel_mm_s"][moving]), ".",
                ms=2, color="tab:red", label="ActVel")
        ax.plot(cols["act_pos_mm"][moving], np.abs(cols["cmd_vel_mm_s"][moving]), ".",
                ms=2, color="tab:blue", label="CmdVel")
        ax.set_title(label)
        ax.set_xlabel("position [mm]")
        ax.set_ylabel("|velocity| [mm/s]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="lower center", ncol=2, fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def error_series(cols: dict[str, np.ndarray], period_s: float = 0.1
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time [s] from the window's first record, by sequence number and the log period;
    velocity error ActVel - CmdVel [mm/s]; following error CmdPos - ActPos [mm])."""
    seq = np.asarray(cols["seq"], dtype=np.float64)
    t = (seq - seq[0]) * period_s if len(seq) else seq
    return (t, np.asarray(cols["act_vel_mm_s"]) - np.asarray(cols["cmd_vel_mm_s"]),
            np.asarray(cols["cmd_pos_mm"]) - np.asarray(cols["act_pos_mm"]))


def errors_figure(before: dict[str, np.ndarray], after: dict[str, np.ndarray] | None,
                  title: str, period_s: float = 0.1):
    """Velocity error and following error against time, before and after overlaid."""
    fig, (ax_v, ax_f) = plt.subplots(2, 1, figsize=(10, 6.4), sharex=True)
    for label, cols, color in (("before", before, "tab:red"), ("after", after, "tab:green")):
        if cols is None:
            continue
        t, ev, ef = error_series(cols, period_s)
        ax_v.plot(t, ev, lw=0.8, color=color, label=label)
        ax_f.plot(t, ef, lw=0.8, color=color, label=label)
    ax_v.set_title(f"{title}: errors against time (before: starting set, after: validation "
                   "window on the final set)")
    ax_v.set_ylabel("velocity error\nActVel - CmdVel [mm/s]", fontsize=8)
    ax_f.set_ylabel("following error\nCmdPos - ActPos [mm]", fontsize=8)
    ax_f.set_xlabel("time [s] from the start of the window")
    for ax in (ax_v, ax_f):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def plot_errors_vs_time(path: str | Path, before: dict[str, np.ndarray],
                        after: dict[str, np.ndarray] | None, title: str) -> None:
    _save(errors_figure(before, after, title), path)


def _y(windows: Sequence[dict], key: str) -> list[float]:
    return [np.nan if w.get(key) is None else float(w[key]) for w in windows]


def window_metrics_figure(windows: Sequence[dict], title: str, config=None,
                          after: dict | None = None):
    """One row per metric over the window number (one dict per window: the session's
    ``windows``). With ``config`` (a TunerConfig): its thresholds as dashed lines; a window's
    ``guard_limit`` [mm/s] as the guard's line on MAE_vel and ``guard_fired`` as a mark; with
    ``after`` (the validation summary) its figures one step right of the last window."""
    series = [
        ("mae_vel", "MAE_vel [mm/s]", "mae_vel_threshold", "MAE_vel threshold"),
        ("mae_pos", "MAE_pos [mm]", "mae_pos_threshold", "MAE_pos threshold"),
        ("zcr", "zero-crossing rate [-]", "zcr_threshold", "ZCR threshold"),
        ("inertia_ratio_pct", "inertia ratio [%]", None, None),
        ("stiffness", "stiffness level R", None, None),
    ]
    x = np.arange(1, len(windows) + 1)
    fig, axes = plt.subplots(len(series), 1, figsize=(8, 2.0 * len(series)), sharex=True)
    for ax, (key, label, threshold, th_label) in zip(axes, series):
        ax.plot(x, _y(windows, key), "o-", label=key)
        if config is not None and threshold is not None:
            ax.axhline(getattr(config, threshold), ls="--", lw=0.8, color="tab:gray",
                       label=th_label)
        if after is not None and after.get(key) is not None:
            ax.plot([len(windows) + 1], [after[key]], "s", color="tab:green", label="validation")
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
    ax = axes[0]
    if any(w.get("guard_limit") is not None for w in windows):
        ax.plot(x, _y(windows, "guard_limit"), "_--", color="tab:orange", label="guard limit")
    fired = [i for i, w in zip(x, windows) if w.get("guard_fired")]
    if fired:
        ax.plot(fired, [windows[i - 1]["mae_vel"] for i in fired], "x", ms=10, mew=2,
                color="tab:red", label="guard fired")
    ax.legend(loc="upper right", fontsize=7)
    axes[0].set_title(f"{title}: metrics per window")
    axes[-1].set_xlabel("window (validation: one step right of the last)")
    fig.tight_layout()
    return fig


def plot_window_metrics(path: str | Path, windows: Sequence[dict], title: str, config=None,
                        after: dict | None = None) -> None:
    """The figure of ``window_metrics_figure``, saved as a PNG."""
    _save(window_metrics_figure(windows, title, config, after), path)
