"""The 100 ms log: record layout, ring buffer addressed by sequence, axis logging."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drive_emulator.axis import AxisMode, ServoAxis
from drive_emulator.log import LOG_RECORD, LOG_RECORD_SIZE, LogBuffer, LogRangeError, decode_records
from drive_emulator.params import DriveParams
from drive_emulator.plant import Plant
from drive_emulator.programs import TestRunConfig


def _fill(buf: LogBuffer, n: int) -> None:
    for i in range(n):
        buf.append(i * 100, float(i), -float(i), 0.5 * i, 0.25 * i, 1.0, 2.0, 0.125, 0x0237, i)


def test_appended_record_bytes_match_the_construct_declaration():
    buf = LogBuffer(4)
    buf.append(1234, 400.0, 398.5, 1000.25, 999.75, 2.5, -1.75, 0.5, 0x1637, 3)
    data = buf.read_bytes(0, 1)
    expected = LOG_RECORD.build(dict(seq=0, t_ms=1234, cmd_vel=400.0, act_vel=398.5,
                                     cmd_pos=1000.25, act_pos=999.75, cmd_trq=2.5, act_trq=-1.75,
                                     following_error=0.5, statusword=0x1637, param_set=3))
    assert data == expected
    # independent byte check of the first fields: little-endian u32 seq, u32 t_ms, f32 cmd_vel
    assert data[:12] == struct.pack("<IIf", 0, 1234, 400.0)
    rec = decode_records(data)[0]
    assert rec["statusword"] == 0x1637 and rec["act_vel"] == np.float32(398.5)


def test_empty_log_reports_minus_one_and_reads_nothing():
    buf = LogBuffer(10)
    assert buf.newest_seq == -1 and buf.oldest_seq == -1
    assert buf.read_bytes(0, 5) == b""
    with pytest.raises(LogRangeError):
        buf.read_bytes(1, 5)


def test_ten_thousand_consecutive_records_read_by_sequence_have_no_gap():
    buf = LogBuffer(10000)
    _fill(buf, 13517)                     # wrapped: the oldest 3517 are gone
    assert buf.oldest_seq == 3517 and buf.newest_seq == 13516
    seqs = []
    nxt = buf.oldest_seq
    while True:
        chunk = decode_records(buf.read_bytes(nxt, 777))
        if len(chunk) == 0:
            break
        seqs.append(chunk["seq"])
        nxt = int(chunk["seq"][-1]) + 1
    allseq = np.concatenate(seqs)
    assert len(allseq) == 10000
    assert np.array_equal(allseq, np.arange(3517, 13517))
    recs = buf.records()
    assert np.array_equal(recs["t_ms"], np.arange(3517, 13517) * 100)


def test_request_older_than_the_buffer_raises_with_oldest_in_message():
    buf = LogBuffer(100)
    _fill(buf, 250)
    with pytest.raises(LogRangeError, match="oldest held is 150"):
        buf.read_bytes(149, 10)
    assert len(buf.read_bytes(150, 10)) == 10 * LOG_RECORD_SIZE


def test_request_beyond_newest_plus_one_raises_and_newest_plus_one_is_empty():
    buf = LogBuffer(100)
    _fill(buf, 5)
    assert buf.read_bytes(5, 10) == b""
    with pytest.raises(LogRangeError, match="does not exist yet"):
        buf.read_bytes(6, 10)


@settings(max_examples=100, deadline=None)
@given(capacity=st.integers(1, 50), n=st.integers(0, 200), start=st.integers(-5, 260),
       count=st.integers(0, 80))
def test_ring_buffer_reads_equal_a_plain_list_model(capacity, n, start, count):
    buf = LogBuffer(capacity)
    _fill(buf, n)
    model = list(range(n))[-capacity:] if n else []
    oldest = model[0] if model else 0
    if start < oldest or start > n:
        with pytest.raises(LogRangeError):
            buf.read_bytes(start, count)
        return
    got = decode_records(buf.read_bytes(start, count))["seq"].tolist()
    assert got == [s for s in model if s >= start][:count]


def _quiet_plant() -> Plant:
    return Plant.from_dict({"disturbance": {"noise_pct": 0.0}})


def test_axis_logs_every_period_with_statusword_and_param_set():
    ax = ServoAxis(_quiet_plant())
    ax.statusword_provider = lambda: 0x0627
    ax.set_enabled(True)
    ax.set_mode(AxisMode.POSITION)
    ax.run(1.0)
    ax.set_params(DriveParams(spd_gain1_hz=40.0))
    ax.run(1.0)
    recs = ax.log.records()
    assert recs["seq"].tolist() == list(range(20))
    assert recs["t_ms"].tolist() == list(range(100, 2001, 100))
    assert set(recs["statusword"].tolist()) == {0x0627}
    assert recs["param_set"].tolist() == [0] * 10 + [1] * 10


def test_log_period_changes_the_record_spacing():
    ax = ServoAxis(_quiet_plant())
    ax.set_log_period(10)
    ax.run(0.1)
    assert ax.log.records()["t_ms"].tolist() == list(range(10, 101, 10))
    with pytest.raises(ValueError):
        ax.set_log_period(0)


def test_same_seed_gives_bit_identical_logs_and_other_seed_differs():
    def log_bytes(seed: int) -> bytes:
        ax = ServoAxis(Plant.default(), seed=seed)
        ax.set_enabled(True)
        ax.start_program(TestRunConfig(program=1))
        ax.run(5.0)
        return ax.log.read_bytes(0, 1000)

    a, b, c = log_bytes(3), log_bytes(3), log_bytes(4)
    assert len(a) == 50 * LOG_RECORD_SIZE
    assert a == b
    assert a != c


def test_log_fields_carry_the_axis_signals_in_their_units():
    ax = ServoAxis(_quiet_plant())
    ax.set_enabled(True)
    ax.start_program(TestRunConfig(program=1))
    ax.run(3.0)           # ramp 0.25 s, then cruising at 400 mm/s
    last = ax.log.records()[-1]
    assert last["cmd_vel"] == pytest.approx(400.0, abs=1e-3)
    assert last["act_vel"] == pytest.approx(400.0, abs=15.0)
    # ramp 0.25 s to 50 mm, then 400 mm/s for 2.75 s
    assert last["cmd_pos"] == pytest.approx(50.0 + 400.0 * 2.75, abs=1e-2)
    assert last["following_error"] == pytest.approx(last["cmd_pos"] - last["act_pos"], abs=1e-3)
    assert last["cmd_trq"] == 0.0
