"""SYNC and EMCY frames (byte-exact) and the SYNC producer."""

import pytest

from protocol.emcy import Emcy, EmcyCode, build_emcy, parse_emcy
from protocol.errors import FrameError
from protocol.sync import SyncProducer, build_sync, parse_sync

from .helpers import h


def test_sync_without_and_with_counter():
    assert build_sync() == b""
    assert build_sync(1) == h("01")
    assert build_sync(240) == h("f0")
    assert parse_sync(b"") is None
    assert parse_sync(h("07")) == 7


@pytest.mark.parametrize("bad", ["00", "f1", "01 02"])
def test_sync_bad_counter_or_length_raises_frame_error(bad):
    with pytest.raises(FrameError):
        parse_sync(h(bad))


def test_sync_producer_counter_wraps_at_overflow():
    p = SyncProducer(0.01, overflow=3)
    frames = [p.tick(k * 0.01) for k in range(5)]
    assert frames == [h("01"), h("02"), h("03"), h("01"), h("02")]
    assert p.tick(0.045) is None


def test_sync_producer_without_counter_sends_empty_frames():
    p = SyncProducer(0.5)
    assert p.tick(0.0) == b"" and p.tick(0.2) is None and p.tick(0.5) == b""


def test_emcy_overcurrent_frame_bytes():
    # code 0x2310 LE, register 0x03 (generic + current), manufacturer "12345"
    assert build_emcy(EmcyCode.OVER_CURRENT, 0x03, b"12345") == h("10 23 03 31 32 33 34 35")
    assert build_emcy(0, 0) == bytes(8)
    assert parse_emcy(h("11 86 21 01 00 00 00 00")) == Emcy(0x8611, 0x21, b"\x01\0\0\0\0")


def test_emcy_bad_input_raises_frame_error():
    with pytest.raises(FrameError):
        build_emcy(0x1000, 0, bytes(6))
    with pytest.raises(FrameError):
        parse_emcy(bytes(7))
