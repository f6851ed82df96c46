"""SDO client: byte-exact traces of what it sends, retries, timeouts and its own aborts."""

import pytest

from protocol.errors import SdoAbortError, SdoTimeoutError
from protocol.od import DataType
from protocol.sdo import SdoClient, SdoServer

from .helpers import LoopPort, h, sample_od


@pytest.fixture
def od():
    return sample_od()


@pytest.fixture
def port(od):
    return LoopPort(SdoServer(od, 5))


def sent(port):
    return [d.hex(" ") for cid, d in port.sent]


def test_client_expedited_read_sends_40_and_decodes(port, od):
    od.set((0x1017, 0), 250)
    client = SdoClient(port, 5)
    assert client.read(0x1017, 0, DataType.UNSIGNED16) == 250
    assert port.sent == [(0x605, h("40 17 10 00 00 00 00 00"))]


def test_client_expedited_write_u16_sends_2b(port, od):
    SdoClient(port, 5).write(0x1017, 0, 0x1234, DataType.UNSIGNED16)
    assert sent(port) == ["2b 17 10 00 34 12 00 00"]
    assert od.get((0x1017, 0)) == 0x1234


def test_client_expedited_write_i8_sends_2f(port, od):
    SdoClient(port, 5).write(0x2006, 0, 3, DataType.INTEGER8)
    assert sent(port) == ["2f 06 20 00 03 00 00 00"]


def test_client_segmented_read_string(port):
    assert SdoClient(port, 5).upload(0x1008, 0) == b"servotune emu"
    assert sent(port) == ["40 08 10 00 00 00 00 00", "60 00 00 00 00 00 00 00",
                          "70 00 00 00 00 00 00 00"]


def test_client_segmented_write_10_bytes(port, od):
    SdoClient(port, 5).download(0x2000, 0, b"0123456789")
    assert sent(port) == ["21 00 20 00 0a 00 00 00", "00 30 31 32 33 34 35 36",
                          "19 37 38 39 00 00 00 00"]
    assert od.get((0x2000, 0)) == b"0123456789"


def test_client_segmented_write_empty_domain_sends_one_empty_last_segment(port, od):
    od.set((0x2000, 0), b"old")
    SdoClient(port, 5).download(0x2000, 0, b"")
    assert sent(port) == ["21 00 20 00 00 00 00 00", "0f 00 00 00 00 00 00 00"]
    assert od.get((0x2000, 0)) == b""


def test_client_segmented_round_trip_1000_bytes(port, od):
    blob = bytes(range(256)) * 3 + bytes(232)
    client = SdoClient(port, 5)
    client.download(0x2000, 0, blob)
    assert client.upload(0x2000, 0) == blob


def test_server_abort_raises_sdo_abort_error_with_code_and_meaning(port):
    client = SdoClient(port, 5)
    with pytest.raises(SdoAbortError) as info:
        client.write(0x1000, 0, 1, DataType.UNSIGNED32)
    err = info.value
    assert (err.code, err.index, err.subindex) == (0x06010002, 0x1000, 0)
    assert err.meaning == "attempt to write a read-only object"


def test_lost_initiate_response_is_retried(port, od):
    port.drop = {0}
    od.set((0x1017, 0), 7)
    client = SdoClient(port, 5, timeout=0.05, retries=2)
    assert client.read(0x1017, 0, DataType.UNSIGNED16) == 7
    # after the timeout the client aborts (closing anything half open), then asks again
    assert sent(port) == ["40 17 10 00 00 00 00 00", "80 17 10 00 00 00 04 05",
                          "40 17 10 00 00 00 00 00"]


def test_silent_server_raises_timeout_after_1_plus_retries_attempts(od):
    port = LoopPort(None)
    client = SdoClient(port, 5, timeout=0.02, retries=2)
    with pytest.raises(SdoTimeoutError):
        client.upload(0x1017, 0)
    assert sent(port) == ["40 17 10 00 00 00 00 00", "80 17 10 00 00 00 04 05"] * 3


def test_timeout_mid_segment_sends_abort_05040000(port):
    port.drop = {1}
    client = SdoClient(port, 5, timeout=0.02, retries=2)
    with pytest.raises(SdoTimeoutError):
        client.upload(0x1008, 0)
    assert sent(port)[-1] == "80 08 10 00 00 00 04 05"


def test_server_toggle_error_makes_client_abort_05030000(port):
    # second segment answered with toggle 0 again: the client must abort
    port.replace = {2: h("03 6e 65 20 65 6d 75 00")}
    client = SdoClient(port, 5, timeout=0.05)
    with pytest.raises(SdoAbortError) as info:
        client.upload(0x1008, 0)
    assert info.value.code == 0x05030000
    assert sent(port)[-1] == "80 08 10 00 00 00 03 05"


def test_response_naming_another_object_is_skipped_as_stale_then_retried(port, od):
    # the first answer is a late one for 0x1018:00; the client ignores it and re-sends
    port.replace = {0: h("4b 18 10 00 01 00 00 00")}
    od.set((0x1017, 0), 9)
    client = SdoClient(port, 5, timeout=0.05)
    assert client.read(0x1017, 0, DataType.UNSIGNED16) == 9
    assert client.stale_frames == 1
    assert sent(port) == ["40 17 10 00 00 00 00 00", "80 17 10 00 00 00 04 05",
                          "40 17 10 00 00 00 00 00"]


def test_late_abort_for_another_object_does_not_fail_the_transfer(port, od):
    port.replace = {0: h("80 00 00 00 01 00 04 05")}   # e.g. the answer to an empty frame
    od.set((0x1017, 0), 3)
    client = SdoClient(port, 5, timeout=0.05)
    assert client.read(0x1017, 0, DataType.UNSIGNED16) == 3
    assert client.stale_frames == 1


def test_wrong_command_in_response_makes_client_abort_05040001(port):
    port.replace = {0: h("60 17 10 00 00 00 00 00")}   # a download response to an upload
    with pytest.raises(SdoAbortError) as info:
        SdoClient(port, 5, timeout=0.05).upload(0x1017, 0)
    assert info.value.code == 0x05040001
    assert sent(port)[-1] == "80 17 10 00 01 00 04 05"


def test_upload_size_mismatch_makes_client_abort_06070010(port):
    # indicated 13 bytes, but the second segment ends after 2 more (9 in total)
    port.replace = {2: h("1b 6e 65 00 00 00 00 00")}
    with pytest.raises(SdoAbortError) as info:
        SdoClient(port, 5, timeout=0.05).upload(0x1008, 0)
    assert info.value.code == 0x06070010


def test_client_rejects_bad_construction_arguments(port):
    with pytest.raises(ValueError):
        SdoClient(port, 0)
    with pytest.raises(ValueError):
        SdoClient(port, 5, timeout=0)
