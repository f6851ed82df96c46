"""Readable reference of one servo cycle, as small blocks (the specification of ServoAxis).

``ServoAxis._inner`` is one hot loop over local floats for speed; this module computes the same
cycle with one small class per part (motor current loop, two-mass plant, encoder, load
disturbances, cascade controller), allocating freely and using numpy for the plant update. A
test steps both side by side and checks they agree. Only the test-run mode is modelled here
(the mode the tuner's data come from).
"""

from __future__ import annotations

import math

import numpy as np

from drive_emulator.dynamics import continuous_matrices, discretise
from drive_emulator.params import INTEGRAL_OFF_MS, DriveParams
from drive_emulator.plant import Plant
from drive_emulator.programs import TestRunConfig, make_program

NOISE_BLOCK = 8192            # same draw pattern as ServoAxis: load block, then torque block


class TwoMassPlant:
    """x = [theta_m, omega_m, twist, omega_l]; exact ZOH step, bilinear spring regimes."""

    def __init__(self, plant: Plant, dt: float) -> None:
        jm, jl = plant.motor.rotor_inertia_kgm2, plant.load_inertia_kgm2
        k, c = plant.spring_nm_per_rad, plant.spring_damping_nm_s_per_rad
        b = plant.load.viscous_friction_nm_s_per_rad
        self.ad, self.bd = discretise(*continuous_matrices(jm, jl, k, c, b, plant.rigid), dt)
        soft = 0.0 if plant.rigid else plant.load.softening_torque_nm
        if soft > 0:
            self.ad2, self.bd2 = discretise(*continuous_matrices(jm, jl, 0.5 * k, c, b, False), dt)
            self.break_rad = soft / k
        else:
            self.ad2, self.bd2, self.break_rad = self.ad, self.bd, math.inf
        self.half_soft = 0.5 * soft
        self.dt = dt
        self.x = np.zeros(4)

    def step(self, t_motor: float, t_load: float) -> None:
        twist_mid = self.x[2] + 0.5 * self.dt * (self.x[1] - self.x[3])
        if abs(twist_mid) <= self.break_rad:
            ad, bd, pair = self.ad, self.bd, 0.0
        else:
            ad, bd, pair = self.ad2, self.bd2, math.copysign(self.half_soft, twist_mid)
        self.x = ad @ self.x + bd @ np.array([t_motor - pair, t_load + pair])


class Encoder:
    """Quantised motor angle; velocity = count difference / dt through a first-order filter."""

    def __init__(self, plant: Plant, dt: float) -> None:
        cpr = plant.sensor.encoder_counts_per_rev
        self.counts_per_rad = cpr / (2 * math.pi)
        self.mm_per_count = plant.transmission.lead_mm / cpr
        self.k = 1 - math.exp(-2 * math.pi * plant.sensor.velocity_filter_hz * dt)
        self.dt = dt
        self.counts = 0
        self.vel_mm_s = 0.0

    def sample(self, theta_m: float) -> float:
        new = math.floor(theta_m * self.counts_per_rad)
        raw = (new - self.counts) * self.mm_per_count / self.dt
        self.vel_mm_s += self.k * (raw - self.vel_mm_s)
        self.counts = new
        return new * self.mm_per_count


class LoadDisturbance:
    """Coulomb friction + raised-cosine bumps against the load velocity, cogging, noise."""

    def __init__(self, plant: Plant, dt: float) -> None:
        d, ld = plant.disturbance, plant.load
        self.rated = plant.motor.rated_torque_nm
        self.coulomb = ld.coulomb_friction_nm
        self.bumps = d.bump_positions_mm
        self.bump_nm = d.bump_torque_pct / 100 * self.rated
        self.half_width = d.bump_width_mm / 2
        self.cog_nm = d.cogging_pct / 100 * self.rated
        self.cog_n = d.cogging_cycles_per_rev
        self.noise_nm = d.noise_pct / 100 * self.rated
        jl = plant.load_inertia_kgm2
        j_side = (jl if not plant.rigid else plant.total_inertia_kgm2) or plant.motor.rotor_inertia_kgm2
        self.w_eps = max(1e-3, dt * (self.coulomb + self._bump_max()) / j_side)
        self.mm_per_rad = plant.transmission.lead_mm / (2 * math.pi)

    def _bump_max(self) -> float:
        # the axis tabulates the bumps at 1 mm; its maximum is the bump peak where bumps do not
        # overlap (true for the plants this reference is used with)
        return self.bump_nm if self.bumps and self.bump_nm > 0 else 0.0

    def bump_at(self, x_mm: float) -> float:
        # the axis evaluates the bump on a 1 mm grid (truncating the position); the same here
        lo = math.floor(min(self.bumps) - self.half_width) - 1.0
        grid_x = lo + math.floor(x_mm - lo)
        total = 0.0
        for c in self.bumps:
            u = min(1.0, max(-1.0, (grid_x - c) / self.half_width))
            total += self.bump_nm * 0.5 * (1 + math.cos(math.pi * u))
        return total

    def load_torque(self, theta_l: float, omega_l: float, noise: float) -> float:
        s = min(1.0, max(-1.0, omega_l / self.w_eps))
        fric = self.coulomb
        if self.bumps and self.bump_nm > 0:
            x = theta_l * self.mm_per_rad
            lo = math.floor(min(self.bumps) - self.half_width) - 1.0
            hi = math.ceil(max(self.bumps) + self.half_width) + 1.0
            if lo <= x < hi + 1.0:
                fric += self.bump_at(x)
        return self.noise_nm * noise - fric * s

    def cogging(self, theta_m: float) -> float:
        return self.cog_nm * math.sin(self.cog_n * theta_m)


class Cascade:
    """Position P + vff -> velocity PI (Kv from the inertia setting) -> filter -> limit."""

    def __init__(self, plant: Plant, params: DriveParams, dt: float) -> None:
        self.plant, self.dt = plant, dt
        self.rad_per_mm = plant.rad_per_mm
        self.set_params(params)
        self.integ = 0.0
        self.tf = 0.0
        self.still = 0
        self.hold = max(1, int(round(0.010 / dt)))

    def set_params(self, p: DriveParams) -> None:
        self.p = p
        self.jset = self.plant.motor.rotor_inertia_kgm2 * (1 + p.inertia_ratio_pct / 100)
        self.tmax = min(self.plant.motor.peak_torque_nm,
                        p.max_torque_pct / 100 * self.plant.motor.rated_torque_nm)

    def gains(self, cmd_vel: float) -> tuple[float, float, float, float]:
        self.still = self.still + 1 if abs(cmd_vel) < 0.5 else 0
        p = self.p
        if p.gain_switching and self.still >= self.hold:
            kp, f, ti, tf = p.pos_gain2_per_s, p.spd_gain2_hz, p.spd_int2_ms, p.trq_filt2_ms
        else:
            kp, f, ti, tf = p.pos_gain1_per_s, p.spd_gain1_hz, p.spd_int1_ms, p.trq_filt1_ms
        kv = 2 * math.pi * f * self.jset * self.rad_per_mm
        ki = 0.0 if ti >= INTEGRAL_OFF_MS else 1000.0 / ti
        kf = 1.0 if tf <= 0 else 1 - math.exp(-self.dt / (tf / 1000))
        return kp, kv, ki, kf

    def torque(self, pos_cmd: float, vel_cmd: float, acc_cmd: float, pos: float,
               vel: float) -> float:
        kp, kv, ki, kf = self.gains(vel_cmd)
        ev = kp * (pos_cmd - pos) + self.p.vff_pct / 100 * vel_cmd - vel
        self.integ += ev * self.dt
        demand = kv * (ev + ki * self.integ) + \
            self.p.tff_pct / 100 * self.jset * self.rad_per_mm * acc_cmd
        if ki != 0.0 and abs(demand) > self.tmax:
            self.integ -= ev * self.dt
        if ki == 0.0:
            self.integ = 0.0
        self.tf += kf * (demand - self.tf)
        return max(-self.tmax, min(self.tmax, self.tf))


class ReferenceAxis:
    """Test-run mode only: program -> cascade -> delay -> current loop -> plant."""

    def __init__(self, plant: Plant, params: DriveParams, cfg: TestRunConfig,
                 seed: int) -> None:
        self.dt = dt = 1.0 / plant.drive.servo_rate_hz
        self.plant_model = TwoMassPlant(plant, dt)
        self.encoder = Encoder(plant, dt)
        self.disturbance = LoadDisturbance(plant, dt)
        self.cascade = Cascade(plant, params, dt)
        self.program = make_program(cfg)
        self.k_cur = 1 - math.exp(-2 * math.pi * plant.motor.current_loop_bandwidth_hz * dt)
        self.delay = plant.drive.computation_delay_cycles == 1
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.noise_load: list[float] = []
        self.noise_trq: list[float] = []
        self.i = NOISE_BLOCK
        self.t_motor = 0.0
        self.t_prev = 0.0
        self.pos_cmd = 0.0
        self.vel_cmd = 0.0
        self.acc_cmd = 0.0
        tau_s = params.pos_cmd_filter_ms / 1000.0
        self.k_cmd = 1.0 if tau_s <= 0 else 1 - math.exp(-dt / tau_s)
        self.trq_noise_pct = plant.sensor.torque_noise_pct
        self.rated = plant.motor.rated_torque_nm
        self.act_trq_pct = 0.0

    def step(self) -> None:
        if self.i >= NOISE_BLOCK:
            self.noise_load = self.rng.standard_normal(NOISE_BLOCK).tolist()
            self.noise_trq = self.rng.standard_normal(NOISE_BLOCK).tolist()
            self.i = 0
        th, wm, tw, wl = self.plant_model.x
        pos = self.encoder.sample(th)
        p, v, a = self.program.next(self.dt)
        # position command filter (first-order, Pr2.22) on position, velocity and acceleration
        self.pos_cmd += self.k_cmd * (p - self.pos_cmd)
        self.vel_cmd += self.k_cmd * (v - self.vel_cmd)
        self.acc_cmd += self.k_cmd * (a - self.acc_cmd)
        limited = self.cascade.torque(self.pos_cmd, self.vel_cmd, self.acc_cmd, pos,
                                      self.encoder.vel_mm_s)
        if self.delay:
            limited, self.t_prev = self.t_prev, limited
        self.t_motor += self.k_cur * (limited - self.t_motor)
        t_load = self.disturbance.load_torque(th - tw, wl, self.noise_load[self.i])
        self.act_trq_pct = self.t_motor * 100 / self.rated + \
            self.trq_noise_pct * self.noise_trq[self.i]
        self.i += 1
        self.plant_model.step(self.t_motor + self.disturbance.cogging(th), t_load)
