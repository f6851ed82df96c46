"""SDO block upload (CiA 301 7.2.4.3.12-14): server traces, client traces, CRC, aborts.

Block download (7.2.4.3.9-11) too. Command bytes by hand: initiate request 0xA0 | cc<<2; start 0xA3; acknowledge 0xA2 ackseq
blksize; client end 0xA1; server initiate response 0xC0 | sc<<2 | s<<1; segment c<<7 | seqno;
server end 0xC1 | n<<2 + CRC LE. The CRC is checked against binascii.crc_hqx (CRC-CCITT,
initial 0), an independent implementation.
"""

import binascii

import pytest
from hypothesis import given, settings, strategies as st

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


def _crc_bitwise(data: bytes, crc: int = 0) -> int:
    """CiA 301's CRC bit by bit (polynomial 0x1021, initial value crc, no reflection)."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


@settings(deadline=None)
@given(data=st.binary(max_size=300), start=st.integers(0, 0xFFFF))
def test_crc_matches_the_bitwise_definition(data, start):
    assert crc16_ccitt(data, start) == _crc_bitwise(data, start)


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


# --- block download ------------------------------------------------------------------------
# client: initiate 0xC0 | cc<<2 | s<<1, segments c<<7 | seqno, end 0xC1 | n<<2 + CRC LE;
# server: initiate response 0xA0 | sc<<2 + blksize, acknowledge 0xA2 ackseq blksize, end 0xA1


@pytest.fixture
def srv4(od):
    return SdoServer(od, 5, block_size=4)


def test_block_download_10_bytes_one_block_with_crc(srv4, od):
    data = b"0123456789"
    run_trace(srv4, [
        ("c6 00 20 00 0a 00 00 00", ["a4 00 20 00 04 00 00 00"]),
        ("01 30 31 32 33 34 35 36", []),                       # no answer inside a block
        ("82 37 38 39 00 00 00 00", ["a2 02 04 00 00 00 00 00"]),
        (f"d1 {crc_le(data)} 00 00 00 00 00", ["a1 00 00 00 00 00 00 00"]),   # n = 4
    ])
    assert od.get((0x2000, 0)) == data and not srv4.busy


def test_block_download_lost_segment_is_acknowledged_short_and_resent(srv4, od):
    data = bytes(range(1, 36))       # 35 bytes: 5 full segments
    seg = [data[i:i + 7].hex(" ") for i in range(0, 35, 7)]
    run_trace(srv4, [
        ("c6 00 20 00 23 00 00 00", ["a4 00 20 00 04 00 00 00"]),
        ("01 " + seg[0], []),
        ("03 " + seg[2], []),                                  # segment 2 lost
        ("04 " + seg[3], ["a2 01 04 00 00 00 00 00"]),         # only 1 in sequence
        ("01 " + seg[1], []),
        ("02 " + seg[2], []),
        ("03 " + seg[3], []),
        ("84 " + seg[4], ["a2 04 04 00 00 00 00 00"]),
        (f"c1 {crc_le(data)} 00 00 00 00 00", ["a1 00 00 00 00 00 00 00"]),
    ])
    assert od.get((0x2000, 0)) == data


BLOCK_DOWNLOAD_ABORTS = [
    ("read-only object", [], "c6 00 10 00 04 00 00 00", "80 00 10 00 02 00 01 06"),
    ("size too high for U16", [], "c6 17 10 00 04 00 00 00", "80 17 10 00 12 00 07 06"),
    ("too big for memory", [], "c6 00 20 00 01 00 01 00", "80 00 20 00 05 00 04 05"),
    ("end without transfer", [], "c1 00 00 00 00 00 00 00", "80 00 00 00 01 00 04 05"),
    ("bad crc", ["c6 00 20 00 03 00 00 00", "81 61 62 63 00 00 00 00"],
     "d1 00 00 00 00 00 00 00", "80 00 20 00 04 00 04 05"),
    ("size mismatch", ["c6 00 20 00 03 00 00 00", "81 61 62 63 00 00 00 00"],
     "d5 00 00 00 00 00 00 00", "80 00 20 00 10 00 07 06"),             # n = 5: 2 bytes
    ("short segment", ["c6 00 20 00 03 00 00 00"], "81 61", "80 00 20 00 01 00 04 05"),
    ("value out of range", ["c6 04 20 00 02 00 00 00", "81 e9 03 00 00 00 00 00"],
     "d5 00 00 00 00 00 00 00", "80 04 20 00 31 00 09 06"),             # 1001 > 1000, no CRC
]


@pytest.mark.parametrize("what,before,request_,abort", BLOCK_DOWNLOAD_ABORTS,
                         ids=[b[0] for b in BLOCK_DOWNLOAD_ABORTS])
def test_block_download_bad_request_aborts(srv4, what, before, request_, abort):
    if what == "value out of range":
        before = ["c2 04 20 00 02 00 00 00", "81 e9 03 00 00 00 00 00"]   # cc = 0: no CRC
    for frame in before:
        srv4.handle_all(h(frame))
    assert [r.hex(" ") for r in srv4.handle_all(h(request_))] == [abort]
    assert not srv4.busy


def test_block_download_client_abort_ends_transfer_silently(srv4):
    srv4.handle_all(h("c6 00 20 00 0a 00 00 00"))
    assert srv4.receiving_block
    assert srv4.handle_all(h("80 00 20 00 00 00 04 05")) == []
    assert not srv4.busy


def test_client_block_download_trace_and_value(od):
    blob = bytes((i * 7) & 0xFF for i in range(100))     # 15 segments: blocks 4, 4, 4, 3
    port = LoopPort(SdoServer(od, 5, block_size=4), multi=True)
    SdoClient(port, 5).download_block(0x2000, 0, blob)
    assert od.get((0x2000, 0)) == blob
    sent = [d for _, d in port.sent]
    assert sent[0] == h("c6 00 20 00 64 00 00 00")
    assert [d[0] for d in sent[1:16]] == [1, 2, 3, 4] * 3 + [1, 2, 0x83]
    assert sent[16] == bytes.fromhex("d5" + crc_le(blob).replace(" ", "")) + bytes(5)   # n = 5
    assert [d.hex(" ") for _, d in port.received][-1] == "a1 00 00 00 00 00 00 00"


def test_client_block_download_resends_unacknowledged_segments(od):
    blob = bytes(range(28))

    port = LoopPort(SdoServer(od, 5, block_size=4), multi=True)
    port.lose = {3}                          # request 3 = segment 3 of the first block
    SdoClient(port, 5).download_block(0x2000, 0, blob)
    assert od.get((0x2000, 0)) == blob
    seqnos = [d[0] for _, d in port.sent[1:]]
    # first block 1-4 (3 lost, 4 out of sequence: ack 2), second block resends 3 and 4
    assert seqnos[:6] == [1, 2, 3, 0x84, 1, 0x82]


def test_client_block_download_empty_value(od):
    od.set((0x2000, 0), b"old")
    port = LoopPort(SdoServer(od, 5), multi=True)
    SdoClient(port, 5).download_block(0x2000, 0, b"")
    assert od.get((0x2000, 0)) == b""
    assert port.sent[1][1] == h("81 00 00 00 00 00 00 00")
    assert port.sent[2][1] == h("dd 00 00 00 00 00 00 00")   # n = 7, CRC of nothing = 0


@pytest.mark.parametrize("service", ["upload_block", "upload"])
def test_transfer_left_by_ctrl_c_sends_the_abort_and_the_server_takes_the_next_request(
        od, service):
    data = bytes(range(200))                         # several segments / blocks of 7 bytes
    od.set((0x2000, 0), data)
    srv = SdoServer(od, 5)
    calls = []

    def ctrl_c_in_the_middle(n, frames):
        calls.append(n)
        if n == 2:                                   # the third request of the transfer
            raise KeyboardInterrupt
        return frames

    port = LoopPort(srv, multi=service == "upload_block", tamper=ctrl_c_in_the_middle)
    client = SdoClient(port, 5, timeout=0.05, retries=0)
    with pytest.raises(KeyboardInterrupt):
        getattr(client, service)(0x2000, 0)
    # CiA 301 abort (0x80), index 0x2000 LE, sub 0, code 0x08000000 (general error) LE
    assert port.sent[-1] == (0x605, h("80 00 20 00 00 00 00 08"))
    assert not srv.busy
    port.tamper = None
    assert client.upload(0x2000, 0) == data          # the server is ready for the next one
