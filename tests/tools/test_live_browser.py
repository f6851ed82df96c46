"""The live view in a real headless Chromium (Debian's chromium, driven over its own debugging
protocol: tests/tools/cdp.py): a demo started with --live on a free loopback port, the page's
charts and window table growing, its Stop button rolling the drive back like Ctrl-C; and
browsers that close, reload or come two at once changing nothing in the session's results.

A missing chromium FAILS these tests with how to install it (.ci/install-chromium.sh, which
`make test-slow` runs first); they never skip.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.tools.cdp import Chromium
from tools.profiles.profile import LOGICAL_PARAMS

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]


class _Demo:
    """`servotune demo --scenario constant` as a subprocess; stderr collected while it runs."""

    def __init__(self, out: Path, *extra: str) -> None:
        argv = [sys.executable, "-m", "tools.cli", "demo", "--scenario", "constant",
                "--seed", "1", "--out", str(out), *extra]
        self.proc = subprocess.Popen(argv, cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.stdout = ""
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)

    def url(self, timeout_s: float = 60.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in self.lines:
                m = re.search(r"live view: (http://\S+)", line)
                if m:
                    return m.group(1)
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        pytest.fail("the demo printed no live view URL:\n" + "".join(self.lines))

    def wait(self, timeout_s: float = 200.0) -> int:
        try:
            self.stdout, _ = self.proc.communicate(timeout=timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(10)
        self._reader.join(5)
        return self.proc.returncode

    def text(self) -> str:
        return "".join(self.lines)


@pytest.fixture
def chromium():
    browser = Chromium(width=1280, height=1250)
    try:
        yield browser
    finally:
        browser.quit()


def _rows_in_table(page) -> int:
    return page.eval("document.querySelectorAll('#windows tbody tr').length")


def _series_pixels(page, canvas_id: str) -> int:
    """Pixels of the two series colours drawn on a chart (0 on an empty chart)."""
    return page.eval(f"""(() => {{
        const c = document.getElementById('{canvas_id}');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4) {{
            const r = d[i], g = d[i + 1], b = d[i + 2];
            if ((b > 150 && r < 90) || (r > 200 && g > 90 && g < 150 && b < 80)) n++;
        }}
        return n; }})()""")


def test_live_page_updates_and_its_stop_button_rolls_the_drive_back(tmp_path, chromium):
    out = tmp_path / "demo"
    demo = _Demo(out, "--live", "127.0.0.1:0")
    try:
        url = demo.url()
        assert url.startswith("http://127.0.0.1:")
        page, _ = chromium.new_page()
        page.navigate(url)
        page.wait_for("window.__live && window.__live.rowMessages > 0", 60, "a sample update")
        # The charts update: several updates with new rows, and the series drawn.
        first = page.eval("[window.__live.rowMessages, window.__live.rows.length, "
                          "performance.now()]")
        page.wait_for("document.querySelectorAll('#windows tbody tr').length >= 1", 90,
                      "a first window row")
        page.wait_for("document.querySelectorAll('#windows tbody tr').length >= 2", 90,
                      "a second window row (the table grows)")
        later = page.eval("[window.__live.rowMessages, window.__live.rows.length, "
                          "performance.now()]")
        assert later[0] > first[0] + 3, (first, later)
        rate = (later[0] - first[0]) / ((later[2] - first[2]) / 1000.0)
        for chart in ("c_vel", "c_verr", "c_ferr", "c_trq"):
            assert _series_pixels(page, chart) > 50, f"chart {chart} is empty"
        start_cells = page.eval("[...document.querySelectorAll('#params tbody tr')]"
                                ".map(r => r.dataset.param)")
        assert start_cells == list(LOGICAL_PARAMS)
        shot = page.screenshot(tmp_path / "live.png")
        assert shot.stat().st_size > 10_000
        if os.environ.get("SERVOTUNE_LIVE_SCREENSHOT"):      # refresh docs/img/live.png
            shutil.copy(shot, os.environ["SERVOTUNE_LIVE_SCREENSHOT"])
        windows_seen = _rows_in_table(page)
        (tmp_path / "live_figures.json").write_text(json.dumps(
            {"row_updates_per_s": rate, "windows_seen_before_stop": windows_seen}))
        print(f"live view: {rate:.1f} chart updates per second; stop after {windows_seen} "
              f"windows; screenshot {shot}")
        page.click("#stop")
        page.wait_for("window.__live.state.state === 'finished: interrupted' || "
                      "document.getElementById('note').textContent.includes('Ctrl-C')", 30,
                      "the server's answer to Stop")
        page.wait_for("window.__live.state.state === 'finished: interrupted'", 60,
                      "the session's end (interrupted) after Stop")
        rc = demo.wait()
    finally:
        if demo.proc.poll() is None:
            demo.proc.kill()
            demo.wait(10)
    err = demo.text()
    # exactly what Ctrl-C does: exit 130, the starting set read back from the drive, drive off
    assert rc == 128 + signal.SIGINT, err
    assert "Traceback" not in err
    folder = out / "constant"
    before = json.loads((folder / "params_before.json").read_text())
    after = json.loads((folder / "params_after.json").read_text())
    assert after["interrupted"] is True and after["restored"] == "the starting set", after
    assert after["raw"] == before["raw"]
    assert after["statusword"] & 0x6F != 0x27       # not OPERATION ENABLED
    assert "interrupted" in (folder / "report.md").read_text()


def _windows_and_final_set(folder: Path) -> tuple[list[dict], dict]:
    entries = [json.loads(line) for line in
               (folder / "decisions.jsonl").read_text().splitlines() if line.strip()]
    return entries, json.loads((folder / "params_after.json").read_text())["raw"]


def _stalled_reader(url: str) -> socket.socket:
    """An event stream client that never reads: the slowest browser there is."""
    host, port = re.match(r"http://([^:/]+):(\d+)/", url).groups()
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect((host, int(port)))
    s.sendall(f"GET /events HTTP/1.1\r\nHost: {host}\r\n\r\n".encode())
    return s


def test_closed_reloaded_and_two_browsers_change_nothing_in_the_results(tmp_path, chromium):
    plain = _Demo(tmp_path / "plain", "--quiet")
    assert plain.wait() == 0, plain.text()
    demo = _Demo(tmp_path / "live", "--quiet", "--live", "127.0.0.1:0")
    stalled = None
    try:
        url = demo.url()
        stalled = _stalled_reader(url)
        a, a_id = chromium.new_page(url)
        b, _ = chromium.new_page(url)              # two browsers at once
        a.wait_for("window.__live && window.__live.rowMessages > 2", 60, "updates in tab a")
        b.wait_for("window.__live && window.__live.rowMessages > 2", 60, "updates in tab b")
        chromium.close_page(a, a_id)               # a closed browser
        b.wait_for("document.querySelectorAll('#windows tbody tr').length >= 1", 90,
                   "a window row")
        b.reload()                                 # a reload
        b.wait_for("window.__live && window.__live.messages > 0 && "
                   "document.querySelectorAll('#windows tbody tr').length >= 1", 30,
                   "the windows again after the reload")
        rc = demo.wait()
    finally:
        if stalled is not None:
            stalled.close()
        if demo.proc.poll() is None:
            demo.proc.kill()
            demo.wait(10)
    assert rc == 0, demo.text()
    want_windows, want_set = _windows_and_final_set(tmp_path / "plain" / "constant")
    got_windows, got_set = _windows_and_final_set(tmp_path / "live" / "constant")
    assert len(got_windows) == len(want_windows) >= 2
    assert got_windows == want_windows
    assert got_set == want_set
    assert (tmp_path / "live" / "constant" / "log.csv").read_bytes() == \
        (tmp_path / "plain" / "constant" / "log.csv").read_bytes()


def test_view_replays_the_session_folder_in_the_page(tmp_path, chromium):
    demo = _Demo(tmp_path / "s", "--quiet", "--max-windows", "3")
    assert demo.wait() == 0, demo.text()
    windows, _ = _windows_and_final_set(tmp_path / "s" / "constant")
    final = json.loads((tmp_path / "s" / "constant" / "params_after.json").read_text())
    view = subprocess.Popen([sys.executable, "-m", "tools.cli", "view", str(tmp_path / "s"),
                             "--address", "127.0.0.1:0", "--speed", "200"], cwd=ROOT, env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        url = re.search(r"live view: (http://\S+)", view.stderr.readline()).group(1)
        page, _ = chromium.new_page(url)
        page.wait_for("window.__live && window.__live.state && "
                      "String(window.__live.state.state).startsWith('finished')", 60,
                      "the end of the replay")
        assert _rows_in_table(page) == len(windows)
        shown = page.eval("Object.fromEntries([...document.querySelectorAll('#params tbody tr')]"
                          ".map(r => [r.dataset.param, Number(r.cells[2].textContent)]))")
        assert shown == final["engineering"]
        assert page.eval("document.getElementById('stop').disabled") is True
        view.send_signal(signal.SIGINT)
        assert view.wait(20) == 0
    finally:
        if view.poll() is None:
            view.kill()
            view.wait(10)
        view.stderr.close()


def test_the_keep_best_button_leaves_the_best_measured_set_on_the_drive(tmp_path, chromium):
    out = tmp_path / "demo"
    # the paper's method: its second window already beats the start set, so "the best set"
    # differs from the starting one when Keep best is pressed (the product method's first
    # windows drop to a safe level and may score worse than the start)
    demo = _Demo(out, "--quiet", "--live", "127.0.0.1:0", "--method", "paper")
    try:
        page, _ = chromium.new_page(demo.url())
        page.wait_for("document.querySelectorAll('#windows tbody tr').length >= 2", 120,
                      "two window rows")
        page.click("#keepbest")
        page.wait_for("window.__live.state.state === 'finished: interrupted'", 60,
                      "the session's end after Keep best")
        rc = demo.wait()
    finally:
        if demo.proc.poll() is None:
            demo.proc.kill()
            demo.wait(10)
    assert rc == 128 + signal.SIGINT, demo.text()
    folder = out / "constant"
    entries, _ = _windows_and_final_set(folder)
    best = min(entries, key=lambda e: e["score"])          # the set each window ran on
    after = json.loads((folder / "params_after.json").read_text())
    assert after["restored"] == "the best set", after
    assert after["engineering"] == best["params"]
    assert after["raw"] != json.loads((folder / "params_before.json").read_text())["raw"]
