"""ZhaoAxis: the "zhao" plant kind behind the CANopen device (seed 000 section 3 drive).

The drive of ``drive_emulator.zhao`` (a velocity PI, a proportional current loop, the stator
and the rotor) stepped with ``ZhaoDrive``'s exact discretisation at ``ZHAO_SERVO_RATE_HZ``
(8 kHz). It offers the part of ``ServoAxis``'s interface that ``drive_emulator.device`` uses, so
the device puts either behind the same object dictionary (``[model] kind`` of the plant file).

Units: the axis speaks the device's mm, mm/s and % of rated torque; the model speaks rad and
rad/s, converted with the screw lead ``[zhao] lead_mm`` (rad/s = mm/s * 2 pi / lead_mm).

==========================  =====================================================================
behaviour                   what the zhao axis does
==========================  =====================================================================
velocity command            the target (PV: ramped with ``velocity_accel_mm_s2``; CSV: as set),
                            held over each servo step (zero-order hold), plus the signal
                            generator's sine (``start_sine``) integrated exactly between steps
measured velocity           true rotor speed + seeded Gaussian noise (``[zhao] noise_radps``)
position                    rotor angle, quantised to ``[sensor] encoder_counts_per_rev`` counts
torque (actual)             K_T i as % of ``[motor] rated_torque_nm`` (1.27 N m by default)
torque (demand)             K_T u_i / Kii: the current the current loop is asked for, as torque
commanded torque (log)      (J' + load) x commanded angular acceleration, % of rated
POSITION mode               hold: velocity command 0 (the drive has no position loop; the
                            velocity PI holds the rotor); the device uses it for "no mode"
disabled                    power stage off: i = 0, regulators cleared; the model has no
                            friction, so the rotor coasts at its speed
drive parameters 0x3xxx     accepted and kept (``set_params``, ``param_set`` counts them) but do
                            not act on the model: its gains are the plant file's Kpv and Kiv
torque limit                none (``torque_limited`` is always False)
test-run programs           refused (``start_program`` raises ProgramError)
==========================  =====================================================================
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from protocol.cia402 import OpMode

from drive_emulator.axis import AT_STANDSTILL_ACT_VEL_MM_S, AxisBase, AxisMode
from drive_emulator.log import LogBuffer
from drive_emulator.params import DriveParams, validate_params
from drive_emulator.plant import Plant, PlantError
from drive_emulator.programs import ProgramError, TestRunConfig
from drive_emulator.zhao import ZhaoDrive

__all__ = ["ZHAO_SERVO_RATE_HZ", "ZhaoAxis"]

ZHAO_SERVO_RATE_HZ = 8000.0
_NOISE_BLOCK = 8192


class ZhaoAxis(AxisBase):
    """The zhao drive as an axis: ``ZhaoAxis(plant).run_steps(8000)`` simulates one second."""

    #: a velocity-mode amplifier: PV and CSV only (0x6502 bits 2 and 8)
    SUPPORTED_MODES = (int(OpMode.PV), int(OpMode.CSV))

    def __init__(self, plant: Plant, params: DriveParams = DriveParams(),
                 seed: int | None = None, log_capacity: int = 10000) -> None:
        if not plant.is_zhao:
            raise PlantError('model.kind: ZhaoAxis needs a plant of kind "zhao"')
        z = plant.zhao
        self.plant = plant
        self.params = params
        self.servo_rate_hz = ZHAO_SERVO_RATE_HZ
        self.servo_dt_s = 1.0 / ZHAO_SERVO_RATE_HZ
        self.seed = plant.disturbance.seed if seed is None else seed
        self.model = ZhaoDrive(z.params, rate_hz=ZHAO_SERVO_RATE_HZ, noise_radps=z.noise_radps,
                               seed=self.seed, load_inertia_kgm2=z.load_inertia_kgm2)
        self.log = LogBuffer(log_capacity)
        self.log_period_ms = 100
        self.statusword_provider: Callable[[], int] = lambda: 0
        self.param_set = 0
        self.velocity_accel_mm_s2 = 0.0
        validate_params(params)
        ad, g0 = self.model.discretisation()
        self._ad = tuple(float(v) for v in ad.ravel())
        self._g0 = tuple(float(v) for v in g0)
        zp = z.params
        self._noise = z.noise_radps
        self._rng = np.random.default_rng(self.seed)
        self._noise_buf: list[float] = []
        self._noise_i = _NOISE_BLOCK
        self._rad_per_mm = 2.0 * math.pi / z.lead_mm
        self._mm_per_rad = z.lead_mm / (2.0 * math.pi)
        cpr = plant.sensor.encoder_counts_per_rev
        self._cnt_per_rad = cpr / (2.0 * math.pi)
        self._mm_per_count = z.lead_mm / cpr
        self._kt = zp.torque_constant_nm_per_a
        self._pct_per_nm = 100.0 / plant.motor.rated_torque_nm
        # current demand: u_i = Kpv (c u - aT w) + Kiv z, i_ref = u_i / Kii
        self._kpv_c = zp.speed_gain_kpv * zp.command_v_per_radps
        self._kpv_at = zp.speed_gain_kpv * zp.speed_feedback_v_s_per_rad
        self._kiv = zp.speed_integral_kiv
        self._inv_kii = 1.0 / zp.current_feedback_v_per_a
        self._j_total = zp.rotor_inertia_kgm2 + z.load_inertia_kgm2
        self._overspeed_mm_s = plant.drive.overspeed_rpm / 60.0 * z.lead_mm
        self._steps = 0
        # model state [z, i, w, th] and the measured speed
        self._x = [0.0, 0.0, 0.0, 0.0]
        self._w_meas = 0.0
        # command state: target, ramped reference [mm/s], command position [mm]
        self._mode = AxisMode.DISABLED
        self._enabled = False
        self._target_vel = 0.0
        self._target_pos = 0.0
        self._target_trq_pct = 0.0
        self._v_ref = 0.0
        self._pf = 0.0
        self._af = 0.0              # commanded acceleration [mm/s^2]
        self._u_prev = 0.0          # total command of the last step [rad/s]
        # generator oscillator [rad/s]: s = A sin(w t), c = A cos(w t)
        self._sine_on = False
        self._s = 0.0
        self._c = 0.0
        self._gs = (0.0, 0.0, 0.0, 0.0)
        self._gc = (0.0, 0.0, 0.0, 0.0)
        self._cos_wt = 1.0
        self._sin_wt = 0.0
        # supervision
        self._fe_window_mm = math.inf
        self._fe_timeout_steps = 0
        self._fe_steps = 0
        self.following_error_fault = False
        self.overspeed = False
        self._pending_params: DriveParams | None = None
        self._dirty = False
        self._log_countdown = self._log_steps()
        self._sum_af = 0.0
        self._sum_trq = 0.0
        self._n_in_period = 0

    # ------------------------------------------------------------------ ServoAxis interface
    def set_enabled(self, on: bool) -> None:
        on = bool(on)
        if not on or not self._enabled:
            self._reset_loops()
        if not on:
            self.stop_sine()
        self._enabled = on
        self._dirty = True

    def set_mode(self, mode: AxisMode) -> None:
        mode = AxisMode(mode)
        if mode in (AxisMode.TORQUE, AxisMode.TEST_RUN):
            raise ValueError(f"the zhao drive has no {mode.name} mode (PV and CSV only)")
        if mode == self._mode:
            return
        self._mode = mode
        if mode == AxisMode.POSITION:
            self._pf = self.act_pos_mm
            self._target_pos = self._pf
        elif mode == AxisMode.VELOCITY:
            self._v_ref = self._u_prev * self._mm_per_rad
        self._dirty = True

    def set_torque_target(self, pct: float) -> None:
        self._target_trq_pct = float(pct)

    def start_program(self, cfg: TestRunConfig) -> None:
        raise ProgramError("the zhao drive has no test-run programs")

    def stop_program(self) -> None:
        return

    @property
    def program_running(self) -> bool:
        return False

    def _reset_loops(self) -> None:
        x = self._x
        x[0] = 0.0
        x[1] = 0.0
        self._pf = self.act_pos_mm
        self._target_pos = self._pf
        self._v_ref = 0.0
        self._af = 0.0
        self._u_prev = 0.0

    # ------------------------------------------------------------------ the generator's sine
    def start_sine(self, amplitude_mm_s: float, freq_hz: float) -> None:
        """Add A sin(2 pi f t) to the velocity command, t = 0 now, exact between the steps."""
        gs, gc, cos_wt, sin_wt = self.model.sine_input_vectors(freq_hz)
        self._gs = tuple(float(v) for v in gs)
        self._gc = tuple(float(v) for v in gc)
        self._cos_wt, self._sin_wt = cos_wt, sin_wt
        self._s = 0.0
        self._c = float(amplitude_mm_s) * self._rad_per_mm
        self._sine_on = True
        self._dirty = True

    def stop_sine(self) -> None:
        self._sine_on = False
        self._s = 0.0
        self._c = 0.0
        self._dirty = True

    def run_generator_steps(self, n: int, offset_mm_s: float, sine_mm_s: Callable[[float], float],
                            base_step: int) -> None:
        """Run ``n`` steps; the axis adds its own sine (``start_sine``), exact between the steps,
        to the velocity target (the offset), so the device's sample of it is not needed."""
        self.run_steps(n)

    @property
    def sine_mm_s(self) -> float:
        """The generator's sine at the present instant [mm/s] (0 when off)."""
        return self._s * self._mm_per_rad

    # ------------------------------------------------------------------ readouts
    @property
    def act_pos_mm(self) -> float:
        return math.floor(self._x[3] * self._cnt_per_rad) * self._mm_per_count

    @property
    def cmd_vel_mm_s(self) -> float:
        """The velocity command now: the (ramped) target plus the generator's sine."""
        if not self._enabled or self._mode != AxisMode.VELOCITY:
            return 0.0
        return self._v_ref + self._s * self._mm_per_rad

    @property
    def act_vel_mm_s(self) -> float:
        return self._w_meas * self._mm_per_rad

    @property
    def cmd_trq_pct(self) -> float:
        return self._af * self._rad_per_mm * self._j_total * self._pct_per_nm

    @property
    def act_trq_pct(self) -> float:
        return self._kt * self._x[1] * self._pct_per_nm

    @property
    def trq_demand_pct(self) -> float:
        if not self._enabled:
            return 0.0
        z, _, w, _ = self._x
        u_i = self._kpv_c * self._u_prev - self._kpv_at * w + self._kiv * z
        return self._kt * u_i * self._inv_kii * self._pct_per_nm

    @property
    def torque_command_pct(self) -> float:
        """The torque the current loop is commanded (the torque demand; this model has no
        torque filter or notch), % rated: what the capture 0x2F31 records."""
        return self.trq_demand_pct

    @property
    def following_error_mm(self) -> float:
        return self._pf - self.act_pos_mm

    @property
    def motor_pos_mm(self) -> float:
        """Truth (unquantised) rotor position."""
        return self._x[3] * self._mm_per_rad

    @property
    def motor_vel_mm_s(self) -> float:
        """Truth (noise-free) rotor speed."""
        return self._x[2] * self._mm_per_rad

    @property
    def at_standstill(self) -> bool:
        return abs(self.act_vel_mm_s) < AT_STANDSTILL_ACT_VEL_MM_S

    @property
    def torque_limited(self) -> bool:
        return False

    # ------------------------------------------------------------------ stepping
    def _advance(self, n: int) -> None:
        while n > 0:
            if self._pending_params is not None:
                self.params, self._pending_params = self._pending_params, None
                self.param_set += 1
            self._dirty = False
            n -= self._inner(n)

    def _inner(self, n: int) -> int:  # noqa: C901 - one hot loop on purpose (speed)
        """Up to n steps with the state in locals; stops early when a setter was called."""
        (a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23,
         a30, a31, a32, a33) = self._ad
        g0, g1, g2, g3 = self._g0
        sine_on = self._sine_on
        gs0, gs1, gs2, gs3 = self._gs
        gc0, gc1, gc2, gc3 = self._gc
        cw, sw = self._cos_wt, self._sin_wt
        s, c = self._s, self._c
        dt = self.servo_dt_s
        inv_dt = 1.0 / dt
        rad_per_mm = self._rad_per_mm
        mm_per_rad = self._mm_per_rad
        mm_per_count = self._mm_per_count
        cnt_per_rad = self._cnt_per_rad
        floor = math.floor
        noise = self._noise
        noise_buf = self._noise_buf
        noise_i = self._noise_i
        enabled = self._enabled
        mode = int(self._mode) if enabled else 0
        target_vel = self._target_vel
        vel_ramp = self.velocity_accel_mm_s2 * dt
        v_ref = self._v_ref
        pf = self._pf
        af = self._af
        u_prev = self._u_prev
        fe_window = self._fe_window_mm
        fe_timeout = self._fe_timeout_steps
        fe_steps = self._fe_steps
        overspeed_rad = self._overspeed_mm_s * rad_per_mm
        trq_pct_per_a = self._kt * self._pct_per_nm
        cmdtrq_per_acc = rad_per_mm * self._j_total * self._pct_per_nm
        log_append = self.log.append
        log_steps = self._log_steps()
        countdown = self._log_countdown
        sum_af = self._sum_af
        sum_trq = self._sum_trq
        n_in_period = self._n_in_period
        status = self.statusword_provider
        param_set = self.param_set
        z, i, w, th = self._x
        w_meas = self._w_meas
        steps = self._steps
        done = 0
        while done < n:
            if self._dirty:
                break
            # ---- velocity command over this step [mm/s], held; the sine is added exactly
            if mode == 2:
                dv = target_vel - v_ref
                if vel_ramp > 0.0:
                    if dv > vel_ramp:
                        dv = vel_ramp
                    elif dv < -vel_ramp:
                        dv = -vel_ramp
                v_ref += dv
                u = v_ref * rad_per_mm
                u_tot = u + s if sine_on else u
                pf += u_tot * mm_per_rad * dt
            else:
                u = 0.0
                u_tot = 0.0
            af = (u_tot - u_prev) * mm_per_rad * inv_dt
            u_prev = u_tot
            # ---- the drive (exact discretisation; power stage off: no current, no regulator)
            if mode != 0:
                if sine_on:
                    z, i, w, th = (
                        a00 * z + a01 * i + a02 * w + a03 * th + g0 * u + gs0 * s + gc0 * c,
                        a10 * z + a11 * i + a12 * w + a13 * th + g1 * u + gs1 * s + gc1 * c,
                        a20 * z + a21 * i + a22 * w + a23 * th + g2 * u + gs2 * s + gc2 * c,
                        a30 * z + a31 * i + a32 * w + a33 * th + g3 * u + gs3 * s + gc3 * c,
                    )
                    s, c = s * cw + c * sw, c * cw - s * sw
                else:
                    z, i, w, th = (
                        a00 * z + a01 * i + a02 * w + a03 * th + g0 * u,
                        a10 * z + a11 * i + a12 * w + a13 * th + g1 * u,
                        a20 * z + a21 * i + a22 * w + a23 * th + g2 * u,
                        a30 * z + a31 * i + a32 * w + a33 * th + g3 * u,
                    )
            else:
                z = 0.0
                i = 0.0
                th += w * dt
            if mode == 1:
                pf = self._target_pos
            elif mode == 0:
                pf = floor(th * cnt_per_rad) * mm_per_count
            # ---- measurement
            if noise > 0.0:
                if noise_i >= _NOISE_BLOCK:
                    noise_buf = self._rng.standard_normal(_NOISE_BLOCK).tolist()
                    self._noise_buf = noise_buf
                    noise_i = 0
                w_meas = w + noise * noise_buf[noise_i]
                noise_i += 1
            else:
                w_meas = w
            steps += 1
            done += 1
            # ---- supervision
            if mode == 1:
                fe = pf - floor(th * cnt_per_rad) * mm_per_count
                if fe > fe_window or fe < -fe_window:
                    fe_steps += 1
                    if fe_steps > fe_timeout:
                        self.following_error_fault = True
                else:
                    fe_steps = 0
            if w_meas > overspeed_rad or w_meas < -overspeed_rad:
                self.overspeed = True
            # ---- log
            countdown -= 1
            sum_af += af
            sum_trq += i * trq_pct_per_a
            n_in_period += 1
            if countdown <= 0:
                inv_n = 1.0 / n_in_period
                pos = floor(th * cnt_per_rad) * mm_per_count
                log_append(int(round(steps * dt * 1000.0)), u_tot * mm_per_rad,
                           w_meas * mm_per_rad, pf, pos, sum_af * inv_n * cmdtrq_per_acc,
                           sum_trq * inv_n, pf - pos, status(), param_set)
                countdown = log_steps
                sum_af = 0.0
                sum_trq = 0.0
                n_in_period = 0
        self._x = [z, i, w, th]
        self._w_meas = w_meas
        self._s, self._c = s, c
        self._noise_i = noise_i
        self._v_ref = v_ref
        self._pf = pf
        self._af = af
        self._u_prev = u_prev
        self._fe_steps = fe_steps
        self._steps = steps
        self._log_countdown = countdown
        self._sum_af = sum_af
        self._sum_trq = sum_trq
        self._n_in_period = n_in_period
        return done
