"""The tuning session over SocketCAN on a real kernel: every peer its own process, as users run them.

One emulated drive (``servotune emulate ... --node-id 3 --timing realtime``) serves the whole
module, because every ``servotune`` start costs many seconds in the VM's guest (docs/vcan.md);
the tests run in file order against it and the last one kills it with SIGKILL:

1. ``servotune tune`` in a second process runs a short session to its end and writes its folder,
2. ``candump -L vcan0`` recorded that session, and ``servotune export`` of the recording gives
   the session's own ``log.csv`` record for record (plus, at the end only, the few records the
   session's last upload carried beyond the newest seq it had asked for; see the test),
3. a hand-written ``cansend`` SDO upload of 0x1018:01 is answered with the bytes written out
   below by hand,
4. ``cangen`` floods the bus: the drive keeps running, its log has no gap, an SDO read works,
5. SIGKILL of the drive during a session: ``servotune tune`` fails naming the lost node.

Every wait is bounded and waits for something observable (a line of output, a file, a frame).
Expected bytes are written out by hand from CiA 301 and drive_emulator/dictionary.py's values.
"""

from __future__ import annotations

import csv
import json
import signal
import time
from pathlib import Path

import can
import pytest

from tests.vcan.conftest import (CHANNEL, SERVOTUNE_START_S, WAIT_S, Candump, Peer, Peers,
                                 run_tool, servotune_argv, wait_until)

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(900)]

NODE = 3
SDO_RX = 0x603          # CiA 301: SDO client -> server, 0x600 + node
SDO_TX = 0x583          # SDO server -> client, 0x580 + node
HEARTBEAT = 0x703       # 0x700 + node
LOG_PERIOD_S = 0.1      # 0x2F10:06 default, 100 ms
SESSION_ARGS = ("--method", "paper", "--window", "50", "--poll", "2")
# A session of two 50-sample windows plus its validation is a few hundred records of 100 ms,
# tens of seconds of drive time (measured in the guest: emulate start, tune start and session
# together 100 s).
# The bound leaves a failing session room to fail here, with its output, before the VM's.
SESSION_S = 240.0
LOG_COLUMNS = ("seq", "t_s", "cmd_vel_mm_s", "act_vel_mm_s", "cmd_pos_mm", "act_pos_mm",
               "cmd_trq_pct", "act_trq_pct", "following_error_mm")


def _bus_args() -> list[str]:
    return ["--interface", "socketcan", "--channel", CHANNEL, "--node-id", str(NODE)]


def _read_csv(path: Path) -> list[tuple]:
    """(seq, values...) per row, parsed with the csv module, not with the project's reader."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == LOG_COLUMNS, rows[0]
    return [(int(r[0]), *(float(v) for v in r[1:])) for r in rows[1:]]


def _assert_no_gap(rows: list[tuple]) -> None:
    seqs = [r[0] for r in rows]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "seq is not consecutive"
    steps = {round(b[1] - a[1], 6) for a, b in zip(rows, rows[1:])}
    assert steps == {LOG_PERIOD_S}, f"record times advance by {sorted(steps)} s"


def _sdo_expedited(bus: can.BusABC, request_hex: str, timeout_s: float = WAIT_S) -> bytes:
    """Send one hand-written SDO request to node 3 and return the data of the answer to it
    (the first 0x583 frame with the same index and subindex), bounded by timeout_s."""
    request = bytes.fromhex(request_hex)
    bus.send(can.Message(arbitration_id=SDO_RX, data=request, is_extended_id=False))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = bus.recv(timeout=1.0)
        if (m is not None and m.arbitration_id == SDO_TX and not m.is_extended_id
                and bytes(m.data[1:4]) == request[1:4]):
            return bytes(m.data)
    pytest.fail(f"no SDO answer from node {NODE} to {SDO_RX:03X}#{request_hex} within "
                f"{timeout_s:.0f} s", pytrace=False)


def _u32(data: bytes) -> int:
    return int.from_bytes(data[4:8], "little")


# ---- the drive and the session, shared by the module ------------------------------------
@pytest.fixture(scope="module")
def module_peers(tmp_path_factory):
    group = Peers(tmp_path_factory.mktemp("peers"))
    try:
        yield group
    finally:
        group.stop_all()


@pytest.fixture(scope="module")
def drive(module_peers: Peers) -> Peer:
    """``servotune emulate`` of node 3 in real time, up once its start-up line is printed."""
    peer = module_peers.start("emulate", servotune_argv(
        "emulate", "--interface", "socketcan", "--channel", CHANNEL, "--node-id", str(NODE),
        "--timing", "realtime"))
    peer.wait_output(f"servotune emulate: node {NODE} on socketcan:{CHANNEL}",
                     timeout_s=SERVOTUNE_START_S)
    return peer


@pytest.fixture(scope="module")
def session(drive: Peer, module_peers: Peers, tmp_path_factory) -> dict:
    """A short tuning session in its own process, recorded by candump from before its start."""
    out = tmp_path_factory.mktemp("session") / "tune-out"
    rec = Candump(module_peers, "candump-session")
    bus = can.Bus(interface="socketcan", channel=CHANNEL)
    try:
        rec.wait_ready(bus)
        tune = module_peers.start("tune", servotune_argv(
            "tune", *_bus_args(), *SESSION_ARGS, "--max-windows", "2", "--out", str(out),
            "--quiet"))
        rc = tune.wait(timeout_s=SERVOTUNE_START_S + SESSION_S)
        # The tuner has ended, so all its frames are on the bus: the end frame after them
        # shows when candump has recorded them all.
        rec.wait_flushed(bus)
    finally:
        bus.shutdown()
    return {"rc": rc, "tune": tune, "out": out, "candump": rec.stop(), "drive": drive}


def test_tune_against_emulate_in_two_processes_completes_and_writes_session_folder(session):
    tune: Peer = session["tune"]
    assert session["rc"] == 0, tune.describe()
    assert session["drive"].running(), "the emulated drive ended during the session"
    out: Path = session["out"]
    for name in ("params_before.json", "params_after.json", "decisions.jsonl", "log.csv",
                 "report.md"):
        assert (out / name).is_file(), f"{name} missing from the session folder"
    before = json.loads((out / "params_before.json").read_text())
    after = json.loads((out / "params_after.json").read_text())
    assert f"node {NODE} on socketcan:{CHANNEL}" in before["drive"]
    assert before["raw"] and set(after["raw"]) == set(before["raw"])
    decisions = [json.loads(ln) for ln in (out / "decisions.jsonl").read_text().splitlines()]
    assert 1 <= len(decisions) <= 2            # --max-windows 2
    assert all("metrics" in d and "params" in d for d in decisions)
    rows = _read_csv(out / "log.csv")
    assert len(rows) >= 2 * 50                 # two windows of 50 samples at least
    _assert_no_gap(rows)
    assert (out / "report.md").read_text().startswith("# servotune session")


def test_candump_recording_of_the_session_exports_the_same_records_as_its_log_csv(
        session, tmp_path):
    assert session["rc"] == 0, session["tune"].describe()
    recording: Path = session["candump"]
    lines = recording.read_text().splitlines()
    # The recording holds the session's SDO traffic to and from node 3, in candump's format.
    assert any(f" {CHANNEL} {SDO_RX:03X}#" in ln for ln in lines)
    assert any(f" {CHANNEL} {SDO_TX:03X}#" in ln for ln in lines)
    exported = tmp_path / "from-candump.csv"
    peers = Peers(tmp_path)
    try:
        export = peers.start("export", servotune_argv(
            "export", str(recording), "--node-id", str(NODE), "-o", str(exported)))
        rc = export.wait(timeout_s=SERVOTUNE_START_S)
    finally:
        peers.stop_all()
    assert rc == 0, export.describe()
    from_candump = _read_csv(exported)
    own = _read_csv(session["out"] / "log.csv")
    # Every record the session read (log.csv) and no other: the recording's log uploads are the
    # session's own, value for value and in the same order.
    assert len(own) > 0
    assert from_candump == own


def test_cansend_sdo_upload_of_vendor_id_is_answered_with_expected_bytes(drive, candump, bus):
    rec = candump()
    rec.wait_ready(bus)
    sent = run_tool(["cansend", CHANNEL, f"{SDO_RX:03X}#4018100100000000"])
    assert sent.returncode == 0, sent.stderr
    # CiA 301 expedited upload response, 4 bytes: command 0x43, index 0x1018 little-endian
    # (18 10), subindex 01, then the vendor id 0x00000A5E (drive_emulator/dictionary.py,
    # VENDOR_ID) little-endian: 5E 0A 00 00.
    want = f"{SDO_TX:03X}#431810015E0A0000"
    wait_until(lambda: any(ln.endswith(f" {CHANNEL} {want}") for ln in rec.recorded_lines()),
               f"candump to show {want}", watch=[rec.peer, drive])
    sdo = [ln.split(" ")[2] for ln in rec.recorded_lines()
           if ln.split(" ")[2].startswith((f"{SDO_RX:03X}#", f"{SDO_TX:03X}#"))]
    assert sdo == [f"{SDO_RX:03X}#4018100100000000", want]


def test_cangen_flood_keeps_drive_running_its_log_without_gap_and_sdo_answering(
        drive, peers, bus, tmp_path, servotune):
    # Heartbeat every 100 ms (hand-written SDO download of 0x1017 = 100 = 0x0064, 2 bytes:
    # command 0x2B) so that the drive's liveness is visible many times during the flood.
    assert _sdo_expedited(bus, "2B17100064000000") == bytes.fromhex("6017100000000000")
    newest_before = _u32(_sdo_expedited(bus, "40102F0300000000"))     # 0x2F10:03 newest seq
    # What the test claims: frames not addressed to the drive change nothing. cangen's
    # random 11-bit ids would include NMT 0x000 (stop/reset the drive, which a flood on a
    # real bus may do and is not a fault) and SDO 0x603 (random requests, answered with
    # aborts), so the flood is: random 29-bit ids (a CANopen device ignores extended frames,
    # whatever their low bits), random 11-bit remote frames (ignored, every id), and random
    # data on 0x604, the SDO request id of node 4 (not this drive).
    floods = [
        peers.start("cangen-ext", ["cangen", CHANNEL, "-e", "-n", "500", "-g", "2"]),
        peers.start("cangen-rtr", ["cangen", CHANNEL, "-R", "-n", "500", "-g", "2"]),
        peers.start("cangen-604", ["cangen", CHANNEL, "-I", "604", "-n", "500", "-g", "2"]),
    ]
    heartbeats_during = 0
    answers = []
    seen_flood = 0
    deadline = time.monotonic() + WAIT_S
    while any(p.running() for p in floods) and time.monotonic() < deadline:
        m = bus.recv(timeout=0.5)
        if m is None:
            continue
        if m.is_extended_id or m.is_remote_frame or m.arbitration_id == 0x604:
            seen_flood += 1
        elif m.arbitration_id == HEARTBEAT:
            heartbeats_during += 1
        elif m.arbitration_id == SDO_TX:
            answers.append(m)
    for p in floods:
        assert p.wait() == 0, p.describe()
    assert seen_flood > 0
    assert answers == [], "the drive answered frames not addressed to it"
    assert heartbeats_during > 0, "no heartbeat from the drive during the flood"
    assert drive.running(), drive.describe()
    # After the flood: SDO still answers, and the log went on through it.
    assert _sdo_expedited(bus, "4018100100000000") == bytes.fromhex("431810015E0A0000")
    newest_after = _u32(_sdo_expedited(bus, "40102F0300000000"))
    assert newest_after > newest_before
    out = tmp_path / "f.csv"
    export = peers.start("export-live", servotune("export", "live", *_bus_args(), "-o", str(out)))
    assert export.wait(timeout_s=SERVOTUNE_START_S) == 0, export.describe()
    rows = _read_csv(out)
    _assert_no_gap(rows)
    seqs = {r[0] for r in rows}
    assert newest_before in seqs and newest_after in seqs


def test_sigkill_of_emulate_during_a_session_makes_tune_fail_naming_the_lost_node(
        drive, peers, tmp_path, servotune):
    out = tmp_path / "tune-out"
    tune = peers.start("tune-killed", servotune(
        "tune", *_bus_args(), *SESSION_ARGS, "--max-windows", "12", "--out", str(out)))
    # The session is under way once it has written its snapshot and read log records.
    log = out / "log.csv"
    wait_until(lambda: log.is_file() and len(log.read_text().splitlines()) > 1,
               "the session to read its first log records",
               timeout_s=SERVOTUNE_START_S + WAIT_S, watch=[tune, drive])
    drive.send_signal(signal.SIGKILL)
    assert drive.proc.wait(timeout=WAIT_S) == -signal.SIGKILL
    # The tuner's heartbeat consumer times out after 1 s, an SDO request after 0.5 s and two
    # retries: whichever notices first names the node. The bound is generous for the guest.
    rc = tune.wait(timeout_s=WAIT_S)
    err = tune.stderr()
    assert rc == 1, tune.describe()
    last = err.strip().splitlines()[-1]
    assert last.startswith("servotune tune: failed: "), tune.describe()
    assert (f"lost node {NODE} on socketcan:{CHANNEL}: no heartbeat" in last
            or f"no answer from node {NODE} on socketcan:{CHANNEL}" in last), tune.describe()
    assert "Traceback" not in err
