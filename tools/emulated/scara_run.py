"""The experiment of Kato, Fujii, Hayakawa (1991) on the emulated SCARA, in this process, no bus.

``run_experiment`` runs, at the SYNC period (2 ms):
1. the PD servo alone: the drives get the arm reference q_d as their set-point (the paper's
   "original PD controller"), on the paper's move (both joints 30 deg -> 0 in 0.4 s, T1 = 0.165 s);
2. the adaptive compensation (firmware_py.scara_comp): phi's from the catalogue, estimation on a
   random reference (random point-to-point moves of both joints) for ``estimate_s`` seconds, then
   ``refine_steps`` repeated 30 -> 0 -> 30 deg steps with the estimator's gain reset ("larger
   Gamma"), then the same measured move as in 1 with the estimation frozen.

Metrics per joint (all from the emulator): motor-angle tracking error against the ideal motor
angle p* = q_d + tau(q_d)/K_S (the motor motion for which the arm follows q_d exactly, from the
true parameters), RMS and max over the move and 0.2 s after it; the arm's residual vibration
after the goal (the arm-side scale, the paper's gap sensor): peak-to-peak over the window
``residual_window_s`` after the goal time, and the decay time until it stays inside
``band_frac`` of the move distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drive_emulator.scara import ScaraMachine, ScaraPlant
from firmware_py.scara_comp import (N_PHI, PHI_NAMES, ScaraCompConfig, ScaraCompensator,
                                    ScaraState, phi_from_physical)
from tools.model.scara_ref import ideal_motor_angle, move_reference

__all__ = ["ExperimentConfig", "run_experiment", "catalogue_phi", "servo_constants"]

DEG = math.pi / 180.0


@dataclass(frozen=True)
class ExperimentConfig:
    period_s: float = 0.002
    start_deg: tuple[float, float] = (30.0, 30.0)
    goal_deg: tuple[float, float] = (0.0, 0.0)
    move_time_s: float = 0.4
    accel_time_s: float = 0.165
    dwell_s: float = 1.6
    estimate_s: float = 30.0
    refine_steps: int = 6
    residual_window_s: float = 1.0
    band_frac: float = 1e-3
    random_span_deg: tuple[float, float] = (40.0, 60.0)
    random_acc_radps2: tuple[float, float] = (8.0, 40.0)
    identifiable_rel_std: float = 0.02
    # the catalogue's physical values (the phi's start): what a data sheet and a CAD model give
    catalogue: dict = field(default_factory=lambda: {
        "M12": 0.2, "m11": 1.2, "m12": 0.09, "b1": 1.0, "b2": 0.3, "KS1": 1.0e4, "KS2": 1.6e3})


def servo_constants(plant: ScaraPlant):
    """(Jm, Dm, Kp) per joint on the arm side: the drive's data the designer has in hand."""
    jm = tuple(j.jm_arm for j in plant.joints)
    dm = tuple(j.dm_arm for j in plant.joints)
    kp = tuple(j.kp_arm for j in plant.joints)
    return jm, dm, kp


def catalogue_phi(cfg: ExperimentConfig) -> tuple[float, ...]:
    c = cfg.catalogue
    return phi_from_physical(c["M12"], c["m11"], c["m12"], c["b1"], c["b2"], c["KS1"], c["KS2"])


def true_phi(plant: ScaraPlant) -> tuple[float, ...]:
    t = plant.true_parameters()
    return phi_from_physical(t["M12"], t["m11"], t["m12"], t["b1"], t["b2"], t["KS1"], t["KS2"])


class InProcess:
    """The machine in this process: one SYNC = one ``step_sync`` (set-point lead 1 cycle)."""

    lead_cycles = 1

    def __init__(self, plant: ScaraPlant, start_rad, period_s: float) -> None:
        self.machine = ScaraMachine(plant, initial_rad=start_rad)
        self.period_s = period_s

    def sample(self):
        return self.machine.motor_rad(), self.machine.arm_rad()

    def send(self, u) -> None:
        self.machine.step_sync(u, self.period_s)

    @property
    def time_s(self) -> float:
        return self.machine.time_s


class _Rig:
    """Transport + block + recording, one SYNC per ``sync()``."""

    def __init__(self, plant: ScaraPlant, cfg: ExperimentConfig, transport):
        self.plant = plant
        self.cfg = cfg
        self.transport = transport
        jm, dm, kp = servo_constants(plant)
        self.block = ScaraCompensator(ScaraCompConfig(
            period_s=cfg.period_s, jm_arm_kgm2=jm, dm_arm_nm_s_per_rad=dm,
            kp_arm_nm_per_rad=kp, phi_catalogue=catalogue_phi(cfg),
            lead_cycles=transport.lead_cycles))
        self.compensate = False
        self.rec: list[tuple] = []
        self.recording = False
        self.k = 0
        b = self.block
        b.inp.execute = True
        self._feed()
        b.cycle()
        self.transport.send((b.out.ref1_rad, b.out.ref2_rad))

    def _feed(self):
        p, q = self.transport.sample()
        self.block.inp.act1_rad = p[0]
        self.block.inp.act2_rad = p[1]
        return p, q

    def sync(self):
        b = self.block
        p, q = self._feed()
        b.cycle()
        if b.out.error:
            raise RuntimeError(f"compensation block error {b.out.error_id.name}")
        o = b.out
        if self.recording:
            self.rec.append((self.k * self.cfg.period_s, o.qd1_rad, o.qd2_rad, p[0], p[1],
                             q[0], q[1]))
        self.k += 1
        if self.compensate:
            u = (o.u1_rad, o.u2_rad)
        else:
            # PD alone: the arm reference is the set-point (at the same lead as u)
            u = (o.ref1_rad, o.ref2_rad)
        self.transport.send(u)

    def move(self, target_rad, T, T1, dwell_s):
        b = self.block
        b.inp.target1_rad, b.inp.target2_rad = target_rad
        b.inp.move_time_s = T
        b.inp.accel_time_s = T1
        b.inp.move = True
        n = int(round((T + dwell_s) / self.cfg.period_s))
        k = 0
        while k < n or b.state == ScaraState.MOVE:     # the move's lead cycles at least
            self.sync()
            b.inp.move = False
            k += 1


def identifiability(block: ScaraCompensator) -> np.ndarray:
    """Relative standard deviation of each phi from the data's information (the estimator's
    ``info``, with its forgetting: the last few seconds of excitation) through the constrained
    parametrisation psi (Cramér-Rao with the block's assumed noise): cov = J (J' W J)^-1 J'."""
    psi = block._psi
    J = np.zeros((N_PHI, 7))
    m, i, k, b1, b2, c1, c2 = psi
    for row, col, val in ((0, 0, c1), (0, 5, m), (1, 1, c1), (1, 5, i), (2, 2, c1), (2, 5, k),
                          (3, 3, c1), (3, 5, b1), (4, 0, 1.0), (5, 1, 1.0), (6, 2, 1.0),
                          (7, 3, 1.0), (8, 0, c2), (8, 6, m), (9, 2, c2), (9, 6, k),
                          (10, 4, c2), (10, 6, b2), (11, 0, 1.0), (12, 2, 1.0), (13, 4, 1.0)):
        J[row, col] = val
    H = J.T @ block.info @ J
    try:
        cov = J @ np.linalg.inv(H) @ J.T
    except np.linalg.LinAlgError:
        return np.full(N_PHI, np.inf)
    theta = J @ np.zeros(7) + np.array([m * c1, i * c1, k * c1, b1 * c1, m, i, k, b1, m * c2,
                                         k * c2, b2 * c2, m, k, b2])
    return np.sqrt(np.clip(np.diag(cov), 0, None)) / np.abs(theta)


def _metrics(rec, plant, cfg, start_rad, goal_rad, t0):
    a = np.array(rec)
    t = a[:, 0] - t0
    truth = plant.true_parameters()
    ref1 = move_reference(t, start_rad[0], goal_rad[0], cfg.move_time_s, cfg.accel_time_s)
    ref2 = move_reference(t, start_rad[1], goal_rad[1], cfg.move_time_s, cfg.accel_time_s)
    pstar = ideal_motor_angle(ref1, ref2, truth["M12"], truth["m11"], truth["m12"], truth["b1"],
                              truth["b2"], truth["KS1"], truth["KS2"])
    out = []
    track = (t >= 0) & (t <= cfg.move_time_s + 0.2)
    after = (t >= cfg.move_time_s) & (t <= cfg.move_time_s + cfg.residual_window_s)
    for j in range(2):
        e = pstar[j] - a[:, 3 + j]
        arm = a[:, 5 + j] - goal_rad[j]
        band = cfg.band_frac * abs(goal_rad[j] - start_rad[j])
        seg = arm[after]
        tt = t[after]
        outside = np.nonzero(np.abs(seg) > band)[0]
        decay_ms = 0.0 if outside.size == 0 else (tt[outside[-1]] - cfg.move_time_s) * 1e3
        out.append({
            "tracking_rms_deg": float(np.sqrt(np.mean(e[track] ** 2)) / DEG),
            "tracking_max_deg": float(np.max(np.abs(e[track])) / DEG),
            "residual_pp_deg": float((seg.max() - seg.min()) / DEG),
            "residual_decay_ms": float(decay_ms),
        })
    series = {"t_s": t, "error_deg": [(pstar[j] - a[:, 3 + j]) / DEG for j in range(2)],
              "arm_deg": [(a[:, 5 + j] - goal_rad[j]) / DEG for j in range(2)]}
    return out, series


def _random_moves(rng, cfg: ExperimentConfig, duration_s: float):
    """Random point-to-point moves of both joints (uniform targets, random peak accelerations)."""
    t = 0.0
    moves = []
    while t < duration_s:
        tgt = (rng.uniform(-1, 1) * cfg.random_span_deg[0] * DEG,
               rng.uniform(-1, 1) * cfg.random_span_deg[1] * DEG)
        alpha = rng.uniform(0.2, 0.5)
        a_max = rng.uniform(*cfg.random_acc_radps2)
        moves.append((tgt, alpha, a_max, rng.uniform(0.0, 0.1)))
        t += 0.6
    return moves


def run_experiment(plant: ScaraPlant, cfg: ExperimentConfig | None = None,
                   seed: int | None = None, progress=None, transport=None) -> dict:
    """The whole experiment on one machine: ``transport`` is the in-process machine (default,
    started at the 30 deg start point) or a bus transport (``tools.master.scara_bus``)."""
    cfg = cfg or ExperimentConfig()
    seed = plant.seed if seed is None else seed
    rng = np.random.default_rng(seed)
    start = tuple(d * DEG for d in cfg.start_deg)
    goal = tuple(d * DEG for d in cfg.goal_deg)
    T, T1 = cfg.move_time_s, cfg.accel_time_s
    if transport is None:
        transport = InProcess(plant, start, cfg.period_s)
    rig = _Rig(plant, cfg, transport)
    b = rig.block
    result: dict = {}
    # 1. PD alone: to the start point, settle, the measured move
    rig.move(start, 1.0, 0.3, 0.5)
    rig.recording = True
    t0 = rig.k * cfg.period_s
    rig.move(goal, T, T1, cfg.dwell_s)
    rig.recording = False
    pd_metrics, pd_series = _metrics(rig.rec, plant, cfg, start, goal, t0)
    if progress:
        progress("PD servo alone: measured move done")
    # 2. adaptive: random reference with estimation
    rig.rec = []
    rig.compensate = True
    b.inp.estimate = True
    elapsed = 0.0
    cur = goal
    for tgt, alpha, a_max, dwell in _random_moves(rng, cfg, cfg.estimate_s):
        if elapsed >= cfg.estimate_s:
            break
        dist = max(abs(tgt[0] - cur[0]), abs(tgt[1] - cur[1]), 1e-3)
        Tm = math.sqrt(140.0 / 64.0 * dist / (alpha * (1 - alpha) * a_max))
        Tm = max(Tm, 0.1)
        rig.move(tgt, Tm, alpha * Tm, dwell)
        elapsed += Tm + dwell
        cur = tgt
    if progress:
        progress(f"estimated on {elapsed:.1f} s of random reference")
    rig.move(start, 1.0, 0.3, 0.5)
    # refinement on repeated steps with the larger gain
    b.inp.reset_gain = True
    rig.sync()
    b.inp.reset_gain = False
    for _ in range(cfg.refine_steps):
        rig.move(goal, T, T1, 0.6)
        rig.move(start, T, T1, 0.6)
    b.inp.estimate = False
    rig.move(start, T, T1, 0.5)         # settle at the start
    rig.recording = True
    t0 = rig.k * cfg.period_s
    rig.move(goal, T, T1, cfg.dwell_s)
    ad_metrics, ad_series = _metrics(rig.rec, plant, cfg, start, goal, t0)
    phi_true = true_phi(plant)
    rel_std = identifiability(b)
    result["joints"] = [{"joint": j + 1, "pd": pd_metrics[j], "adaptive": ad_metrics[j]}
                        for j in range(2)]
    result["phi"] = [{"name": PHI_NAMES[k], "estimate": float(b.phi[k]), "true": phi_true[k],
                      "identifiable": bool(rel_std[k] < cfg.identifiable_rel_std),
                      "rel_std": float(rel_std[k]),
                      "catalogue": catalogue_phi(cfg)[k]} for k in range(N_PHI)]
    result["series"] = {"pd": pd_series, "adaptive": ad_series}
    result["updates"] = b.out.updates
    result["simulated_s"] = rig.k * cfg.period_s
    return result
