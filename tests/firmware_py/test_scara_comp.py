"""The SCARA compensation block: trajectory, regressors and feed-forward against independent
derivations, the estimator's convergence, fixed memory, the handshake."""

from __future__ import annotations

import dataclasses
import math
import tracemalloc

import numpy as np
import pytest

from drive_emulator.scara import ScaraMachine, ScaraPlant
from firmware_py.errors import ConfigError
from firmware_py.scara_comp import (N_PHI, ScaraCompConfig, ScaraCompensator, ScaraError,
                                    ScaraState, phi_from_physical, scara_regressors, traj_point)
from tools.model.scara_ref import RlsReference, move_reference, regressors

PLANT = ScaraPlant()


def servo():
    j1, j2 = PLANT.joints
    return (j1.jm_arm, j2.jm_arm), (j1.dm_arm, j2.dm_arm), (j1.kp_arm, j2.kp_arm)


def block_traj(t, start, end, T, T1):
    out = [0.0] * 5
    rows = []
    for tt in t:
        traj_point(float(tt), start, end, T, T1, out)
        rows.append(list(out))
    return np.array(rows).T


@pytest.mark.parametrize("start,end,T,T1", [(0.5236, 0.0, 0.4, 0.165), (-0.2, 0.9, 1.3, 0.65),
                                            (0.1, 0.05, 0.2, 0.03)])
def test_trajectory_matches_the_polynomial_reference_and_is_smooth(start, end, T, T1):
    t = np.linspace(-0.05, T + 0.05, 1201)
    ref = move_reference(t, start, end, T, T1)
    got = block_traj(t, start, end, T, T1)
    scale = np.abs(ref).max(axis=1) + 1e-12
    assert np.all(np.abs(got - ref).max(axis=1) / scale < 1e-9)
    # ends and phase joints: q'' .. q'''' are 0 (the 4th derivative is continuous)
    for tt in (0.0, T1, T - T1, T):
        for side in (-1e-9, 1e-9):
            v = block_traj([tt + side], start, end, T, T1)[:, 0]
            assert np.all(np.abs(v[2:]) < 1e-3 * scale[2:])
    assert got[0, -1] == end and got[0, 0] == start


def test_regressors_match_the_jet_reference():
    t = np.linspace(0.0, 0.6, 301)
    r1 = move_reference(t, 0.4, -0.3, 0.6, 0.2)
    r2 = move_reference(t, -1.0, 0.5, 0.6, 0.25)
    jm, dm, kp = servo()
    f0, f = regressors(r1, r2, jm, dm, kp)
    fb = [0.0] * 16
    y = [0.0] * 7
    for n in range(t.size):
        scara_regressors(list(r1[:, n]) + list(r2[:, n]), jm[0], dm[0], kp[0], jm[1], dm[1],
                         kp[1], fb, y)
        want = np.concatenate([f0[:, n], f[:, n]])
        assert np.allclose(fb, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


class Jet:
    """Truncated Taylor series in time (value, 1st, 2nd derivative / 2): exact derivatives
    through +, *, cos, sin to round-off."""

    def __init__(self, c):
        self.c = np.asarray(c, dtype=float)

    def __add__(self, o):
        return Jet(self.c + (o.c if isinstance(o, Jet) else np.array([o, 0, 0])))

    __radd__ = __add__

    def __sub__(self, o):
        return self + (o * -1.0)

    def __mul__(self, o):
        if not isinstance(o, Jet):
            return Jet(self.c * o)
        a, b = self.c, o.c
        return Jet([a[0] * b[0], a[0] * b[1] + a[1] * b[0], a[0] * b[2] + a[1] * b[1] + a[2] * b[0]])

    __rmul__ = __mul__

    def cos(self):
        a = self.c
        return Jet([math.cos(a[0]), -math.sin(a[0]) * a[1],
                    -math.sin(a[0]) * a[2] - 0.5 * math.cos(a[0]) * a[1] ** 2])

    def sin(self):
        a = self.c
        return Jet([math.sin(a[0]), math.cos(a[0]) * a[1],
                    math.cos(a[0]) * a[2] - 0.5 * math.sin(a[0]) * a[1] ** 2])


def test_feed_forward_with_the_true_phis_is_the_exact_inverse_dynamics():
    """u_j = p_j + (Jm p_j'' + Dm p_j' + tau_j) / Kp_j with p = q + tau / K_S and
    tau = M(q) q'' + h(q, q') of eq. 1, derived here along q_d with jets (not through the
    regressors), equals the block's u = f_0 + sum phi f with the true phi's, to round-off."""
    tp = PLANT.true_parameters()
    phi = phi_from_physical(tp["M12"], tp["m11"], tp["m12"], tp["b1"], tp["b2"], tp["KS1"],
                            tp["KS2"])
    jm, dm, kp = servo()
    ks = (tp["KS1"], tp["KS2"])
    t = np.linspace(0.0, 0.5, 126)
    r1 = move_reference(t, 0.5236, -0.1, 0.5, 0.2)
    r2 = move_reference(t, -0.4, 0.9, 0.5, 0.15)
    fb = [0.0] * 16
    y = [0.0] * 7
    worst = 0.0
    for n in range(t.size):
        q = [Jet([r[0, n], r[1, n], r[2, n] / 2]) for r in (r1, r2)]
        w = [Jet([r[1, n], r[2, n], r[3, n] / 2]) for r in (r1, r2)]
        a = [Jet([r[2, n], r[3, n], r[4, n] / 2]) for r in (r1, r2)]
        c2, s2 = q[1].cos(), q[1].sin()
        M12, m11, m12 = tp["M12"], tp["m11"], tp["m12"]
        tau1 = (m11 + c2 * (2 * M12)) * a[0] + (m12 + c2 * M12) * a[1] \
            - s2 * M12 * w[1] * (w[0] * 2.0 + w[1]) + w[0] * tp["b1"]
        tau2 = (m12 + c2 * M12) * a[0] + a[1] * m12 + s2 * M12 * w[0] * w[0] + w[1] * tp["b2"]
        u_exact = []
        for j, tau in enumerate((tau1, tau2)):
            p, dp, ddp = (q[j].c[0] + tau.c[0] / ks[j], w[j].c[0] + tau.c[1] / ks[j],
                          a[j].c[0] + 2 * tau.c[2] / ks[j])
            u_exact.append(p + (jm[j] * ddp + dm[j] * dp + tau.c[0]) / kp[j])
        scara_regressors(list(r1[:, n]) + list(r2[:, n]), jm[0], dm[0], kp[0], jm[1], dm[1],
                         kp[1], fb, y)
        u1 = fb[0] + sum(phi[i] * fb[2 + i] for i in range(8))
        u2 = fb[1] + sum(phi[8 + i] * fb[10 + i] for i in range(6))
        worst = max(worst, abs(u1 - u_exact[0]), abs(u2 - u_exact[1]))
    assert worst < 1e-13


def make_block(**kw):
    jm, dm, kp = servo()
    return ScaraCompensator(ScaraCompConfig(jm_arm_kgm2=jm, dm_arm_nm_s_per_rad=dm,
                                            kp_arm_nm_per_rad=kp, **kw))


def closed_loop(plant, block, moves, period=0.002):
    machine = ScaraMachine(plant, initial_rad=(0.2, -0.3))
    b = block
    b.inp.execute = True

    def sync():
        p = machine.motor_rad()
        b.inp.act1_rad, b.inp.act2_rad = p
        b.cycle()
        assert not b.out.error, b.out.error_id
        machine.step_sync((b.out.u1_rad, b.out.u2_rad), period)

    sync()
    for tgt, T, T1, dwell in moves:
        b.inp.target1_rad, b.inp.target2_rad = tgt
        b.inp.move_time_s, b.inp.accel_time_s = T, T1
        b.inp.move = True
        for _ in range(int(round((T + dwell) / period))):
            sync()
            b.inp.move = False
    return machine


def random_moves(rng, n):
    moves = []
    for _ in range(n):
        tgt = (rng.uniform(-0.7, 0.7), rng.uniform(-1.0, 1.0))
        T = rng.uniform(0.35, 0.7)
        moves.append((tgt, T, rng.uniform(0.2, 0.5) * T, 0.05))
    return moves


def test_estimator_converges_on_noise_free_data():
    """A mechanism exactly of the model's form (no spring damping, no friction beyond the
    viscous terms) with fine encoders, from catalogue values 20-30 % off: 10 s of random moves
    bring every phi of joint 1 and the plain phi's of joint 2 within 5 %, and the estimate moved
    from the catalogue towards the truth (the test fails if the estimator does nothing)."""
    joints = tuple(dataclasses.replace(j, spring_damping_nm_s_per_rad=0.0,
                                       encoder_counts_per_rev=1 << 30) for j in PLANT.joints)
    plant = dataclasses.replace(PLANT, joints=joints)
    tp = plant.true_parameters()
    true = np.array(phi_from_physical(tp["M12"], tp["m11"], tp["m12"], tp["b1"], tp["b2"],
                                      tp["KS1"], tp["KS2"]))
    b = make_block()
    cat = np.array(b.phi)
    b.inp.estimate = True
    closed_loop(plant, b, random_moves(np.random.default_rng(3), 13))
    err = np.abs(b.phi / true - 1)
    assert b.out.updates > 2500
    assert np.all(err[:8] < 0.05), err
    assert np.all(err[[11, 12, 13]] < 0.05), err
    assert np.all(err[[8, 9, 10]] < 0.15), err
    assert err.max() < 0.25 * np.abs(cat / true - 1).max()


def test_block_rls_step_agrees_with_the_reference_twin():
    b = make_block()
    ref = RlsReference(b.config.phi_catalogue, b.config.prior_rel, b.config.forgetting)
    rng = np.random.default_rng(0)
    g = np.zeros(30)
    for _ in range(50):
        g[:] = 0.0
        g[2:16] = rng.normal(size=14) * 1e-3
        y = rng.normal() * 1e-3
        b._P *= b._inv_f
        ref.forget()
        b._data_row(g, 2, y)
        ref.update(g[2:16], y, b.config.noise_rad ** 2)
    assert np.allclose(b._theta, ref.theta, rtol=1e-9, atol=1e-12)
    assert np.allclose(b._P, ref.P, rtol=1e-7, atol=1e-15)


def test_cycle_allocates_nothing_with_estimation():
    b = make_block()
    b.inp.estimate = True
    b.inp.execute = True
    rng = np.random.default_rng(1)
    noise = rng.normal(0, 1e-5, 4096).tolist()
    state = {"k": 0}

    def run(n):
        for _ in range(n):
            k = state["k"]
            state["k"] += 1
            phase = k % 300
            if phase == 0:
                b.inp.move = True
                b.inp.target1_rad = 0.3 if (k // 300) % 2 else -0.3
                b.inp.target2_rad = -b.inp.target1_rad
            elif phase == 1:
                b.inp.move = False
            b.inp.act1_rad = b.out.qd1_rad + noise[k % 4096]
            b.inp.act2_rad = b.out.qd2_rad + noise[(k + 7) % 4096]
            b.cycle()

    run(850)
    tracemalloc.start()
    try:
        run(50)                     # tracemalloc slows numpy's scalar paths ~20x: a short window
        before = tracemalloc.get_traced_memory()[0]
        updates = b.out.updates
        run(200)
        after = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert b.out.updates - updates > 80
    assert not b.out.error
    assert after - before < 256


def test_handshake_errors_and_bad_config():
    b = make_block()
    b.inp.execute = True
    b.cycle()
    assert b.state == ScaraState.HOLD and b.out.busy
    b.inp.act1_rad = math.nan
    b.cycle()
    assert b.out.error and b.out.error_id == ScaraError.NONFINITE_INPUT and not b.out.busy
    b.inp.act1_rad = 0.0
    b.cycle()
    assert b.out.error                              # stays until execute falls
    b.inp.execute = False
    b.cycle()
    assert not b.out.error and b.state == ScaraState.IDLE
    b.inp.execute = True
    b.cycle()
    b.inp.move = True
    b.inp.move_time_s = 0.4
    b.inp.accel_time_s = 0.3                        # > T/2
    b.cycle()
    assert b.out.error_id == ScaraError.INVALID_MOVE
    b.inp.execute = False
    b.inp.move = False
    b.cycle()
    b.inp.execute = True
    b.cycle()
    b.inp.act1_rad = 0.5                            # far from the reference
    b.cycle()
    assert b.out.error_id == ScaraError.FOLLOWING_ERROR
    with pytest.raises(ConfigError):
        make_block(period_s=0.0)
    with pytest.raises(ConfigError):
        make_block(phi_catalogue=(1.0,) * (N_PHI - 1))
    with pytest.raises(ConfigError):
        make_block(filter_hz=200.0)


def test_a_move_requested_during_a_move_is_refused():
    b = make_block()
    b.inp.execute = True
    b.cycle()
    b.inp.target1_rad = 0.1
    b.inp.move = True
    b.cycle()
    b.inp.move = False
    b.cycle()
    b.inp.move = True
    b.cycle()
    assert b.out.error_id == ScaraError.INVALID_MOVE


def test_a_move_ends_at_its_target_with_done():
    b = make_block()
    b.inp.execute = True
    b.cycle()
    b.inp.target1_rad, b.inp.target2_rad = 0.1, -0.05
    b.inp.move = True
    done = 0
    for _ in range(300):
        b.inp.act1_rad, b.inp.act2_rad = b.out.qd1_rad, b.out.qd2_rad
        b.cycle()
        b.inp.move = False
        done += b.out.done
    assert done == 1
    assert b.out.qd1_rad == 0.1 and b.out.qd2_rad == -0.05
    assert b.state == ScaraState.HOLD
