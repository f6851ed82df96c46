"""COB-IDs of the predefined connection set (CiA 301 table 73), worked out from the bases."""

import pytest

from protocol.cobid import (check_node_id, emcy_cobid, heartbeat_cobid, nmt_cobid, rpdo_cobid,
                            sdo_rx_cobid, sdo_tx_cobid, sync_cobid, tpdo_cobid)
from protocol.errors import NodeIdError, ProtocolError


def test_cobids_for_node_5_match_predefined_connection_set():
    assert nmt_cobid() == 0x000
    assert sync_cobid() == 0x080
    assert emcy_cobid(5) == 0x085
    assert [tpdo_cobid(n, 5) for n in (1, 2, 3, 4)] == [0x185, 0x285, 0x385, 0x485]
    assert [rpdo_cobid(n, 5) for n in (1, 2, 3, 4)] == [0x205, 0x305, 0x405, 0x505]
    assert sdo_tx_cobid(5) == 0x585
    assert sdo_rx_cobid(5) == 0x605
    assert heartbeat_cobid(5) == 0x705


def test_cobids_for_node_127_stay_11_bit():
    assert heartbeat_cobid(127) == 0x77F
    assert sdo_rx_cobid(127) == 0x67F


@pytest.mark.parametrize("bad", [0, 128, -1, 255, 1.0, "5", True, None])
def test_node_id_outside_1_127_raises_node_id_error(bad):
    with pytest.raises(NodeIdError):
        check_node_id(bad)
    with pytest.raises(NodeIdError):
        sdo_rx_cobid(bad)


def test_node_id_error_is_protocol_and_value_error():
    assert issubclass(NodeIdError, ProtocolError)
    assert issubclass(NodeIdError, ValueError)


@pytest.mark.parametrize("n", [0, 5])
def test_pdo_number_outside_1_4_raises(n):
    with pytest.raises(NodeIdError):
        tpdo_cobid(n, 1)
    with pytest.raises(NodeIdError):
        rpdo_cobid(n, 1)
