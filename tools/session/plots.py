"""Plots of a tuning session (matplotlib, no display needed).

- velocity against position before and after tuning, in the style of the paper's Figs. 2-5
  (Karakaya et al.): commanded and actual velocity [mm/s] over the actual position [mm]; the
  same for a whole exported log, in one panel;
- the metrics per window: MAE_vel, MAE_pos, zero-crossing rate, inertia ratio, stiffness level.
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


def plot_window_metrics(path: str | Path, windows: Sequence[dict], title: str) -> None:
    """One row per metric over the window number (one dict per window, decisions.jsonl shape)."""
    series = [
        ("mae_vel", "MAE_vel [mm/s]"),
        ("mae_pos", "MAE_pos [mm]"),
        ("zcr", "zero-crossing rate [-]"),
        ("inertia_ratio_pct", "inertia ratio [%]"),
        ("stiffness", "stiffness level R"),
    ]
    x = np.arange(1, len(windows) + 1)
    fig, axes = plt.subplots(len(series), 1, figsize=(8, 2.0 * len(series)), sharex=True)
    for ax, (key, label) in zip(axes, series):
        y = [w.get(key, np.nan) if w.get(key) is not None else np.nan for w in windows]
        ax.plot(x, y, "o-")
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"{title}: metrics per window")
    axes[-1].set_xlabel("window")
    fig.tight_layout()
    _save(fig, path)
