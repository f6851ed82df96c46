"""10,000 seeded random frames (random COB-IDs, lengths 0-8) into a device's SDO server: it stays
up and answers every SDO request frame with a valid response or an abort."""

import random

from hypothesis import given, settings, strategies as st

from protocol.cia402 import add_cia402_objects
from protocol.errors import ABORT_CODES
from protocol.pdo import add_pdo_objects
from protocol.sdo import SdoServer

from .helpers import sample_od

NODE = 5
# request ccs -> the response scs a valid (non-abort) answer must carry
EXPECTED_SCS = {1: 3, 0: 1, 2: 2, 3: 0, 6: 5}


def device():
    od = sample_od()
    add_cia402_objects(od)
    add_pdo_objects(od, NODE)
    # a frozen clock: no transfer expires mid-run, whatever the machine's load
    return od, SdoServer(od, NODE, clock=lambda: 0.0)


def check_response(request: bytes, response: bytes | None, in_block: bool = False) -> str:
    """'abort', 'ok' or 'silent' for a request/response pair; fails on anything invalid.

    ``in_block``: the server was receiving block download segments, which CiA 301 answers
    only at the end of a block (with an acknowledge, scs 5).
    """
    if response is None:
        assert in_block or (request and request[0] >> 5 == 4), f"no answer to {request.hex()}"
        return "silent"
    assert len(response) == 8
    scs = response[0] >> 5
    if scs == 4:
        code = int.from_bytes(response[4:8], "little")
        assert code in ABORT_CODES, f"{request.hex()} -> unknown abort {code:#x}"
        return "abort"
    if in_block:
        assert scs == 5 and response[0] & 0x03 == 2, (request.hex(), response.hex())
        return "ok"
    assert len(request) == 8 and scs == EXPECTED_SCS[request[0] >> 5], (request.hex(), response.hex())
    if scs == 3:   # initiate download response echoes the multiplexer, rest zero
        assert response[1:4] == request[1:4] and response[4:] == bytes(4)
    if scs == 1:
        assert response[0] & 0x0F == 0 and response[1:] == bytes(7)
    if scs == 2:
        assert response[1:4] == request[1:4]
    return "ok"


def random_frame(rng: random.Random, indices: list[int]) -> tuple[int, bytes]:
    # half the frames go to our SDO COB-ID so the server sees thousands of requests; half
    # of those are full 8-byte frames whose first 4 bytes often name a real object, so the
    # deep paths (segmented transfers, range checks, PDO hooks) get exercised too
    can_id = 0x600 + NODE if rng.random() < 0.5 else rng.randrange(0x800)
    length = 8 if can_id == 0x600 + NODE and rng.random() < 0.5 else rng.randrange(9)
    data = bytearray(rng.randbytes(length))
    if length >= 4 and rng.random() < 0.6:
        index = rng.choice(indices)
        data[1:3] = index.to_bytes(2, "little")
        data[3] = rng.choice((0, 0, 1, 2, 3, rng.randrange(256)))
    return can_id, bytes(data)


def test_10000_random_frames_server_stays_up_and_answers_every_sdo_request():
    od, server = device()
    indices = [o.index for o in od.objects()]
    rng = random.Random(20261213)
    counts = {"ok": 0, "abort": 0, "silent": 0}
    sdo_frames = 0
    for _ in range(10_000):
        can_id, data = random_frame(rng, indices)
        if can_id != server.rx_cobid:
            continue          # the device's dispatcher hands the server only its own COB-ID
        sdo_frames += 1
        in_block = server.receiving_block
        counts[check_response(data, server.handle(data), in_block)] += 1
    assert sdo_frames > 4000
    assert counts["ok"] > 100 and counts["abort"] > 1000 and counts["silent"] > 100
    # still serving correctly afterwards (abort first to close any open transfer)
    server.handle(bytes([0x80]) + bytes(7))
    od.set((0x1017, 0), 0x0102)
    assert server.handle(bytes.fromhex("4017100000000000")) == bytes.fromhex("4b17100002010000")
    assert server.handle(bytes.fromhex("4008100000000000")) == bytes.fromhex("410810000d000000")
    assert server.last_exception is None


def test_10000_random_frames_into_handle_all_block_upload_included():
    od, server = device()
    indices = [o.index for o in od.objects()]
    rng = random.Random(7)
    answered = 0
    for _ in range(10_000):
        can_id, data = random_frame(rng, indices)
        if can_id != server.rx_cobid:
            continue
        if data and rng.random() < 0.3:      # steer towards block upload (ccs 5)
            data = bytes([0xA0 | (data[0] & 0x1F)]) + data[1:]
        in_block = server.receiving_block
        frames = server.handle_all(data)
        silent_ok = in_block or (data and (data[0] >> 5 == 4 or (
            data[0] >> 5 == 5 and len(data) == 8 and data[0] & 0x03 == 1)))
        assert frames or silent_ok, data.hex()
        for frame in frames:
            assert len(frame) == 8
            if frame[0] == 0x80:      # an abort (block segments never carry seqno 0)
                assert int.from_bytes(frame[4:8], "little") in ABORT_CODES
        answered += bool(frames)
    assert answered > 4000
    assert server.last_exception is None


@settings(deadline=None, max_examples=80)   # builds a device per example: no per-example deadline
@given(frames=st.lists(st.binary(max_size=8), max_size=20))
def test_any_sequence_of_frames_gets_valid_answers_and_never_raises(frames):
    od, server = device()
    for data in frames:
        in_block = server.receiving_block
        check_response(data, server.handle(data), in_block)
    assert server.last_exception is None
