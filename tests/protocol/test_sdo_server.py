"""SDO server: byte-exact request/response traces (node 5, payloads of 0x605 -> 0x585).

Every expected frame is worked out by hand from the CiA 301 command-byte layout:
initiate download ccs=1 -> 0x20 | n<<2 | e<<1 | s; initiate upload response scs=2 ->
0x40 | n<<2 | e<<1 | s; segments: cs<<5 | t<<4 | n<<1 | c; abort 0x80 + index, sub, code LE.
"""

import pytest

from protocol.errors import ABORT_CODES, SdoAbortError
from protocol.sdo import MAX_SEGMENTED_BYTES, SdoServer

from .helpers import h, sample_od


@pytest.fixture
def od():
    return sample_od()


@pytest.fixture
def srv(od):
    return SdoServer(od, 5)


def run_trace(srv, trace):
    for request, response in trace:
        got = srv.handle(h(request))
        assert (got.hex(" ") if got is not None else None) == response, request


# --- expedited -------------------------------------------------------------------
def test_expedited_upload_u16_answers_4b_with_two_unused_bytes(srv, od):
    od.set((0x1017, 0), 1000)
    run_trace(srv, [("40 17 10 00 00 00 00 00", "4b 17 10 00 e8 03 00 00")])


def test_expedited_upload_u32_answers_43(srv):
    run_trace(srv, [("40 00 10 00 00 00 00 00", "43 00 10 00 92 01 02 00")])


def test_expedited_upload_u8_answers_4f(srv):
    run_trace(srv, [("40 01 10 00 00 00 00 00", "4f 01 10 00 00 00 00 00")])


def test_expedited_upload_real32_sends_ieee754_bytes(srv):
    # 1.5 = 0x3FC00000
    run_trace(srv, [("40 02 20 00 00 00 00 00", "43 02 20 00 00 00 c0 3f")])


def test_expedited_upload_record_sub0_reports_highest_subindex(srv):
    run_trace(srv, [("40 10 20 00 00 00 00 00", "4f 10 20 00 02 00 00 00")])


def test_expedited_download_u16_with_size_stores_and_answers_60(srv, od):
    run_trace(srv, [("2b 17 10 00 f4 01 00 00", "60 17 10 00 00 00 00 00")])
    assert od.get((0x1017, 0)) == 500


def test_expedited_download_without_size_uses_object_size(srv, od):
    # e=1, s=0 (0x22): the object is 2 bytes, the rest of the data field is padding
    run_trace(srv, [("22 17 10 00 0a 00 ff ff", "60 17 10 00 00 00 00 00")])
    assert od.get((0x1017, 0)) == 10


def test_expedited_download_record_sub2_by_index(srv, od):
    run_trace(srv, [("23 10 20 02 18 fc ff ff", "60 10 20 02 00 00 00 00")])
    assert od.get("Limits.Max speed") == -1000


def test_expedited_download_real32_and_boolean(srv, od):
    run_trace(srv, [
        ("23 02 20 00 00 00 20 41", "60 02 20 00 00 00 00 00"),   # 10.0 = 0x41200000
        ("2f 03 20 00 01 00 00 00", "60 03 20 00 00 00 00 00"),
    ])
    assert od.get((0x2002, 0)) == 10.0
    assert od.get((0x2003, 0)) is True


# --- segmented upload --------------------------------------------------------------
def test_segmented_upload_string_13_bytes_two_segments(srv):
    # "servotune emu" = 13 bytes: 7 in the first segment, 6 + c=1, n=1 in the second (t=1)
    run_trace(srv, [
        ("40 08 10 00 00 00 00 00", "41 08 10 00 0d 00 00 00"),
        ("60 00 00 00 00 00 00 00", "00 73 65 72 76 6f 74 75"),
        ("70 00 00 00 00 00 00 00", "13 6e 65 20 65 6d 75 00"),
    ])
    assert not srv.busy


def test_segmented_upload_exact_multiple_of_7_ends_with_full_last_segment(srv, od):
    od.set((0x2000, 0), bytes(range(14)))
    run_trace(srv, [
        ("40 00 20 00 00 00 00 00", "41 00 20 00 0e 00 00 00"),
        ("60 00 00 00 00 00 00 00", "00 00 01 02 03 04 05 06"),
        ("70 00 00 00 00 00 00 00", "11 07 08 09 0a 0b 0c 0d"),
    ])


def test_segmented_upload_empty_domain_sends_one_empty_last_segment(srv):
    run_trace(srv, [
        ("40 00 20 00 00 00 00 00", "41 00 20 00 00 00 00 00"),
        ("60 00 00 00 00 00 00 00", "0f 00 00 00 00 00 00 00"),
    ])


def test_segmented_upload_domain_snapshot_taken_at_initiate(srv, od):
    od.set((0x2000, 0), b"ABCDEFGHIJ")
    assert srv.handle(h("40 00 20 00 00 00 00 00")) == h("41 00 20 00 0a 00 00 00")
    od.set((0x2000, 0), b"zzzzzzzzzzzzzzzzzzz")
    assert srv.handle(h("60 00 00 00 00 00 00 00")) == b"\x00ABCDEFG"
    assert srv.handle(h("70 00 00 00 00 00 00 00")) == h("19") + b"HIJ" + bytes(4)


# --- segmented download ------------------------------------------------------------
def test_segmented_download_10_bytes_two_segments(srv, od):
    run_trace(srv, [
        ("21 00 20 00 0a 00 00 00", "60 00 20 00 00 00 00 00"),
        ("00 30 31 32 33 34 35 36", "20 00 00 00 00 00 00 00"),
        ("19 37 38 39 00 00 00 00", "30 00 00 00 00 00 00 00"),
    ])
    assert od.get((0x2000, 0)) == b"0123456789"


def test_segmented_download_without_size_indication(srv, od):
    run_trace(srv, [
        ("20 05 20 00 00 00 00 00", "60 05 20 00 00 00 00 00"),
        ("0b 61 62 00 00 00 00 00", "20 00 00 00 00 00 00 00"),   # t=0, n=5, c=1: "ab"
    ])
    assert od.get((0x2005, 0)) == "ab"


def test_segmented_download_300_bytes_toggles_every_segment(srv, od):
    payload = bytes((i * 7) & 0xFF for i in range(300))
    assert srv.handle(h("21 00 20 00 2c 01 00 00")) == h("60 00 20 00 00 00 00 00")
    segments = [payload[i:i + 7] for i in range(0, 300, 7)]   # 42 full + 1 of 6 bytes
    assert len(segments) == 43
    for k, chunk in enumerate(segments):
        t, last = k % 2, k == len(segments) - 1
        cmd = (t << 4) | ((7 - len(chunk)) << 1) | int(last)
        assert srv.handle(bytes([cmd]) + chunk.ljust(7, b"\0")) == bytes([0x20 | (t << 4)]) + bytes(7)
    assert od.get((0x2000, 0)) == payload


def test_new_initiate_during_open_transfer_restarts(srv, od):
    assert srv.handle(h("21 00 20 00 0a 00 00 00")) == h("60 00 20 00 00 00 00 00")
    run_trace(srv, [("40 17 10 00 00 00 00 00", "4b 17 10 00 00 00 00 00")])
    assert not srv.busy


# --- aborts ------------------------------------------------------------------------
ABORT_TRACES = [
    # (what, request, abort response)
    ("unknown index", "40 99 30 00 00 00 00 00", "80 99 30 00 00 00 02 06"),
    ("unknown subindex", "40 10 20 07 00 00 00 00", "80 10 20 07 11 00 09 06"),
    ("unknown index on download", "2b 99 30 00 01 00 00 00", "80 99 30 00 00 00 02 06"),
    ("read write-only", "40 01 20 00 00 00 00 00", "80 01 20 00 01 00 01 06"),
    ("write read-only", "2f 01 10 00 01 00 00 00", "80 01 10 00 02 00 01 06"),
    ("write const", "21 08 10 00 03 00 00 00", "80 08 10 00 02 00 01 06"),
    ("length too high (4 into U16)", "23 17 10 00 01 00 00 00", "80 17 10 00 12 00 07 06"),
    ("length too low (1 into U16)", "2f 17 10 00 01 00 00 00", "80 17 10 00 13 00 07 06"),
    ("segmented size too high for U16", "21 17 10 00 05 00 00 00", "80 17 10 00 12 00 07 06"),
    ("value too high", "2b 04 20 00 e9 03 00 00", "80 04 20 00 31 00 09 06"),       # 1001 > 1000
    ("value too low", "2b 04 20 00 17 fc 00 00", "80 04 20 00 32 00 09 06"),        # -1001
    ("record sub max", "2b 10 20 01 f5 01 00 00", "80 10 20 01 31 00 09 06"),        # 501 > 500
    ("real too high", "23 02 20 00 00 00 c8 42", "80 02 20 00 31 00 09 06"),  # 0x42C80000 = 100.0 = max, see test
    ("value not allowed", "2f 06 20 00 02 00 00 00", "80 06 20 00 30 00 09 06"),
    ("boolean not 0/1", "2f 03 20 00 02 00 00 00", "80 03 20 00 30 00 09 06"),
    ("block upload via handle()", "a0 17 10 00 7f 00 00 00", "80 17 10 00 01 00 04 05"),
    ("command 7", "e0 17 10 00 00 00 00 00", "80 17 10 00 01 00 04 05"),
    ("download segment without initiate", "00 01 02 03 04 05 06 07", "80 00 00 00 01 00 04 05"),
    ("upload segment without initiate", "60 00 00 00 00 00 00 00", "80 00 00 00 01 00 04 05"),
    ("short frame", "40 17 10", "80 17 10 00 01 00 04 05"),
    ("empty frame", "", "80 00 00 00 01 00 04 05"),
    ("too big for memory", "21 00 20 00 01 00 01 00", "80 00 20 00 05 00 04 05"),
]


@pytest.mark.parametrize("what,request_,response", ABORT_TRACES, ids=[t[0] for t in ABORT_TRACES])
def test_bad_request_answers_matching_abort_frame(srv, what, request_, response):
    if what == "real too high":
        # 100.0 is the max itself and accepted; 100.5 = 0x42C90000 is above it
        run_trace(srv, [(request_, "60 02 20 00 00 00 00 00")])
        request_ = "23 02 20 00 00 00 c9 42"
    run_trace(srv, [(request_, response)])
    assert not srv.busy


def test_too_big_limit_is_the_documented_constant():
    assert MAX_SEGMENTED_BYTES == 0x10000   # the trace above asks for 0x10001


def test_rejected_write_keeps_old_value(srv, od):
    srv.handle(h("2b 04 20 00 e9 03 00 00"))
    assert od.get((0x2004, 0)) == 0


def test_download_segment_wrong_toggle_aborts_05030000(srv):
    run_trace(srv, [
        ("21 00 20 00 0a 00 00 00", "60 00 20 00 00 00 00 00"),
        ("10 30 31 32 33 34 35 36", "80 00 20 00 00 00 03 05"),
    ])
    assert not srv.busy


def test_upload_segment_wrong_toggle_aborts_05030000(srv):
    run_trace(srv, [
        ("40 08 10 00 00 00 00 00", "41 08 10 00 0d 00 00 00"),
        ("60 00 00 00 00 00 00 00", "00 73 65 72 76 6f 74 75"),
        ("60 00 00 00 00 00 00 00", "80 08 10 00 00 00 03 05"),
    ])


def test_segmented_download_fewer_bytes_than_indicated_aborts_06070010(srv, od):
    run_trace(srv, [
        ("21 00 20 00 0a 00 00 00", "60 00 20 00 00 00 00 00"),
        ("03 30 31 32 33 34 00 00", "80 00 20 00 10 00 07 06"),   # n=1, c=1: 6 of 10 bytes
    ])
    assert od.get((0x2000, 0)) == b""


def test_segmented_download_more_bytes_than_indicated_aborts_06070010(srv):
    run_trace(srv, [
        ("21 00 20 00 05 00 00 00", "60 00 20 00 00 00 00 00"),
        ("01 30 31 32 33 34 35 36", "80 00 20 00 10 00 07 06"),
    ])


def test_client_abort_ends_transfer_without_response(srv):
    assert srv.handle(h("21 00 20 00 0a 00 00 00")) is not None
    assert srv.handle(h("80 00 20 00 00 00 04 05")) is None
    assert not srv.busy
    run_trace(srv, [("00 30 31 32 33 34 35 36", "80 00 00 00 01 00 04 05")])


def test_short_client_abort_gets_no_response(srv):
    assert srv.handle(h("80 00")) is None


def test_write_refused_by_hook_sends_hook_abort_code_08000022(srv, od):
    def refuse(value):
        raise SdoAbortError(0x08000022, 0x1017, 0)
    od.on_write((0x1017, 0), refuse)
    run_trace(srv, [("2b 17 10 00 01 00 00 00", "80 17 10 00 22 00 00 08")])
    assert od.get((0x1017, 0)) == 0


@pytest.mark.parametrize("code", sorted(ABORT_CODES))
def test_every_table_abort_code_from_a_hook_reaches_the_wire_little_endian(srv, od, code):
    def refuse(value):
        raise SdoAbortError(code, 0x1017, 0)
    od.on_write((0x1017, 0), refuse)
    expected = bytes([0x80, 0x17, 0x10, 0x00]) + bytes([(code >> s) & 0xFF for s in (0, 8, 16, 24)])
    assert srv.handle(h("2b 17 10 00 01 00 00 00")) == expected


def test_hook_bug_becomes_general_error_08000000_not_exception(srv, od):
    def broken(value):
        raise ZeroDivisionError("bug")
    od.on_write((0x1017, 0), broken)
    run_trace(srv, [("2b 17 10 00 01 00 00 00", "80 17 10 00 00 00 00 08")])
    assert isinstance(srv.last_exception, ZeroDivisionError)


def test_read_hook_bug_in_an_upload_becomes_general_error_naming_the_object(srv, od):
    od.on_read((0x1017, 0), lambda: 1 // 0)
    run_trace(srv, [("40 17 10 00 00 00 00 00", "80 17 10 00 00 00 00 08")])
    assert isinstance(srv.last_exception, ZeroDivisionError)
    assert not srv.busy                      # and the server serves the next request
    od.on_read((0x1017, 0), lambda: 0x1234)
    run_trace(srv, [("40 17 10 00 00 00 00 00", "4b 17 10 00 34 12 00 00")])


def test_live_provider_value_is_uploaded(srv, od):
    od.on_read((0x1017, 0), lambda: 0x1234)
    run_trace(srv, [("40 17 10 00 00 00 00 00", "4b 17 10 00 34 12 00 00")])


def test_transfer_idle_longer_than_timeout_is_dropped_and_next_frame_served_fresh(od):
    now = [0.0]
    srv = SdoServer(od, 5, timeout_s=1.0, clock=lambda: now[0])
    assert srv.handle(h("c6 00 20 00 0a 00 00 00")) == h("a4 00 20 00 7f 00 00 00")
    now[0] = 0.5
    assert srv.handle(h("40 17 10 00 00 00 00 00")) is None      # still a block segment
    now[0] = 1.6
    assert srv.handle(h("40 17 10 00 00 00 00 00")) == h("4b 17 10 00 00 00 00 00")
    assert srv.expired_transfers == 1


def test_transfer_within_timeout_continues(od):
    now = [0.0]
    srv = SdoServer(od, 5, timeout_s=1.0, clock=lambda: now[0])
    srv.handle(h("40 08 10 00 00 00 00 00"))
    now[0] = 0.9
    assert srv.handle(h("60 00 00 00 00 00 00 00")) == h("00 73 65 72 76 6f 74 75")
    assert srv.expired_transfers == 0
