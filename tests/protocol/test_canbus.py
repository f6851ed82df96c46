"""CanPort on python-can's virtual interface: dispatch, unsubscribe, SDO over a real bus."""

import queue
import uuid

import can
import pytest

from protocol.canbus import CanPort
from protocol.errors import ProtocolError
from protocol.od import DataType
from protocol.sdo import SdoClient, SdoServer

from .helpers import sample_od


def ports():
    channel = f"port-{uuid.uuid4().hex}"
    a = CanPort(can.Bus(interface="virtual", channel=channel), owns_bus=True)
    b = CanPort(can.Bus(interface="virtual", channel=channel), owns_bus=True)
    return a, b


def test_subscriber_gets_only_its_cobid_and_catch_all_gets_every_frame():
    a, b = ports()
    try:
        mine, every = queue.Queue(), queue.Queue()
        b.subscribe(0x123, lambda cid, d, t: mine.put((cid, d)))
        b.subscribe(None, lambda cid, d, t: every.put((cid, d)))
        a.send(0x124, b"\x01")
        a.send(0x123, b"\x02\x03")
        assert mine.get(timeout=2) == (0x123, b"\x02\x03")
        assert {every.get(timeout=2), every.get(timeout=2)} == {(0x124, b"\x01"), (0x123, b"\x02\x03")}
        assert mine.empty()
    finally:
        a.close()
        b.close()


def test_unsubscribed_callback_is_not_called_and_failing_callback_is_recorded():
    a, b = ports()
    try:
        got = queue.Queue()
        unsub = b.subscribe(0x100, lambda cid, d, t: got.put(d))
        b.subscribe(0x101, lambda cid, d, t: 1 / 0)
        b.subscribe(0x101, lambda cid, d, t: got.put(b"after-failure"))
        unsub()
        a.send(0x100, b"x")
        a.send(0x101, b"y")
        assert got.get(timeout=2) == b"after-failure"
        assert got.empty()
        assert isinstance(b.errors[0], ZeroDivisionError)
    finally:
        a.close()
        b.close()


def test_send_refuses_29_bit_id_and_long_payload():
    a, b = ports()
    try:
        with pytest.raises(ProtocolError):
            a.send(0x800, b"")
        with pytest.raises(ProtocolError):
            a.send(0x100, bytes(9))
    finally:
        a.close()
        b.close()


def test_sdo_client_and_server_over_virtual_bus_segmented_round_trip():
    dev, master = ports()
    try:
        od = sample_od()
        server = SdoServer(od, 9)

        def serve(cid, data, t):
            response = server.handle(data)
            if response is not None:
                dev.send(server.tx_cobid, response)

        dev.subscribe(server.rx_cobid, serve)
        client = SdoClient(master, 9, timeout=1.0)
        blob = bytes(range(200)) + bytes(100)
        client.download(0x2000, 0, blob)
        assert client.upload(0x2000, 0) == blob
        client.write(0x2004, 0, -12, DataType.INTEGER16)
        assert od.get((0x2004, 0)) == -12
    finally:
        dev.close()
        master.close()


def test_remote_error_and_29_bit_frames_are_not_dispatched():
    channel = f"port-{uuid.uuid4().hex}"
    raw = can.Bus(interface="virtual", channel=channel)
    port = CanPort(can.Bus(interface="virtual", channel=channel), owns_bus=True)
    try:
        got = queue.Queue()
        port.subscribe(None, lambda cid, d, t: got.put((cid, d)))
        raw.send(can.Message(arbitration_id=0x123, is_remote_frame=True, is_extended_id=False))
        raw.send(can.Message(arbitration_id=0x123, is_error_frame=True, is_extended_id=False))
        raw.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=True))
        raw.send(can.Message(arbitration_id=0x124, data=b"\x02", is_extended_id=False))
        assert got.get(timeout=2) == (0x124, b"\x02")   # frames arrive in order: the 3 before were dropped
        assert got.empty()
    finally:
        port.close()
        raw.shutdown()


def test_frame_payload_copies_into_an_independent_equal_bytearray():
    import copy

    from protocol.canbus import FramePayload
    original = FramePayload(b"\x01\x02\x03\x04\x05\x06\x07\x08")
    msg = can.Message(arbitration_id=0x581, data=original, is_extended_id=False)
    assert msg.data is original                      # can.Message keeps a bytearray as it is
    dup = copy.deepcopy(msg)
    assert isinstance(dup.data, bytearray) and dup.data is not original
    assert dup.data == bytearray(range(1, 9)) and dup.dlc == 8
    original[0] = 0xFF                               # the copy is independent
    assert dup.data[0] == 0x01
    assert copy.deepcopy(FramePayload()) == bytearray()


def test_a_frame_sent_by_the_port_arrives_whole_at_a_plain_python_can_bus():
    channel = f"port-{uuid.uuid4().hex}"
    port = CanPort(can.Bus(interface="virtual", channel=channel), owns_bus=True)
    peer = can.Bus(interface="virtual", channel=channel)
    try:
        payload = bytearray(b"\x43\x00\x20\x00\x78\x56\x34\x12")
        port.send(0x589, payload)
        payload[0] = 0                              # the port sent a copy of the caller's data
        msg = peer.recv(timeout=2)
        assert msg is not None and msg.arbitration_id == 0x589 and not msg.is_extended_id
        assert bytes(msg.data) == b"\x43\x00\x20\x00\x78\x56\x34\x12" and msg.dlc == 8
    finally:
        port.close()
        peer.shutdown()
