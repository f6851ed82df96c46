"""The Delta robot of Zhao et al. (2015) as one machine of three drives: the section-3 servo
amplifier (``drive_emulator.zhao``, Table 3) on each motor, the three coupled through the rigid
mechanism of ``drive_emulator.delta``.

Per axis i, in the drive's own units (the equations of ``drive_emulator.zhao``)::

    e_v,i = c_cmd vel_cmd,i - alpha_T omega_m,i              velocity error voltage [V]
    z_i'  = e_v,i                                            velocity PI integral [V s]
    u_i   = Kpv e_v,i + Kiv z_i                              current command voltage [V]
    L i_i' = Kpi (u_i - Kii i_i) - R i_i - K_E omega_m,i     stator circuit
    omega_m,i = j th_i'                                      rotor rigid with its link

and the mechanism: (M(th) + j^2 J' E_3) th'' = j K_T i + (Coriolis and gravity terms of eq. 9),
``DeltaRobot.forward_dynamics``, so each motor feels the configuration-dependent inertia of
eq. 19 and the coupling to the other two at every servo step, where the paper's simulation
replaces J' by J' + I_L(i, i). The state (th, th', i, z) is integrated by classic Runge-Kutta at
the servo rate (8 kHz, the zhao axis's rate) with the velocity commands held.

The drives are velocity-mode amplifiers, as on the paper's prototype (the NI motion controller
closes the PD + feed-forward position loop, Fig. 3): ``step_sync(vel_cmd_radps, period_s)`` is one
SYNC period of cyclic synchronous velocity, the three commands taking effect together and held
over the period; the motor angles are sampled at its end, quantised by each encoder. This is the
interface of the multi-axis machines of issue 16 (``n_axes``, ``step_sync``, ``motor_rad``,
``motor_counts``, ``time_s``) with velocity set-points where the SCARA's drives take positions.

At start the machine is at rest at the given plate position with each velocity integrator
holding its axis against gravity (the currents of the static torques), so a zero command keeps
it still.
"""

from __future__ import annotations

import math

import numpy as np

from drive_emulator.delta import DeltaMechanism, DeltaModelError, DeltaRobot
from drive_emulator.zhao import ZhaoParams

__all__ = ["DeltaMachine", "DELTA_SERVO_RATE_HZ"]

DELTA_SERVO_RATE_HZ = 8000.0        # as the single zhao axis (ZHAO_SERVO_RATE_HZ)


class DeltaMachine:
    """Three section-3 drives on the Delta mechanism, stepped together at the servo rate.

    =========================  =========  ==========  =========================================
    argument                   unit       default     meaning
    =========================  =========  ==========  =========================================
    robot                      -          Tables 1-2  the mechanism (``DeltaRobot``)
    drive                      -          Table 3     the servo amplifier (``ZhaoParams``), the
                                                      same on the three axes; its rotor inertia
                                                      J' turns rigidly with the link
    plate_m                    m          (0,0,-0.9)  start position of the plate, at rest
    servo_rate_hz              Hz         8000        integration rate
    encoder_counts_per_rev     counts     2^20        motor encoder (as the single zhao axis)
    =========================  =========  ==========  =========================================
    """

    n_axes = 3

    def __init__(self, robot: DeltaRobot | None = None, drive: ZhaoParams | None = None,
                 plate_m: tuple[float, float, float] = (0.0, 0.0, -0.9),
                 servo_rate_hz: float = DELTA_SERVO_RATE_HZ,
                 encoder_counts_per_rev: int = 1 << 20) -> None:
        if not (math.isfinite(servo_rate_hz) and servo_rate_hz > 0):
            raise DeltaModelError(f"servo_rate_hz must be > 0, got {servo_rate_hz!r}")
        if not (isinstance(encoder_counts_per_rev, int) and encoder_counts_per_rev >= 16):
            raise DeltaModelError("encoder_counts_per_rev must be an integer >= 16")
        self.robot = robot or DeltaRobot()
        self.drive = drive or ZhaoParams()
        self.mech = DeltaMechanism(self.robot, self.drive.rotor_inertia_kgm2, plate_m)
        self.dt_s = 1.0 / servo_rate_hz
        self.encoder_counts_per_rev = encoder_counts_per_rev
        self.time_s = 0.0
        d = self.drive
        self._j = self.robot.inertia.reduction
        self._ktj = d.torque_constant_nm_per_a * self._j       # link torque per ampere
        # equilibrium at rest: the currents of the static torques, the integrators that hold them
        hold = self.robot.inverse_dynamics(self.mech.plate_m(), np.zeros(3), np.zeros(3))
        self.current_a = [float(t) / self._ktj for t in hold]
        ui_per_a = d.stator_resistance_ohm / d.current_gain_kpi + d.current_feedback_v_per_a
        if d.speed_integral_kiv > 0:
            self.integral_vs = [i * ui_per_a / d.speed_integral_kiv for i in self.current_a]
        else:
            self.integral_vs = [0.0, 0.0, 0.0]

    # ---- the drives' electrical and velocity-loop part ------------------------------------------
    def _drive_rates(self, w_link, cur, integ, cmd):
        d = self.drive
        di, dz = [], []
        for k in range(3):
            wm = self._j * w_link[k]
            ev = d.command_v_per_radps * cmd[k] - d.speed_feedback_v_s_per_rad * wm
            ui = d.speed_gain_kpv * ev + d.speed_integral_kiv * integ[k]
            v = d.current_gain_kpi * (ui - d.current_feedback_v_per_a * cur[k])
            di.append((v - d.stator_resistance_ohm * cur[k] - d.back_emf_v_s_per_rad * wm)
                      / d.stator_inductance_h)
            dz.append(ev)
        return di, dz

    def _rates(self, th, w, cur, integ, cmd):
        di, dz = self._drive_rates(w, cur, integ, cmd)
        _, acc = self.mech.derivative(th, w, [self._ktj * c for c in cur])
        return w, acc, di, dz

    def step(self, vel_cmd_radps) -> None:
        """One servo step (RK4, ``dt_s``) with the three motor-side velocity commands [rad/s]."""
        cmd = [float(c) for c in vel_cmd_radps]
        if len(cmd) != 3 or not all(math.isfinite(c) for c in cmd):
            raise DeltaModelError("the Delta machine takes three finite velocity commands [rad/s]")
        h = self.dt_s
        s0 = (list(self.mech.theta_rad), list(self.mech.omega_radps), self.current_a,
              self.integral_vs)
        k1 = self._rates(*s0, cmd)
        s1 = [[s0[p][k] + 0.5 * h * k1[p][k] for k in range(3)] for p in range(4)]
        k2 = self._rates(*s1, cmd)
        s2 = [[s0[p][k] + 0.5 * h * k2[p][k] for k in range(3)] for p in range(4)]
        k3 = self._rates(*s2, cmd)
        s3 = [[s0[p][k] + h * k3[p][k] for k in range(3)] for p in range(4)]
        k4 = self._rates(*s3, cmd)
        new = [[s0[p][k] + h / 6.0 * (k1[p][k] + 2 * k2[p][k] + 2 * k3[p][k] + k4[p][k])
                for k in range(3)] for p in range(4)]
        self.mech.theta_rad = np.array(new[0])
        self.mech.omega_radps = np.array(new[1])
        self.mech.time_s += h
        self.current_a, self.integral_vs = new[2], new[3]
        self.time_s += h

    def step_sync(self, vel_cmd_radps, period_s: float) -> None:
        """One SYNC period of CSV: the commands held over ``period_s`` (whole servo steps)."""
        if not (math.isfinite(period_s) and period_s > 0):
            raise DeltaModelError(f"the SYNC period must be > 0 s, got {period_s!r}")
        n = max(1, int(round(period_s / self.dt_s)))
        for _ in range(n):
            self.step(vel_cmd_radps)

    # ---- what the drives measure ----------------------------------------------------------------
    def motor_counts(self) -> tuple[int, int, int]:
        """The three motor encoders [counts] (what 0x6064 carries)."""
        cpr = self.encoder_counts_per_rev
        return tuple(math.floor(self._j * th / (2 * math.pi) * cpr + 0.5)
                     for th in self.mech.theta_rad)

    def motor_rad(self) -> tuple[float, float, float]:
        """Motor shaft angles [rad], quantised by the encoders."""
        cpr = self.encoder_counts_per_rev
        return tuple(c * 2 * math.pi / cpr for c in self.motor_counts())

    def motor_velocity_radps(self) -> tuple[float, float, float]:
        """True motor speeds [rad/s]."""
        return tuple(self._j * float(w) for w in self.mech.omega_radps)

    def link_rad(self) -> tuple[float, float, float]:
        """True proximal link angles [rad] (the emulator's truth)."""
        return tuple(float(t) for t in self.mech.theta_rad)

    def plate_m(self) -> np.ndarray:
        """True plate position [m]."""
        return self.mech.plate_m()

    def motor_torque_nm(self) -> tuple[float, float, float]:
        """Motor torques K_T i [N m] (motor side)."""
        kt = self.drive.torque_constant_nm_per_a
        return tuple(kt * i for i in self.current_a)

    def motor_load_inertia(self) -> np.ndarray:
        """I_L(i, i) at the present pose [kg m^2] (eq. 19)."""
        return self.mech.motor_load_inertia()
