"""Figures like the paper's: Bode measured vs fitted (Fig. 7), tuning rounds (Figs. 9-11), step
responses (Fig. 12). Matplotlib with the Agg backend; every file is written atomically."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tools.logs.atomic import atomic_output  # noqa: E402
from tools.model.tffit import TfFit, freqresp  # noqa: E402

__all__ = ["bode", "tuning_rounds", "step_responses"]


def _save(fig, path: Path) -> None:
    with atomic_output(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=100)
    plt.close(fig)


def bode(path, freq_hz: np.ndarray, measured: np.ndarray, fit: TfFit) -> None:
    dense = np.logspace(math.log10(freq_hz.min()), math.log10(freq_hz.max()), 300)
    hf = freqresp(fit.num, fit.den, dense)
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    ax1.semilogx(freq_hz, 20 * np.log10(np.abs(measured)), "o", label="measured")
    ax1.semilogx(dense, 20 * np.log10(np.abs(hf)), "-", label="fitted")
    ax1.set_ylabel("amplitude [dB]")
    ax1.legend()
    ax1.grid(True, which="both")
    ax2.semilogx(freq_hz, np.degrees(np.angle(measured)), "o")
    ax2.semilogx(dense, np.degrees(np.angle(hf)), "-")
    ax2.set_ylabel("phase [deg]")
    ax2.set_xlabel("frequency [Hz]")
    ax2.grid(True, which="both")
    fig.suptitle("velocity loop: measured vs fitted")
    _save(fig, Path(path))


_UNITS = {"kp": " [1/s]", "kd": " [-]", "kaff": " [s]"}


def tuning_rounds(path, result) -> None:
    rounds = result.rounds
    fig, axes = plt.subplots(len(rounds), 1, figsize=(7, 2.2 * len(rounds)), squeeze=False)
    for ax, r in zip(axes[:, 0], rounds):
        idx = [x.index for x in r.search.rounds]
        xs = [x.x for x in r.search.rounds]
        vals = [x.value if math.isfinite(x.value) else np.nan for x in r.search.rounds]
        ax.plot(idx, xs, "o-", label=r.parameter)
        ax.fill_between(idx, [x.lo for x in r.search.rounds], [x.hi for x in r.search.rounds],
                        alpha=0.2)
        unit = _UNITS.get(r.parameter, "")
        ax.set_ylabel(f"{r.parameter}{unit} (pass {r.pass_index})")
        ax2 = ax.twinx()
        ax2.semilogy(idx, vals, "x:", color="tab:red")
        ax2.set_ylabel("cost [rad^2]")
    axes[-1, 0].set_xlabel("round (Fibonacci evaluation; band: bracket)")
    fig.suptitle("Fibonacci search, one gain at a time (x: cost)")
    fig.tight_layout()
    _save(fig, Path(path))


def step_responses(path, responses: dict, amplitude_rad: float) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, r in responses.items():
        ax.plot(r.t_s * 1e3, r.act_pos_rad / amplitude_rad, label=name)
    ax.axhline(1.02, ls=":", color="grey")
    ax.axhline(0.98, ls=":", color="grey")
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("position / step")
    ax.set_title(f"step response of each set ({amplitude_rad:g} rad; dotted: 2 % band)")
    ax.legend()
    ax.grid(True)
    _save(fig, Path(path))
