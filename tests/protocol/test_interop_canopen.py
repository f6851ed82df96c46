"""Interop with the independent `canopen` library on one python-can virtual channel, each peer
with its own can.Bus: (a) a canopen RemoteNode built from our EDS against our SDO server,
(b) our SDO client against a canopen LocalNode, (c) canopen.import_od() of our EDS."""

import uuid

import can
import canopen
import pytest
from canopen.objectdictionary import datatypes as cdt
from canopen.sdo.exceptions import SdoAbortedError

from protocol.canbus import CanPort
from protocol.cia402 import add_cia402_objects
from protocol.eds import write_eds
from protocol.errors import SdoAbortError
from protocol.od import Access, DataType
from protocol.pdo import add_pdo_objects
from protocol.sdo import SdoClient, SdoServer

from .helpers import sample_od

NODE = 5
# canopen's own type codes, looked up by name: the second opinion on our DataType numbers
CANOPEN_TYPES = {
    DataType.BOOLEAN: cdt.BOOLEAN, DataType.INTEGER8: cdt.INTEGER8, DataType.INTEGER16: cdt.INTEGER16,
    DataType.INTEGER32: cdt.INTEGER32, DataType.UNSIGNED8: cdt.UNSIGNED8,
    DataType.UNSIGNED16: cdt.UNSIGNED16, DataType.UNSIGNED32: cdt.UNSIGNED32,
    DataType.REAL32: cdt.REAL32, DataType.VISIBLE_STRING: cdt.VISIBLE_STRING, DataType.DOMAIN: cdt.DOMAIN,
}


def full_od():
    od = sample_od()
    add_cia402_objects(od)
    add_pdo_objects(od, NODE)
    return od


# module-scoped peers: a canopen Network takes about 1 s to stop its notifier
@pytest.fixture(scope="module")
def channel():
    return f"interop-{uuid.uuid4().hex}"


@pytest.fixture(scope="module")
def eds_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("eds") / "device.eds"
    write_eds(path, full_od(), node_id=NODE)
    return path


@pytest.fixture(scope="module")
def our_device(channel):
    """Our SDO server on its own bus, answering 0x605 on 0x585 (handle_all: block upload too)."""
    od = full_od()
    server = SdoServer(od, NODE)
    port = CanPort(can.Bus(interface="virtual", channel=channel), owns_bus=True)

    def serve(cid, data, t):
        for response in server.handle_all(data):
            port.send(server.tx_cobid, response)

    port.subscribe(server.rx_cobid, serve)
    yield od
    port.close()


@pytest.fixture(scope="module")
def canopen_master(channel, eds_path, our_device):
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    node = canopen.RemoteNode(NODE, str(eds_path))
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = 2.0
    yield node
    network.disconnect()


# --- (a) canopen RemoteNode -> our SDO server ------------------------------------------
def test_canopen_remote_node_expedited_read_and_write(canopen_master, our_device):
    our_device.set((0x1017, 0), 250)
    assert canopen_master.sdo[0x1017].raw == 250
    canopen_master.sdo[0x1017].raw = 1000
    assert our_device.get((0x1017, 0)) == 1000
    canopen_master.sdo[0x2010][2].raw = -123456
    assert our_device.get((0x2010, 2)) == -123456
    assert canopen_master.sdo[0x2002].raw == pytest.approx(1.5)


def test_canopen_remote_node_segmented_300_bytes_both_ways(canopen_master, our_device):
    blob = bytes((i * 37 + 11) & 0xFF for i in range(300))
    canopen_master.sdo.download(0x2000, 0, blob)
    assert our_device.get((0x2000, 0)) == blob
    our_device.set((0x2000, 0), blob[::-1])
    assert canopen_master.sdo.upload(0x2000, 0) == blob[::-1]
    assert canopen_master.sdo[0x1008].raw == "servotune emu"


def test_canopen_remote_node_block_upload_300_bytes_with_crc(canopen_master, our_device):
    blob = bytes((i * 53 + 1) & 0xFF for i in range(300))
    our_device.set((0x2000, 0), blob)
    with canopen_master.sdo.open(0x2000, 0, "rb", block_transfer=True) as stream:
        assert stream.read() == blob


def test_canopen_remote_node_block_download_300_bytes_with_crc(canopen_master, our_device):
    blob = bytes((i * 29 + 3) & 0xFF for i in range(300))
    with canopen_master.sdo.open(0x2000, 0, "wb", block_transfer=True, size=len(blob)) as stream:
        stream.write(blob)
    assert our_device.get((0x2000, 0)) == blob


@pytest.mark.parametrize("action,code", [
    (lambda n: setattr(n.sdo[0x1000], "raw", 1), 0x06010002),
    (lambda n: n.sdo.upload(0x3000, 0), 0x06020000),
    (lambda n: n.sdo.upload(0x2010, 9), 0x06090011),
    (lambda n: n.sdo.upload(0x2001, 0), 0x06010001),
    (lambda n: n.sdo.download(0x2004, 0, (1001).to_bytes(2, "little")), 0x06090031),
    (lambda n: n.sdo.download(0x2004, 0, b"\x01\x00\x00\x00"), 0x06070012),
    (lambda n: n.sdo.download(0x1A01, 1, (0x60650020).to_bytes(4, "little")), 0x06040041),
], ids=["write-ro", "no-object", "no-subindex", "read-wo", "too-high", "too-long", "not-mappable"])
def test_canopen_remote_node_receives_our_abort_codes(canopen_master, action, code):
    with pytest.raises(SdoAbortedError) as info:
        action(canopen_master)
    assert info.value.code == code


def test_canopen_remote_node_pdo_save_uses_standard_sequence(canopen_master, our_device):
    canopen_master.tpdo.read()
    tpdo = canopen_master.tpdo[1]
    tpdo.clear()
    tpdo.add_variable(0x6041)
    tpdo.add_variable(0x6064)
    tpdo.trans_type = 1
    tpdo.enabled = True
    tpdo.save()
    assert our_device.get((0x1A00, 0)) == 2
    assert our_device.get((0x1A00, 1)) == 0x60410010
    assert our_device.get((0x1A00, 2)) == 0x60640020
    assert our_device.get((0x1800, 1)) & 0x800007FF == 0x185
    assert our_device.get((0x1800, 2)) == 1


# --- (b) our SDO client -> canopen LocalNode ---------------------------------------------
@pytest.fixture(scope="module")
def local_node(channel, eds_path):
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    node = canopen.LocalNode(9, str(eds_path))
    network.add_node(node)
    yield node
    network.disconnect()


@pytest.fixture(scope="module")
def our_client(channel, local_node):
    port = CanPort(can.Bus(interface="virtual", channel=channel), owns_bus=True)
    yield SdoClient(port, 9, timeout=2.0)
    port.close()


def test_our_client_reads_and_writes_canopen_local_node_expedited(our_client, local_node):
    assert our_client.read(0x1000, 0, DataType.UNSIGNED32) == 0x00020192
    our_client.write(0x1017, 0, 500, DataType.UNSIGNED16)
    assert local_node.sdo[0x1017].raw == 500
    local_node.sdo[0x2004].raw = -77
    assert our_client.read(0x2004, 0, DataType.INTEGER16) == -77


def test_our_client_segmented_300_bytes_with_canopen_local_node(our_client, local_node):
    blob = bytes((i * 13 + 5) & 0xFF for i in range(300))
    our_client.download(0x2000, 0, blob)
    assert local_node.sdo[0x2000].raw == blob
    assert our_client.upload(0x2000, 0) == blob
    assert our_client.upload(0x1008, 0) == b"servotune emu"


def test_our_block_upload_follows_canopen_local_node_protocol_switch(our_client, local_node):
    # canopen's server answers a block upload with a normal upload (CiA 301 allows the switch)
    blob = bytes(range(100, 250))
    local_node.sdo[0x2000].raw = blob
    assert our_client.upload_block(0x2000, 0) == blob


def test_our_block_download_gets_canopen_local_node_refusal_05040001(our_client):
    # canopen's device side does not implement block download and says so with an abort
    with pytest.raises(SdoAbortError) as info:
        our_client.download_block(0x2000, 0, bytes(50))
    assert info.value.code == 0x05040001


def test_our_client_gets_canopen_local_node_abort_as_sdo_abort_error(our_client):
    with pytest.raises(SdoAbortError) as info:
        our_client.write(0x1000, 0, 1, DataType.UNSIGNED32)
    assert info.value.code == 0x06010002
    with pytest.raises(SdoAbortError) as info:
        our_client.upload(0x3000, 0)
    assert info.value.code == 0x06020000


# --- (c) canopen.import_od of our EDS ----------------------------------------------------
def test_canopen_import_od_keeps_every_object_type_access_and_limit(eds_path):
    ours = full_od()
    theirs = canopen.import_od(str(eds_path), NODE)
    assert sorted(o.index for o in ours.objects()) == sorted(theirs.indices if hasattr(theirs, "indices")
                                                               else theirs.keys())
    for e in ours:
        obj = theirs[e.index]
        var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[e.subindex]
        where = f"0x{e.index:04X}:{e.subindex:02X}"
        assert var.name == e.name, where
        assert var.data_type == CANOPEN_TYPES[e.data_type], where
        assert var.access_type == e.access.value, where
        assert var.pdo_mappable == e.pdo_mappable, where
        assert var.default == e.default, where
        if e.data_type is not DataType.REAL32:   # canopen parses limits as integers only
            assert (var.min, var.max) == (e.min, e.max), where
        assert (var.unit or "") == e.unit, where
        assert var.factor == e.scale, where
    assert "DefaultValue=$NODEID+0x" in eds_path.read_text()   # resolved to ours above
    assert theirs[0x2010].name == "Limits"
    readable = {e.access for e in ours}
    assert readable == {Access.RO, Access.RW, Access.WO, Access.CONST}
