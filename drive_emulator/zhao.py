"""The "zhao" drive model: the AC servo drive of seed 000 section 3 (Zhao, Wang, Mei 2015, Fig. 4).

A velocity-mode servo amplifier: an analog velocity command (volts) is compared with the
velocity feedback, a PI velocity regulator makes the current command, a proportional current
regulator drives the stator (resistance, inductance, back-EMF), the torque accelerates the rotor.

Block diagram, written as equations (all signals in the drive's own units)::

    u_v   = c_cmd * vel_cmd                        command voltage [V] (c_cmd: command scale)
    e_v   = u_v - alpha_T * omega                  velocity error voltage [V]
    u_i   = Kpv * e_v + Kiv * integral(e_v)        current command voltage [V]  (velocity PI)
    v     = Kpi * (u_i - Kii * i)                  stator voltage [V]           (current P)
    L di/dt = v - R i - K_E omega                  stator circuit
    J' domega/dt = K_T i                           rotor (load inertia adds to J')
    dtheta/dt = omega

Eliminating i and the PI state gives the transfer function from the command voltage to the
rotor speed (the derivation is in docs/identification.md)::

    omega(s)       b1 s + b0                       b1 = Kpi K_T Kpv,  b0 = Kpi K_T Kiv
    -------- = ---------------------------,        a3 = J' L,         a2 = J' (R + Kpi Kii)
    u_v(s)     a3 s^3 + a2 s^2 + a1 s + a0         a1 = K_E K_T + alpha_T Kpi K_T Kpv
                                                   a0 = alpha_T Kpi K_T Kiv

Parameters (``ZhaoParams``; Table 3 of the paper unless said otherwise):

    =========================  ==========  =========  ========================================
    name                       unit        default    meaning
    =========================  ==========  =========  ========================================
    current_gain_kpi           V/V         60         current regulator gain Kpi
    torque_constant_nm_per_a   N m/A       1.58       torque constant K_T
    current_feedback_v_per_a   V/A         1          current feedback gain Kii
    stator_resistance_ohm      ohm         16         stator resistance R_ph
    stator_inductance_h        H           41.5e-3    stator inductance L_D
    back_emf_v_s_per_rad       V s/rad     1.315      back-EMF constant K_E
    rotor_inertia_kgm2         kg m^2      10e-4      rotor inertia J'
    speed_feedback_v_s_per_rad V s/rad     0.106      velocity feedback alpha_T
    speed_gain_kpv             V/V         2          velocity PI gain Kpv (not in Table 3:
                                                      "adjusted and known"; chosen for a
                                                      ~45 Hz velocity bandwidth)
    speed_integral_kiv         1/s         200        velocity PI integral gain Kiv (Ti 10 ms)
    command_v_per_radps        V s/rad     0.106      command scale c_cmd: 1 rad/s commanded
                                                      is c_cmd volts (default alpha_T, so the
                                                      DC gain vel_cmd -> omega is 1)
    =========================  ==========  =========  ========================================

``ZhaoDrive`` simulates the model exactly (matrix exponential) at a configurable step rate,
with seeded Gaussian noise on the measured velocity. ``step(vel_cmd)`` holds the command over
the step (what a cyclic controller sees); ``step_ramp(vel_cmd)`` ramps the command linearly
from the previous value over the step (no half-sample hold delay); ``run_sine`` is the drive's
signal generator, whose sine is integrated exactly between trace samples. Position is the integral of the
true velocity.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from drive_emulator.errors import EmulatorError
from numerics.linalg import expm

__all__ = ["ZhaoParams", "ZhaoDrive", "ZhaoModelError", "transfer_function", "frequency_response"]


class ZhaoModelError(EmulatorError, ValueError):
    """A zhao model parameter or step setting is out of its documented range."""


@dataclass(frozen=True, slots=True)
class ZhaoParams:
    """Physical parameters of the section-3 drive; see the module docstring for the table."""

    current_gain_kpi: float = 60.0
    torque_constant_nm_per_a: float = 1.58
    current_feedback_v_per_a: float = 1.0
    stator_resistance_ohm: float = 16.0
    stator_inductance_h: float = 41.5e-3
    back_emf_v_s_per_rad: float = 1.315
    rotor_inertia_kgm2: float = 10e-4
    speed_feedback_v_s_per_rad: float = 0.106
    speed_gain_kpv: float = 2.0
    speed_integral_kiv: float = 200.0
    command_v_per_radps: float = 0.106

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ZhaoModelError(f"{f.name} must be a finite number, got {v!r}")
            if f.name == "speed_integral_kiv":
                if v < 0:
                    raise ZhaoModelError(f"{f.name} must be >= 0, got {v}")
            elif v <= 0:
                raise ZhaoModelError(f"{f.name} must be > 0, got {v}")

    def replace(self, **changes: float) -> "ZhaoParams":
        return dataclasses.replace(self, **changes)


def transfer_function(p: ZhaoParams, load_inertia_kgm2: float = 0.0,
                      from_command: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) polynomial coefficients, highest power first, of omega(s) / input(s).

    ``from_command`` True: the input is ``vel_cmd`` in rad/s (includes the command scale);
    False: the input is the command voltage u_v as in the paper's eq. 10.
    """
    kpi, kt = p.current_gain_kpi, p.torque_constant_nm_per_a
    j = p.rotor_inertia_kgm2 + load_inertia_kgm2
    num = np.array([kpi * kt * p.speed_gain_kpv, kpi * kt * p.speed_integral_kiv])
    if from_command:
        num = num * p.command_v_per_radps
    den = np.array([
        j * p.stator_inductance_h,
        j * (p.stator_resistance_ohm + kpi * p.current_feedback_v_per_a),
        p.back_emf_v_s_per_rad * kt + p.speed_feedback_v_s_per_rad * kpi * kt * p.speed_gain_kpv,
        p.speed_feedback_v_s_per_rad * kpi * kt * p.speed_integral_kiv,
    ])
    return num, den


def frequency_response(p: ZhaoParams, freq_hz: np.ndarray,
                       load_inertia_kgm2: float = 0.0) -> np.ndarray:
    """Complex omega / vel_cmd at ``freq_hz`` (the true continuous model)."""
    num, den = transfer_function(p, load_inertia_kgm2)
    s = 2j * np.pi * np.asarray(freq_hz, dtype=float)
    return np.polyval(num, s) / np.polyval(den, s)


def _continuous(p: ZhaoParams, load_inertia_kgm2: float) -> tuple[np.ndarray, np.ndarray]:
    """State x = [z, i, omega, theta] with z the velocity-error integral [V s]; input vel_cmd."""
    kpi, kt, kii = p.current_gain_kpi, p.torque_constant_nm_per_a, p.current_feedback_v_per_a
    ll, r, ke = p.stator_inductance_h, p.stator_resistance_ohm, p.back_emf_v_s_per_rad
    at, kpv, kiv = p.speed_feedback_v_s_per_rad, p.speed_gain_kpv, p.speed_integral_kiv
    j = p.rotor_inertia_kgm2 + load_inertia_kgm2
    c = p.command_v_per_radps
    a = np.zeros((4, 4))
    b = np.zeros(4)
    # dz = c*cmd - alpha_T*omega
    a[0, 2] = -at
    b[0] = c
    # L di = Kpi*(Kpv*(c*cmd - aT*w) + Kiv*z - Kii*i) - R i - KE w
    a[1, 0] = kpi * kiv / ll
    a[1, 1] = -(kpi * kii + r) / ll
    a[1, 2] = -(kpi * kpv * at + ke) / ll
    b[1] = kpi * kpv * c / ll
    a[2, 1] = kt / j
    a[3, 2] = 1.0
    return a, b


class ZhaoDrive:
    """The section-3 drive as a simulation, stepped at ``rate_hz``.

    ``step(vel_cmd)`` / ``step_ramp(vel_cmd)`` take the velocity command [rad/s] and return the
    measured velocity [rad/s] at the end of the step (true velocity plus Gaussian noise of
    ``noise_radps`` standard deviation from a generator seeded with ``seed``).
    """

    def __init__(self, params: ZhaoParams | None = None, rate_hz: float = 2000.0,
                 noise_radps: float = 0.05, seed: int = 0, load_inertia_kgm2: float = 0.0) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ZhaoModelError(f"rate_hz must be > 0, got {rate_hz}")
        if not (math.isfinite(noise_radps) and noise_radps >= 0):
            raise ZhaoModelError(f"noise_radps must be >= 0, got {noise_radps}")
        self.params = params if params is not None else ZhaoParams()
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.noise_radps = float(noise_radps)
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._x = np.zeros(4)
        self._last_cmd = 0.0
        self.time_s = 0.0
        self.set_load_inertia(load_inertia_kgm2)

    # ---- parameters -------------------------------------------------------------------------
    def set_load_inertia(self, load_inertia_kgm2: float) -> None:
        """Change the load inertia on the shaft [kg m^2]; coefficients are recomputed here."""
        if not (math.isfinite(load_inertia_kgm2) and load_inertia_kgm2 >= 0):
            raise ZhaoModelError(f"load inertia must be >= 0 kg m^2, got {load_inertia_kgm2}")
        self.load_inertia_kgm2 = float(load_inertia_kgm2)
        a, b = _continuous(self.params, self.load_inertia_kgm2)
        n = 4
        # Augmented exponential gives the ZOH and the first-order-hold (ramp) input matrices:
        # M = [[A, B, 0], [0, 0, 1/T], [0, 0, 0]] * T.
        m = np.zeros((n + 2, n + 2))
        m[:n, :n] = a * self.period_s
        m[:n, n] = b * self.period_s
        m[n, n + 1] = 1.0
        e = expm(m)
        self._ad = e[:n, :n]
        self._g0 = e[:n, n]          # ZOH input vector: response to a held unit input
        self._g1 = e[:n, n + 1]      # response to a unit ramp 0 -> 1 over the step
        self._a = a
        self._b = b

    def discretisation(self) -> tuple[np.ndarray, np.ndarray]:
        """(Ad, g0) of one step with the command held: x' = Ad x + g0 vel_cmd (copies).

        State x = [z, i, omega, theta]: velocity-error integral [V s], current [A], rotor
        speed [rad/s], rotor angle [rad].
        """
        return self._ad.copy(), self._g0.copy()

    def sine_input_vectors(self, freq_hz: float) -> tuple[np.ndarray, np.ndarray, float, float]:
        """The exact step with a sine command of ``freq_hz`` (the generator's oscillator).

        With the command vel_cmd(t) = u + s(t), s = A sin(w t), and c = A cos(w t) at the
        step's start, one step is ``x' = Ad x + g0 u + gs s + gc c`` and the oscillator turns
        by w T: ``s' = s cos_wt + c sin_wt``, ``c' = c cos_wt - s sin_wt``. Returns
        (gs, gc, cos_wt, sin_wt), from the exponential of the system augmented with (s, c),
        as ``run_sine`` uses; the sine is integrated exactly between the steps.
        """
        if not (math.isfinite(freq_hz) and freq_hz >= 0):
            raise ZhaoModelError(f"sine frequency must be >= 0 Hz, got {freq_hz}")
        w = 2.0 * math.pi * freq_hz
        m = np.zeros((6, 6))
        m[:4, :4] = self._a
        m[:4, 4] = self._b
        m[4, 5] = w
        m[5, 4] = -w
        e = expm(m * self.period_s)
        return (e[:4, 4].copy(), e[:4, 5].copy(), math.cos(w * self.period_s),
                math.sin(w * self.period_s))

    def transfer_function(self) -> tuple[np.ndarray, np.ndarray]:
        """(num, den) of the true omega / vel_cmd at the present load inertia."""
        return transfer_function(self.params, self.load_inertia_kgm2)

    def frequency_response(self, freq_hz: np.ndarray) -> np.ndarray:
        return frequency_response(self.params, freq_hz, self.load_inertia_kgm2)

    # ---- state ------------------------------------------------------------------------------
    def reset(self, reseed: bool = False) -> None:
        """Rotor at rest at position 0, regulators cleared; ``reseed`` restarts the noise."""
        self._x[:] = 0.0
        self._last_cmd = 0.0
        self.time_s = 0.0
        if reseed:
            self._rng = np.random.default_rng(self._seed)

    @property
    def velocity_radps(self) -> float:
        """True rotor speed [rad/s] (no measurement noise)."""
        return float(self._x[2])

    @property
    def position_rad(self) -> float:
        """True rotor angle [rad]."""
        return float(self._x[3])

    @property
    def current_a(self) -> float:
        return float(self._x[1])

    # ---- stepping ---------------------------------------------------------------------------
    def _measure(self) -> float:
        w = float(self._x[2])
        if self.noise_radps > 0.0:
            w += self.noise_radps * float(self._rng.standard_normal())
        return w

    def _check(self, vel_cmd: float) -> float:
        v = float(vel_cmd)
        if not math.isfinite(v):
            raise ZhaoModelError(f"velocity command must be finite, got {vel_cmd!r}")
        return v

    def step(self, vel_cmd: float) -> float:
        """Hold ``vel_cmd`` [rad/s] for one period; return the measured velocity [rad/s]."""
        v = self._check(vel_cmd)
        self._x = self._ad @ self._x + self._g0 * v
        self._last_cmd = v
        self.time_s += self.period_s
        return self._measure()

    def step_ramp(self, vel_cmd: float) -> float:
        """Ramp the command from the previous value to ``vel_cmd`` over one period."""
        v = self._check(vel_cmd)
        u0 = self._last_cmd
        self._x = self._ad @ self._x + self._g0 * u0 + self._g1 * (v - u0)
        self._last_cmd = v
        self.time_s += self.period_s
        return self._measure()

    def run_sine(self, amplitude_radps: float, freq_hz: float, n_samples: int,
                 settle_s: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The signal generator: command A sin(2 pi f t), t from the call, exactly integrated.

        Settles for ``settle_s`` (not recorded), then records ``n_samples`` at ``rate_hz``.
        Returns (t_s, commanded_radps, measured_radps), t measured from the first record.
        """
        if not (math.isfinite(freq_hz) and 0 < freq_hz < self.rate_hz / 2):
            raise ZhaoModelError(
                f"sine frequency {freq_hz} Hz must be in (0, {self.rate_hz / 2:g}) Hz, "
                "the Nyquist limit of the trace rate")
        if n_samples < 1:
            raise ZhaoModelError(f"n_samples must be >= 1, got {n_samples}")
        w = 2.0 * math.pi * freq_hz
        n_settle = int(round(settle_s * self.rate_hz))
        # The generator's sine is part of the exact discretisation: the state is augmented with
        # the oscillator (sin, cos), so the command between trace samples is the true sine, as
        # from a generator running at the current-loop rate, not an interpolation of the samples
        # (linear interpolation would attenuate the fundamental by sinc^2(w T / 2)).
        m = np.zeros((6, 6))
        m[:4, :4] = self._a
        m[:4, 4] = self._b * amplitude_radps
        m[4, 5] = w
        m[5, 4] = -w
        e = expm(m * self.period_s)
        xa = np.zeros(6)
        xa[:4] = self._x
        t0 = self.time_s
        xa[5] = 1.0                      # sin(0) = 0, cos(0) = 1
        t_all = (np.arange(n_settle + n_samples) + 1) * self.period_s
        cmd_all = amplitude_radps * np.sin(w * t_all)
        meas = np.empty(n_samples)
        for k in range(n_settle + n_samples):
            xa = e @ xa
            self._x = xa[:4]
            y = self._measure()
            if k >= n_settle:
                meas[k - n_settle] = y
        self._last_cmd = float(cmd_all[-1])
        self.time_s = t0 + (n_settle + n_samples) * self.period_s
        t = t_all[n_settle:] - t_all[n_settle]
        return t, cmd_all[n_settle:].copy(), meas
