"""A session over the virtual bus with a CPU hog beside it: a busy machine changes nothing.

In lockstep the emulated drive simulates each SYNC when it reaches it, so the only thing a busy
machine changes is how long everything takes: the drive falls behind its receive queue, SDO
answers and the master's heartbeats wait behind SYNC bursts. The session must neither time out
nor see a lost master, and its windows, decisions and final set must be those of the same
session run in-process over SimLink (which has no bus, so no timing at all; the equality of the
two on a quiet machine is tests/tools/test_session_simlink.py).

The hog is bounded: two busy processes (this machine has 2 cores), each ending by itself after
HOG_S seconds and killed when the test ends.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.tools.test_session_simlink import OPTIONS, _bus_session, _entries
from tools.emulated.simlink import SimLink
from tools.profiles.profile import DriveProfile
from tools.session.loop import SessionOptions, TuningSession

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

HOG_S = 240.0
HOG = ("import time\n"
       f"end = time.monotonic() + {HOG_S}\n"
       "while time.monotonic() < end:\n"
       "    pass\n")


def test_a_lockstep_session_with_a_cpu_hog_beside_it_gives_the_quiet_result(tmp_path):
    hogs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(2)]
    try:
        bus = _bus_session(tmp_path / "bus")
        assert all(h.poll() is None for h in hogs)     # the hog ran through the whole session
    finally:
        for h in hogs:
            h.kill()
            h.wait(timeout=10)
    sim = TuningSession(SimLink(seed=1), DriveProfile.default(), SessionOptions(**OPTIONS),
                        tmp_path / "sim").run()
    assert bus["status"] == sim["status"] and bus["error"] is None
    for a, b in zip(_entries(tmp_path / "sim"), _entries(tmp_path / "bus"), strict=True):
        assert a == b, f"window {a['window']} differs"
    assert bus["params_after"] == sim["params_after"]
    raw = [json.loads((tmp_path / side / "params_after.json").read_text())["raw"]
           for side in ("sim", "bus")]
    assert raw[0] == raw[1]
    assert bus["lost_records"] == 0
