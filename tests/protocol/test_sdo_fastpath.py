"""The SDO hot frames are packed and unpacked with struct in protocol/sdo.py: every one agrees
byte for byte with its construct declaration in protocol/formats.py (the specification), on
random field values and random frames, failures included (both raise FrameError). The same
for the fixed-size value codecs of protocol/od.py against construct's integer and float fields."""

import construct as cs
import pytest
from hypothesis import given, settings, strategies as st

from protocol import formats as f
from protocol import sdo
from protocol.errors import FrameError
from protocol.od import Access, DataType, ObjectDictionary, OdEntry, decode_value, encode_value, type_size

# a little beyond every field's range on both sides, so refusals are compared too
cs_ = st.integers(-1, 8)
bit = st.integers(-1, 2)
u8, u16, u32 = st.integers(-1, 0x100), st.integers(-1, 0x10000), st.integers(-1, 0x100000000)
frames = st.binary(max_size=10)


def same(fast, spec):
    """fast() and spec() return equal values, or both raise FrameError."""
    try:
        expected = spec()
    except FrameError:
        with pytest.raises(FrameError):
            fast()
        return
    assert fast() == expected


# --- builders -------------------------------------------------------------------------
@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(index=u16, sub=u8, code=u32)
def test_build_abort_matches_sdo_abort(index, sub, code):
    same(lambda: sdo.build_abort(index, sub, code),
         lambda: f.build(f.SDO_ABORT, dict(command={}, index=index, subindex=sub, code=code)))


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(index=u16, sub=u8)
def test_build_addressed_frames_match_sdo_addressed(index, sub):
    for build, scs in ((sdo.build_initiate_upload_request, f.ClientCommand.INITIATE_UPLOAD),
                       (sdo.build_initiate_download_response, f.ServerCommand.INITIATE_DOWNLOAD)):
        same(lambda: build(index, sub),
             lambda: f.build(f.SDO_ADDRESSED, dict(command=dict(cs=scs), index=index, subindex=sub)))


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(cs=cs_, index=u16, sub=u8, data=st.binary(min_size=1, max_size=4))
def test_build_initiate_expedited_matches_sdo_initiate(cs, index, sub, data):
    command = dict(cs=cs, n=4 - len(data), e=True, s=True)
    same(lambda: sdo.build_initiate(cs, index, sub, data, None),
         lambda: f.build(f.SDO_INITIATE, dict(command=command, index=index, subindex=sub,
                                              data=data.ljust(4, b"\x00"))))


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(cs=cs_, index=u16, sub=u8, size=st.one_of(st.none(), st.integers(0, 0xFFFFFFFF)))
def test_build_initiate_segmented_matches_sdo_initiate(cs, index, sub, size):
    command = dict(cs=cs, n=0, e=False, s=size is not None)
    same(lambda: sdo.build_initiate(cs, index, sub, None, size),
         lambda: f.build(f.SDO_INITIATE, dict(command=command, index=index, subindex=sub,
                                              data=(size or 0).to_bytes(4, "little"))))


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(cs=cs_, toggle=bit, chunk=st.binary(max_size=7), last=st.booleans())
def test_build_segment_matches_sdo_segment(cs, toggle, chunk, last):
    command = dict(cs=cs, t=toggle, n=7 - len(chunk), c=last)
    same(lambda: sdo.build_segment(cs, toggle, chunk, last),
         lambda: f.build(f.SDO_SEGMENT, dict(command=command, data=chunk.ljust(7, b"\x00"))))


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(cs=cs_, toggle=bit)
def test_build_toggle_matches_sdo_toggle(cs, toggle):
    same(lambda: sdo.build_toggle(cs, toggle),
         lambda: f.build(f.SDO_TOGGLE, dict(command=dict(cs=cs, t=toggle))))


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(last=st.booleans(), seqno=st.integers(-1, 128), chunk=st.binary(max_size=7))
def test_build_block_segment_matches_sdo_block_segment(last, seqno, chunk):
    same(lambda: sdo.build_block_segment(seqno, chunk, last),
         lambda: f.build(f.SDO_BLOCK_SEGMENT, dict(header=dict(c=last, seqno=seqno),
                                                   data=chunk.ljust(7, b"\x00"))))


def test_builders_refuse_more_data_than_a_frame_holds():
    with pytest.raises(FrameError):
        sdo.build_segment(0, 0, bytes(8), True)
    with pytest.raises(FrameError):
        sdo.build_block_segment(1, bytes(8), True)
    with pytest.raises(FrameError):
        sdo.build_initiate(1, 0x2000, 0, bytes(5), None)


# --- parsers --------------------------------------------------------------------------
@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(frame=frames)
def test_parse_initiate_matches_sdo_initiate(frame):
    def spec():
        p = f.parse(f.SDO_INITIATE, frame)
        c = p.command
        return c.cs, c.n, c.e, c.s, p.index, p.subindex, p.data
    same(lambda: sdo.parse_initiate(frame), spec)


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(frame=frames)
def test_parse_addressed_matches_sdo_addressed(frame):
    def spec():
        p = f.parse(f.SDO_ADDRESSED, frame)
        return p.command.cs, p.index, p.subindex
    same(lambda: sdo.parse_addressed(frame), spec)


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(frame=frames)
def test_parse_segment_matches_sdo_segment(frame):
    def spec():
        p = f.parse(f.SDO_SEGMENT, frame)
        c = p.command
        return c.cs, c.t, c.n, c.c, p.data
    same(lambda: sdo.parse_segment(frame), spec)


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(frame=frames)
def test_parse_toggle_matches_sdo_toggle(frame):
    def spec():
        p = f.parse(f.SDO_TOGGLE, frame)
        return p.command.cs, p.command.t
    same(lambda: sdo.parse_toggle(frame), spec)


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(frame=st.one_of(frames, st.binary(min_size=7, max_size=7).map(lambda b: b"\x80" + b)))
def test_parse_abort_matches_sdo_abort(frame):
    def spec():
        p = f.parse(f.SDO_ABORT, frame)
        return p.index, p.subindex, p.code
    same(lambda: sdo.parse_abort(frame), spec)


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(frame=frames)
def test_parse_block_segment_matches_sdo_block_segment(frame):
    def spec():
        p = f.parse(f.SDO_BLOCK_SEGMENT, frame)
        return p.header.c, p.header.seqno, p.data
    same(lambda: sdo.parse_block_segment(frame), spec)


# --- the value codecs of the dictionary (every SDO request encodes or decodes one) ------
FIXED = {DataType.BOOLEAN: (cs.Int8ul, st.booleans()),
         DataType.INTEGER8: (cs.Int8sl, st.integers(-(2**7), 2**7 - 1)),
         DataType.INTEGER16: (cs.Int16sl, st.integers(-(2**15), 2**15 - 1)),
         DataType.INTEGER32: (cs.Int32sl, st.integers(-(2**31), 2**31 - 1)),
         DataType.UNSIGNED8: (cs.Int8ul, st.integers(0, 2**8 - 1)),
         DataType.UNSIGNED16: (cs.Int16ul, st.integers(0, 2**16 - 1)),
         DataType.UNSIGNED32: (cs.Int32ul, st.integers(0, 2**32 - 1)),
         DataType.REAL32: (cs.Float32l, st.floats(width=32))}


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(data=st.data())
def test_value_codecs_match_construct(data):
    data_type = data.draw(st.sampled_from(sorted(FIXED)))
    fmt, values = FIXED[data_type]
    value = data.draw(values)
    assert type_size(data_type) == fmt.sizeof()
    assert encode_value(data_type, value) == fmt.build(value)
    raw = data.draw(st.binary(min_size=fmt.sizeof(), max_size=fmt.sizeof()))
    if data_type is DataType.BOOLEAN and raw[0] > 1:
        with pytest.raises(FrameError):
            decode_value(data_type, raw)
        return
    decoded, expected = decode_value(data_type, raw), fmt.parse(raw)
    if data_type is DataType.BOOLEAN:
        expected = bool(expected)
    assert decoded == expected or (decoded != decoded and expected != expected)   # NaN


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(index=st.integers(1, 0xFFFF), sub=st.integers(0, 0xFE), data=st.binary(min_size=1, max_size=4))
def test_server_expedited_upload_response_matches_sdo_initiate(index, sub, data):
    od = ObjectDictionary()
    entry = OdEntry(index, sub, "value", DataType.DOMAIN, Access.RO, data)
    if sub:
        od.add_record(index, "record", [entry])
    else:
        od.add(entry)
    response = sdo.SdoServer(od, 1).handle(sdo.build_initiate_upload_request(index, sub))
    assert response == f.build(f.SDO_INITIATE, dict(
        command=dict(cs=f.ServerCommand.INITIATE_UPLOAD, n=4 - len(data), e=True, s=True),
        index=index, subindex=sub, data=data.ljust(4, b"\x00")))


# --- block upload, the client's frames ---------------------------------------------------
@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(index=u16, sub=u8, blksize=u8, crc=st.booleans(), pst=u8)
def test_build_block_upload_initiate_matches_its_format(index, sub, blksize, crc, pst):
    same(lambda: sdo.build_block_upload_initiate(index, sub, blksize, crc=crc, pst=pst),
         lambda: f.build(f.SDO_BLOCK_UPLOAD_INITIATE, dict(
             command=dict(cc=crc), index=index, subindex=sub, blksize=blksize, pst=pst)))


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(subcommand=st.integers(-1, 4), ackseq=u8, blksize=u8)
def test_build_block_upload_command_matches_its_format(subcommand, ackseq, blksize):
    same(lambda: sdo.build_block_upload_command(subcommand, ackseq, blksize),
         lambda: f.build(f.SDO_BLOCK_UPLOAD_COMMAND, dict(
             command=dict(subcommand=subcommand), ackseq=ackseq, blksize=blksize)))


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(frame=st.one_of(frames, st.binary(min_size=7, max_size=7).flatmap(
    lambda b: st.integers(0xC0, 0xDF).map(lambda c: bytes([c]) + b))))
def test_parse_block_upload_initiate_response_matches_its_format(frame):
    def spec():
        p = f.parse(f.SDO_BLOCK_UPLOAD_INITIATE_RESPONSE, frame)
        return p.command.sc, p.command.s, p.index, p.subindex, p.size
    same(lambda: sdo.parse_block_upload_initiate_response(frame), spec)


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(frame=st.one_of(frames, st.binary(min_size=7, max_size=7).flatmap(
    lambda b: st.integers(0xC0, 0xDF).map(lambda c: bytes([c]) + b))))
def test_parse_block_upload_end_matches_its_format(frame):
    def spec():
        p = f.parse(f.SDO_BLOCK_UPLOAD_END, frame)
        return p.command.n, p.crc
    same(lambda: sdo.parse_block_upload_end(frame), spec)


# --- the dictionary's per-entry read and write paths (precomputed when an entry is added) ----
INTEGER_FIXED = {dt: FIXED[dt] for dt in FIXED if dt not in (DataType.BOOLEAN, DataType.REAL32)}


def _abort_code(fn):
    """fn()'s SDO abort code, or None when it returns."""
    from protocol.errors import SdoAbortError
    try:
        fn()
    except SdoAbortError as exc:
        return exc.code
    return None


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(data=st.data())
def test_integer_read_and_write_paths_match_construct_and_the_range_rules(data):
    """read_raw/write_raw of an integer entry with random min/max/allowed values: the bytes
    are construct's, and a write is stored or refused exactly as CiA 301 says (wrong length
    0x06070012/13, above max 0x06090031, below min 0x06090032, not allowed 0x06090030), each
    abort computed here from the rule, not from the dictionary's own checks."""
    from protocol.errors import SdoAbortCode
    data_type = data.draw(st.sampled_from(sorted(INTEGER_FIXED)))
    fmt, values = INTEGER_FIXED[data_type]
    lo = data.draw(st.none() | values)
    hi = data.draw(st.none() | values)
    if lo is not None and hi is not None and lo > hi:
        lo, hi = hi, lo
    allowed = tuple(data.draw(st.lists(values, max_size=3)))
    default = data.draw(values.filter(lambda v: (lo is None or v >= lo) and (hi is None or v <= hi)
                                      and (not allowed or v in allowed))
                        if not allowed else st.sampled_from(allowed).filter(
                            lambda v: (lo is None or v >= lo) and (hi is None or v <= hi)))
    od = ObjectDictionary()
    od.add(OdEntry(0x2000, 0, "v", data_type, Access.RW, default, lo, hi, allowed=allowed))
    assert od.read_raw(0x2000, 0) == fmt.build(default)

    raw = data.draw(st.binary(min_size=fmt.sizeof() - 1, max_size=fmt.sizeof() + 1))
    if len(raw) != fmt.sizeof():
        expected = (SdoAbortCode.LENGTH_TOO_HIGH if len(raw) > fmt.sizeof()
                    else SdoAbortCode.LENGTH_TOO_LOW)
    else:
        value = fmt.parse(raw)
        expected = (SdoAbortCode.VALUE_TOO_HIGH if hi is not None and value > hi else
                    SdoAbortCode.VALUE_TOO_LOW if lo is not None and value < lo else
                    SdoAbortCode.VALUE_RANGE if allowed and value not in allowed else None)
    assert _abort_code(lambda: od.write_raw(0x2000, 0, raw)) == expected
    stored = default if expected is not None else fmt.parse(raw)
    assert od.get(0x2000) == stored
    assert od.read_raw(0x2000, 0) == fmt.build(stored)


@settings(deadline=None)   # the machine's load is no failure of the agreement
@given(data=st.data())
def test_integer_read_path_takes_the_checked_encoder_for_other_values(data):
    """A live value that is not a plain in-range int (bool, out of range, a float, numpy)
    is encoded or refused as encode_value does (0x06090030 for a value the type cannot hold)."""
    import numpy as np
    from protocol.errors import SdoAbortCode
    data_type = data.draw(st.sampled_from(sorted(INTEGER_FIXED)))
    fmt, values = INTEGER_FIXED[data_type]
    value = data.draw(st.one_of(st.booleans(), st.integers(-(2**33), 2**33), st.floats(),
                                values.map(np.int64)))
    od = ObjectDictionary()
    od.add(OdEntry(0x2000, 0, "v", data_type, Access.RO, 0))
    od.on_read(0x2000, lambda: value)
    try:
        expected = encode_value(data_type, value)
    except FrameError:
        assert _abort_code(lambda: od.read_raw(0x2000, 0)) == SdoAbortCode.VALUE_RANGE
        return
    assert od.read_raw(0x2000, 0) == expected


def test_access_paths_refuse_as_before():
    """Write-only read, read-only write, missing object and sub-index: the same aborts."""
    from protocol.errors import SdoAbortCode
    od = ObjectDictionary()
    od.add(OdEntry(0x2000, 0, "wo", DataType.UNSIGNED16, Access.WO, 0))
    od.add(OdEntry(0x2001, 0, "ro", DataType.UNSIGNED16, Access.RO, 0))
    od.add(OdEntry(0x2002, 0, "const", DataType.UNSIGNED16, Access.CONST, 0))
    assert _abort_code(lambda: od.read_raw(0x2000, 0)) == SdoAbortCode.READ_WRITE_ONLY
    for index in (0x2001, 0x2002):
        assert _abort_code(lambda: od.write_raw(index, 0, b"\x01\x00")) == SdoAbortCode.WRITE_READ_ONLY
        assert _abort_code(lambda: od.check_writable(index, 0)) == SdoAbortCode.WRITE_READ_ONLY
    for fn in (od.read_raw, lambda i, s: od.write_raw(i, s, b"\x01\x00"), od.check_writable):
        assert _abort_code(lambda: fn(0x3000, 0)) == SdoAbortCode.NO_OBJECT
        assert _abort_code(lambda: fn(0x2000, 1)) == SdoAbortCode.NO_SUBINDEX
    od.write_raw(0x2000, 0, b"\x34\x12")
    assert od.get(0x2000) == 0x1234
