"""SDO block upload (CiA 301 7.2.4.3.12-14): server traces, client traces, CRC, aborts.

Command bytes by hand: initiate request 0xA0 | cc<<2; start 0xA3; acknowledge 0xA2 ackseq
blksize; client end 0xA1; server initiate response 0xC0 | sc<<2 | s<<1; segment c<<7 | seqno;
server end 0xC1 | n<<2 + CRC LE. The CRC is checked against binascii.crc_hqx (CRC-CCITT,
initial 0), an independent implementation.
"""

import binascii

import pytest

from protocol.errors import SdoAbortError
from protocol.sdo import SdoClient, SdoServer, crc16_ccitt

from .helpers import LoopPort, h, sample_od


@pytest.fixture
def od():
    return sample_od()


@pytest.fixture
def srv(od):
    return SdoServer(od, 5)


def run_trace(srv, trace):
    for request, responses in trace:
        got = [r.hex(" ") for r in srv.handle_all(h(request))]
        assert got == responses, request


def crc_le(data: bytes) -> str:
    crc = binascii.crc_hqx(data, 0)
    return f"{crc & 0xFF:02x} {crc >> 8:02x}"


def test_crc16_matches_binascii_and_check_value():
    assert crc16_ccitt(b"123456789") == binascii.crc_hqx(b"123456789", 0) == 0x31C3
    assert crc16_ccitt(b"") == 0


def test_block_upload_string_one_block_with_crc(srv):
    run_trace(srv, [
        ("a4 08 10 00 7f 00 00 00", ["c6 08 10 00 0d 00 00 00"]),
        ("a3 00 00 00 00 00 00 00", ["01 73 65 72 76 6f 74 75", "82 6e 65 20 65 6d 75 00"]),
        ("a2 02 7f 00 00 00 00 00", [f"c5 {crc_le(b'servotune emu')} 00 00 00 00 00"]),
        ("a1 00 00 00 00 00 00 00", []),
    ])
    assert not srv.busy


def test_block_upload_blksize_2_three_blocks_and_retransmission(srv, od):
    data = bytes(range(1, 31))       # 30 bytes: segments of 7, 7, 7, 7, 2
    od.set((0x2000, 0), data)
    seg = [data[i:i + 7] for i in range(0, 30, 7)]
    run_trace(srv, [
        ("a4 00 20 00 02 00 00 00", ["c6 00 20 00 1e 00 00 00"]),
        ("a3 00 00 00 00 00 00 00", ["01 " + seg[0].hex(" "), "02 " + seg[1].hex(" ")]),
        # only segment 1 arrived: the server resends from segment 2 as sequence 1
        ("a2 01 02 00 00 00 00 00", ["01 " + seg[1].hex(" "), "02 " + seg[2].hex(" ")]),
        ("a2 02 02 00 00 00 00 00", ["01 " + seg[3].hex(" "), "82 " + seg[4].hex(" ") + " 00 00 00 00 00"]),
        ("a2 02 02 00 00 00 00 00", [f"d5 {crc_le(data)} 00 00 00 00 00"]),   # n = 5
        ("a1 00 00 00 00 00 00 00", []),
    ])


def test_block_upload_empty_domain_sends_one_empty_segment_and_n_7(srv):
    run_trace(srv, [
        ("a0 00 20 00 10 00 00 00", ["c6 00 20 00 00 00 00 00"]),
        ("a3 00 00 00 00 00 00 00", ["81 00 00 00 00 00 00 00"]),
        ("a2 01 10 00 00 00 00 00", ["dd 00 00 00 00 00 00 00"]),   # no CRC asked: field 0
    ])


def test_block_upload_protocol_switch_below_threshold(srv):
    # pst 20 bytes >= 13: the server answers as a normal segmented upload
    run_trace(srv, [("a4 08 10 00 7f 14 00 00", ["41 08 10 00 0d 00 00 00"]),
                    ("60 00 00 00 00 00 00 00", ["00 73 65 72 76 6f 74 75"])])


BLOCK_ABORTS = [
    ("block size 0", [], "a4 08 10 00 00 00 00 00", "80 08 10 00 02 00 04 05"),
    ("block size 128", [], "a4 08 10 00 80 00 00 00", "80 08 10 00 02 00 04 05"),
    ("start without initiate", [], "a3 00 00 00 00 00 00 00", "80 00 00 00 01 00 04 05"),
    ("ack without block", [], "a2 01 7f 00 00 00 00 00", "80 00 00 00 01 00 04 05"),
    ("end without end", [], "a1 00 00 00 00 00 00 00", "80 00 00 00 01 00 04 05"),
    ("ack beyond block", ["a4 08 10 00 7f 00 00 00", "a3 00 00 00 00 00 00 00"],
     "a2 03 7f 00 00 00 00 00", "80 08 10 00 03 00 04 05"),
    ("ack with block size 0", ["a4 08 10 00 7f 00 00 00", "a3 00 00 00 00 00 00 00"],
     "a2 02 00 00 00 00 00 00", "80 08 10 00 02 00 04 05"),
    ("unknown object", [], "a4 00 30 00 7f 00 00 00", "80 00 30 00 00 00 02 06"),
    ("write-only object", [], "a4 01 20 00 7f 00 00 00", "80 01 20 00 01 00 01 06"),
    ("block download", [], "c6 00 20 00 0a 00 00 00", "80 00 20 00 01 00 04 05"),
]


@pytest.mark.parametrize("what,before,request_,abort", BLOCK_ABORTS, ids=[b[0] for b in BLOCK_ABORTS])
def test_block_upload_bad_request_aborts(srv, what, before, request_, abort):
    for frame in before:
        assert srv.handle_all(h(frame))
    assert [r.hex(" ") for r in srv.handle_all(h(request_))] == [abort]
    assert not srv.busy


def test_single_frame_handle_refuses_block_upload_05040001(srv):
    assert srv.handle(h("a4 08 10 00 7f 00 00 00")) == h("80 08 10 00 01 00 04 05")


def test_client_abort_during_block_upload_gets_no_answer(srv):
    srv.handle_all(h("a4 08 10 00 7f 00 00 00"))
    assert srv.handle_all(h("80 08 10 00 00 00 04 05")) == []
    assert not srv.busy


# --- client ------------------------------------------------------------------------------
def test_client_block_upload_trace_and_value(od):
    blob = bytes((i * 31) & 0xFF for i in range(300))
    od.set((0x2000, 0), blob)
    port = LoopPort(SdoServer(od, 5), multi=True)
    assert SdoClient(port, 5).upload_block(0x2000, 0, blksize=10) == blob
    sent = [d.hex(" ") for _, d in port.sent]
    # 300 bytes = 43 segments: blocks of 10, 10, 10, 10, 3
    assert sent[0] == "a4 00 20 00 0a 00 00 00"
    assert sent[1] == "a3 00 00 00 00 00 00 00"
    assert sent[2:7] == ["a2 0a 0a 00 00 00 00 00"] * 4 + ["a2 03 0a 00 00 00 00 00"]
    assert sent[7] == "a1 00 00 00 00 00 00 00"


def test_client_block_upload_recovers_a_lost_segment(od):
    blob = bytes(range(40))
    od.set((0x2000, 0), blob)

    def lose_second_segment_once(n, frames):
        if n == 1:          # the first block (answer to "start"): drop its 2nd segment
            return frames[:1] + frames[2:]
        return frames
    port = LoopPort(SdoServer(od, 5), multi=True, tamper=lose_second_segment_once)
    assert SdoClient(port, 5, timeout=0.05).upload_block(0x2000, 0, blksize=4) == blob
    assert [d.hex(" ") for _, d in port.sent][2] == "a2 01 04 00 00 00 00 00"


def test_client_block_upload_bad_crc_aborts_05040004(od):
    def corrupt_crc(n, frames):
        if frames and frames[0][0] & 0xE3 == 0xC1:      # the server's end frame
            return [frames[0][:1] + bytes([frames[0][1] ^ 0xFF]) + frames[0][2:]]
        return frames
    port = LoopPort(SdoServer(od, 5), multi=True, tamper=corrupt_crc)
    with pytest.raises(SdoAbortError) as info:
        SdoClient(port, 5).upload_block(0x1008, 0)
    assert info.value.code == 0x05040004
    assert port.sent[-1][1] == h("80 08 10 00 04 00 04 05")


def test_client_block_upload_follows_protocol_switch_of_single_frame_server(od):
    # a server answering the block request with a normal initiate response (CiA 301 allows it)
    def switch(n, frames):
        return [port.server.handle(h("40 08 10 00 00 00 00 00"))] if n == 0 else frames
    port = LoopPort(SdoServer(od, 5), tamper=switch)
    assert SdoClient(port, 5).upload_block(0x1008, 0) == b"servotune emu"
    assert [d[0] for _, d in port.sent] == [0xA4, 0x60, 0x70]


def test_client_block_upload_server_abort_raises(od):
    port = LoopPort(SdoServer(od, 5), multi=True)
    with pytest.raises(SdoAbortError) as info:
        SdoClient(port, 5).upload_block(0x3000, 0)
    assert info.value.code == 0x06020000
