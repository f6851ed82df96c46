"""Gain and phase margins of the sampled position loop on the identified model.

The loop is the one ``simulate`` runs and a CANopen master closes: the position sampled at each
SYNC, the PD law of ``firmware_py.pdff`` (error rate = set-point velocity minus the backward
difference of the measured position), the command applied ``io_delay_cycles`` periods later and
held (zero-order hold). Cut at the plant input, the open loop is

    L(z) = (Kp + Kd / T (1 - z^-1)) P(z) z^-d,     z = exp(j w T),

with P(z) the exact zero-order-hold discretisation of position / velocity command
(``simulate.discretize``) at the inertia ratio rho. Kaff is a feed-forward term and does not
enter the loop, so it changes neither margin.

Gain margin: 1 / |L| at the phase crossovers (phase -180 degrees modulo 360), the smallest over
all crossovers below the Nyquist frequency; the factor by which Kp and Kd together may grow before
the loop oscillates. Phase margin: 180 degrees + the phase of L at the gain crossovers (|L| = 1),
the smallest; the extra lag the loop tolerates at its crossover. Both are the classical
definitions (e.g. Franklin, Powell & Workman, "Digital Control of Dynamic Systems", section 7.4),
evaluated on the unit circle, so the sampling and the delay are in them.

Requirement (``MarginSpec``): at least 6 dB of gain margin and 30 degrees of phase margin, the
figures control texts and drive vendors give as the minimum for a robust servo loop. A set also
has to be stable (every closed-loop pole inside the unit circle): the margins above are read off
the frequency response and say nothing about a loop that is already unstable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from tools.model import IdentError
from tools.model.simulate import Gains, PlantModel, closed_loop_poles, discretize

__all__ = ["MarginSpec", "Margins", "LoopPlant", "frequency_grid", "loop_margins", "margins", "set_margins"]

_GRID = 2000            # log-spaced frequencies per margin search, refined by bisection
_REFINE = 32            # bisection steps on log(w) per crossing (grid step / 2^32)


@dataclass(frozen=True, slots=True)
class MarginSpec:
    """What a recommended set must keep on the identified model."""

    gain_margin_db: float = 6.0
    phase_margin_deg: float = 30.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain_margin_db) and self.gain_margin_db >= 0):
            raise IdentError(f"the gain margin must be >= 0 dB, got {self.gain_margin_db}")
        if not (math.isfinite(self.phase_margin_deg) and 0 <= self.phase_margin_deg < 180):
            raise IdentError(f"the phase margin must be within 0..180 deg, got "
                             f"{self.phase_margin_deg}")


@dataclass(frozen=True, slots=True)
class Margins:
    gain_margin_db: float        # +inf: no phase crossover below Nyquist
    phase_margin_deg: float      # +inf: no gain crossover below Nyquist
    phase_crossover_hz: float    # where the gain margin is taken (nan if none)
    gain_crossover_hz: float     # where the phase margin is taken (nan if none)
    stable: bool                 # every closed-loop pole inside the unit circle

    def meets(self, spec: MarginSpec) -> bool:
        return (self.stable and self.gain_margin_db >= spec.gain_margin_db
                and self.phase_margin_deg >= spec.phase_margin_deg)

    def shortfall(self, spec: MarginSpec) -> str:
        """What the set misses, in words ('' when it meets the spec)."""
        parts = []
        if not self.stable:
            parts.append("unstable")
        if self.gain_margin_db < spec.gain_margin_db:
            parts.append(f"gain margin below {spec.gain_margin_db:g} dB")
        if self.phase_margin_deg < spec.phase_margin_deg:
            parts.append(f"phase margin below {spec.phase_margin_deg:g} deg")
        return ", ".join(parts)


def _crossings(x: np.ndarray) -> np.ndarray:
    """Indices i with a sign change between x[i] and x[i + 1]."""
    s = np.signbit(x)
    return np.nonzero(s[:-1] != s[1:])[0]


def _refine(f: Callable[[float], float], lo: float, hi: float) -> float:
    """Bisection on log(w) for the sign change of f between lo and hi."""
    flo = f(lo)
    a, b = math.log(lo), math.log(hi)
    for _ in range(_REFINE):
        m = 0.5 * (a + b)
        fm = f(math.exp(m))
        if (fm < 0) == (flo < 0):
            a, flo = m, fm
        else:
            b = m
    return math.exp(0.5 * (a + b))


def frequency_grid(period_s: float, w_min_radps: float = 1e-2) -> np.ndarray:
    """The log-spaced search grid from ``w_min_radps`` to just below Nyquist [rad/s]."""
    return np.geomspace(w_min_radps, math.pi / period_s * (1.0 - 1e-9), _GRID)


def loop_margins(loop: Callable[[np.ndarray], np.ndarray], period_s: float,
                 grid: tuple[np.ndarray, np.ndarray] | None = None
                 ) -> tuple[float, float, float, float]:
    """(gain margin [dB], phase margin [deg], phase crossover [Hz], gain crossover [Hz]) of the
    open loop ``loop(w)`` (complex, vectorised over w [rad/s]) below Nyquist.

    ``grid`` (w, loop(w)) may be given when the caller has it; by default ``frequency_grid``.
    """
    if grid is None:
        w = frequency_grid(period_s)
        lw = loop(w)
    else:
        w, lw = grid

    def one(x: float) -> complex:
        return complex(loop(np.array([x]))[0])

    gm, w_pc = math.inf, math.nan
    # phase crossover: Im L changes sign where Re L < 0 (the -180 degree line, modulo 360)
    for i in _crossings(lw.imag):
        if lw.real[i] >= 0 and lw.real[i + 1] >= 0:
            continue                       # a crossing of the 0 degree line
        x = _refine(lambda v: one(v).imag, float(w[i]), float(w[i + 1]))
        lx = one(x)
        if lx.real >= 0:
            continue
        g = -20.0 * math.log10(abs(lx))
        if g < gm:
            gm, w_pc = g, x
    pm, w_gc = math.inf, math.nan
    for i in _crossings(np.abs(lw) - 1.0):
        x = _refine(lambda v: abs(one(v)) - 1.0, float(w[i]), float(w[i + 1]))
        lx = one(x)
        p = 180.0 + math.degrees(math.atan2(lx.imag, lx.real))
        if p > 180.0:
            p -= 360.0
        if p < pm:
            pm, w_gc = p, x
    return gm, pm, w_pc / (2 * math.pi), w_gc / (2 * math.pi)


class LoopPlant:
    """P(z) z^-d of a model at one inertia ratio, for the margins of many gain sets."""

    def __init__(self, plant: PlantModel, period_s: float, io_delay_cycles: int = 1,
                 rho: float = 1.0) -> None:
        if io_delay_cycles not in (0, 1):
            raise IdentError("io_delay_cycles must be 0 or 1")
        self.plant, self.period_s, self.io_delay_cycles, self.rho = (plant, period_s,
                                                                     io_delay_cycles, rho)
        self._ad, self._gd, self._cp, _ = discretize(plant, period_s, rho)
        self._w = frequency_grid(period_s)
        self._p = self.response(self._w)

    def response(self, w: np.ndarray) -> np.ndarray:
        """P(e^{jwT}) e^{-jwTd}: position per velocity command, delay included."""
        z = np.exp(1j * np.asarray(w, float) * self.period_s)
        m = z[:, None, None] * np.eye(4) - self._ad
        x = np.linalg.solve(m, np.broadcast_to(self._gd, (z.size, 4))[..., None])[..., 0]
        return (x @ self._cp) * z ** (-self.io_delay_cycles)

    def margins(self, gains: Gains) -> Margins:
        t = self.period_s
        kp, kd = gains.kp_per_s, gains.kd / t

        def pd(w: np.ndarray) -> np.ndarray:
            return kp + kd * (1.0 - np.exp(-1j * w * t))

        gm, pm, f_pc, f_gc = loop_margins(lambda w: pd(w) * self.response(w), t,
                                          (self._w, pd(self._w) * self._p))
        poles = closed_loop_poles(self.plant, gains, t, self.io_delay_cycles, self.rho)
        return Margins(gm, pm, f_pc, f_gc, bool(np.max(np.abs(poles)) < 1.0))


def margins(plant: PlantModel, gains: Gains, period_s: float, io_delay_cycles: int = 1,
            rho: float = 1.0) -> Margins:
    """The margins of one gain set at one inertia ratio (see the module docstring)."""
    return LoopPlant(plant, period_s, io_delay_cycles, rho).margins(gains)


def set_margins(loops: list[tuple[float, LoopPlant]], gains: Gains, spec: MarginSpec) -> dict:
    """A set's margins at each (load inertia [kg m^2], loop), the worst, and whether it meets
    ``spec`` at all of them: the gains document's entry."""
    by = []
    for load, lp in loops:
        m = lp.margins(gains)
        by.append({"load_inertia_kgm2": load, "gain_margin_db": m.gain_margin_db,
                   "phase_margin_deg": m.phase_margin_deg,
                   "phase_crossover_hz": m.phase_crossover_hz,
                   "gain_crossover_hz": m.gain_crossover_hz, "stable": m.stable,
                   "shortfall": m.shortfall(spec)})
    worst = Margins(min(b["gain_margin_db"] for b in by), min(b["phase_margin_deg"] for b in by),
                    math.nan, math.nan, all(b["stable"] for b in by))
    return {"gain_margin_db": worst.gain_margin_db, "phase_margin_deg": worst.phase_margin_deg,
            "stable": worst.stable, "meets": worst.meets(spec),
            "shortfall": worst.shortfall(spec), "by_load": by}
