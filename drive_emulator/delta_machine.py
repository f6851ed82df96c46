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

Two ways to drive it, one SYNC period per call; the angles are sampled at the end of the period,
quantised by each encoder:

* ``step_sync_velocity(vel_cmd_radps, period_s)``: cyclic synchronous velocity, the amplifiers
  as on the paper's prototype (the motion controller closes the position loop); the three motor
  commands take effect together and are held over the period.
* ``step_sync(targets_rad, period_s)``: cyclic synchronous position, the interface of issue 16's
  ``drive_emulator.machine`` (``n_axes``, ``step_sync``, ``motor_counts``, ``arm_counts``, a
  ``plant`` with ``joints[j].node_id / gear_ratio / encoder_counts_per_rev``). The targets are
  link angles [rad]; each drive interpolates its target linearly over the period and closes the
  paper's PD + acceleration feed-forward law (Fig. 3) at the servo rate, in link radians,

      vel_cmd = j limit(Kp (u - th) + Kd (u' - th') + Kaff u''),

  with u' the target's slope over the period and u'' its second difference over the last two
  periods (the drive sees targets, not the generator's acceleration). The gains are the plant's
  (``DeltaPlant.kp_per_s``, ``kd``, ``kaff_s``), the same on the three axes as in the paper.

At start the machine is at rest at the given plate position with each velocity integrator
holding its axis against gravity (the currents of the static torques), so a zero command keeps
it still.
"""

from __future__ import annotations

import math

import numpy as np

from drive_emulator.delta import DeltaMechanism, DeltaModelError
from drive_emulator.delta_plant import DELTA_SERVO_RATE_HZ, DeltaJoint, DeltaPlant

__all__ = ["DeltaMachine", "DeltaPlant", "DeltaJoint", "DELTA_SERVO_RATE_HZ"]


class DeltaMachine:
    """Three section-3 drives on the Delta mechanism, stepped together at the servo rate.

    ``plant`` (``DeltaPlant``) holds the robot, the amplifiers, the nodes and the CSP gains;
    ``plate_m`` [m] is the start position, at rest.
    """

    n_axes = 3

    def __init__(self, plant: DeltaPlant | None = None,
                 plate_m: tuple[float, float, float] = (0.0, 0.0, -0.9)) -> None:
        self.plant = plant if plant is not None else DeltaPlant()
        self.plant.validate()
        self.robot = self.plant.robot
        self.drive = self.plant.drive
        self.mech = DeltaMechanism(self.robot, self.drive.rotor_inertia_kgm2, plate_m)
        self.dt_s = 1.0 / self.plant.servo_rate_hz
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
        start = self.link_rad()
        self._targets = list(start)            # CSP: the last two SYNC targets [rad]
        self._targets_prev = list(start)
        self.saturated = [False, False, False]

    def reset_targets(self, targets_rad) -> None:
        """Make ``targets_rad`` the last CSP targets (no slope, no acceleration from them)."""
        t = [float(v) for v in targets_rad]
        self._targets = list(t)
        self._targets_prev = list(t)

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

    def step_sync_velocity(self, vel_cmd_radps, period_s: float) -> None:
        """One SYNC period of CSV: the commands held over ``period_s`` (whole servo steps)."""
        for _ in range(self._servo_steps(period_s)):
            self.step(vel_cmd_radps)

    def step_sync(self, targets_rad, period_s: float) -> None:
        """One SYNC period of CSP: link-angle targets [rad], interpolated, PD + FF per servo step."""
        n = self._servo_steps(period_s)
        u1 = [float(v) for v in targets_rad]
        if len(u1) != 3 or not all(math.isfinite(v) for v in u1):
            raise DeltaModelError("the Delta machine takes three finite target angles [rad]")
        p = self.plant
        u0, um = self._targets, self._targets_prev
        slope = [(u1[k] - u0[k]) / period_s for k in range(3)]
        acc = [(u1[k] - 2.0 * u0[k] + um[k]) / (period_s * period_s) for k in range(3)]
        lim = p.vel_limit_radps
        for i in range(1, n + 1):
            frac = i / n
            th, w = self.mech.theta_rad, self.mech.omega_radps
            cmd = []
            for k in range(3):
                u = u0[k] + (u1[k] - u0[k]) * frac
                v = self._j * (p.kp_per_s * (u - th[k]) + p.kd * (slope[k] - w[k])
                               + p.kaff_s * acc[k])
                if v > lim or v < -lim:
                    self.saturated[k] = True
                    v = lim if v > 0 else -lim
                cmd.append(v)
            self.step(cmd)
        self._targets_prev, self._targets = u0, u1

    def _servo_steps(self, period_s: float) -> int:
        if not (math.isfinite(period_s) and period_s > 0):
            raise DeltaModelError(f"the SYNC period must be > 0 s, got {period_s!r}")
        return max(1, int(round(period_s / self.dt_s)))

    # ---- what the drives measure ----------------------------------------------------------------
    def motor_counts(self) -> tuple[int, ...]:
        """The three motor encoders [counts] (what 0x6064 carries)."""
        return tuple(math.floor(self._j * th / (2 * math.pi) * jp.encoder_counts_per_rev + 0.5)
                     for th, jp in zip(self.mech.theta_rad, self.plant.joints))

    def arm_counts(self) -> tuple[int, ...]:
        """The link angles on an external scale [counts] (issue 16's arm-side object)."""
        return tuple(math.floor(th / (2 * math.pi) * jp.arm_encoder_counts_per_rev + 0.5)
                     for th, jp in zip(self.mech.theta_rad, self.plant.joints))

    def motor_rad(self) -> tuple[float, ...]:
        """Motor shaft angles [rad], quantised by the encoders."""
        return tuple(c * 2 * math.pi / jp.encoder_counts_per_rev
                     for c, jp in zip(self.motor_counts(), self.plant.joints))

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
