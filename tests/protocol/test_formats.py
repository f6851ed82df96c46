"""Every construct format: hypothesis round trips (parse, build, size) and random bytes into
every parser raise only FrameError."""

import construct as cs
import pytest
from hypothesis import given, strategies as st

from protocol import formats as f
from protocol.emcy import parse_emcy
from protocol.errors import FrameError
from protocol.nmt import parse_heartbeat, parse_nmt
from protocol.sync import parse_sync

bit = st.integers(0, 1)
u8, u16, u32 = st.integers(0, 0xFF), st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF)

VALUES = {
    "SDO_INITIATE": st.fixed_dictionaries(dict(
        command=st.fixed_dictionaries(dict(cs=st.integers(0, 7), n=st.integers(0, 3),
                                           e=st.booleans(), s=st.booleans())),
        index=u16, subindex=u8, data=st.binary(min_size=4, max_size=4))),
    "SDO_ADDRESSED": st.fixed_dictionaries(dict(
        command=st.fixed_dictionaries(dict(cs=st.integers(0, 7))), index=u16, subindex=u8)),
    "SDO_SEGMENT": st.fixed_dictionaries(dict(
        command=st.fixed_dictionaries(dict(cs=st.integers(0, 7), t=bit, n=st.integers(0, 7),
                                           c=st.booleans())),
        data=st.binary(min_size=7, max_size=7))),
    "SDO_TOGGLE": st.fixed_dictionaries(dict(
        command=st.fixed_dictionaries(dict(cs=st.integers(0, 7), t=bit)))),
    "SDO_ABORT": st.fixed_dictionaries(dict(command=st.just({}), index=u16, subindex=u8, code=u32)),
    "SDO_BLOCK_UPLOAD_INITIATE": st.fixed_dictionaries(dict(
        command=st.fixed_dictionaries(dict(cc=st.booleans())), index=u16, subindex=u8,
        blksize=u8, pst=u8)),
    "SDO_BLOCK_UPLOAD_COMMAND": st.fixed_dictionaries(dict(
        command=st.fixed_dictionaries(dict(subcommand=st.integers(0, 3))), ackseq=u8, blksize=u8)),
    "SDO_BLOCK_UPLOAD_INITIATE_RESPONSE": st.fixed_dictionaries(dict(
        command=st.fixed_dictionaries(dict(sc=st.booleans(), s=st.booleans())), index=u16,
        subindex=u8, size=u32)),
    "SDO_BLOCK_SEGMENT": st.fixed_dictionaries(dict(
        header=st.fixed_dictionaries(dict(c=st.booleans(), seqno=st.integers(0, 127))),
        data=st.binary(min_size=7, max_size=7))),
    "SDO_BLOCK_UPLOAD_END": st.fixed_dictionaries(dict(
        command=st.fixed_dictionaries(dict(n=st.integers(0, 7))), crc=u16)),
    "SDO_BLOCK_DOWNLOAD_INITIATE": st.fixed_dictionaries(dict(
        command=st.fixed_dictionaries(dict(cc=st.booleans(), s=st.booleans())), index=u16,
        subindex=u8, size=u32)),
    "SDO_BLOCK_DOWNLOAD_END": st.fixed_dictionaries(dict(
        command=st.fixed_dictionaries(dict(n=st.integers(0, 7))), crc=u16)),
    "SDO_BLOCK_DOWNLOAD_RESPONSE": st.fixed_dictionaries(dict(
        command=st.fixed_dictionaries(dict(sc=st.booleans(), subcommand=st.integers(0, 3))),
        index=u16, subindex=u8, blksize=u8)),
    "SDO_BLOCK_DOWNLOAD_ACK": st.fixed_dictionaries(dict(
        command=st.fixed_dictionaries(dict(subcommand=st.integers(0, 3))), ackseq=u8, blksize=u8)),
    "NMT_COMMAND": st.fixed_dictionaries(dict(command=u8, node=u8)),
    "HEARTBEAT": st.fixed_dictionaries(dict(toggle=bit, state=st.integers(0, 127))),
    "SYNC_COUNTER": st.fixed_dictionaries(dict(counter=u8)),
    "EMCY": st.fixed_dictionaries(dict(code=u16, register=u8, manufacturer=st.binary(min_size=5, max_size=5))),
    "PDO_MAPPING_ENTRY": st.fixed_dictionaries(dict(bits=u8, subindex=u8, index=u16)),
}
SIZES = {"SDO_INITIATE": 8, "SDO_ADDRESSED": 8, "SDO_SEGMENT": 8, "SDO_TOGGLE": 8, "SDO_ABORT": 8,
         "SDO_BLOCK_UPLOAD_INITIATE": 8, "SDO_BLOCK_UPLOAD_COMMAND": 8,
         "SDO_BLOCK_UPLOAD_INITIATE_RESPONSE": 8, "SDO_BLOCK_SEGMENT": 8, "SDO_BLOCK_UPLOAD_END": 8,
         "SDO_BLOCK_DOWNLOAD_INITIATE": 8, "SDO_BLOCK_DOWNLOAD_END": 8,
         "SDO_BLOCK_DOWNLOAD_RESPONSE": 8, "SDO_BLOCK_DOWNLOAD_ACK": 8,
         "NMT_COMMAND": 2, "HEARTBEAT": 1, "SYNC_COUNTER": 1, "EMCY": 8, "PDO_MAPPING_ENTRY": 4}


def test_every_format_constant_has_a_round_trip_strategy():
    declared = {name for name, v in vars(f).items() if isinstance(v, cs.Construct) and name.isupper()
                and name not in ("SDO_COMMAND_SPECIFIER", "SDO_INITIATE_COMMAND", "SDO_ADDRESSED_COMMAND",
                                 "SDO_SEGMENT_COMMAND", "SDO_TOGGLE_COMMAND")}
    assert declared == set(VALUES)


def strip(container):
    if isinstance(container, dict):
        return {k: strip(v) for k, v in container.items() if not k.startswith("_")}
    return container


@pytest.mark.parametrize("name", sorted(VALUES))
@given(data=st.data())
def test_format_round_trip_parse_build_size(name, data):
    fmt = getattr(f, name)
    value = data.draw(VALUES[name])
    raw = f.build(fmt, value)
    assert len(raw) == fmt.sizeof() == SIZES[name]
    parsed = strip(f.parse(fmt, raw))
    consts = {"SDO_ABORT": {"cs": 4}, "SDO_BLOCK_UPLOAD_INITIATE": {"cs": 5, "subcommand": 0},
              "SDO_BLOCK_UPLOAD_COMMAND": {"cs": 5}, "SDO_BLOCK_UPLOAD_INITIATE_RESPONSE": {"cs": 6, "ss": 0},
              "SDO_BLOCK_UPLOAD_END": {"cs": 6, "ss": 1},
              "SDO_BLOCK_DOWNLOAD_INITIATE": {"cs": 6, "subcommand": 0},
              "SDO_BLOCK_DOWNLOAD_END": {"cs": 6, "subcommand": 1},
              "SDO_BLOCK_DOWNLOAD_RESPONSE": {"cs": 5}, "SDO_BLOCK_DOWNLOAD_ACK": {"cs": 5}}
    if name in consts:   # cs.Const fields come back from parse
        value = dict(value, command=dict(value["command"], **consts[name]))
    assert parsed == value
    assert f.build(fmt, parsed) == raw


@pytest.mark.parametrize("name", sorted(VALUES))
@given(raw=st.binary(max_size=10))
def test_random_bytes_into_format_parse_raise_only_frame_error(name, raw):
    try:
        f.parse(getattr(f, name), raw)
    except FrameError:
        pass


def test_sdo_command_byte_bit_order_is_msb_first():
    # 0x2B = 001 0 10 1 1: initiate download, n=2, expedited, size indicated
    parsed = f.parse(f.SDO_INITIATE, bytes.fromhex("2b17100001000000"))
    assert (parsed.command.cs, parsed.command.n, parsed.command.e, parsed.command.s) == (1, 2, True, True)
    assert (parsed.index, parsed.subindex) == (0x1017, 0)


def test_abort_const_rejects_other_command():
    with pytest.raises(FrameError):
        f.parse(f.SDO_ABORT, bytes.fromhex("4000100000000000"))


@pytest.mark.parametrize("parser", [parse_nmt, parse_heartbeat, parse_sync, parse_emcy])
@given(raw=st.binary(max_size=10))
def test_random_bytes_into_service_parsers_raise_only_frame_error(parser, raw):
    try:
        parser(raw)
    except FrameError:
        pass
