"""The identify document, the datasheet file, the heuristic baseline and the optimize command."""

import dataclasses
import json
import math

import numpy as np
import pytest

from drive_emulator.zhao import ZhaoDrive, ZhaoParams, frequency_response
from tools.stiffness import default_table
from tools.cli import main
from tools.model import IdentError
from tools.model.flow import comparison_rows, reduction_vs_zn
from tools.model.heuristic import heuristic_gains, velocity_bandwidth_hz
from tools.model.document import (default_datasheet, identify_document, load_datasheet, load_model,
                               save_model)
from tools.emulated.offline import sweep
from tools.model.simulate import PlantModel
from tools.model.tffit import true_groups


def _true_plant(p=ZhaoParams()):
    from drive_emulator.zhao import transfer_function
    num, den = transfer_function(p)
    return PlantModel(tuple(num / den[0]), tuple(den / den[0]), p.rotor_inertia_kgm2)


@pytest.fixture(scope="module")
def identified():
    sw = sweep(ZhaoDrive(rate_hz=2000.0, noise_radps=0.05, seed=3))
    ds, st = default_datasheet()
    return sw, identify_document(sw, ds, st)


def test_default_datasheet_holds_table3_values_and_the_drive_settings():
    ds, st = default_datasheet()
    p = ZhaoParams()
    assert ds.torque_constant_nm_per_a == p.torque_constant_nm_per_a
    assert ds.back_emf_v_s_per_rad == p.back_emf_v_s_per_rad
    assert ds.rotor_inertia_kgm2 == p.rotor_inertia_kgm2
    assert ds.stator_resistance_ohm == p.stator_resistance_ohm
    assert ds.stator_inductance_h is None and ds.current_gain_kpi is None
    assert (st.speed_gain_kpv, st.speed_integral_kiv, st.command_v_per_radps) == (
        p.speed_gain_kpv, p.speed_integral_kiv, p.command_v_per_radps)


@pytest.mark.parametrize("text, needle", [
    ("[datasheet]\nbogus = 1.0\n[drive]\nspeed_gain_kpv=2\nspeed_integral_kiv=200\n"
     "command_v_per_radps=0.1\n", "bogus"),
    ("[datasheet]\ntorque_constant_nm_per_a = -1.0\n[drive]\nspeed_gain_kpv=2\n"
     "speed_integral_kiv=200\ncommand_v_per_radps=0.1\n", "torque_constant_nm_per_a"),
    ("[datasheet]\nrotor_inertia_kgm2 = 1e-3\n", "[drive]"),
    ("[drive]\nspeed_gain_kpv=2\nspeed_integral_kiv=200\n", "command_v_per_radps"),
    ("[motor]\nx = 1\n", "motor"),
    ("[datasheet\n", "not valid TOML"),
])
def test_datasheet_file_with_a_mistake_is_refused_naming_it(tmp_path, text, needle):
    f = tmp_path / "ds.toml"
    f.write_text(text)
    with pytest.raises(IdentError) as e:
        load_datasheet(f)
    assert needle in str(e.value)


def test_identify_document_fit_and_groups_match_the_true_drive(identified):
    sw, doc = identified
    assert doc["fit"]["max_amp_err_db"] < 0.5 and doc["fit"]["max_phase_err_deg"] < 6.0
    num, den = np.array(doc["model"]["num"]), np.array(doc["model"]["den"])
    f = np.logspace(0, math.log10(50), 100)
    s = 2j * np.pi * f
    h_fit = np.polyval(num, s) / np.polyval(den, s)
    h_true = frequency_response(ZhaoParams(), f)
    assert np.max(np.abs(20 * np.log10(np.abs(h_fit / h_true)))) < 0.5
    assert np.max(np.abs(np.degrees(np.angle(h_fit / h_true)))) < 6.0
    truth = true_groups(ZhaoParams())
    for k in ("alpha_ratio", "drive_gain_per_v_s3", "emf_gain_per_s2", "elec_pole_per_s"):
        assert doc["groups"][k] == pytest.approx(getattr(truth, k), rel=0.05)
    solved = doc["physical"]["solved"]
    assert solved["stator_inductance_h"] == pytest.approx(ZhaoParams().stator_inductance_h, rel=0.05)
    assert len(doc["points"]) == sw.freq_hz.size


def test_model_file_round_trips_and_a_foreign_file_is_refused(tmp_path, identified):
    _, doc = identified
    save_model(tmp_path / "model.json", doc)
    plant, back = load_model(tmp_path / "model.json")
    assert plant.den == tuple(doc["model"]["den"]) and back["fit"] == doc["fit"]
    (tmp_path / "other.json").write_text(json.dumps({"kind": "something else"}))
    with pytest.raises(IdentError, match="not an identified model"):
        load_model(tmp_path / "other.json")
    (tmp_path / "cut.json").write_text(json.dumps(doc)[:100])
    with pytest.raises(IdentError, match="not JSON"):
        load_model(tmp_path / "cut.json")
    with pytest.raises(IdentError, match="No such file"):
        load_model(tmp_path / "missing.json")


@pytest.mark.parametrize("load", [0.0, 1.6e-3])
def test_velocity_bandwidth_is_where_the_true_response_is_3db_down(load):
    bw = velocity_bandwidth_hz(_true_plant(), load)
    p = ZhaoParams()
    dc = abs(frequency_response(p, np.array([1e-3]), load)[0])
    at = abs(frequency_response(p, np.array([bw]), load)[0])
    assert at / dc == pytest.approx(1 / math.sqrt(2), rel=2e-3)
    below = abs(frequency_response(p, np.array([0.9 * bw]), load)[0])
    assert below / dc > 1 / math.sqrt(2)


def test_heuristic_set_is_the_tables_position_gain_at_the_bandwidths_level():
    table = default_table()
    gains, info = heuristic_gains(_true_plant(), 1.6e-3, table)
    # The table's design rule: position gain [1/s] is 2/3 of the velocity gain [Hz] (rounded
    # to 0.1 per row), and the level's velocity gain equals the bandwidth.
    assert table.lookup(info["stiffness_level"])[1] == pytest.approx(info["velocity_bandwidth_hz"])
    assert gains.kp_per_s == pytest.approx(2 / 3 * info["velocity_bandwidth_hz"], rel=0.01)
    assert gains.kd == 0.0 and gains.kaff_s == 0.0


def test_reduction_against_zn_is_percent_of_the_zn_figure():
    comp = [{"name": "fibonacci", "settling_ms": 50.0, "overshoot_pct": 10.0, "tracking_mse": 1.0},
            {"name": "ziegler_nichols", "settling_ms": 200.0, "overshoot_pct": 40.0,
             "tracking_mse": 4.0}]
    assert reduction_vs_zn(comp) == {"settling_ms": 75.0, "overshoot_pct": 75.0,
                                     "tracking_mse": 75.0}
    comp[1]["overshoot_pct"] = 0.0
    assert reduction_vs_zn(comp)["overshoot_pct"] is None


def test_comparison_table_has_a_row_per_set_and_units_in_the_header():
    rows = comparison_rows([{"name": n, "kp_per_s": 1.0, "kd": 0.5, "kaff_s": 0.002,
                             "settling_ms": math.inf if n == "heuristic" else 12.0,
                             "overshoot_pct": 1.0, "tracking_mse": 1e-5}
                            for n in ("fibonacci", "ziegler_nichols", "heuristic")])
    assert "[ms]" in rows[0] and "[rad^2]" in rows[0]
    assert [r.split()[0] for r in rows[1:]] == ["fibonacci", "ziegler_nichols", "heuristic"]
    assert rows[3].split()[4] == "-"          # a set that never settles shows "-", not inf


def test_optimize_command_writes_gains_with_three_sets(tmp_path, identified, capsys):
    _, doc = identified
    save_model(tmp_path / "model.json", doc)
    assert main(["optimize", "--model", str(tmp_path / "model.json"), "--json", "-q"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["sets"]) == {"fibonacci", "ziegler_nichols", "heuristic"}
    assert out["gains"]["kp"] == out["sets"]["fibonacci"]["kp_per_s"]
    on_disk = json.loads((tmp_path / "gains.json").read_text())
    assert on_disk["sets"] == out["sets"]
    assert (tmp_path / "tuning_rounds.png").stat().st_size > 1000
    # on the model's own cost (what it minimised) the Fibonacci set beats the ZN rule's set
    # scaled down until it keeps the same margins (ZN itself does not, so it is no rival)
    from tools.model.flow import gains_from_document
    from tools.model.optimize import TuneConfig, admissible, margin_loads
    from tools.model.pipeline import default_trajectories
    from tools.model.simulate import Gains, tracking_cost
    plant, _ = load_model(tmp_path / "model.json")
    sets = gains_from_document(out)
    trajs = default_trajectories()
    ratios = [1.0 + v / plant.rotor_inertia_kgm2 for v in margin_loads(trajs)]
    zn = sets["ziegler_nichols"]
    k = next(0.97 ** n for n in range(200)
             if admissible(plant, Gains(zn.kp_per_s * 0.97 ** n, zn.kd * 0.97 ** n, 0.0), ratios,
                           TuneConfig()))
    assert k < 1.0
    assert tracking_cost(plant, sets["fibonacci"], trajs) < tracking_cost(
        plant, Gains(zn.kp_per_s * k, zn.kd * k, 0.0), trajs)


def test_optimize_command_refuses_a_missing_model_with_exit_2(tmp_path, capsys):
    assert main(["optimize", "--model", str(tmp_path / "none.json")]) == 2
    assert "No such file" in capsys.readouterr().err


def test_optimize_with_the_stroke_records_it_and_validate_rebuilds_the_same_set(tmp_path,
                                                                               identified, capsys):
    from tools.model.flow import trajectories_from_document
    _, doc = identified
    save_model(tmp_path / "model.json", doc)
    assert main(["optimize", "--model", str(tmp_path / "model.json"), "--stroke", "0.2",
                 "--json", "-q"]) == 0
    out = json.loads(capsys.readouterr().out)
    names = [(t["name"], t["weight"]) for t in out["tuning"]["trajectories"]]
    assert names == [("adept_0deg", 0.5), ("adept_30deg", 0.5), ("stroke_10000mm", 0.2)]
    trajs = trajectories_from_document(out)
    assert [(t.name, t.weight) for t in trajs] == names
    # 10,000 mm through a 20 mm lead is 500 revolutions of the motor
    assert trajs[2].pos_rad[-1] == pytest.approx(500 * 2 * math.pi)
    assert main(["optimize", "--model", str(tmp_path / "model.json"), "--stroke", "-1"]) == 2


def test_optimize_reports_the_margins_of_every_set_and_marks_the_baseline_that_misses_them(
        tmp_path, identified, capsys):
    from tools.model.margins import MarginSpec, margins
    _, doc = identified
    save_model(tmp_path / "model.json", doc)
    assert main(["optimize", "--model", str(tmp_path / "model.json")]) == 0
    printed = capsys.readouterr().out.splitlines()
    out = json.loads((tmp_path / "gains.json").read_text())
    plant, _ = load_model(tmp_path / "model.json")
    m = out["margins"]
    assert m["required"] == {"gain_margin_db": 6.0, "phase_margin_deg": 30.0}
    assert m["load_inertias_kgm2"][0] == 0.0 and len(m["load_inertias_kgm2"]) == 4
    from tools.model.flow import gains_from_document
    for name, g in gains_from_document(out).items():
        entry = m["sets"][name]
        worst = [margins(plant, g, 0.001, 1, 1.0 + load / plant.rotor_inertia_kgm2)
                 for load in m["load_inertias_kgm2"]]
        assert entry["gain_margin_db"] == pytest.approx(min(w.gain_margin_db for w in worst))
        assert entry["phase_margin_deg"] == pytest.approx(min(w.phase_margin_deg for w in worst))
        assert entry["meets"] == all(w.meets(MarginSpec()) for w in worst)
    assert m["sets"]["fibonacci"]["meets"]
    # Kp = 0.8 Ku keeps at most 1.9 dB of gain margin on the P-only loop: ZN misses 6 dB
    assert not m["sets"]["ziegler_nichols"]["meets"]
    rows = {line.split()[0]: line for line in printed if line.split()
            and line.split()[0] in out["sets"]}
    assert rows["fibonacci"].rstrip().endswith("yes")
    assert "no" in rows["ziegler_nichols"].split()
    assert f"{m['sets']['ziegler_nichols']['gain_margin_db']:.1f}" in rows["ziegler_nichols"]


def test_optimize_warns_when_a_search_ends_on_its_bound(tmp_path, identified, capsys):
    _, doc = identified
    save_model(tmp_path / "model.json", doc)
    assert main(["optimize", "--model", str(tmp_path / "model.json"), "--kp-range", "1,40",
                 "--json"]) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert out["tuning"]["on_bound"] == {"kp": "upper"}
    warnings = [line for line in cap.err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "Kp" in warnings[0] and "upper end" in warnings[0]
    assert out["warnings"] == [warnings[0].removeprefix("warning: ")]
    assert main(["optimize", "--model", str(tmp_path / "model.json"), "--json"]) == 0
    cap = capsys.readouterr()
    assert "kp" not in json.loads(cap.out)["tuning"]["on_bound"]


def test_optimize_margin_options_set_the_requirement(tmp_path, identified, capsys):
    _, doc = identified
    save_model(tmp_path / "model.json", doc)
    assert main(["optimize", "--model", str(tmp_path / "model.json"), "--gain-margin", "10",
                 "--phase-margin", "45", "--json", "-q"]) == 0
    out = json.loads(capsys.readouterr().out)
    fib = out["margins"]["sets"]["fibonacci"]
    assert out["margins"]["required"] == {"gain_margin_db": 10.0, "phase_margin_deg": 45.0}
    assert fib["gain_margin_db"] >= 10.0 and fib["phase_margin_deg"] >= 45.0
    assert main(["optimize", "--model", str(tmp_path / "model.json"), "--phase-margin",
                 "200"]) == 2
