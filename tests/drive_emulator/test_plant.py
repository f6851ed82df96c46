"""Plant file: defaults, TOML round trip, refusal of bad keys with one line naming the key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drive_emulator.plant import LoadParams, Plant, PlantError

DEFAULT_TOML = Path(__file__).resolve().parents[2] / "drive_emulator" / "default_plant.toml"


def test_default_plant_file_equals_plant_default():
    assert Plant.from_toml(DEFAULT_TOML) == Plant.default()


def test_default_plant_has_the_issue_motor_and_screw():
    p = Plant.default()
    assert p.motor.rated_torque_nm == 1.27
    assert p.motor.peak_torque_nm == 3.82
    assert p.motor.rotor_inertia_kgm2 == 2.6e-5
    assert p.motor.current_loop_bandwidth_hz == 2000.0
    assert p.transmission.lead_mm == 20.0
    assert p.sensor.encoder_counts_per_rev == 2 ** 20
    assert p.drive.servo_rate_hz == 2000.0
    assert p.disturbance.bump_positions_mm == (1000.0, 2000.0, 5000.0, 9500.0)


def test_to_toml_round_trip_keeps_every_value(tmp_path):
    plant = Plant.from_dict({"load": {"resonance_hz": 321.5, "inertia_ratio_pct": 250},
                             "disturbance": {"bump_positions_mm": [10, 20.5], "seed": 7}})
    f = tmp_path / "p.toml"
    f.write_text(plant.to_toml())
    assert Plant.from_toml(f) == plant


def test_missing_keys_take_default_values():
    plant = Plant.from_dict({"load": {"resonance_hz": 0.0}})
    assert plant.load.resonance_hz == 0.0
    assert plant.load.inertia_ratio_pct == Plant.default().load.inertia_ratio_pct
    assert plant.motor == Plant.default().motor
    assert plant.rigid


def test_integer_given_for_float_key_is_accepted_as_float():
    plant = Plant.from_dict({"transmission": {"lead_mm": 10}})
    assert plant.transmission.lead_mm == 10.0
    assert isinstance(plant.transmission.lead_mm, float)


@pytest.mark.parametrize("data, message", [
    ({"load": {"inertia_ratio_pct": -5}}, "load.inertia_ratio_pct: must be >= 0 (got -5)"),
    ({"load": {"resonanc_hz": 100.0}}, "load.resonanc_hz: unknown key"),
    ({"lode": {}}, "lode: unknown section"),
    ({"load": {"damping_ratio": "low"}}, "load.damping_ratio: must be a number"),
    ({"sensor": {"encoder_counts_per_rev": 1.5}}, "sensor.encoder_counts_per_rev: must be an integer"),
    ({"motor": {"rotor_inertia_kgm2": 0.0}}, "motor.rotor_inertia_kgm2: must be > 0"),
    ({"motor": {"peak_torque_nm": 1.0}}, "motor.peak_torque_nm: must be >= motor.rated_torque_nm"),
    ({"load": {"resonance_hz": 700.0}}, "load.resonance_hz: must be <= drive.servo_rate_hz / 3"),
    ({"load": {"resonance_hz": 700.0}, "drive": {"servo_rate_hz": 4000.0}}, None),
    ({"disturbance": {"bump_positions_mm": 5.0}}, "disturbance.bump_positions_mm: must be a list"),
    ({"load": {"coulomb_friction_nm": True}}, "load.coulomb_friction_nm: must be a number"),
    ({"load": {"damping_ratio": math.inf}}, "load.damping_ratio: must be finite"),
])
def test_bad_plant_values_refused_with_one_line_naming_the_key(data, message):
    if message is None:
        assert Plant.from_dict(data).load.resonance_hz == 700.0
        return
    with pytest.raises(PlantError) as info:
        Plant.from_dict(data)
    text = str(info.value)
    assert text.startswith(message)
    assert "\n" not in text


def test_unreadable_plant_file_names_the_file(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(PlantError, match="nope.toml"):
        Plant.from_toml(missing)
    bad = tmp_path / "bad.toml"
    bad.write_text("[load\nx=")
    with pytest.raises(PlantError, match="not valid TOML"):
        Plant.from_toml(bad)


def test_spring_constant_gives_the_configured_free_resonance():
    # by hand: J_m = 2.6e-5, J_l = 0.9 J_m, w = 2 pi 200: K = w^2 J_m J_l / (J_m + J_l)
    plant = Plant.from_dict({"load": {"resonance_hz": 200.0, "inertia_ratio_pct": 90.0}})
    jm, jl = 2.6e-5, 0.9 * 2.6e-5
    k = (2 * math.pi * 200.0) ** 2 * jm * jl / (jm + jl)
    assert plant.spring_nm_per_rad == pytest.approx(k, rel=1e-12)
    assert Plant(load=LoadParams(resonance_hz=0.0)).spring_nm_per_rad == 0.0


_values = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5),
                    st.lists(st.floats(-1e4, 1e4), max_size=3))


@settings(max_examples=150, deadline=None)
@given(section=st.sampled_from(["motor", "transmission", "load", "disturbance", "sensor",
                                "drive", "other"]),
       key=st.sampled_from(["rated_torque_nm", "lead_mm", "inertia_ratio_pct", "resonance_hz",
                            "seed", "noise_pct", "encoder_counts_per_rev", "servo_rate_hz",
                            "bump_positions_mm", "junk"]),
       value=_values)
def test_any_plant_input_builds_or_raises_plant_error_only(section, key, value):
    try:
        plant = Plant.from_dict({section: {key: value}})
    except PlantError as exc:
        assert "\n" not in str(exc)
        assert str(exc).split(":")[0] in (section, f"{section}.{key}") or "." in str(exc)
    else:
        assert isinstance(plant, Plant)


def test_direct_construction_with_a_float_for_an_integer_field_is_refused():
    from drive_emulator.plant import SensorParams
    with pytest.raises(PlantError, match="sensor.encoder_counts_per_rev: must be an integer"):
        Plant(sensor=SensorParams(encoder_counts_per_rev=1000.5))


# ---- [model] kind and the [zhao] section --------------------------------------------------------
ZHAO_TOML = Path(__file__).resolve().parents[2] / "drive_emulator" / "zhao_plant.toml"


def test_plant_without_model_section_is_cascade():
    assert Plant.default().model.kind == "cascade"
    assert not Plant.from_toml(DEFAULT_TOML).is_zhao


def test_zhao_kind_parses_with_defaults_equal_to_zhao_params():
    from drive_emulator.zhao import ZhaoParams
    plant = Plant.from_dict({"model": {"kind": "zhao"}})
    assert plant.is_zhao
    assert plant.zhao.params == ZhaoParams()
    assert (plant.zhao.noise_radps, plant.zhao.load_inertia_kgm2, plant.zhao.lead_mm) \
        == (0.05, 0.0, 20.0)


def test_shipped_zhao_example_is_the_table3_default():
    assert Plant.from_toml(ZHAO_TOML) == Plant.from_dict({"model": {"kind": "zhao"}})


def test_zhao_plant_round_trips_through_toml(tmp_path):
    plant = Plant.from_dict({"model": {"kind": "zhao"},
                             "zhao": {"speed_gain_kpv": 3.5, "noise_radps": 0,
                                      "load_inertia_kgm2": 2.5e-3, "lead_mm": 10}})
    f = tmp_path / "z.toml"
    f.write_text(plant.to_toml())
    back = Plant.from_toml(f)
    assert back == plant
    assert back.zhao.params.speed_gain_kpv == 3.5
    assert back.bus_lead_mm == 10.0


@pytest.mark.parametrize("data, message", [
    ({"model": {"kind": "bogus"}}, "model.kind: must be one of 'cascade', 'zhao'"),
    ({"model": {"kind": 1}}, "model.kind: must be a string"),
    ({"model": {"knd": "zhao"}}, "model.knd: unknown key"),
    ({"zhao": {"stator_resistnce_ohm": 1.0}}, "zhao.stator_resistnce_ohm: unknown key"),
    ({"zhao": {"lead_mm": 0.0}}, "zhao.lead_mm: must be > 0"),
    ({"zhao": {"noise_radps": -0.1}}, "zhao.noise_radps: must be >= 0"),
    ({"zhao": {"speed_integral_kiv": -1.0}}, "zhao.speed_integral_kiv: must be >= 0"),
    ({"zhao": {"rotor_inertia_kgm2": "big"}}, "zhao.rotor_inertia_kgm2: must be a number"),
])
def test_bad_model_or_zhao_values_refused_naming_the_key(data, message):
    with pytest.raises(PlantError) as info:
        Plant.from_dict(data)
    assert str(info.value).startswith(message)
    assert "\n" not in str(info.value)


@settings(max_examples=150, deadline=None)
@given(section=st.sampled_from(["model", "zhao"]),
       key=st.sampled_from(["kind", "lead_mm", "noise_radps", "speed_integral_kiv",
                            "rotor_inertia_kgm2", "load_inertia_kgm2", "junk"]),
       value=st.one_of(_values, st.sampled_from(["zhao", "cascade"])))
def test_any_model_or_zhao_input_builds_or_raises_plant_error_naming_it(section, key, value):
    try:
        plant = Plant.from_dict({section: {key: value}})
    except PlantError as exc:
        assert "\n" not in str(exc)
        assert str(exc).startswith(f"{section}.{key}: ")
    else:
        assert isinstance(plant, Plant)
        assert plant.model.kind in ("cascade", "zhao")
