"""Object dictionary: lookup, typed access, validation codes, hooks, thread safety."""

import struct
import threading

import pytest
from hypothesis import given, settings, strategies as st

from protocol.errors import FrameError, SdoAbortError
from protocol.od import (Access, DataType, ObjectDictionary, ObjectType, OdEntry, decode_value,
                         encode_value, type_size)

from .helpers import sample_od


def abort_code(fn, *args):
    with pytest.raises(SdoAbortError) as info:
        fn(*args)
    return info.value.code


def test_datatype_codes_are_cia301_values():
    assert [int(t) for t in DataType] == [1, 2, 3, 4, 5, 6, 7, 8, 9, 0x0F]


def test_entry_by_name_and_by_index_is_the_same_object():
    od = sample_od()
    assert od.entry("Producer heartbeat time") is od.entry((0x1017, 0))
    assert od.entry("Limits.Max speed") is od.entry((0x2010, 2))
    assert od.entry("Max speed") is od.entry((0x2010, 2))


def test_unknown_index_aborts_06020000_and_unknown_sub_06090011():
    od = sample_od()
    assert abort_code(od.entry, (0x3000, 0)) == 0x06020000
    assert abort_code(od.entry, (0x2010, 3)) == 0x06090011
    assert abort_code(od.entry, "No such name") == 0x06020000


def test_record_gets_sub0_highest_subindex_read_only():
    od = sample_od()
    sub0 = od.entry((0x2010, 0))
    assert (sub0.data_type, sub0.access, od.get((0x2010, 0))) == (DataType.UNSIGNED8, Access.RO, 2)
    assert od.object(0x2010).object_type is ObjectType.RECORD


def test_iteration_is_in_index_subindex_order():
    keys = [(e.index, e.subindex) for e in sample_od()]
    assert keys == sorted(keys)
    assert (0x2010, 0) in keys and (0x2010, 2) in keys


def test_set_and_get_typed_values_by_name():
    od = sample_od()
    od.set("Gain", 2)
    assert od.get("Gain") == 2.0 and isinstance(od.get("Gain"), float)
    od.set("Enable", 1)
    assert od.get("Enable") is True


def test_set_validates_range_but_ignores_access():
    od = sample_od()
    od.set((0x1001, 0), 0x11)           # RO for the bus, writable by the device
    assert od.get((0x1001, 0)) == 0x11
    assert abort_code(od.set, (0x2004, 0), 1001) == 0x06090031
    assert abort_code(od.set, (0x1001, 0), 256) == 0x06090031
    assert abort_code(od.set, (0x1001, 0), -1) == 0x06090032
    assert abort_code(od.set, (0x1001, 0), "x") == 0x06090030


def test_write_raw_rules():
    od = sample_od()
    assert abort_code(od.write_raw, 0x1000, 0, b"\0\0\0\0") == 0x06010002
    assert abort_code(od.write_raw, 0x1008, 0, b"x") == 0x06010002
    assert abort_code(od.write_raw, 0x2004, 0, b"\0\0\0") == 0x06070012
    assert abort_code(od.write_raw, 0x2004, 0, b"\0") == 0x06070013
    assert abort_code(od.write_raw, 0x2004, 0, struct.pack("<h", -1001)) == 0x06090032
    assert abort_code(od.read_raw, 0x2001, 0) == 0x06010001
    od.write_raw(0x2001, 0, struct.pack("<I", 0xDEADBEEF))
    assert od.get((0x2001, 0)) == 0xDEADBEEF


def test_on_write_hook_sees_decoded_value_before_store():
    od = sample_od()
    seen = []
    od.on_write((0x2004, 0), lambda v: seen.append((v, od.get((0x2004, 0)))))
    od.write_raw(0x2004, 0, struct.pack("<h", -5))
    assert seen == [(-5, 0)] and od.get((0x2004, 0)) == -5


def test_local_set_runs_no_write_hook():
    od = sample_od()
    od.on_write((0x2004, 0), lambda v: (_ for _ in ()).throw(AssertionError("hook ran")))
    od.set((0x2004, 0), 7)
    assert od.get((0x2004, 0)) == 7


def test_on_read_provider_feeds_get_and_read_raw():
    od = sample_od()
    od.on_read("Max speed", lambda: -2)
    assert od.get((0x2010, 2)) == -2
    assert od.read_raw(0x2010, 2) == b"\xfe\xff\xff\xff"


def test_duplicate_index_and_bad_default_are_refused():
    od = sample_od()
    with pytest.raises(ValueError):
        od.add(OdEntry(0x1017, 0, "again", DataType.UNSIGNED16, Access.RW, 0))
    with pytest.raises(ValueError):
        ObjectDictionary().add(OdEntry(0x2000, 0, "bad", DataType.UNSIGNED8, Access.RW, "x"))


def test_scale_and_unit_are_metadata_raw_value_is_stored():
    od = sample_od()
    od.set("Max current", 250)
    assert od.get("Max current") == 250
    assert od.entry("Max current").scale == 10.0 and od.entry("Max current").unit == "mA"


def test_concurrent_writers_never_tear_a_domain_value():
    od = sample_od()
    a, b = b"A" * 512, b"B" * 512
    stop = threading.Event()
    bad = []

    def writer(value):
        while not stop.is_set():
            od.set((0x2000, 0), value)

    def reader():
        for _ in range(3000):
            v = od.read_raw(0x2000, 0)
            if v not in (a, b, b""):
                bad.append(v)

    threads = [threading.Thread(target=writer, args=(x,)) for x in (a, b)]
    for t in threads:
        t.start()
    reader()
    stop.set()
    for t in threads:
        t.join()
    assert bad == []


# --- codecs: round trips against the struct module as the second method -------------
STRUCT_CODES = {DataType.INTEGER8: "<b", DataType.INTEGER16: "<h", DataType.INTEGER32: "<i",
                DataType.UNSIGNED8: "<B", DataType.UNSIGNED16: "<H", DataType.UNSIGNED32: "<I"}


@pytest.mark.parametrize("dt", list(STRUCT_CODES))
@given(data=st.data())
def test_integer_codec_matches_struct_and_round_trips(dt, data):
    fmt = STRUCT_CODES[dt]
    size = struct.calcsize(fmt)
    raw = data.draw(st.binary(min_size=size, max_size=size))
    (value,) = struct.unpack(fmt, raw)
    assert decode_value(dt, raw) == value
    assert encode_value(dt, value) == raw
    assert type_size(dt) == size


@given(st.floats(width=32, allow_nan=False))
def test_real32_codec_matches_struct(x):
    raw = struct.pack("<f", x)
    assert encode_value(DataType.REAL32, x) == raw
    assert decode_value(DataType.REAL32, raw) == x


@given(st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E)))
def test_visible_string_round_trips(s):
    assert decode_value(DataType.VISIBLE_STRING, encode_value(DataType.VISIBLE_STRING, s)) == s


@given(dt=st.sampled_from(list(DataType)), raw=st.binary(max_size=12))
def test_decode_random_bytes_raises_only_frame_error(dt, raw):
    try:
        decode_value(dt, raw)
    except FrameError:
        pass


@settings(deadline=None)
@given(dt=st.sampled_from(list(DataType)), raw=st.binary(max_size=12),
       sub=st.integers(0, 3))
def test_write_raw_random_bytes_raises_only_sdo_abort(dt, raw, sub):
    od = ObjectDictionary()
    default = {DataType.VISIBLE_STRING: "", DataType.DOMAIN: b"", DataType.REAL32: 0.0,
               DataType.BOOLEAN: False}.get(dt, 0)
    od.add(OdEntry(0x2000, 0, "x", dt, Access.RW, default))
    try:
        od.write_raw(0x2000, sub, raw)
    except SdoAbortError as exc:
        assert exc.code in (0x06090011, 0x06070012, 0x06070013, 0x06090030)


def test_real32_set_stores_the_float32_value_the_bus_carries():
    od = sample_od()
    od.set("Gain", 2.1)
    assert od.get("Gain") == struct.unpack("<f", struct.pack("<f", 2.1))[0]
    assert od.get("Gain") != 2.1


def test_real32_beyond_float32_range_aborts_06090030():
    od = ObjectDictionary()
    od.add(OdEntry(0x2000, 0, "x", DataType.REAL32, Access.RW, 0.0))
    with pytest.raises(SdoAbortError) as info:
        od.set((0x2000, 0), 1e39)
    assert info.value.code == 0x06090030
    with pytest.raises(ValueError):
        ObjectDictionary().add(OdEntry(0x2000, 0, "y", DataType.REAL32, Access.RW, 1e39))


def test_numpy_scalars_are_stored_and_encoded_as_plain_numbers():
    import numpy as np
    od = sample_od()
    od.set("Offset", np.int64(-12))
    assert od.get("Offset") == -12 and type(od.get("Offset")) is int
    od.set("Gain", np.float32(2.5))
    assert type(od.get("Gain")) is float
    od.set("Enable", np.bool_(True))
    assert od.get("Enable") is True
    od.on_read("Max speed", lambda: np.int32(-3))     # a live provider returning numpy
    assert od.read_raw(0x2010, 2) == struct.pack("<i", -3)
    with pytest.raises(SdoAbortError) as info:
        od.set("Offset", np.int64(5000))
    assert info.value.code == 0x06090031
