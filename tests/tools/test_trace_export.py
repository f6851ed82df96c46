"""Trace decoding and `servotune export`: the log recovered from recorded SDO uploads.

A real SDO server (protocol.SdoServer) serves a LogBuffer through a DOMAIN on one virtual bus;
a real SDO client uploads it in chunks on another bus of the same channel, and python-can's own
logger records every frame (candump .log and .blf). The records the export recovers from the
trace must be exactly the ones appended to the buffer (known values, not read back from code).
"""

from __future__ import annotations

import threading
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from drive_emulator.log import LogBuffer
from protocol.canbus import CanPort
from protocol.od import Access, DataType, ObjectDictionary, OdEntry
from protocol.sdo import SdoClient, SdoServer
from tools.cli import main
from tools.logs.table import COLUMNS, read_csv
from tools.logs.trace import TraceError, log_from_trace

NODE = 5
N_RECORDS = 230


def _values(i: int) -> tuple:
    # Values exactly representable in float32, so the expected table is exact.
    return (i * 100, 400.0 + i * 0.25, 399.5 - i * 0.125, i * 40.0, i * 40.0 - 0.5,
            (i % 7) - 3.0, (i % 5) * 0.5, 0.5, 0x0237, i // 100)


def _expected_columns() -> dict[str, np.ndarray]:
    rows = [_values(i) for i in range(N_RECORDS)]
    return {
        "seq": np.arange(N_RECORDS),
        "t_s": np.array([r[0] for r in rows]) / 1000.0,
        "cmd_vel_mm_s": np.array([r[1] for r in rows]),
        "act_vel_mm_s": np.array([r[2] for r in rows]),
        "cmd_pos_mm": np.array([r[3] for r in rows]),
        "act_pos_mm": np.array([r[4] for r in rows]),
        "cmd_trq_pct": np.array([r[5] for r in rows]),
        "act_trq_pct": np.array([r[6] for r in rows]),
        "following_error_mm": np.array([r[7] for r in rows]),
    }


class _LogServer:
    """An SDO server for 0x2F10 (read seq + DOMAIN of records) on its own bus and thread."""

    def __init__(self, channel: str) -> None:
        self.log = LogBuffer(1000)
        for i in range(N_RECORDS):
            self.log.append(*_values(i))
        od = ObjectDictionary()
        od.add_record(0x2F10, "log", [
            OdEntry(0x2F10, 1, "read seq", DataType.UNSIGNED32, Access.RW, 0),
            OdEntry(0x2F10, 2, "records", DataType.DOMAIN, Access.RO, b""),
        ])
        od.on_read((0x2F10, 2), lambda: self.log.read_bytes(od.get((0x2F10, 1)), 60))
        self.server = SdoServer(od, NODE)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.02)
            if msg is None or msg.arbitration_id != 0x600 + NODE:
                continue
            for resp in self.server.handle_all(bytes(msg.data)):
                self.bus.send(can.Message(arbitration_id=0x580 + NODE, data=resp,
                                          is_extended_id=False))

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()


def _record_session(tmp_path: Path, suffix: str, block: bool = False) -> Path:
    channel = f"trace-{uuid.uuid4().hex}"
    server = _LogServer(channel)
    trace_path = tmp_path / f"trace{suffix}"
    logger = can.Logger(str(trace_path))
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    port = CanPort(bus)
    port.subscribe(None, lambda cid, data, ts: logger.on_message_received(
        can.Message(arbitration_id=cid, data=data, is_extended_id=False, timestamp=ts)))
    client = SdoClient(port, NODE, timeout=1.0)
    try:
        seq = 0
        while seq < N_RECORDS:
            client.write(0x2F10, 1, seq, DataType.UNSIGNED32)
            data = client.upload_block(0x2F10, 2, blksize=16) if block else client.upload(0x2F10, 2)
            assert len(data) % 40 == 0 and data
            seq += len(data) // 40
    finally:
        port.close()
        bus.shutdown()
        logger.stop()
        server.close()
    return trace_path


@pytest.fixture(params=[(".log", False), (".blf", False), (".log", True)],
                ids=["candump-segmented", "blf-segmented", "candump-block"])
def trace_file(request, tmp_path) -> Path:
    suffix, block = request.param
    return _record_session(tmp_path, suffix, block)


def test_log_from_trace_recovers_every_record_exactly(trace_file):
    recs = log_from_trace(trace_file, NODE)
    assert list(recs["seq"]) == list(range(N_RECORDS))
    exp = _expected_columns()
    assert np.array_equal(recs["cmd_vel"].astype(float), exp["cmd_vel_mm_s"])
    assert np.array_equal(recs["act_pos"].astype(float), exp["act_pos_mm"])


def test_export_of_trace_to_csv_gives_the_buffer_contents(trace_file, tmp_path):
    out = tmp_path / "out.csv"
    assert main(["export", str(trace_file), "-o", str(out)]) == 0
    cols = read_csv(out)
    exp = _expected_columns()
    for name in COLUMNS:
        assert np.allclose(cols[name], exp[name], rtol=0, atol=1e-9), name


def test_export_of_garbage_line_names_file_and_line_and_writes_nothing(tmp_path, capsys):
    good = _record_session(tmp_path, ".log")
    lines = good.read_text().splitlines()
    lines.insert(7, "(12.5) vcan0 this-is-not-a-frame")
    bad = tmp_path / "bad.log"
    bad.write_text("\n".join(lines) + "\n")
    out = tmp_path / "bad.csv"
    assert main(["export", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:8:" in err
    assert not out.exists()
    assert not list(tmp_path.glob(".bad.csv.*"))


def test_export_of_truncated_candump_names_the_cut_line(tmp_path, capsys):
    good = _record_session(tmp_path, ".log")
    text = good.read_text()
    cut = tmp_path / "cut.log"
    cut.write_text(text[: len(text) // 2].rsplit("#", 1)[0])  # ends inside a frame
    out = tmp_path / "cut.csv"
    assert main(["export", str(cut), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    n_lines = cut.read_text().count("\n") + 1
    assert f"{cut}:{n_lines}:" in err
    assert not out.exists()


def test_truncated_blf_is_refused_with_a_clear_error(tmp_path):
    good = _record_session(tmp_path, ".blf")
    data = good.read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(TraceError, match="truncated"):
        log_from_trace(cut)


def test_garbage_file_with_blf_suffix_is_refused(tmp_path):
    junk = tmp_path / "junk.blf"
    junk.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(TraceError, match="junk.blf"):
        log_from_trace(junk)


def test_trace_without_log_uploads_says_what_to_record(tmp_path):
    path = tmp_path / "empty.log"
    path.write_text("(0.000000) vcan0 080#\n(0.010000) vcan0 705#05\n")
    with pytest.raises(TraceError, match="no upload of the drive log"):
        log_from_trace(path)


def test_parquet_without_pyarrow_gives_a_clear_error_or_a_file(tmp_path, capsys):
    good = _record_session(tmp_path, ".log")
    out = tmp_path / "out.parquet"
    code = main(["export", str(good), "-o", str(out)])
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        assert code == 2
        assert "pyarrow" in capsys.readouterr().err
        assert not out.exists()
    else:
        assert code == 0 and out.stat().st_size > 0
