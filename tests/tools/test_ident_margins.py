"""Stability margins of the sampled position loop, and the tuning that must respect them.

The margins are checked against computations that share no code with ``tools.model.margins``:
a loop whose margins follow in closed form, and the roots of the closed-loop characteristic
polynomial built from the discretised model (matrix determinant lemma), with the gain or the
phase of the loop changed by exactly the reported margin.
"""

import math

import numpy as np
import pytest

from drive_emulator.zhao import ZhaoParams, transfer_function
from tools.model import IdentError
from tools.model.margins import MarginSpec, loop_margins, margins
from tools.model.optimize import TuneConfig, admissible, model_ranges, tune
from tools.model.pipeline import default_trajectories
from tools.model.simulate import Gains, PlantModel, discretize
from tools.model.zn import ultimate_gain

T = 0.001


def plant():
    num, den = transfer_function(ZhaoParams())
    return PlantModel(tuple(num / den[0]), tuple(den / den[0]), 1e-3)


def _characteristic(pl: PlantModel, g: Gains, rho: float, factor: complex) -> np.ndarray:
    """z^2 den(z) + factor ((Kp + Kd/T) z - Kd/T) num(z): the loop 1 + factor L(z) = 0 with
    L = C(z) P(z) z^-1, P = num / den from det(zI - A + g c) = det(zI - A) (1 + c (zI - A)^-1 g)."""
    ad, gd, cp, _ = discretize(pl, T, rho)
    den = np.poly(ad)
    num = np.poly(ad - np.outer(gd, cp)) - den
    kd = g.kd / T
    return np.polyadd(np.polymul([1.0, 0.0, 0.0], den),
                      factor * np.polymul([g.kp_per_s + kd, -kd], num))


# ---- the margins ------------------------------------------------------------------------------

@pytest.mark.parametrize("kt", [0.2, 0.5, 0.8])
def test_margins_of_a_delayed_integrator_loop_are_the_hand_worked_values(kt):
    # L(z) = k T / (z (z - 1)): on z = e^{j th}, |L| = kT / (2 sin(th/2)), arg L = -pi/2 - 3 th/2.
    # Phase crossover at th = pi/3 where |L| = kT; gain crossover at th_c = 2 asin(kT / 2).
    def loop(w):
        z = np.exp(1j * w * T)
        return kt / (z * (z - 1.0))

    gm, pm, f_pc, f_gc = loop_margins(loop, T)
    assert gm == pytest.approx(-20 * math.log10(kt), abs=1e-6)
    assert f_pc == pytest.approx(1.0 / (6 * T), rel=1e-6)
    assert pm == pytest.approx(math.degrees(math.pi / 2 - 3 * math.asin(kt / 2)), abs=1e-6)
    assert f_gc == pytest.approx(2 * math.asin(kt / 2) / (2 * math.pi * T), rel=1e-6)


@pytest.mark.parametrize("g, rho", [(Gains(200.0, 1.0, 0.0), 1.0), (Gains(120.0, 0.5, 0.003), 2.5),
                                    (Gains(300.0, 0.0, 0.0), 1.0), (Gains(80.0, 2.0, 0.0), 3.0)])
def test_gain_margin_scaled_gains_put_a_closed_loop_root_on_the_unit_circle(g, rho):
    pl = plant()
    m = margins(pl, g, T, 1, rho)
    assert m.stable
    k = 10 ** (m.gain_margin_db / 20)
    roots = np.roots(_characteristic(pl, g, rho, k))
    i = int(np.argmax(np.abs(roots)))
    assert abs(roots[i]) == pytest.approx(1.0, abs=1e-6)
    assert abs(np.angle(roots[i])) / (2 * math.pi * T) == pytest.approx(m.phase_crossover_hz,
                                                                       rel=1e-5)
    # a little less gain is stable, a little more is not
    assert np.max(np.abs(np.roots(_characteristic(pl, g, rho, 0.99 * k)))) < 1.0
    assert np.max(np.abs(np.roots(_characteristic(pl, g, rho, 1.01 * k)))) > 1.0


@pytest.mark.parametrize("g, rho", [(Gains(200.0, 1.0, 0.0), 1.0), (Gains(120.0, 0.5, 0.003), 2.5),
                                    (Gains(30.0, 0.0, 0.0), 1.0)])
def test_phase_margin_as_extra_lag_puts_a_root_on_the_unit_circle_at_the_crossover(g, rho):
    pl = plant()
    m = margins(pl, g, T, 1, rho)
    lag = np.exp(-1j * math.radians(m.phase_margin_deg))
    roots = np.roots(_characteristic(pl, g, rho, lag))
    z_gc = np.exp(2j * math.pi * m.gain_crossover_hz * T)
    assert np.min(np.abs(roots - z_gc)) < 1e-6


def test_p_loop_at_the_ultimate_gain_has_no_gain_margin():
    pl = plant()
    u = ultimate_gain(pl, T)
    m = margins(pl, Gains(u.ku_per_s, 0.0, 0.0), T)
    assert m.gain_margin_db == pytest.approx(0.0, abs=1e-6)
    assert m.phase_crossover_hz == pytest.approx(1.0 / u.tu_s, rel=1e-6)


def test_margin_spec_refuses_nonsense():
    with pytest.raises(IdentError, match="gain margin"):
        MarginSpec(gain_margin_db=-1.0)
    with pytest.raises(IdentError, match="phase margin"):
        MarginSpec(phase_margin_deg=180.0)


# ---- the tuning respects them -------------------------------------------------------------------

def _loads():
    trajs = default_trajectories(T)
    allv = np.concatenate([t.load_inertia_kgm2 for t in trajs])
    return trajs, [0.0, float(allv.min()), float(allv.mean()), float(allv.max())]


def test_tuned_set_keeps_6db_and_30deg_on_the_identified_model_at_every_inertia():
    pl = plant()
    trajs, loads = _loads()
    res = tune(pl, trajs, TuneConfig())
    for load in loads:
        m = margins(pl, res.gains, T, 1, 1.0 + load / pl.rotor_inertia_kgm2)
        assert m.stable and m.gain_margin_db >= 6.0 and m.phase_margin_deg >= 30.0, load


def test_wide_kp_range_does_not_recommend_a_set_above_the_ultimate_gain():
    pl = plant()
    trajs, _ = _loads()
    ku = ultimate_gain(pl, T).ku_per_s
    res = tune(pl, trajs, TuneConfig(kp_range_per_s=(1.0, 1000.0)))
    assert res.gains.kp_per_s < ku
    assert not admissible(pl, Gains(1.05 * ku, res.gains.kd, res.gains.kaff_s), [1.0],
                          TuneConfig())


def test_admissible_follows_the_configured_margins():
    pl = plant()
    ku = ultimate_gain(pl, T).ku_per_s
    # P only at 0.8 Ku keeps 1 / 0.8 = 1.94 dB of gain margin: enough for 1.5 dB, not for 6
    g = Gains(0.8 * ku, 0.0, 0.0)
    assert not admissible(pl, g, [1.0], TuneConfig())
    assert admissible(pl, g, [1.0], TuneConfig(gain_margin_db=1.5, phase_margin_deg=0.0))
    assert not admissible(pl, g, [1.0], TuneConfig(gain_margin_db=2.5, phase_margin_deg=0.0))


def test_search_ending_on_the_top_of_its_range_is_flagged():
    pl = plant()
    trajs, _ = _loads()
    # well inside the admissible region the cost still falls with Kp: the best Kp is the top
    res = tune(pl, trajs, TuneConfig(kp_range_per_s=(1.0, 40.0)))
    assert res.gains.kp_per_s == pytest.approx(40.0, abs=40.0 / 200)
    assert res.on_bound["kp"] == "upper"
    free = tune(pl, trajs, TuneConfig())
    kp_lo, kp_hi = model_ranges(pl, TuneConfig())[0]
    assert "kp" not in free.on_bound
    assert kp_lo + 1.0 < free.gains.kp_per_s < kp_hi - 1.0


def test_no_admissible_set_in_the_ranges_is_an_error_not_a_recommendation():
    pl = plant()
    trajs, _ = _loads()
    ku = ultimate_gain(pl, T).ku_per_s
    with pytest.raises(IdentError, match="6 dB"):
        tune(pl, trajs, TuneConfig(kp_range_per_s=(1.5 * ku, 2 * ku), kd_range=(0.0, 0.01)))
