"""PD + acceleration feed-forward position controller (Zhao et al. 2015, Fig. 3), as a function block.

The block runs once per SYNC period (``PdffConfig.period_s``) in front of a drive in cyclic
synchronous velocity mode: it reads the commanded position, velocity and acceleration (the
trajectory generator's set-points) and the actual position (TPDO), and writes the velocity
command (RPDO)::

    e_k     = cmd_pos_k - act_pos_k                                 following error [rad]
    edot_k  = cmd_vel_k - (act_pos_k - act_pos_{k-1}) / T           error rate [rad/s]
    u_k     = Kp e_k + Kd edot_k + Kaff cmd_acc_k                   velocity command [rad/s]
    out     = limit(-vel_limit, u_k, vel_limit)

The error rate takes the set-point velocity from the generator and differentiates only the
measured position. Along a smooth trajectory this is the derivative of the error; when the
position set-point jumps (a step), it does not fire a one-cycle kick of Kd * jump / T (with the
drive in velocity mode such a kick alone moves the axis by about Kd times the step).

Units: Kp [1/s], Kd [-] (rad/s of command per rad/s of error rate), Kaff [s] (rad/s per
rad/s^2). On the first cycle after the rising edge of ``execute`` act_pos_{k-1} is taken equal
to act_pos_k (measured velocity 0). ``pdff_reference`` is the same law over numpy arrays.

States (``PdffState``)::

    IDLE --execute rising--> RUN --problem--> ERROR --execute falls--> IDLE
    RUN --execute falls--> IDLE

Handshake: ``busy`` and ``active`` while regulating; a regulator never finishes, so ``done``
stays false (PLCopen's enable-type blocks have no Done either) and is never true together with
``error``; ``error``/``error_id`` stay until ``execute`` falls. In IDLE and ERROR the velocity
command is 0 (the drive holds the axis).

Error ids (``PdffError``):
    NONE              no error.
    NONFINITE_INPUT   a position, acceleration or gain input was NaN or infinite.
    INVALID_GAIN      a gain input was negative.
    FOLLOWING_ERROR   |e| exceeded ``max_following_error_rad`` (the axis does not follow).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from firmware_py.errors import ConfigError

__all__ = ["PdffConfig", "PdffIn", "PdffOut", "PdffState", "PdffError", "PdffController",
           "pdff_reference"]


class PdffState(IntEnum):
    IDLE = 0
    RUN = 10
    ERROR = 99


class PdffError(IntEnum):
    NONE = 0
    NONFINITE_INPUT = 1
    INVALID_GAIN = 2
    FOLLOWING_ERROR = 3


@dataclass(frozen=True, slots=True)
class PdffConfig:
    """Construction-time settings: cycle period [s], command limit [rad/s], error limit [rad]."""

    period_s: float = 0.001
    vel_limit_radps: float = 300.0
    max_following_error_rad: float = math.inf

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ConfigError(f"period_s must be > 0 s, got {self.period_s}")
        if not (math.isfinite(self.vel_limit_radps) and self.vel_limit_radps > 0):
            raise ConfigError(f"vel_limit_radps must be > 0 rad/s, got {self.vel_limit_radps}")
        if not (self.max_following_error_rad > 0):
            raise ConfigError(
                f"max_following_error_rad must be > 0 rad, got {self.max_following_error_rad}")


@dataclass(slots=True)
class PdffIn:
    """VAR_INPUT: positions [rad], velocity [rad/s], acceleration [rad/s^2], gains Kp [1/s],
    Kd [-], Kaff [s]."""

    execute: bool = False
    cmd_pos: float = 0.0
    cmd_vel: float = 0.0
    cmd_acc: float = 0.0
    act_pos: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    kaff: float = 0.0


@dataclass(slots=True)
class PdffOut:
    """VAR_OUTPUT: velocity command [rad/s], following error [rad], flags."""

    busy: bool = False
    active: bool = False
    done: bool = False
    error: bool = False
    error_id: PdffError = PdffError.NONE
    vel_cmd: float = 0.0
    following_error: float = 0.0
    saturated: bool = False


def _limit(lo: float, x: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class PdffController:
    """The fixed-memory block: write ``inp``, call ``cycle()``, read ``out``."""

    def __init__(self, config: PdffConfig) -> None:
        self.config = config
        self.inp = PdffIn()
        self.out = PdffOut()
        self._state = PdffState.IDLE
        self._prev_execute = False
        self._prev_act = 0.0
        self._first = True
        self._inv_t = 1.0 / config.period_s

    @property
    def state(self) -> PdffState:
        return self._state

    def _enter_idle(self) -> None:
        o = self.out
        o.busy = False
        o.active = False
        o.done = False
        o.error = False
        o.error_id = PdffError.NONE
        o.vel_cmd = 0.0
        o.saturated = False
        self._state = PdffState.IDLE

    def _fail(self, error_id: PdffError) -> None:
        o = self.out
        o.busy = False
        o.active = False
        o.done = False
        o.error = True
        o.error_id = error_id
        o.vel_cmd = 0.0
        o.saturated = False
        self._state = PdffState.ERROR

    def cycle(self) -> None:
        i = self.inp
        rising = i.execute and not self._prev_execute
        self._prev_execute = i.execute
        match self._state:
            case PdffState.IDLE:
                if rising:
                    self._state = PdffState.RUN
                    self._first = True
                    self.out.busy = True
                    self.out.active = True
                    self._regulate()
            case PdffState.RUN:
                if not i.execute:
                    self._enter_idle()
                else:
                    self._regulate()
            case PdffState.ERROR:
                if not i.execute:
                    self._enter_idle()

    def _regulate(self) -> None:
        i = self.inp
        o = self.out
        if not (math.isfinite(i.cmd_pos) and math.isfinite(i.act_pos) and math.isfinite(i.cmd_acc)
                and math.isfinite(i.cmd_vel) and math.isfinite(i.kp) and math.isfinite(i.kd)
                and math.isfinite(i.kaff)):
            self._fail(PdffError.NONFINITE_INPUT)
            return
        if i.kp < 0.0 or i.kd < 0.0 or i.kaff < 0.0:
            self._fail(PdffError.INVALID_GAIN)
            return
        e = i.cmd_pos - i.act_pos
        o.following_error = e
        if abs(e) > self.config.max_following_error_rad:
            self._fail(PdffError.FOLLOWING_ERROR)
            return
        if self._first:
            self._prev_act = i.act_pos
            self._first = False
        edot = i.cmd_vel - (i.act_pos - self._prev_act) * self._inv_t
        u = i.kp * e + i.kd * edot + i.kaff * i.cmd_acc
        self._prev_act = i.act_pos
        lim = self.config.vel_limit_radps
        v = _limit(-lim, u, lim)
        o.saturated = v != u
        o.vel_cmd = v


def pdff_reference(cmd_pos: np.ndarray, cmd_vel: np.ndarray, cmd_acc: np.ndarray,
                   act_pos: np.ndarray, kp: float, kd: float, kaff: float, period_s: float,
                   vel_limit_radps: float) -> tuple[np.ndarray, np.ndarray]:
    """The control law over whole arrays (allocating; the readable specification).

    Returns (vel_cmd [rad/s], saturated [bool]) for samples taken from the first cycle of a run.
    """
    act = np.asarray(act_pos, dtype=float)
    e = np.asarray(cmd_pos, dtype=float) - act
    edot = np.asarray(cmd_vel, dtype=float) - np.diff(act, prepend=act[:1]) / period_s
    u = kp * e + kd * edot + kaff * np.asarray(cmd_acc, dtype=float)
    v = np.clip(u, -vel_limit_radps, vel_limit_radps)
    return v, v != u
