"""The parameter table: exactly the issue-3 table, raw <-> engineering conversion."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drive_emulator.params import (MAX_TORQUE_SPEC, PARAMETERS, DriveParams, ParamError,
                                   factory_raw, params_from_raw, params_to_raw)

# (index, unit, min, max, default) transcribed from issue 3 and the brief; the notch filters
# Pr2.01..2.06 from issue 13 (MINAS numbering and its 5000 Hz = off; width 1/Q in 0.01, depth %)
ISSUE_TABLE = {
    0x3201: ("Hz", 50, 5000, 5000),
    0x3202: ("0.01", 5, 500, 100),
    0x3203: ("%", 0, 100, 0),
    0x3204: ("Hz", 50, 5000, 5000),
    0x3205: ("0.01", 5, 500, 100),
    0x3206: ("%", 0, 100, 0),
    0x3003: ("-", 1, 20, 10),
    0x3004: ("%", 0, 10000, 100),
    0x3100: ("0.1 /s", 10, 30000, 500),
    0x3105: ("0.1 /s", 10, 30000, 300),
    0x3101: ("0.1 Hz", 10, 32767, 750),
    0x3106: ("0.1 Hz", 10, 32767, 500),
    0x3102: ("0.1 ms", 10, 10000, 500),
    0x3107: ("0.1 ms", 10, 10000, 500),
    0x3104: ("0.01 ms", 0, 2500, 50),
    0x3109: ("0.01 ms", 0, 2500, 50),
    0x3110: ("0.1 %", 0, 1000, 300),
    0x3112: ("0.1 %", 0, 1000, 0),
    0x3115: ("-", 0, 1, 1),
    0x3222: ("0.1 ms", 0, 10000, 0),
}


def test_parameter_table_is_exactly_the_issue_table():
    got = {s.index: (s.unit_raw, s.min_raw, s.max_raw, s.default_raw) for s in PARAMETERS}
    assert got == ISSUE_TABLE
    assert all(s.subindex == 0 and s.access == "rw" and s.data_type == "UNSIGNED16"
               for s in PARAMETERS)
    assert all(0 <= s.max_raw <= 0xFFFF for s in PARAMETERS)


def test_factory_raw_gives_the_paper_table_2_defaults():
    p = params_from_raw(factory_raw())
    # paper Table 2: ratio 100, Kp1 50, Kv1 75, Ti1 50, Kp2 30, Kv2 50, Ti2 50; torque filters
    # raw 50 x 0.01 ms = 0.5 ms as the issue's table gives them
    assert p == DriveParams()
    assert (p.inertia_ratio_pct, p.pos_gain1_per_s, p.spd_gain1_hz, p.spd_int1_ms) == \
        (100.0, 50.0, 75.0, 50.0)
    assert (p.pos_gain2_per_s, p.spd_gain2_hz, p.spd_int2_ms) == (30.0, 50.0, 50.0)
    assert p.trq_filt1_ms == pytest.approx(0.5) and p.trq_filt2_ms == pytest.approx(0.5)
    assert p.max_torque_pct == pytest.approx(300.0)


def test_raw_units_scale_to_engineering_units():
    p = params_from_raw({0x3100: 123, 0x3101: 4567, 0x3102: 10000, 0x3104: 8, 0x3110: 1000,
                         0x3222: 15, 0x6072: 1500})
    assert p.pos_gain1_per_s == pytest.approx(12.3)
    assert p.spd_gain1_hz == pytest.approx(456.7)
    assert p.spd_int1_ms == pytest.approx(1000.0)
    assert p.trq_filt1_ms == pytest.approx(0.08)
    assert p.vff_pct == pytest.approx(100.0)
    assert p.pos_cmd_filter_ms == pytest.approx(1.5)
    assert p.max_torque_pct == pytest.approx(150.0)
    assert isinstance(p.stiffness, int) and isinstance(p.gain_switching, int)


@pytest.mark.parametrize("index, value", [(0x3003, 0), (0x3003, 21), (0x3101, 9),
                                          (0x3115, 2), (0x3222, 10001)])
def test_raw_value_outside_range_raises_param_error(index, value):
    with pytest.raises(ParamError, match=f"0x{index:04X}"):
        params_from_raw({index: value})


def test_unknown_index_raises_param_error():
    with pytest.raises(ParamError, match="0x3999"):
        params_from_raw({0x3999: 1})


@settings(max_examples=200, deadline=None)
@given(st.fixed_dictionaries({s.index: st.integers(s.min_raw, s.max_raw)
                              for s in PARAMETERS + (MAX_TORQUE_SPEC,)}))
def test_raw_to_engineering_to_raw_round_trip_is_exact(raw):
    assert params_to_raw(params_from_raw(raw)) == raw


@pytest.mark.parametrize("field, value", [("spd_int1_ms", 0.0), ("spd_gain2_hz", -1.0),
                                          ("stiffness", 21), ("max_torque_pct", 600.0),
                                          ("vff_pct", float("nan"))])
def test_engineering_value_outside_the_object_range_is_refused_naming_the_field(field, value):
    from drive_emulator.axis import ServoAxis
    from drive_emulator.params import validate_params
    from drive_emulator.plant import Plant
    bad = DriveParams(**{field: value})
    with pytest.raises(ParamError, match=field):
        validate_params(bad)
    axis = ServoAxis(Plant.default())
    with pytest.raises(ParamError, match=field):
        axis.set_params(bad)
    with pytest.raises(ParamError, match=field):
        ServoAxis(Plant.default(), bad)
