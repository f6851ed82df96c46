"""The live view without a browser: the session's observer hook, the hub (never blocking the
session), the server's routes and stream, the replay of a session folder, the loopback rule and
the Stop path (tools.interrupt.request). The browser tests are tests/tools/test_live_browser.py.
"""

from __future__ import annotations

import http.client
import json
import signal
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tools import interrupt
from tools.emulated.simlink import SimLink
from tools.errors import UserError
from tools.live.hub import HISTORY_S, ROW_FIELDS, LiveHub
from tools.live.options import LiveView, parse_address
from tools.live.replay import replay_folder, session_folders, window_marks
from tools.live.server import LiveServer
from tools.logs.table import read_csv
from tools.profiles.profile import DriveProfile
from tools.session.loop import SessionOptions, TuningSession

OPTIONS = dict(name="live", program="constant", window=300, max_windows=3)


def _session(out: Path, observer=None) -> dict:
    return TuningSession(SimLink(seed=1), DriveProfile.default(), SessionOptions(**OPTIONS), out,
                         observer=observer).run()


def _entries(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "decisions.jsonl").read_text().splitlines()]


def _last_rows(folder: Path) -> list[list[float]]:
    """The chart rows of the last HISTORY_S of log.csv, computed here from the file."""
    c = read_csv(folder / "log.csv")
    t = c["t_s"]
    keep = t >= t[-1] - HISTORY_S
    table = np.column_stack([t, c["cmd_vel_mm_s"], c["act_vel_mm_s"],
                             c["act_vel_mm_s"] - c["cmd_vel_mm_s"], c["following_error_mm"],
                             c["cmd_trq_pct"], c["act_trq_pct"]])[keep]
    return table.tolist()


@pytest.fixture(scope="module")
def plain(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plain")
    _session(out)
    return out


def test_hub_state_is_the_session_folder_and_the_results_are_unchanged(tmp_path, plain):
    hub = LiveHub()
    result = _session(tmp_path, hub)
    assert hub.drain()
    snap = hub.snapshot()
    st = snap["state"]
    assert _entries(tmp_path) == _entries(plain)            # observing changes nothing
    assert json.loads((tmp_path / "params_after.json").read_text())["raw"] == \
        json.loads((plain / "params_after.json").read_text())["raw"]
    assert [w["window"] for w in st["windows"]] == [1, 2, 3]
    assert [w["why"] for w in st["windows"]] == [e["why"] for e in _entries(plain)]
    assert st["start_params"] == json.loads((plain / "params_before.json").read_text())[
        "engineering"]
    assert st["params"] == result["params_after"]
    assert st["state"] == "finished: max_windows"
    assert st["time_left_s"] == 0.0
    assert tuple(snap["fields"]) == ROW_FIELDS
    want = _last_rows(plain)
    assert len(snap["rows"]) == len(want) == int(HISTORY_S / 0.1) + 1
    np.testing.assert_allclose(snap["rows"], want, atol=1e-3)   # rows are rounded to 1e-4
    assert hub.dropped == 0
    hub.close()


def test_a_stuck_hub_never_blocks_the_session_and_drops_are_counted(tmp_path, plain):
    hub = LiveHub(queue_size=2)
    with hub._cond:                         # the worker cannot fold anything meanwhile
        t0 = time.monotonic()
        _session(tmp_path, hub)
        took = time.monotonic() - t0
    assert took < 60                        # it ended at all (bounded), the worker stuck
    assert hub.dropped > 0
    assert _entries(tmp_path) == _entries(plain)
    hub.close()


def test_an_observer_that_raises_does_not_end_the_session(tmp_path, plain):
    calls = []

    def bad(kind, data):
        calls.append(kind)
        raise RuntimeError("a broken view")

    _session(tmp_path, bad)
    assert _entries(tmp_path) == _entries(plain)
    assert calls[0] == "started" and calls[-1] == "finished"
    assert {"samples", "applied", "window", "state"} <= set(calls)


@pytest.mark.parametrize("text, want", [("127.0.0.1:8402", ("127.0.0.1", 8402)),
                                        (":0", ("127.0.0.1", 0)),
                                        ("localhost:9000", ("localhost", 9000)),
                                        ("[::1]:9001", ("::1", 9001))])
def test_parse_address_takes_loopback(text, want):
    assert parse_address(text) == want


@pytest.mark.parametrize("text, words", [("8402", "HOST:PORT"), ("127.0.0.1:x", "not a port"),
                                         ("127.0.0.1:70000", "0..65535"),
                                         ("0.0.0.0:8402", "--live-allow-remote"),
                                         ("192.0.2.7:8402", "not a loopback")])
def test_parse_address_refuses_bad_or_remote_addresses(text, words):
    with pytest.raises(UserError, match=words):
        parse_address(text)


def test_parse_address_takes_a_remote_address_with_the_flag():
    assert parse_address("0.0.0.0:8402", allow_remote=True) == ("0.0.0.0", 8402)


def test_a_busy_port_is_one_clear_error():
    hub = LiveHub()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        with pytest.raises(UserError, match="cannot serve there"):
            LiveServer(hub, "127.0.0.1", s.getsockname()[1])
    hub.close()


def _get(port: int, path: str, method: str = "GET"):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    c.request(method, path)
    r = c.getresponse()
    body = r.read()
    c.close()
    return r.status, r.getheader("Content-Type"), body


def test_server_serves_the_page_without_outside_assets_and_the_state(plain):
    hub = LiveHub("replay")
    server = LiveServer(hub, "127.0.0.1", 0).start()
    try:
        status, ctype, page = _get(server.port, "/")
        assert status == 200 and ctype.startswith("text/html")
        _, _, js = _get(server.port, "/live.js")
        for text in (page, js):
            assert b"http://" not in text and b"https://" not in text and b"//cdn" not in text
        assert b'src="live.js"' in page and b"EventSource" in js
        status, _, body = _get(server.port, "/state")
        assert status == 200 and json.loads(body)["type"] == "snapshot"
        assert _get(server.port, "/stop", "POST")[0] == 409          # a replay stops nothing
        assert _get(server.port, "/nope")[0] == 404
    finally:
        server.stop()
        hub.close()


def _sse_messages(port: int, count: int, timeout_s: float = 10.0) -> list[dict]:
    s = socket.create_connection(("127.0.0.1", port), timeout=timeout_s)
    s.sendall(b"GET /events HTTP/1.1\r\nHost: x\r\n\r\n")
    buf, out = b"", []
    deadline = time.monotonic() + timeout_s
    while len(out) < count and time.monotonic() < deadline:
        buf += s.recv(65536)
        while b"\n\n" in buf:
            block, buf = buf.split(b"\n\n", 1)
            for line in block.split(b"\n"):
                if line.startswith(b"data: "):
                    out.append(json.loads(line[6:]))
    s.close()
    return out


def test_the_stream_sends_a_snapshot_then_updates_with_only_what_is_new(plain):
    hub = LiveHub("replay")
    server = LiveServer(hub, "127.0.0.1", 0).start()
    stop = threading.Event()
    try:
        replayer = threading.Thread(target=replay_folder, args=(hub, plain, 300.0, stop))
        replayer.start()
        msgs = _sse_messages(server.port, 12)
        replayer.join(30)
        assert msgs[0]["type"] == "snapshot"
        assert all(m["type"] in ("update", "snapshot") for m in msgs[1:])
        assert sum(len(m["rows"]) for m in msgs) > len(msgs[0]["rows"])    # rows kept coming
        times = [r[0] for m in msgs for r in m["rows"] if m["epoch"] == msgs[-1]["epoch"]]
        assert times == sorted(times) and len(times) == len(set(times))   # nothing sent twice
    finally:
        stop.set()
        server.stop()
        hub.close()


def test_window_marks_cut_the_log_in_equal_parts():
    assert window_marks(400, 3, True) == [100, 200, 300]
    assert window_marks(300, 3, False) == [100, 200, 300]
    assert window_marks(0, 0, True) == []


def test_replay_of_a_session_folder_shows_its_windows_and_final_set(plain):
    hub = LiveHub("replay")
    replay_folder(hub, plain, 1e6, threading.Event())
    assert hub.drain()
    st = hub.snapshot()["state"]
    assert [w["why"] for w in st["windows"]] == [e["why"] for e in _entries(plain)]
    assert st["params"] == json.loads((plain / "params_after.json").read_text())["engineering"]
    assert st["state"] == "finished: replayed"
    np.testing.assert_allclose(hub.snapshot()["rows"], _last_rows(plain), atol=1e-3)
    hub.close()


def test_session_folders_refuses_a_folder_that_is_not_a_session(tmp_path, plain):
    assert session_folders(plain) == [plain]
    with pytest.raises(UserError, match="not a session folder"):
        session_folders(tmp_path)
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "params_before.json").write_text("{}")
    with pytest.raises(UserError, match="missing decisions.jsonl, log.csv"):
        session_folders(tmp_path)


def test_stop_is_a_ctrl_c_and_keep_best_sets_keep_best_first():
    view = LiveView(LiveHub(), None)
    assert "nothing to stop" in view.stop_session()         # outside deferred(): no session
    options = SessionOptions()
    view.attach(options)
    with pytest.raises(interrupt.Interrupted) as exc:
        with interrupt.deferred():
            view.keep_best()
            assert options.keep_best is True
            interrupt.check()
    assert exc.value.signum == signal.SIGINT
    view.hub.close()


def test_emulate_live_shows_the_drive_and_its_stop_button_ends_it_like_ctrl_c():
    import os
    import re
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "emulate", "--interface", "virtual", "--channel",
         f"live-{os.getpid()}", "--node-id", "1", "--timing", "realtime", "--speed", "5",
         "--live", "127.0.0.1:0"], cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env=dict(os.environ, PYTHONPATH=str(root), PYTHONUNBUFFERED="1"))
    try:
        line = proc.stderr.readline()
        port = int(re.search(r"live view: http://127\.0\.0\.1:(\d+)/", line).group(1))
        deadline = time.monotonic() + 20
        snap = None
        while time.monotonic() < deadline:
            snap = json.loads(_get(port, "/state")[2])
            if len(snap["rows"]) >= 5 and snap["state"]["state"].startswith("drive "):
                break
            time.sleep(0.1)
        assert len(snap["rows"]) >= 5, snap
        assert snap["state"]["start_params"]["stiffness"] == 10     # the drive's factory set
        times = [r[0] for r in snap["rows"]]
        assert times == sorted(times)
        assert _get(port, "/keep-best", "POST")[0] == 409
        assert _get(port, "/stop", "POST")[0] == 200
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        proc.stdout.close()
        proc.stderr.close()


def test_tune_refuses_a_remote_live_address_before_it_opens_the_bus(capsys, tmp_path):
    from tools.cli import main

    rc = main(["tune", "--interface", "virtual", "--channel", "never-opened", "--node-id", "1",
               "--out", str(tmp_path / "s"), "--live", "192.0.2.7:8402"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.strip().splitlines() == [
        "servotune tune: error: --live '192.0.2.7:8402': 192.0.2.7 is not a loopback address; "
        "the page can stop the drive, so serving it to the network needs --live-allow-remote"]
    assert not (tmp_path / "s").exists()
