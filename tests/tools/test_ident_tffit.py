"""Transfer-function fit and identifiable groups, on exact data and on the noisy zhao drive."""

import dataclasses

import numpy as np
import pytest

from drive_emulator.zhao import ZhaoDrive, ZhaoParams, transfer_function
from tools.model import IdentError
from tools.emulated.offline import sweep
from tools.model.pipeline import SweepConfig
from tools.model.tffit import (Datasheet, fit_errors, fit_tf, freqresp, groups, physical_values,
                               true_groups)


def test_fit_exact_data_recovers_known_coefficients():
    num = [3.0e5, 2.0e7]
    den = [1.0, 1500.0, 4.0e5, 2.1e7]
    f = np.logspace(0, np.log10(50), 15)
    fit = fit_tf(f, freqresp(num, den, f))
    assert fit.num == pytest.approx(num, rel=1e-6)
    assert fit.den == pytest.approx(den, rel=1e-6)


def test_fit_second_order_structure_on_exact_data():
    num = [100.0]
    den = [1.0, 20.0, 100.0]
    f = np.logspace(-1, 1.5, 12)
    fit = fit_tf(f, freqresp(num, den, f), nb=0, na=2)
    assert fit.den == pytest.approx(den, rel=1e-8)


def test_fit_too_few_points_raises():
    with pytest.raises(IdentError, match="cannot determine"):
        fit_tf(np.array([1.0]), np.array([1.0 + 0j]))


@pytest.fixture(scope="module")
def noisy_identification():
    drive = ZhaoDrive(rate_hz=2000.0, noise_radps=0.05, seed=5)
    sw = sweep(drive, SweepConfig())
    return drive, sw, fit_tf(sw.freq_hz, sw.response)


def test_identification_on_noisy_zhao_bode_within_half_db_and_6_deg_of_true_model(noisy_identification):
    drive, _, fit = noisy_identification
    f = np.logspace(0, np.log10(50), 300)
    amp, ph = fit_errors(drive.frequency_response(f), freqresp(fit.num, fit.den, f))
    assert amp < 0.5
    assert ph < 6.0


def test_identification_on_noisy_zhao_groups_within_5_percent(noisy_identification):
    drive, _, fit = noisy_identification
    p = drive.params
    got = groups(fit, p.speed_gain_kpv, p.speed_integral_kiv, p.command_v_per_radps)
    # the truth, by hand from Table 3: alpha/c = 1, 60*1.58/(1e-3*41.5e-3), 1.315*1.58/(4.15e-5),
    # (16 + 60)/41.5e-3
    assert got.alpha_ratio == pytest.approx(1.0, rel=0.05)
    assert got.drive_gain_per_v_s3 == pytest.approx(60 * 1.58 / 4.15e-5, rel=0.05)
    assert got.emf_gain_per_s2 == pytest.approx(1.315 * 1.58 / 4.15e-5, rel=0.05)
    assert got.elec_pole_per_s == pytest.approx(76 / 41.5e-3, rel=0.05)
    assert true_groups(p).elec_pole_per_s == pytest.approx(76 / 41.5e-3)


def test_physical_values_from_datasheet_solve_inductance_gain_and_feedback(noisy_identification):
    drive, _, fit = noisy_identification
    p = drive.params
    g = groups(fit, p.speed_gain_kpv, p.speed_integral_kiv, p.command_v_per_radps)
    sheet = Datasheet(torque_constant_nm_per_a=1.58, back_emf_v_s_per_rad=1.315,
                      rotor_inertia_kgm2=1e-3, stator_resistance_ohm=16.0, current_feedback_v_per_a=1.0)
    pv = physical_values(g, sheet, p.command_v_per_radps)
    assert set(pv.solved) == {"speed_feedback_v_s_per_rad", "stator_inductance_h", "current_gain_kpi"}
    assert pv.unresolved == ()
    assert pv.values.stator_inductance_h == pytest.approx(41.5e-3, rel=0.05)
    assert pv.values.current_gain_kpi == pytest.approx(60.0, rel=0.05)
    assert pv.values.speed_feedback_v_s_per_rad == pytest.approx(0.106, rel=0.05)


def test_physical_values_underdetermined_reports_unresolved():
    num, den = transfer_function(ZhaoParams())
    from tools.model.tffit import TfFit
    fit = TfFit(tuple(num / den[0]), tuple(den / den[0]), 0, 0, 0.0)
    g = groups(fit, 2.0, 200.0, 0.106)
    pv = physical_values(g, Datasheet(torque_constant_nm_per_a=1.58), 0.106)
    assert "rotor_inertia_kgm2" in pv.unresolved
    assert pv.values.speed_feedback_v_s_per_rad == pytest.approx(0.106)


def test_identification_noise_free_zhao_recovers_coefficients_to_1e6():
    drive = ZhaoDrive(rate_hz=2000.0, noise_radps=0.0)
    sw = sweep(drive, SweepConfig(count=8, record_s=0.1))
    fit = fit_tf(sw.freq_hz, sw.response)
    num, den = transfer_function(drive.params)
    assert fit.num == pytest.approx(num / den[0], rel=1e-6)
    assert fit.den == pytest.approx(den / den[0], rel=1e-6)


def test_physical_values_overdetermined_reports_small_consistency_residuals(noisy_identification):
    drive, _, fit = noisy_identification
    p = drive.params
    g = groups(fit, p.speed_gain_kpv, p.speed_integral_kiv, p.command_v_per_radps)
    sheet = Datasheet(current_gain_kpi=60.0, torque_constant_nm_per_a=1.58,
                      current_feedback_v_per_a=1.0, stator_resistance_ohm=16.0,
                      back_emf_v_s_per_rad=1.315, rotor_inertia_kgm2=1e-3,
                      speed_feedback_v_s_per_rad=0.106)
    pv = physical_values(g, sheet, p.command_v_per_radps)
    assert pv.solved == ("stator_inductance_h",)
    assert {name for name, _ in pv.consistency} == {"alpha", "emf", "elec"}
    assert all(r < 0.05 for _, r in pv.consistency)
    # a wrong datasheet value shows up as a large residual
    bad = physical_values(g, dataclasses.replace(sheet, stator_resistance_ohm=60.0),
                          p.command_v_per_radps)
    assert dict(bad.consistency)["elec"] > 0.3
