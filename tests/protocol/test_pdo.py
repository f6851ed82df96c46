"""PDOs: reconfiguration through SDO (byte-exact), validation aborts, packing, scheduling."""

import pytest

from protocol.cia402 import add_cia402_objects
from protocol.errors import PdoError, SdoAbortError
from protocol.pdo import (PdoScheduler, add_pdo_objects, mapping, mapping_value, pack_pdo,
                          set_default_mapping, unpack_pdo)
from protocol.sdo import SdoServer

from .helpers import h


@pytest.fixture
def od():
    from .helpers import sample_od
    od = sample_od()
    add_cia402_objects(od)
    add_pdo_objects(od, 5)
    return od


@pytest.fixture
def srv(od):
    return SdoServer(od, 5)


def run_trace(srv, trace):
    for request, response in trace:
        got = srv.handle(h(request))
        assert (got.hex(" ") if got is not None else None) == response, request


# the standard reconfiguration of TPDO1: statusword (16 bits) + position actual (32 bits)
TPDO1_SEQUENCE = [
    ("23 00 18 01 85 01 00 c0", "60 00 18 01 00 00 00 00"),   # COB-ID 0x185, bits 31+30: invalid
    ("2f 00 1a 00 00 00 00 00", "60 00 1a 00 00 00 00 00"),   # count 0
    ("23 00 1a 01 10 00 41 60", "60 00 1a 01 00 00 00 00"),   # 0x6041:00, 16 bits
    ("23 00 1a 02 20 00 64 60", "60 00 1a 02 00 00 00 00"),   # 0x6064:00, 32 bits
    ("2f 00 1a 00 02 00 00 00", "60 00 1a 00 00 00 00 00"),   # count 2
    ("2f 00 18 02 01 00 00 00", "60 00 18 02 00 00 00 00"),   # every SYNC
    ("23 00 18 01 85 01 00 40", "60 00 18 01 00 00 00 00"),   # valid
]


def test_pdo_objects_defaults_use_predefined_cobids_and_start_invalid(od):
    assert od.get((0x1400, 1)) == 0x80000205
    assert od.get((0x1803, 1)) == 0xC0000485
    assert od.get((0x1A00, 0)) == 0
    assert od.get((0x1800, 0)) == 5
    assert od.get((0x1800, 2)) == 255


def test_standard_reconfiguration_sequence_is_accepted_and_packs(srv, od):
    run_trace(srv, TPDO1_SEQUENCE)
    assert mapping(od, "tpdo", 1) == [(0x6041, 0, 16), (0x6064, 0, 32)]
    od.set((0x6041, 0), 0x0237)
    od.set((0x6064, 0), -2)
    assert pack_pdo(od, "tpdo", 1) == h("37 02 fe ff ff ff")
    assert PdoScheduler(od).on_sync() == [(0x185, h("37 02 fe ff ff ff"))]


def test_rpdo_reconfiguration_and_unpack_writes_through_od(srv, od):
    run_trace(srv, [
        ("23 00 14 01 05 02 00 80", "60 00 14 01 00 00 00 00"),
        ("2f 00 16 00 00 00 00 00", "60 00 16 00 00 00 00 00"),
        ("23 00 16 01 10 00 40 60", "60 00 16 01 00 00 00 00"),   # controlword
        ("23 00 16 02 20 00 ff 60", "60 00 16 02 00 00 00 00"),   # target velocity
        ("2f 00 16 00 02 00 00 00", "60 00 16 00 00 00 00 00"),
        ("23 00 14 01 05 02 00 00", "60 00 14 01 00 00 00 00"),
    ])
    seen = []
    od.on_write((0x6040, 0), seen.append)
    unpack_pdo(od, "rpdo", 1, h("0f 00 e8 03 00 00"))
    assert od.get((0x6040, 0)) == 0x000F and od.get((0x60FF, 0)) == 1000 and seen == [0x0F]


PDO_ABORTS = [
    ("count while valid", "2f 00 1a 00 00 00 00 00", "80 00 1a 00 00 00 01 06"),
    ("entry while valid", "23 00 1a 01 10 00 41 60", "80 00 1a 01 00 00 01 06"),
    ("cob-id change while valid", "23 00 18 01 86 01 00 40", "80 00 18 01 30 00 09 06"),
    ("inhibit while valid", "2b 00 18 03 0a 00 00 00", "80 00 18 03 30 00 09 06"),
    ("transmission type 252", "2f 00 18 02 fc 00 00 00", "80 00 18 02 30 00 09 06"),
    ("29-bit id", "23 00 18 01 85 01 00 e0", "80 00 18 01 30 00 09 06"),
]


@pytest.mark.parametrize("what,req,resp", PDO_ABORTS, ids=[p[0] for p in PDO_ABORTS])
def test_pdo_write_on_valid_pdo_aborts(srv, what, req, resp):
    run_trace(srv, TPDO1_SEQUENCE + [(req, resp)])


MAP_ABORTS = [
    ("not mappable", "23 00 1a 01 20 00 65 60", "80 00 1a 01 41 00 04 06"),       # 0x6065
    ("wrong length", "23 00 1a 01 20 00 41 60", "80 00 1a 01 41 00 04 06"),       # 0x6041 as 32 bits
    ("missing object", "23 00 1a 01 20 00 00 30", "80 00 1a 01 00 00 02 06"),     # 0x3000
    ("missing subindex", "23 00 1a 01 20 05 10 20", "80 00 1a 01 11 00 09 06"),   # 0x2010:05
    ("entry while count not 0", None, "80 00 1a 02 00 00 01 06"),
]


@pytest.mark.parametrize("what,req,resp", MAP_ABORTS, ids=[p[0] for p in MAP_ABORTS])
def test_mapping_refused_with_matching_abort(srv, od, what, req, resp):
    run_trace(srv, TPDO1_SEQUENCE[:2])
    if req is None:
        run_trace(srv, [TPDO1_SEQUENCE[2], ("2f 00 1a 00 01 00 00 00", "60 00 1a 00 00 00 00 00")])
        req = "23 00 1a 02 20 00 64 60"
    run_trace(srv, [(req, resp)])


def test_read_only_object_in_rpdo_aborts_06040041(srv):
    run_trace(srv, [
        ("23 00 14 01 05 02 00 80", "60 00 14 01 00 00 00 00"),
        ("2f 00 16 00 00 00 00 00", "60 00 16 00 00 00 00 00"),
        ("23 00 16 01 10 00 41 60", "80 00 16 01 41 00 04 06"),   # statusword is ro
    ])


def test_mapping_over_64_bits_aborts_06040042_at_count(srv, od):
    run_trace(srv, TPDO1_SEQUENCE[:2] + [
        ("23 00 1a 01 20 00 64 60", "60 00 1a 01 00 00 00 00"),
        ("23 00 1a 02 20 00 6c 60", "60 00 1a 02 00 00 00 00"),
        ("23 00 1a 03 08 00 01 10", "60 00 1a 03 00 00 00 00"),   # error register, 8 bits
        ("2f 00 1a 00 03 00 00 00", "80 00 1a 00 42 00 04 06"),   # 32 + 32 + 8 = 72 bits
        ("2f 00 1a 00 09 00 00 00", "80 00 1a 00 31 00 09 06"),   # more than 8 entries
        ("2f 00 1a 00 02 00 00 00", "60 00 1a 00 00 00 00 00"),   # 64 bits is fine
    ])
    assert od.get((0x1A00, 0)) == 2


def test_set_default_mapping_validates_and_enables(od):
    set_default_mapping(od, "tpdo", 2, [(0x6041, 0, 16), (0x6061, 0, 8)], trans_type=254,
                        event_timer_ms=10)
    assert od.get((0x1801, 1)) == 0x40000285
    assert od.get((0x1A01, 1)) == mapping_value(0x6041, 0, 16) == 0x60410010
    with pytest.raises(SdoAbortError) as info:
        set_default_mapping(od, "tpdo", 3, [(0x6064, 0, 32), (0x606C, 0, 32), (0x6041, 0, 16)])
    assert info.value.code == 0x06040042
    with pytest.raises(SdoAbortError) as info:
        set_default_mapping(od, "rpdo", 1, [(0x6041, 0, 16)])
    assert info.value.code == 0x06040041


def test_pack_packs_lsb_first_in_map_order(od):
    set_default_mapping(od, "tpdo", 1, [(0x1001, 0, 8), (0x6041, 0, 16), (0x6061, 0, 8),
                                        (0x6077, 0, 16)])
    od.set((0x1001, 0), 0x81)
    od.set((0x6041, 0), 0x1234)
    od.set((0x6061, 0), -1)
    od.set((0x6077, 0), -300)         # 0xFED4
    assert pack_pdo(od, "tpdo", 1) == h("81 34 12 ff d4 fe")


def test_unpack_short_frame_raises_pdo_error_8210_and_writes_nothing(od):
    set_default_mapping(od, "rpdo", 1, [(0x6040, 0, 16), (0x60FF, 0, 32)])
    with pytest.raises(PdoError) as info:
        unpack_pdo(od, "rpdo", 1, h("0f 00 01"))
    assert info.value.emcy_code == 0x8210
    assert od.get((0x6040, 0)) == 0


def test_unpack_out_of_range_value_skips_that_object_only(od):
    set_default_mapping(od, "rpdo", 1, [(0x6060, 0, 8), (0x60FF, 0, 32)])
    with pytest.raises(PdoError) as info:
        unpack_pdo(od, "rpdo", 1, h("02 10 00 00 00"))     # mode 2 is not supported
    assert info.value.aborts[0].code == 0x06090030
    assert od.get((0x60FF, 0)) == 16 and od.get((0x6060, 0)) == 0


def test_scheduler_sync_types_every_nth_and_acyclic_after_trigger(od):
    set_default_mapping(od, "tpdo", 1, [(0x6041, 0, 16)], trans_type=2)
    set_default_mapping(od, "tpdo", 2, [(0x6061, 0, 8)], trans_type=0)
    sched = PdoScheduler(od)
    sent = [[cid for cid, _ in sched.on_sync()] for _ in range(4)]
    assert sent == [[0x285], [0x185], [], [0x185]]     # TPDO2 starts pending once
    sched.trigger(2)
    assert [cid for cid, _ in sched.on_sync()] == [0x285]


def test_scheduler_event_timer_and_inhibit_time(od):
    set_default_mapping(od, "tpdo", 1, [(0x6041, 0, 16)], trans_type=255, event_timer_ms=100,
                        inhibit_100us=200)   # 20 ms inhibit
    sched = PdoScheduler(od)
    times = [0.0, 0.05, 0.1, 0.105, 0.2, 0.25]
    sent = [t for t in times if sched.on_time(t)]
    assert sent == [0.0, 0.1, 0.2]
    sched.trigger(1)
    assert sched.on_time(0.21) == []            # inhibit: 20 ms after 0.2
    assert sched.on_time(0.221) != []


def test_scheduler_inhibit_time_counts_from_when_the_frame_was_sent(od):
    set_default_mapping(od, "tpdo", 1, [(0x6041, 0, 16)], trans_type=255,
                        inhibit_100us=100)   # 10 ms inhibit
    sched = PdoScheduler(od)
    [(cobid, _)] = sched.on_time(0.0)
    sched.sent(cobid, 0.004)                    # it reached the bus 4 ms after the decision
    sched.trigger(1)
    assert sched.on_time(0.010) == []           # 6 ms after it was on the bus
    assert sched.on_time(0.014) != []


def test_scheduler_ignores_invalid_and_sync_tpdos_in_on_time(od):
    set_default_mapping(od, "tpdo", 1, [(0x6041, 0, 16)], trans_type=255, enabled=False)
    set_default_mapping(od, "tpdo", 2, [(0x6041, 0, 16)], trans_type=1)
    assert PdoScheduler(od).on_time(0.0) == []


def test_scheduler_rpdo_event_applies_now_sync_applies_at_next_sync(od):
    set_default_mapping(od, "rpdo", 1, [(0x6040, 0, 16)], trans_type=255)
    set_default_mapping(od, "rpdo", 2, [(0x60FF, 0, 32)], trans_type=1)
    sched = PdoScheduler(od)
    assert sched.on_rpdo(0x205, h("06 00"))
    assert od.get((0x6040, 0)) == 6
    assert sched.on_rpdo(0x305, h("64 00 00 00"))
    assert od.get((0x60FF, 0)) == 0
    sched.on_sync()
    assert od.get((0x60FF, 0)) == 100
    assert not sched.on_rpdo(0x405, h("00"))    # RPDO3 not valid
    assert sched.on_rpdo(0x205, h("06"))        # too short: recorded, not raised
    assert sched.errors[-1].emcy_code == 0x8210


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=60, deadline=None)
@given(raw=st.binary(max_size=8))
def test_random_bytes_into_unpack_raise_only_pdo_error_and_round_trip_when_accepted(raw):
    from .helpers import sample_od
    od = sample_od()
    add_cia402_objects(od)
    add_pdo_objects(od, 5)
    set_default_mapping(od, "rpdo", 1, [(0x6040, 0, 16), (0x60FF, 0, 32), (0x6060, 0, 8)])
    set_default_mapping(od, "tpdo", 1, [(0x6040, 0, 16), (0x60FF, 0, 32), (0x6060, 0, 8)])
    try:
        unpack_pdo(od, "rpdo", 1, raw)
    except PdoError:
        return
    # accepted: the same mapping packed as a TPDO gives the first 7 bytes back
    assert pack_pdo(od, "tpdo", 1) == raw[:7]
