"""protocol.vendor: the family's record formats byte for byte, and its declared numbers."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import ProtocolError
from protocol.vendor import (LOG_DTYPE, LOG_EMPTY_SEQ, LOG_RECORD, LOG_RECORD_SIZE,
                             LOG_RECORD_STRUCT, MAX_TORQUE_SPEC, PARAMETERS, TEST_RUN_MODE,
                             TRACE_DTYPE, TRACE_SAMPLE, TRACE_SAMPLE_SIZE, GeneratorStatus,
                             decode_records, decode_trace_samples, encode_records,
                             supported_drive_modes)
from protocol.vendor_modbus import (REGISTER_MAP, MapValueError, RegisterMap, Table,
                                    registers_from_value, value_from_registers)
from tests.protocol.helpers import h


def test_record_layout_is_40_bytes_in_construct_struct_and_numpy():
    assert LOG_RECORD_SIZE == 40 == LOG_RECORD.sizeof() == LOG_DTYPE.itemsize
    assert LOG_RECORD_STRUCT.size == 40
    assert LOG_DTYPE.names == tuple(sc.name for sc in LOG_RECORD.subcons)


def test_log_record_bytes_written_out_by_hand_decode_to_their_fields():
    # seq 2, t_ms 300, cmd_vel 400.0 (0x43C80000), act_vel -1.5 (0xBFC00000), cmd_pos 0,
    # act_pos 0.25 (0x3E800000), cmd_trq 0, act_trq 0, following error 0,
    # statusword 0x1637, param_set 1
    data = h("02 00 00 00 2C 01 00 00 00 00 C8 43 00 00 C0 BF 00 00 00 00 00 00 80 3E"
             " 00 00 00 00 00 00 00 00 00 00 00 00 37 16 01 00")
    rec = decode_records(data)[0]
    assert (rec["seq"], rec["t_ms"], rec["statusword"], rec["param_set"]) == (2, 300, 0x1637, 1)
    assert (rec["cmd_vel"], rec["act_vel"], rec["act_pos"]) == (400.0, -1.5, 0.25)
    assert LOG_RECORD.parse(data)["act_vel"] == -1.5
    assert encode_records(decode_records(data)) == data


def test_decode_rejects_a_partial_record():
    with pytest.raises(ValueError):
        decode_records(b"\x00" * 41)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1),
                          st.floats(width=32, allow_nan=False), st.integers(0, 0xFFFF)),
                min_size=0, max_size=5))
def test_records_built_by_struct_decode_and_encode_to_the_same_bytes(rows):
    data = b"".join(LOG_RECORD_STRUCT.pack(seq, t, v, v, v, v, v, v, v, sw, sw)
                    for seq, t, v, sw in rows)
    recs = decode_records(data)
    assert len(recs) == len(rows)
    assert encode_records(recs) == data
    for rec, (seq, t, v, sw) in zip(recs, rows):
        assert (int(rec["seq"]), int(rec["t_ms"]), int(rec["statusword"])) == (seq, t, sw)
        assert rec["following_error"] == np.float32(v)


def test_trace_sample_is_two_little_endian_int32_in_um_per_s():
    assert TRACE_SAMPLE.sizeof() == TRACE_SAMPLE_SIZE == TRACE_DTYPE.itemsize == 8
    data = h("E8 03 00 00 18 FC FF FF")             # +1000 um/s, -1000 um/s
    s = decode_trace_samples(data)[0]
    assert (s["cmd_vel_um_s"], s["act_vel_um_s"]) == (1000, -1000)
    assert TRACE_SAMPLE.build(dict(cmd_vel_um_s=1000, act_vel_um_s=-1000)) == data
    with pytest.raises(ValueError):
        decode_trace_samples(data[:7])


def test_supported_drive_modes_has_the_cia402_bits_and_bit_16_for_the_test_run():
    # PP bit 0, PV 2, CSP 7, CSV 8, CST 9 (CiA 402), test run -1 -> bit 16
    assert supported_drive_modes((1, 3, 8, 9, 10, TEST_RUN_MODE)) == 0x00010385
    assert supported_drive_modes((3, 9)) == 0x00000104


def test_generator_status_values_are_those_of_0x2f20_sub5():
    assert [int(s) for s in GeneratorStatus] == [0, 1, 2, 3, 4]


def test_parameter_table_is_sorted_unique_and_its_factory_values_are_in_range():
    indices = [spec.index for spec in PARAMETERS]
    assert indices == sorted(set(indices))
    assert all(0x3000 <= i <= 0x3FFE for i in indices)
    for spec in PARAMETERS + (MAX_TORQUE_SPEC,):
        assert spec.min_raw <= spec.default_raw <= spec.max_raw, spec.name


def test_register_map_rows_are_plain_integers_and_found_by_object():
    regmap = RegisterMap()
    for row in REGISTER_MAP:
        assert type(row.index) is int and type(row.subindex) is int
        assert regmap.find(row.table, row.index, row.subindex) is not None
    assert regmap.find(Table.INPUT, 0x2F10, 3).address == 11     # log newest seq


def test_register_value_out_of_its_type_is_a_protocol_error():
    row = RegisterMap().find(Table.HOLDING, 0x3FFF, 1)            # stage mode, UNSIGNED8
    assert value_from_registers(row, registers_from_value(row, 1)) == 1
    with pytest.raises(MapValueError) as info:
        value_from_registers(row, [300])
    assert isinstance(info.value, ProtocolError) and isinstance(info.value, ValueError)


def test_empty_log_sequence_is_the_unsigned32_of_minus_one():
    assert LOG_EMPTY_SEQ == struct.unpack("<I", struct.pack("<i", -1))[0]
