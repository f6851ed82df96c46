"""NMT frames and slave state machine, heartbeat producer and consumer (byte-exact)."""

import pytest

from protocol.errors import FrameError, SdoAbortError
from protocol.heartbeat import (HeartbeatConsumer, HeartbeatProducer, check_consumer_entries,
                                consumer_entry, parse_consumer_entry)
from protocol.nmt import (NmtCommand, NmtSlave, NmtState, build_bootup, build_heartbeat, build_nmt,
                          parse_heartbeat, parse_nmt)

from .helpers import h


def test_nmt_start_node_5_is_01_05():
    assert build_nmt(NmtCommand.START, 5) == h("01 05")
    assert build_nmt(NmtCommand.STOP, 5) == h("02 05")
    assert build_nmt(NmtCommand.ENTER_PRE_OPERATIONAL) == h("80 00")
    assert build_nmt(NmtCommand.RESET_NODE, 127) == h("81 7f")
    assert build_nmt(NmtCommand.RESET_COMMUNICATION, 1) == h("82 01")


def test_nmt_parse_round_trip_and_bad_frames():
    assert parse_nmt(h("01 05")) == (NmtCommand.START, 5)
    for bad in ("", "01", "01 05 00", "03 05", "01 80"):
        with pytest.raises(FrameError):
            parse_nmt(h(bad))


def test_build_nmt_refuses_bad_node():
    with pytest.raises(ValueError):
        build_nmt(NmtCommand.START, 128)


def test_bootup_and_heartbeat_bytes():
    assert build_bootup() == h("00")
    assert build_heartbeat(NmtState.STOPPED) == h("04")
    assert build_heartbeat(NmtState.OPERATIONAL) == h("05")
    assert build_heartbeat(NmtState.PRE_OPERATIONAL) == h("7f")
    assert parse_heartbeat(h("85")) is NmtState.OPERATIONAL     # toggle bit ignored
    for bad in ("", "06", "05 00"):
        with pytest.raises(FrameError):
            parse_heartbeat(h(bad))


def test_nmt_slave_trace_boot_start_stop_preop_reset():
    slave = NmtSlave(5)
    assert slave.state is NmtState.BOOTUP and slave.bootup_pending
    assert slave.boot() == h("00")
    assert slave.state is NmtState.PRE_OPERATIONAL and slave.sdo_allowed and not slave.pdo_allowed
    assert slave.handle(h("01 05")) is NmtState.OPERATIONAL and slave.pdo_allowed
    assert slave.handle(h("02 06")) is None                      # another node
    assert slave.handle(h("02 00")) is NmtState.STOPPED          # broadcast
    assert not slave.sdo_allowed and not slave.pdo_allowed
    assert slave.handle(h("80 05")) is NmtState.PRE_OPERATIONAL
    assert slave.handle(h("82 05")) is NmtState.BOOTUP
    assert slave.reset is NmtCommand.RESET_COMMUNICATION and slave.bootup_pending
    slave.boot()
    assert slave.reset is None and slave.state is NmtState.PRE_OPERATIONAL


def test_nmt_slave_ignores_malformed_frames():
    slave = NmtSlave(5)
    slave.boot()
    assert slave.handle(h("01")) is None
    assert slave.handle(h("77 05")) is None
    assert slave.state is NmtState.PRE_OPERATIONAL


def test_heartbeat_producer_100ms_sends_every_period():
    p = HeartbeatProducer(100)
    due = [t for t in [0.0, 0.05, 0.099, 0.1, 0.15, 0.2, 0.2, 0.3] if p.tick(t)]
    assert due == [0.1, 0.2, 0.3]


def test_heartbeat_producer_zero_disabled_and_resync_after_stall():
    assert not any(HeartbeatProducer(0).tick(t) for t in (0, 1, 2))
    p = HeartbeatProducer(100)
    p.tick(0.0)
    assert p.tick(1.0)          # 10 periods late: one frame, not a burst
    assert not p.tick(1.05)
    assert p.tick(1.1)


def test_consumer_entry_layout():
    assert consumer_entry(5, 250) == 0x000500FA
    assert parse_consumer_entry(0x000500FA) == (5, 250)


def test_heartbeat_consumer_reports_timeout_once_and_again_after_recovery():
    c = HeartbeatConsumer([consumer_entry(5, 150), consumer_entry(6, 0), 0])
    assert c.nodes == [5]
    assert c.check(10.0) == []            # monitoring starts with the first heartbeat
    c.on_heartbeat(5, 1.0, NmtState.OPERATIONAL)
    assert c.state(5) is NmtState.OPERATIONAL
    assert c.check(1.15) == []
    assert c.check(1.151) == [5]
    assert c.check(2.0) == []
    c.on_heartbeat(5, 2.0)
    assert c.check(2.2) == [5]
    c.on_heartbeat(9, 2.0)                # not monitored: ignored
    assert c.check(5.0) == []


def test_consumer_duplicate_node_aborts_06040043():
    with pytest.raises(SdoAbortError) as info:
        check_consumer_entries([consumer_entry(5, 100), consumer_entry(5, 200)])
    assert info.value.code == 0x06040043
    check_consumer_entries([consumer_entry(5, 100), consumer_entry(5, 0)])
