"""ServoAxis: the emulated drive's control cascade on the physical plant, one servo cycle a step.

Per servo cycle (default 2 kHz), in this order (the controller sees the encoder sampled at the
start of the cycle, so there is one cycle of computation delay as on a real drive):

1. sensors: encoder counts (quantised motor angle) -> position; count difference / dt -> first-
   order velocity detection filter -> velocity;
2. setpoint: test-run program, host position target, velocity target or torque target;
   position command filter (first-order, Pr2.22);
3. gain set: set 2 replaces set 1 when gain switching is on and the command has been at rest
   (|cmd vel| < 0.5 mm/s) for 10 ms; set 1 as soon as it moves;
4. position loop P (+ velocity feed-forward) -> velocity PI with
   Kv [N m s/rad] = 2 pi SpdGain J_motor (1 + inertia ratio setting / 100); integral time
   >= 1000 ms is integral off -> torque feed-forward -> torque command filter (first-order)
   -> notch filters 1 and 2 (Pr2.01..2.06, drive_emulator.notch; skipped when off)
   -> limit to min(peak, 0x6072) -> current loop (first-order lag, exact);
5. plant: exact discretisation of the two-mass spring-damper (drive_emulator.dynamics), friction,
   bumps, cogging and noise held over the step;
6. every log period, one record into ``log``.

Readouts are engineering units: mm, mm/s, % of rated torque.

Why this file is longer than 600 lines: it holds one job, the servo cycle, and that cycle is a
single hot loop (``ServoAxis._inner``) over coefficients precomputed beside it
(``_build_plant_coefficients``, ``_apply_params``); splitting them apart would make a reader
hop between files for one formula and cost the loop its local bindings. ``AxisBase`` is the
interface the zhao axis shares.
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import Callable

import numpy as np

from protocol.cia402 import OpMode
from protocol.vendor import TEST_RUN_MODE, supported_drive_modes

from drive_emulator.dynamics import continuous_matrices, discretise
from drive_emulator.log import LogBuffer
from drive_emulator.notch import notch_coefficients, notch_steady_state
from drive_emulator.params import INTEGRAL_OFF_MS, DriveParams, validate_params
from drive_emulator.plant import Plant
from drive_emulator.programs import StopProfile, TestRunConfig, make_program

STANDSTILL_CMD_VEL_MM_S = 0.5      # command at rest for gain switching
STANDSTILL_HOLD_MS = 10.0          # ... for this long
AT_STANDSTILL_ACT_VEL_MM_S = 1.0   # readout at_standstill: |act vel| below this
_NOISE_BLOCK = 8192


class AxisMode(IntEnum):
    DISABLED = 0
    POSITION = 1     # host position target (CSP / PP)
    VELOCITY = 2     # host velocity target (CSV / PV)
    TORQUE = 3       # host torque target (CST)
    TEST_RUN = 4     # built-in motion program (manufacturer mode -1)


class AxisBase:
    """What every simulated axis shares (ServoAxis, drive_emulator.zhao_axis.ZhaoAxis): time,
    mode and enable flags, the parameter set taken at the next step boundary, host targets,
    fault supervision settings, the log period and the stepping entry points. A subclass sets
    the attributes these use in its __init__ and provides ``_advance(n)``.

    What the CANopen device asks of an axis beyond stepping it, so that it needs no knowledge
    of the kind behind it: ``SUPPORTED_MODES`` (the 0x6060 values it runs),
    ``supported_drive_modes`` (the 0x6502 value), ``servo_rate_hz``, and the signal
    generator's sine (``start_sine``, ``stop_sine``, ``run_generator_steps``)."""

    #: modes of operation (0x6060 values) this axis runs; a subclass narrows or widens it
    SUPPORTED_MODES: tuple[int, ...] = ()
    #: the free-running capture (0x2F31) the device attaches; None = none
    capture = None

    @property
    def supported_drive_modes(self) -> int:
        """0x6502 for ``SUPPORTED_MODES``."""
        return supported_drive_modes(self.SUPPORTED_MODES)

    def _log_steps(self) -> int:
        return max(1, int(round(self.log_period_ms / 1000.0 / self.servo_dt_s)))

    @property
    def t_s(self) -> float:
        return self._steps * self.servo_dt_s

    @property
    def steps(self) -> int:
        return self._steps

    @property
    def mode(self) -> AxisMode:
        return self._mode

    @property
    def enabled(self) -> bool:
        return self._enabled

    def set_params(self, params: DriveParams) -> None:
        """Take a whole parameter set; it applies atomically at the next step boundary."""
        if not isinstance(params, DriveParams):
            raise TypeError("set_params needs a DriveParams")
        validate_params(params)
        self._pending_params = params
        self._dirty = True

    def set_position_target(self, pos_mm: float) -> None:
        self._target_pos = float(pos_mm)
        self._dirty = True

    def set_velocity_target(self, vel_mm_s: float) -> None:
        self._target_vel = float(vel_mm_s)
        self._dirty = True

    def set_following_error_window(self, window_mm: float, timeout_ms: float) -> None:
        """Fault when |following error| > window_mm for longer than timeout_ms (inf = off).

        Checked in the position modes (POSITION, TEST_RUN) only.
        """
        self._fe_window_mm = float(window_mm)
        self._fe_timeout_steps = max(0, int(round(timeout_ms / 1000.0 / self.servo_dt_s)))
        self._fe_steps = 0

    def set_overspeed_limit(self, vel_mm_s: float) -> None:
        self._overspeed_mm_s = float(vel_mm_s)

    def clear_faults(self) -> None:
        self.following_error_fault = False
        self.overspeed = False
        self._fe_steps = 0

    def set_log_period(self, period_ms: int) -> None:
        period_ms = int(period_ms)
        if not 1 <= period_ms <= 1000:
            raise ValueError(f"log period must be 1..1000 ms (got {period_ms})")
        self.log_period_ms = period_ms
        self._log_countdown = min(self._log_countdown, self._log_steps())

    @property
    def cmd_pos_mm(self) -> float:
        return self._pf

    @property
    def torque_command_pct(self) -> float:
        """The torque the current loop is commanded, % rated (what the capture 0x2F31
        records); an axis kind with filters after the demand overrides it."""
        return self.trq_demand_pct

    def step(self) -> None:
        """One servo cycle."""
        self.run_steps(1)

    def run(self, seconds: float) -> None:
        """Simulate ``seconds`` (rounded to whole servo cycles)."""
        self.run_steps(int(round(seconds / self.servo_dt_s)))

    def run_steps(self, n: int) -> None:
        """Simulate ``n`` servo cycles. While a capture (``self.capture``, a
        ``drive_emulator.scope.Capture``) records, the cycles run in pieces that end at its
        sample instants; the pieces give the same floating-point result as one run."""
        n = int(n)
        cap = self.capture
        while n > 0:
            if cap is None or not cap.recording:
                self._advance(n)
                return
            k = min(n, cap.steps_to_sample())
            self._advance(k)
            n -= k
            cap.stepped(k, self)


class ServoAxis(AxisBase):
    """The drive's cascade control on the plant; usable alone: ``ServoAxis(plant).run(10.0)``."""

    SUPPORTED_MODES = (int(OpMode.PP), int(OpMode.PV), int(OpMode.CSP), int(OpMode.CSV),
                       int(OpMode.CST), TEST_RUN_MODE)

    def __init__(self, plant: Plant, params: DriveParams = DriveParams(),
                 seed: int | None = None, log_capacity: int = 10000) -> None:
        self.plant = plant
        self.params = params
        self.servo_rate_hz = plant.drive.servo_rate_hz
        self.servo_dt_s = 1.0 / plant.drive.servo_rate_hz
        self.seed = plant.disturbance.seed if seed is None else seed
        self.log = LogBuffer(log_capacity)
        self.log_period_ms = 100
        self.statusword_provider: Callable[[], int] = lambda: 0
        self.param_set = 0
        self.velocity_accel_mm_s2 = 0.0    # ramp limit of velocity targets; 0 = none
        self._rng = np.random.Generator(np.random.PCG64(self.seed))
        self._build_plant_coefficients()
        self._steps = 0
        # physical state (rad, rad/s)
        self._th = 0.0
        self._wm = 0.0
        self._de = 0.0
        self._wl = 0.0
        # sensor state
        self._counts = 0
        self._vel_fb = 0.0
        # controller state (mm, mm/s, mm/s^2, N m)
        self._pf = 0.0
        self._vf = 0.0
        self._af = 0.0
        self._v_ref = 0.0
        self._integ = 0.0
        self._tf = 0.0
        self._tq_cmd = 0.0
        self._tm = 0.0
        self._tl_prev = 0.0
        self._t_dem = 0.0
        self._vcmd = 0.0
        self._still_steps = 0
        self._limited = False
        self._act_trq_meas = 0.0
        # targets and mode
        self._mode = AxisMode.DISABLED
        self._enabled = False
        self._target_pos = 0.0
        self._target_vel = 0.0
        self._target_trq_pct = 0.0
        self._program = None
        self._program_cfg: TestRunConfig | None = None
        self._prog_origin = 0.0
        # faults
        self._fe_window_mm = math.inf
        self._fe_timeout_steps = 0
        self._fe_steps = 0
        self.following_error_fault = False
        self.overspeed = False
        self._overspeed_mm_s = plant.drive.overspeed_rpm / 60.0 * plant.transmission.lead_mm
        # pending changes (applied at a step boundary)
        self._pending_params: DriveParams | None = None
        self._dirty = False
        self._noise_i = _NOISE_BLOCK
        self._noise_load: list[float] = []
        self._noise_trq: list[float] = []
        validate_params(params)
        self._apply_params(params)
        self._log_countdown = self._log_steps()
        self._sum_af = 0.0
        self._sum_trq = 0.0
        self._n_in_period = 0

    # ------------------------------------------------------------------ configuration
    def _build_plant_coefficients(self) -> None:
        p = self.plant
        jm = p.motor.rotor_inertia_kgm2
        jl = p.load_inertia_kgm2
        a, b = continuous_matrices(jm, jl, p.spring_nm_per_rad, p.spring_damping_nm_s_per_rad,
                                   p.load.viscous_friction_nm_s_per_rad, p.rigid)
        ad, bd = discretise(a, b, self.servo_dt_s)
        self._ad = ad
        self._bd = bd
        self._c = tuple(float(v) for v in np.concatenate([ad.ravel(), bd.ravel()]))
        # softening spring (bilinear): beyond the break twist the spring is K/2 plus a constant
        # torque pair F/2; that regime has its own exact matrices, chosen at each step start
        soft = p.load.softening_torque_nm if not p.rigid else 0.0
        if soft > 0.0:
            a2, b2 = continuous_matrices(jm, jl, 0.5 * p.spring_nm_per_rad,
                                         p.spring_damping_nm_s_per_rad,
                                         p.load.viscous_friction_nm_s_per_rad, False)
            ad2, bd2 = discretise(a2, b2, self.servo_dt_s)
            self._c_soft = tuple(float(v) for v in np.concatenate([ad2.ravel(), bd2.ravel()]))
            self._soft_break_rad = soft / p.spring_nm_per_rad
            self._soft_half_nm = 0.5 * soft
        else:
            self._c_soft = self._c
            self._soft_break_rad = math.inf
            self._soft_half_nm = 0.0
        dt = self.servo_dt_s
        self._k_cur = 1.0 - math.exp(-2.0 * math.pi * p.motor.current_loop_bandwidth_hz * dt)
        self._k_velf = 1.0 - math.exp(-2.0 * math.pi * p.sensor.velocity_filter_hz * dt)
        self._rated = p.motor.rated_torque_nm
        self._rad_per_mm = p.rad_per_mm
        self._mm_per_rad = 1.0 / p.rad_per_mm
        cpr = p.sensor.encoder_counts_per_rev
        self._cnt_per_rad = cpr / (2.0 * math.pi)
        self._mm_per_count = p.transmission.lead_mm / cpr
        # friction bumps as a 1 mm lookup table over [lo, hi)
        d = p.disturbance
        bump_nm = d.bump_torque_pct / 100.0 * self._rated
        if d.bump_positions_mm and bump_nm > 0:
            half = d.bump_width_mm / 2.0
            lo = math.floor(min(d.bump_positions_mm) - half) - 1.0
            hi = math.ceil(max(d.bump_positions_mm) + half) + 1.0
            res = min(1.0, d.bump_width_mm / 40.0)
            xs = lo + res * np.arange(int((hi - lo) / res) + 1)
            table = np.zeros_like(xs)
            for c in d.bump_positions_mm:
                u = np.clip((xs - c) / half, -1.0, 1.0)
                table += bump_nm * 0.5 * (1.0 + np.cos(np.pi * u))
            self._bump_lo = float(lo)
            self._bump_inv_res = 1.0 / res
            self._bump_table = [float(v) for v in table]
        else:
            self._bump_lo = 0.0
            self._bump_inv_res = 1.0
            self._bump_table = []
        self._bump_max_nm = max(self._bump_table, default=0.0)
        self._coulomb = p.load.coulomb_friction_nm
        # friction is explicit in the load velocity: the sign is smoothed over w_eps so that
        # F / w_eps * dt / J stays below 1 (no chatter at rest)
        j_side = jl if not p.rigid else jm + jl
        if j_side <= 0:
            j_side = jm
        self._w_eps = max(1e-3, dt * (self._coulomb + self._bump_max_nm) / j_side)
        self._cog_nm = d.cogging_pct / 100.0 * self._rated
        self._cog_n = float(d.cogging_cycles_per_rev)
        self._noise_nm = d.noise_pct / 100.0 * self._rated
        self._trq_noise_pct = p.sensor.torque_noise_pct
        self._delay1 = p.drive.computation_delay_cycles == 1

    def _apply_params(self, p: DriveParams) -> None:
        self.params = p
        dt = self.servo_dt_s
        jset = self.plant.motor.rotor_inertia_kgm2 * (1.0 + p.inertia_ratio_pct / 100.0)
        self._jset = jset
        r = self._rad_per_mm

        def gains(kp: float, f_hz: float, ti_ms: float, tf_ms: float) -> tuple[float, ...]:
            kv = 2.0 * math.pi * f_hz * jset * r          # N m per mm/s
            ki = 0.0 if ti_ms >= INTEGRAL_OFF_MS else 1000.0 / ti_ms
            kf = 1.0 if tf_ms <= 0 else 1.0 - math.exp(-dt / (tf_ms / 1000.0))
            return kp, kv, ki, kf

        self._g1 = gains(p.pos_gain1_per_s, p.spd_gain1_hz, p.spd_int1_ms, p.trq_filt1_ms)
        self._g2 = gains(p.pos_gain2_per_s, p.spd_gain2_hz, p.spd_int2_ms, p.trq_filt2_ms)
        self._vff = p.vff_pct / 100.0
        self._tff = p.tff_pct / 100.0 * jset * r          # N m per mm/s^2
        self._k_cmdf = (1.0 if p.pos_cmd_filter_ms <= 0
                        else 1.0 - math.exp(-dt / (p.pos_cmd_filter_ms / 1000.0)))
        self._tmax = min(self.plant.motor.peak_torque_nm,
                         p.max_torque_pct / 100.0 * self._rated)
        self._gain_switching = bool(p.gain_switching)
        self._cmdtrq_per_acc = jset * r / self._rated * 100.0   # % per mm/s^2
        self._set_notches(p)

    def _set_notches(self, p: DriveParams) -> None:
        """Coefficients of the two notches; a notch whose coefficients change starts from the
        steady state of the torque it filters now (bumpless: no jump when switched on)."""
        rate = self.servo_rate_hz
        new = (notch_coefficients(p.notch1_hz, p.notch1_width, p.notch1_depth_pct, rate),
               notch_coefficients(p.notch2_hz, p.notch2_width, p.notch2_depth_pct, rate))
        old = getattr(self, "_notch", (None, None))
        states = list(getattr(self, "_notch_state", ((0.0, 0.0), (0.0, 0.0))))
        x = self._tf     # the first notch's input; the second's is the first's output
        for i, c in enumerate(new):
            if c is not None and c != old[i]:
                states[i] = notch_steady_state(c, x)
        self._notch = new
        self._notch_state = tuple(states)

    # ------------------------------------------------------------------ public setters
    def set_enabled(self, on: bool) -> None:
        """Power stage on/off; off = no torque, loops reset, command follows the actual position."""
        on = bool(on)
        if on and not self._enabled:
            self._reset_loops()
        if not on:
            self._reset_loops()
            self._program = None
        self._enabled = on
        self._dirty = True

    def set_mode(self, mode: AxisMode) -> None:
        mode = AxisMode(mode)
        if mode == self._mode:
            return
        self._mode = mode
        if mode == AxisMode.POSITION:
            self._target_pos = self._pf
        elif mode == AxisMode.VELOCITY:
            self._v_ref = self._vf
        elif mode == AxisMode.TEST_RUN:
            self._program = None
        self._dirty = True

    def set_torque_target(self, pct: float) -> None:
        self._target_trq_pct = float(pct)
        self._dirty = True

    def start_program(self, cfg: TestRunConfig) -> None:
        """Run a built-in program from the present command position (mode becomes TEST_RUN)."""
        prog = make_program(cfg)
        self._mode = AxisMode.TEST_RUN
        self._program_cfg = cfg
        self._prog_origin = self._pf
        self._program = prog
        self._dirty = True

    def stop_program(self) -> None:
        """Decelerate at the program's acceleration and hold (mode stays TEST_RUN)."""
        if self._program is None or self._program_cfg is None:
            return
        self._program = StopProfile(self._pf - self._prog_origin, self._vf,
                                    self._program_cfg.accel_mm_s2)
        self._dirty = True

    @property
    def program_running(self) -> bool:
        return self._program is not None and not isinstance(self._program, StopProfile)

    # ------------------------------------------------------------------ the generator's sine
    def start_sine(self, amplitude_mm_s: float, freq_hz: float) -> None:
        """Nothing to set up: the cascade takes the sine as its velocity command step by step
        (``run_generator_steps``)."""

    def stop_sine(self) -> None:
        """Nothing to undo (see ``start_sine``); the caller sets the velocity target again."""

    def run_generator_steps(self, n: int, offset_mm_s: float, sine_mm_s: Callable[[float], float],
                            base_step: int) -> None:
        """Run ``n`` steps with the command offset + the generator's sine at the middle of each
        step (``sine_mm_s(step)``, steps counted from the generator start), held over the step."""
        for j in range(n):
            self.set_velocity_target(offset_mm_s + sine_mm_s(base_step + j + 0.5))
            self.run_steps(1)

    def reset_state(self, motor_pos_mm: float = 0.0, motor_vel_mm_s: float = 0.0,
                    twist_mm: float = 0.0, load_vel_mm_s: float | None = None) -> None:
        """Place the plant in a given state (tests, simulation set-up); resets the loops."""
        r = self._rad_per_mm
        self._th = motor_pos_mm * r
        self._wm = motor_vel_mm_s * r
        self._de = 0.0 if self.plant.rigid else twist_mm * r
        self._wl = (motor_vel_mm_s if load_vel_mm_s is None or self.plant.rigid
                    else load_vel_mm_s) * r
        self._counts = math.floor(self._th * self._cnt_per_rad)
        self._vel_fb = motor_vel_mm_s
        self._reset_loops()

    def _reset_loops(self) -> None:
        pos = self._counts * self._mm_per_count
        self._pf = pos
        self._target_pos = pos
        self._vf = 0.0
        self._af = 0.0
        self._v_ref = 0.0
        self._integ = 0.0
        self._tf = 0.0
        self._tm = 0.0
        self._tl_prev = 0.0
        self._t_dem = 0.0
        self._vcmd = 0.0
        self._still_steps = 0
        self._limited = False
        self._notch_state = ((0.0, 0.0), (0.0, 0.0))
        self._tq_cmd = 0.0

    # ------------------------------------------------------------------ readouts
    @property
    def act_pos_mm(self) -> float:
        return self._counts * self._mm_per_count

    @property
    def cmd_vel_mm_s(self) -> float:
        return self._vf

    @property
    def act_vel_mm_s(self) -> float:
        return self._vel_fb

    @property
    def cmd_trq_pct(self) -> float:
        return self._af * self._cmdtrq_per_acc

    @property
    def act_trq_pct(self) -> float:
        return self._act_trq_meas

    @property
    def trq_demand_pct(self) -> float:
        return self._t_dem / self._rated * 100.0

    @property
    def torque_command_pct(self) -> float:
        """The torque command of the last cycle after the torque filter, the notches and the
        limit, % rated: what the current loop takes (one cycle later with the computation
        delay)."""
        return self._tq_cmd / self._rated * 100.0

    @property
    def following_error_mm(self) -> float:
        return self._pf - self._counts * self._mm_per_count

    @property
    def load_pos_mm(self) -> float:
        return (self._th - self._de) * self._mm_per_rad

    @property
    def load_vel_mm_s(self) -> float:
        return self._wl * self._mm_per_rad

    @property
    def motor_pos_mm(self) -> float:
        """Truth (unquantised) motor position."""
        return self._th * self._mm_per_rad

    @property
    def motor_vel_mm_s(self) -> float:
        return self._wm * self._mm_per_rad

    @property
    def twist_rad(self) -> float:
        return self._de

    @property
    def at_standstill(self) -> bool:
        return abs(self._vel_fb) < AT_STANDSTILL_ACT_VEL_MM_S

    @property
    def torque_limited(self) -> bool:
        return self._limited

    @property
    def gain_set(self) -> int:
        """1 or 2: the gain set used in the last cycle."""
        return 2 if (self._gain_switching and self._still_steps >= self._still_hold()) else 1

    def _still_hold(self) -> int:
        return max(1, int(round(STANDSTILL_HOLD_MS / 1000.0 / self.servo_dt_s)))

    def stored_energy_j(self) -> float:
        """Kinetic + spring energy of the plant (truth, for tests)."""
        p = self.plant
        jm, jl = p.motor.rotor_inertia_kgm2, p.load_inertia_kgm2
        if p.rigid:
            return 0.5 * (jm + jl) * self._wm ** 2
        return (0.5 * jm * self._wm ** 2 + 0.5 * jl * self._wl ** 2
                + 0.5 * p.spring_nm_per_rad * self._de ** 2)

    # ------------------------------------------------------------------ stepping
    def _advance(self, n: int) -> None:
        while n > 0:
            if self._pending_params is not None:
                params, self._pending_params = self._pending_params, None
                self._apply_params(params)
                self.param_set += 1
            self._dirty = False
            n -= self._inner(n)

    def _refill_noise(self) -> None:
        self._noise_load = self._rng.standard_normal(_NOISE_BLOCK).tolist()
        self._noise_trq = self._rng.standard_normal(_NOISE_BLOCK).tolist()
        self._noise_i = 0

    def _inner(self, n: int) -> int:  # noqa: C901 - one hot loop on purpose (speed)
        """Run up to n cycles with all state in locals; stops early when a setter was called."""
        (_a00, a01, a02, a03, _a10, a11, a12, a13, _a20, a21, a22, a23, _a30, a31, a32, a33,
         b00, b01, b10, b11, b20, b21, b30, b31) = self._c
        dt = self.servo_dt_s
        inv_dt = 1.0 / dt
        k_cur = self._k_cur
        k_velf = self._k_velf
        cnt_per_rad = self._cnt_per_rad
        mm_per_count = self._mm_per_count
        rated = self._rated
        pct_per_nm = 100.0 / rated
        coulomb = self._coulomb
        inv_w_eps = 1.0 / self._w_eps
        bump_table = self._bump_table
        bump_n = len(bump_table)
        bump_lo = self._bump_lo
        bump_inv_res = self._bump_inv_res
        mm_per_rad = self._mm_per_rad
        cog_nm = self._cog_nm
        cog_n = self._cog_n
        noise_nm = self._noise_nm
        trq_noise = self._trq_noise_pct
        sin = math.sin
        (_s00, s01, s02, s03, _s10, s11, s12, s13, _s20, s21, s22, s23, _s30, s31, s32, s33,
         r00, r01, r10, r11, r20, r21, r30, r31) = self._c_soft
        soft_break = self._soft_break_rad
        soft_half = self._soft_half_nm
        half_dt = 0.5 * dt
        floor = math.floor
        kp1, kv1, ki1, kf1 = self._g1
        kp2, kv2, ki2, kf2 = self._g2
        switching = self._gain_switching
        hold = self._still_hold()
        vff = self._vff
        tff = self._tff
        k_cmdf = self._k_cmdf
        tmax = self._tmax
        cmdtrq_per_acc = self._cmdtrq_per_acc
        n1, n2 = self._notch
        (n1s1, n1s2), (n2s1, n2s2) = self._notch_state
        if n1 is not None:
            n1b0, n1b1, n1b2, n1a1, n1a2 = n1
        if n2 is not None:
            n2b0, n2b1, n2b2, n2a1, n2a2 = n2
        notch1 = n1 is not None
        notch2 = n2 is not None
        tq_cmd = self._tq_cmd
        enabled = self._enabled
        mode = int(self._mode) if enabled else 0
        target_pos = self._target_pos
        target_vel = self._target_vel
        target_trq = self._target_trq_pct / 100.0 * rated
        vel_ramp = self.velocity_accel_mm_s2 * dt
        program = self._program
        prog_next = program.next if program is not None else None
        origin = self._prog_origin
        fe_window = self._fe_window_mm
        fe_timeout = self._fe_timeout_steps
        fe_steps = self._fe_steps
        overspeed_lim = self._overspeed_mm_s
        log = self.log
        log_append = log.append
        log_steps = self._log_steps()
        countdown = self._log_countdown
        sum_af = self._sum_af
        sum_trq = self._sum_trq
        n_in_period = self._n_in_period
        status = self.statusword_provider
        param_set = self.param_set
        th, wm, de, wl = self._th, self._wm, self._de, self._wl
        counts = self._counts
        vel_fb = self._vel_fb
        pf, vf, af = self._pf, self._vf, self._af
        v_ref = self._v_ref
        integ = self._integ
        tf = self._tf
        tm = self._tm
        tl_prev = self._tl_prev
        delay1 = self._delay1
        t_dem = self._t_dem
        vcmd = self._vcmd
        still = self._still_steps
        limited = self._limited
        noise_i = self._noise_i
        noise_load = self._noise_load
        noise_trq = self._noise_trq
        act_trq = self._act_trq_meas
        steps = self._steps
        done = 0
        while done < n:
            if self._dirty:
                break
            if noise_i >= _NOISE_BLOCK:
                self._refill_noise()
                noise_load = self._noise_load
                noise_trq = self._noise_trq
                noise_i = 0
            # ---- sensors (sampled at the start of the cycle)
            c_new = floor(th * cnt_per_rad)
            pos_fb = c_new * mm_per_count
            vel_fb += k_velf * ((c_new - counts) * mm_per_count * inv_dt - vel_fb)
            counts = c_new
            # ---- setpoint
            if mode == 4:
                if prog_next is not None:
                    p, v, a = prog_next(dt)
                    p += origin
                else:
                    p, v, a = pf, 0.0, 0.0
                if k_cmdf == 1.0:
                    pf, vf, af = p, v, a
                else:
                    pf += k_cmdf * (p - pf)
                    vf += k_cmdf * (v - vf)
                    af += k_cmdf * (a - af)
            elif mode == 1:
                pn = pf + k_cmdf * (target_pos - pf)
                vn = (pn - pf) * inv_dt
                af = (vn - vf) * inv_dt
                pf, vf = pn, vn
            elif mode == 2:
                dv = target_vel - v_ref
                if vel_ramp > 0.0:
                    if dv > vel_ramp:
                        dv = vel_ramp
                    elif dv < -vel_ramp:
                        dv = -vel_ramp
                v_ref += dv
                af = dv * inv_dt
                vf = v_ref
                pf += v_ref * dt
            else:
                # disabled or torque control: the command follows the actual position, so
                # a later switch to a position mode starts without a jump
                pf = pos_fb
                vf = 0.0
                af = 0.0
            # ---- gain set
            if -0.5 < vf < 0.5:
                still += 1
            else:
                still = 0
            if switching and still >= hold:
                kp, kv, ki, kf = kp2, kv2, ki2, kf2
            else:
                kp, kv, ki, kf = kp1, kv1, ki1, kf1
            # ---- control cascade
            if mode == 0:
                t_dem = 0.0
                tf = 0.0
                n1s1 = n1s2 = n2s1 = n2s2 = 0.0
                tq_cmd = 0.0
                tm = 0.0
                tl_prev = 0.0
                integ = 0.0
                limited = False
            else:
                if mode == 3:
                    t_dem = target_trq
                else:
                    if mode == 2:
                        vcmd = v_ref
                    else:
                        vcmd = kp * (pf - pos_fb) + vff * vf
                    ev = vcmd - vel_fb
                    integ += ev * dt
                    t_dem = kv * (ev + ki * integ) + tff * af
                    if ki != 0.0 and (t_dem > tmax or t_dem < -tmax):
                        # conditional integration: no wind-up while saturated
                        integ -= ev * dt
                    if ki == 0.0:
                        integ = 0.0
                tf += kf * (t_dem - tf)
                tn = tf
                if notch1:      # direct form II transposed
                    y = n1b0 * tn + n1s1
                    n1s1 = n1b1 * tn - n1a1 * y + n1s2
                    n1s2 = n1b2 * tn - n1a2 * y
                    tn = y
                if notch2:
                    y = n2b0 * tn + n2s1
                    n2s1 = n2b1 * tn - n2a1 * y + n2s2
                    n2s2 = n2b2 * tn - n2a2 * y
                    tn = y
                if tn > tmax:
                    tl = tmax
                    limited = True
                elif tn < -tmax:
                    tl = -tmax
                    limited = True
                else:
                    tl = tn
                    limited = False
                tq_cmd = tl
                if delay1:
                    tl, tl_prev = tl_prev, tl
                tm += k_cur * (tl - tm)
            # ---- disturbances (held over the step)
            s = wl * inv_w_eps
            if s > 1.0:
                s = 1.0
            elif s < -1.0:
                s = -1.0
            fric = coulomb
            if bump_n:
                j = int(((th - de) * mm_per_rad - bump_lo) * bump_inv_res)
                if 0 <= j < bump_n:
                    fric += bump_table[j]
            t_load = noise_nm * noise_load[noise_i] - fric * s
            u0 = tm + cog_nm * sin(cog_n * th)

            act_trq = tm * pct_per_nm + trq_noise * noise_trq[noise_i]
            noise_i += 1
            # ---- plant (exact ZOH, in the spring regime of the predicted mid-step twist)
            de_mid = de + half_dt * (wm - wl)
            if -soft_break <= de_mid <= soft_break:
                th, wm, de, wl = (
                    th + a01 * wm + a02 * de + a03 * wl + b00 * u0 + b01 * t_load,
                    a11 * wm + a12 * de + a13 * wl + b10 * u0 + b11 * t_load,
                    a21 * wm + a22 * de + a23 * wl + b20 * u0 + b21 * t_load,
                    a31 * wm + a32 * de + a33 * wl + b30 * u0 + b31 * t_load,
                )
            else:
                # K/2 spring plus the constant pair F/2 (against the twist on the motor)
                h = soft_half if de_mid > 0.0 else -soft_half
                u0 -= h
                t_load += h
                th, wm, de, wl = (
                    th + s01 * wm + s02 * de + s03 * wl + r00 * u0 + r01 * t_load,
                    s11 * wm + s12 * de + s13 * wl + r10 * u0 + r11 * t_load,
                    s21 * wm + s22 * de + s23 * wl + r20 * u0 + r21 * t_load,
                    s31 * wm + s32 * de + s33 * wl + r30 * u0 + r31 * t_load,
                )
            steps += 1
            done += 1
            # ---- supervision
            fe = pf - pos_fb
            if (fe > fe_window or fe < -fe_window) and (mode == 1 or mode == 4):
                fe_steps += 1
                if fe_steps > fe_timeout:
                    self.following_error_fault = True
            else:
                fe_steps = 0
            if vel_fb > overspeed_lim or vel_fb < -overspeed_lim:
                self.overspeed = True
            # ---- 100 ms log
            countdown -= 1
            sum_af += af
            sum_trq += act_trq
            n_in_period += 1
            if countdown <= 0:
                # torques are the means over the log period (velocities and positions are
                # instantaneous): the samples then carry the period's impulse, which is what
                # the tuner's eq. 5 compares, and a ringing mode averages out of them
                inv_n = 1.0 / n_in_period
                # what the statusword provider reads (torque limit, following error) as of
                # this cycle, not of the start of this run of cycles: the record is then the
                # same however the cycles were grouped (a capture runs them in pieces)
                self._limited = limited
                self._pf = pf
                self._counts = counts
                log_append(int(round(steps * dt * 1000.0)), vf, vel_fb, pf, pos_fb,
                           sum_af * inv_n * cmdtrq_per_acc, sum_trq * inv_n, fe, status(),
                           param_set)
                countdown = log_steps
                sum_af = 0.0
                sum_trq = 0.0
                n_in_period = 0
        # write the state back
        self._th, self._wm, self._de, self._wl = th, wm, de, wl
        self._counts = counts
        self._vel_fb = vel_fb
        self._pf, self._vf, self._af = pf, vf, af
        self._v_ref = v_ref
        self._integ = integ
        self._tf = tf
        self._notch_state = ((n1s1, n1s2), (n2s1, n2s2))
        self._tq_cmd = tq_cmd
        self._tm = tm
        self._tl_prev = tl_prev
        self._t_dem = t_dem
        self._vcmd = vcmd
        self._still_steps = still
        self._limited = limited
        self._noise_i = noise_i
        self._act_trq_meas = act_trq
        self._steps = steps
        self._fe_steps = fe_steps
        self._log_countdown = countdown
        self._sum_af = sum_af
        self._sum_trq = sum_trq
        self._n_in_period = n_in_period
        return done
