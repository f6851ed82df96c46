"""Built-in test-run motion programs (object 0x2E00): pure setpoint generators.

Positions are relative to where the program starts (the command position at start = 0 mm).

1. constant speed: 0 -> stroke at speed1, dwell, back to 0, dwell, repeating (paper scenario 1)
2. variable speed: the stroke is cut into five sections run at speed1, speed2, speed1, speed2,
   speed1, starting at 0, 22, 42, 62 and 82 % of the stroke (400/600/400/600/400 mm/s over
   0-2200-4200-6200-8200-10000 mm by default, so the paper's 600 mm/s plateau between 7000 and
   8000 mm and its 400 mm/s sections at 1000-2000 and 8500-9500 mm are where the paper saw them,
   and no speed change sits on a default friction bump); each speed change is a ramp centred on
   the section boundary; on the way back the positions meet the same speeds
3. point-to-point: 0 -> step_mm, dwell, back to 0, dwell, repeating (trapezoid, or triangle if the
   step is too short to reach speed1), for step responses

Every move uses the same acceleration ``accel_mm_s2`` (default calibrated, see
docs/emulator_physics.md): 1600 mm/s^2 makes a 0 -> 400 mm/s ramp last 0.25 s, so a 100 ms log
holds 2-3 samples per ramp and a 1000-sample window holds about 20 ramp samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drive_emulator.errors import EmulatorError

DEFAULT_ACCEL_MM_S2 = 1600.0
#: program 2: where the speed sections start, as fractions of the stroke (see module doc)
_VARIABLE_SPEED_STARTS = (0.0, 0.22, 0.42, 0.62, 0.82)


class ProgramError(EmulatorError, ValueError):
    """A test-run configuration that cannot be run (one line naming the field)."""


@dataclass(frozen=True, slots=True)
class TestRunConfig:
    """Test-run program and its sub-entries (engineering units)."""

    __test__ = False  # not a pytest test class

    program: int = 1
    stroke_mm: float = 10000.0
    speed1_mm_s: float = 400.0
    speed2_mm_s: float = 600.0
    accel_mm_s2: float = DEFAULT_ACCEL_MM_S2
    dwell_ms: float = 500.0
    step_mm: float = 100.0

    def validate(self) -> None:
        if self.program not in (1, 2, 3):
            raise ProgramError(f"program: must be 1, 2 or 3 (got {self.program})")
        for name in ("stroke_mm", "speed1_mm_s", "speed2_mm_s", "accel_mm_s2", "step_mm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ProgramError(f"{name}: must be a finite number > 0 (got {v!r})")
        if not (math.isfinite(self.dwell_ms) and self.dwell_ms >= 0):
            raise ProgramError(f"dwell_ms: must be >= 0 (got {self.dwell_ms!r})")


# A piece: (t_start_s, duration_s, s0_mm, v0_mm_s, a_mm_s2) along the path coordinate s.
Piece = tuple[float, float, float, float, float]


def _pieces_for_path(length_mm: float, sections: list[tuple[float, float]], accel: float,
                     what: str) -> list[tuple[float, float, float, float]]:
    """Constant-acceleration pieces (duration, s0, v0, a) covering 0..length_mm.

    ``sections`` = [(s_start, speed), ...] with s_start[0] = 0; a speed change is a ramp centred on
    the section boundary, the run starts and ends at rest.
    """
    out: list[tuple[float, float, float, float]] = []
    # ramp list: (s_begin, s_end, v_from, v_to)
    ramps: list[tuple[float, float, float, float]] = []
    v0 = sections[0][1]
    ramps.append((0.0, v0 * v0 / (2 * accel), 0.0, v0))
    for (_, v_prev), (s_b, v_next) in zip(sections, sections[1:]):
        d = abs(v_next * v_next - v_prev * v_prev) / (2 * accel)
        ramps.append((s_b - d / 2, s_b + d / 2, v_prev, v_next))
    v_last = sections[-1][1]
    d_end = v_last * v_last / (2 * accel)
    ramps.append((length_mm - d_end, length_mm, v_last, 0.0))
    s = 0.0
    for s_begin, s_end, v_from, v_to in ramps:
        cruise = s_begin - s
        if cruise < -1e-9:
            raise ProgramError(f"{what}: too short for the speeds at accel_mm_s2 = {accel:g} "
                               "(ramps overlap)")
        if cruise > 1e-12:
            out.append((cruise / v_from, s, v_from, 0.0))
        a = accel if v_to > v_from else -accel
        if v_to != v_from:
            out.append((abs(v_to - v_from) / accel, s_begin, v_from, a))
        s = s_end
    return out


def _single_move(length_mm: float, speed: float, accel: float
                 ) -> list[tuple[float, float, float, float]]:
    """Trapezoid (or triangle) from rest to rest over length_mm."""
    if length_mm <= speed * speed / accel:
        vp = math.sqrt(accel * length_mm)
        t = vp / accel
        return [(t, 0.0, 0.0, accel), (t, length_mm / 2, vp, -accel)]
    return _pieces_for_path(length_mm, [(0.0, speed)], accel, "stroke_mm")


class _Profile:
    """Repeating sequence of constant-acceleration pieces in absolute position."""

    def __init__(self, pieces: list[Piece]) -> None:
        self._pieces = pieces
        self.period_s = pieces[-1][0] + pieces[-1][1]
        self._i = 0
        self._t = 0.0        # time inside the current period
        self._cycles = 0

    def next(self, dt: float) -> tuple[float, float, float]:
        """Advance by dt; (pos_mm, vel_mm_s, acc_mm_s2) at the new time."""
        t = self._t + dt
        if t >= self.period_s:
            self._cycles += int(t // self.period_s)
            t = t % self.period_s
            self._i = 0
        pieces = self._pieces
        i = self._i
        p = pieces[i]
        while t >= p[0] + p[1] and i + 1 < len(pieces):
            i += 1
            p = pieces[i]
        self._i = i
        self._t = t
        tau = t - p[0]
        x0, v0, a = p[2], p[3], p[4]
        return x0 + (v0 + 0.5 * a * tau) * tau, v0 + a * tau, a

    @property
    def cycles(self) -> int:
        return self._cycles


def _place(pieces: list[tuple[float, float, float, float]], t0: float, x0: float,
           direction: float) -> tuple[list[Piece], float]:
    out: list[Piece] = []
    t = t0
    for dur, s0, v0, a in pieces:
        out.append((t, dur, x0 + direction * s0, direction * v0, direction * a))
        t += dur
    return out, t


def _dwell(t0: float, x: float, dwell_s: float) -> tuple[list[Piece], float]:
    if dwell_s <= 0:
        return [], t0
    return [(t0, dwell_s, x, 0.0, 0.0)], t0 + dwell_s


def make_program(cfg: TestRunConfig) -> _Profile:
    """Setpoint generator for a test-run configuration (relative positions, starts at 0)."""
    cfg.validate()
    a = float(cfg.accel_mm_s2)
    dwell = cfg.dwell_ms / 1000.0
    if cfg.program == 1:
        move = _single_move(cfg.stroke_mm, cfg.speed1_mm_s, a)
        length = cfg.stroke_mm
        back = move
    elif cfg.program == 2:
        L = cfg.stroke_mm
        speeds = [cfg.speed1_mm_s, cfg.speed2_mm_s, cfg.speed1_mm_s, cfg.speed2_mm_s,
                  cfg.speed1_mm_s]
        fwd_sections = [(f * L, v) for f, v in zip(_VARIABLE_SPEED_STARTS, speeds)]
        move = _pieces_for_path(L, fwd_sections, a, "stroke_mm")
        # the way back meets the same speeds at the same positions
        bounds = [st for st, _ in fwd_sections[1:]]
        back_sections = [(0.0, speeds[-1])] + [(L - b, v) for b, v in
                                               zip(reversed(bounds), reversed(speeds[:-1]))]
        back = _pieces_for_path(L, back_sections, a, "stroke_mm")
        length = L
    else:
        move = _single_move(cfg.step_mm, cfg.speed1_mm_s, a)
        back = move
        length = cfg.step_mm
    pieces: list[Piece] = []
    part, t = _place(move, 0.0, 0.0, 1.0)
    pieces += part
    part, t = _dwell(t, length, dwell)
    pieces += part
    part, t = _place(back, t, length, -1.0)
    pieces += part
    part, t = _dwell(t, 0.0, dwell)
    pieces += part
    return _Profile(pieces)


class StopProfile:
    """Decelerate from (pos, vel) to rest at accel, then hold."""

    def __init__(self, pos_mm: float, vel_mm_s: float, accel_mm_s2: float) -> None:
        self._x0 = pos_mm
        self._v0 = vel_mm_s
        self._a = -math.copysign(abs(accel_mm_s2), vel_mm_s) if vel_mm_s else 0.0
        self._t_end = abs(vel_mm_s) / abs(accel_mm_s2) if accel_mm_s2 else 0.0
        self._t = 0.0
        self.period_s = math.inf

    def next(self, dt: float) -> tuple[float, float, float]:
        self._t += dt
        t = min(self._t, self._t_end)
        a = self._a if self._t < self._t_end else 0.0
        return self._x0 + (self._v0 + 0.5 * self._a * t) * t, self._v0 + self._a * t, a
