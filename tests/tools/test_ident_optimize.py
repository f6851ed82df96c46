"""Kp -> Kd -> Kaff Fibonacci tuning: ranges from the model, admissibility, recorded rounds."""

import numpy as np
import pytest

from drive_emulator.zhao import ZhaoParams, transfer_function
from tools.model import IdentError
from tools.model.fibonacci import evaluations_for
from tools.model.optimize import TuneConfig, admissible, model_ranges, tune
from tools.model.simulate import Gains, PlantModel, closed_loop_poles, move_345, tracking_cost
from tools.model.zn import ultimate_gain


def plant():
    num, den = transfer_function(ZhaoParams())
    return PlantModel(tuple(num / den[0]), tuple(den / den[0]), 1e-3)


def test_ultimate_derivative_gain_puts_a_pole_on_the_unit_circle():
    pl = plant()
    u = ultimate_gain(pl, 0.001, derivative=True)
    poles = closed_loop_poles(pl, Gains(0.0, u.ku_per_s, 0.0), 0.001)
    # the D-only loop leaves a pole at z = 1 (position is not regulated); take the others
    poles = poles[np.abs(poles - 1.0) > 1e-6]
    assert np.max(np.abs(poles)) == pytest.approx(1.0, abs=1e-6)


def test_model_ranges_default_to_the_ultimate_gains():
    pl = plant()
    kp, kd = model_ranges(pl, TuneConfig())
    assert kp == (1.0, pytest.approx(ultimate_gain(pl, 0.001).ku_per_s))
    assert kd == (0.0, pytest.approx(ultimate_gain(pl, 0.001, derivative=True).ku_per_s))


def test_admissible_rejects_a_set_that_is_unstable_on_the_bare_motor():
    pl = plant()
    ku = ultimate_gain(pl, 0.001).ku_per_s
    g = Gains(1.1 * ku, 0.0, 0.0)
    stable_only = TuneConfig(gain_margin_db=0.0, phase_margin_deg=0.0)
    assert not admissible(pl, g, [3.0], stable_only)
    assert admissible(pl, Gains(0.5 * ku, 0.0, 0.0), [1.0], stable_only)


def test_tune_rounds_in_papers_order_with_fibonacci_evaluation_counts():
    pl = plant()
    tr = [move_345("m", 0.5, 0.1, load_inertia_kgm2=(1e-3, 1.5e-3))]
    cfg = TuneConfig(passes=1)
    res = tune(pl, tr, cfg)
    assert [r.parameter for r in res.rounds] == ["kp", "kd", "kaff"]
    kp, kd = model_ranges(pl, cfg)
    assert res.rounds[0].search.evaluations == evaluations_for(kp[1] - kp[0], (kp[1] - kp[0]) / 200)
    assert res.evaluations == sum(r.search.evaluations for r in res.rounds)
    start = Gains(0.5 * (kp[0] + kp[1]), 0.5 * (kd[0] + kd[1]), 0.025)
    assert res.cost_rad2 <= tracking_cost(pl, start, tr)
    assert res.cost_rad2 == pytest.approx(tracking_cost(pl, res.gains, tr))


def test_tune_trajectory_at_other_period_raises():
    with pytest.raises(IdentError, match="sampled at"):
        tune(plant(), [move_345("m", 0.5, 0.1, period_s=0.002)], TuneConfig())


def test_config_inverted_range_raises():
    with pytest.raises(IdentError, match="kd_range"):
        TuneConfig(kd_range=(2.0, 1.0))
