"""The tuning session end to end over CANopen on python-can's virtual bus (issue 5).

Every test runs the real session (tools.session.runner.run_canopen_session / `servotune demo`) against
the real emulated drive (drive_emulator.DriveEmulator), each on its own can.Bus of one virtual
channel. What is asserted is what a user cares about: better tracking, a right inertia estimate,
no lost records, parameters inside the drive's limits, a complete session folder, and that a lost
drive, a refused write or Ctrl-C never leaves the drive on a set nobody measured.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from drive_emulator import DriveEmulator
from drive_emulator.params import PARAMETERS
from drive_emulator.plant import Plant
from protocol.errors import SdoAbortError
from tests.tools.test_tuner_plants import CALIBRATION_FLAGS
from tools.cli import main
from tools.links.base import LinkError
from tools.logs.table import COLUMNS, read_csv
from tools.profiles.profile import LOGICAL_PARAMS, DriveProfile
from tools.session.runner import run_canopen_session
from tools.session.loop import SessionError, SessionOptions
from tools.logs.trace import log_from_trace

ROOT = Path(__file__).resolve().parents[2]
LIMITS = {spec.index: (spec.min_raw, spec.max_raw) for spec in PARAMETERS}


def _assert_within_drive_limits(raw: dict[str, int]) -> None:
    profile = DriveProfile.default()
    for name, value in raw.items():
        lo, hi = LIMITS[profile.params[name].index]
        assert lo <= value <= hi, f"{name} = {value} outside {lo}..{hi}"


def _assert_session_folder(folder: Path) -> None:
    before = json.loads((folder / "params_before.json").read_text())
    after = json.loads((folder / "params_after.json").read_text())
    assert set(before["raw"]) == set(after["raw"]) == set(LOGICAL_PARAMS)
    lines = (folder / "decisions.jsonl").read_text().splitlines()
    assert lines
    for line in lines:
        entry = json.loads(line)
        # a window of the paper's method names its regime and rules, the product's its phase
        # and rule (a drive-fault entry of the product has no metrics)
        assert {"window", "params"} <= set(entry) or {"window", "event"} <= set(entry)
        assert ({"metrics", "regime", "rules_fired"} <= set(entry)
                or {"phase", "rule", "why", "metrics"} <= set(entry) or "event" in entry)
    cols = read_csv(folder / "log.csv")
    assert len(cols["seq"]) > 0
    assert np.all(np.diff(cols["seq"]) == 1), "log.csv has a gap"
    assert (folder / "report.md").read_text().startswith("# servotune session")
    for png in ("velocity_vs_position.png", "metrics_per_window.png"):
        assert (folder / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    traces = list(folder.glob("trace.*"))
    assert len(traces) == 1


@pytest.fixture(scope="module")
def demo_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    import io
    from contextlib import redirect_stdout

    buf = io.StringIO()
    with redirect_stdout(buf):
        code = main(["demo", "--json", "--out", str(out)])
    assert code == 0
    return json.loads(buf.getvalue()), out


@pytest.mark.slow
def test_demo_json_has_the_documented_schema(demo_result):
    doc, _ = demo_result
    assert [s["name"] for s in doc["scenarios"]] == ["constant", "variable"]
    for s in doc["scenarios"]:
        assert {"name", "windows", "converged", "lost_records", "before", "after",
                "params_before", "params_after", "true_inertia_ratio_pct", "seconds"} <= set(s)
        for part in ("before", "after"):
            assert {"mae_vel", "mae_pos", "zcr", "vel_band"} <= set(s[part])
        assert set(LOGICAL_PARAMS) <= set(s["params_before"])   # + vel_ff_pct (product)
        assert s["params_before"]["spd_gain1"] == 75.0  # the paper's factory default (Table 2)


@pytest.mark.slow
@pytest.mark.parametrize("index", [0, 1], ids=["constant", "variable"])
def test_demo_scenario_improves_tracking_and_estimates_inertia(demo_result, index):
    doc, out = demo_result
    s = doc["scenarios"][index]
    assert s["lost_records"] == 0
    assert s["after"]["mae_vel"] < 0.5 * s["before"]["mae_vel"]
    true = s["true_inertia_ratio_pct"]
    assert true == Plant.default().load.inertia_ratio_pct
    assert s["converged"]
    assert abs(s["inertia_estimate_pct"] - true) <= 0.15 * true
    # the product method chooses the setting by measurement (it may sit below the estimate)
    assert s["params_after"]["inertia_ratio_pct"] == s["inertia_setting_pct"]
    raw = json.loads((out / s["name"] / "params_after.json").read_text())["raw"]
    _assert_within_drive_limits(raw)
    _assert_session_folder(out / s["name"])


@pytest.mark.slow
def test_export_of_the_demo_trace_equals_the_session_log(demo_result, tmp_path):
    _, out = demo_result
    folder = out / "constant"
    exported = tmp_path / "exported.csv"
    assert main(["export", str(folder / "trace.blf"), "-o", str(exported)]) == 0
    a, b = read_csv(exported), read_csv(folder / "log.csv")
    for name in COLUMNS:
        assert np.array_equal(a[name], b[name]), name


# ---- shorter sessions for the fault cases ----------------------------------------------------

class Rig:
    """An emulated drive and a master bus on one fresh virtual channel."""

    def __init__(self, tmp: Path, params_file: Path | None = None, plant: Plant | None = None):
        self.channel = f"e2e-{uuid.uuid4().hex}"
        self.params_file = params_file
        self.plant = plant or Plant.default()
        self.drive_bus = can.Bus(interface="virtual", channel=self.channel)
        self.emulator = self._start()
        self.master_bus = can.Bus(interface="virtual", channel=self.channel,
                                  receive_own_messages=True)

    def _start(self) -> DriveEmulator:
        emu = DriveEmulator(self.drive_bus, node_id=1, plant=self.plant, timing="sync", seed=1,
                            params_file=self.params_file)
        emu.start()
        return emu

    def restart(self) -> DriveEmulator:
        self.emulator.stop()
        self.emulator = self._start()
        return self.emulator

    def close(self) -> None:
        self.emulator.stop()
        self.master_bus.shutdown()
        self.drive_bus.shutdown()

    def session(self, out: Path, *, progress_hook=None, trace_format="blf", **opts) -> dict:
        # the paper's loop with the calibration flags these plant tests were written for (the
        # product method has its own: tests/tools/test_product_*.py)
        opts.setdefault("tuner_overrides", dict(CALIBRATION_FLAGS))
        options = SessionOptions(name="e2e", program=opts.pop("program", "constant"),
                                 method=opts.pop("method", "paper"),
                                 window=opts.pop("window", 300),
                                 max_windows=opts.pop("max_windows", 4), **opts)
        return run_canopen_session(self.master_bus, 1, DriveProfile.default(), options, out,
                                   interface_desc=f"virtual:{self.channel}", lockstep=True,
                                   trace_format=trace_format, quiet=progress_hook is None,
                                   stream=_HookStream(progress_hook) if progress_hook else None)


class _HookStream:
    def __init__(self, hook) -> None:
        self.hook = hook

    def write(self, text: str) -> None:
        if text.strip():
            self.hook(text)

    def flush(self) -> None:
        pass


def _drive_raw(emu: DriveEmulator) -> dict[str, int]:
    profile = DriveProfile.default()
    return {name: int(emu.dictionary.get((pm.index, pm.subindex)))
            for name, pm in profile.params.items()}


def test_candump_trace_of_a_session_exports_the_same_records(tmp_path):
    rig = Rig(tmp_path)
    try:
        rig.session(tmp_path / "s", trace_format="log", window=100, max_windows=1)
    finally:
        rig.close()
    recs = log_from_trace(tmp_path / "s" / "trace.log", node_id=1)
    log = read_csv(tmp_path / "s" / "log.csv")
    assert np.array_equal(recs["seq"].astype(np.int64), log["seq"])
    assert np.array_equal(recs["act_vel"].astype(np.float64), log["act_vel_mm_s"])


def test_drive_lost_mid_session_ends_with_a_clear_error_and_keeps_the_snapshot(tmp_path):
    params_file = tmp_path / "drive_params.json"
    rig = Rig(tmp_path, params_file=params_file)
    # A non-factory starting set stored on the drive: the snapshot the session must not lose.
    rig.emulator.dictionary.set((0x3101, 0), 700)
    rig.emulator.dictionary.set((0x3104, 0), 60)
    from drive_emulator.device import write_params_file
    write_params_file(params_file, {i: int(rig.emulator.dictionary.get((i, 0)))
                                    for i in LIMITS})
    rig.restart()
    snapshot = _drive_raw(rig.emulator)
    applied = threading.Event()

    def hook(line: str) -> None:
        if "window  1" in line:
            applied.set()

    def killer() -> None:
        applied.wait(60)
        time.sleep(0.3)
        rig.emulator.stop()

    threading.Thread(target=killer, daemon=True).start()
    try:
        with pytest.raises(LinkError, match="node 1") as exc:
            rig.session(tmp_path / "s", progress_hook=hook, window=200, max_windows=6)
        assert applied.is_set()
        assert "virtual:" in str(exc.value)
        back = rig.restart()
        assert _drive_raw(back) == snapshot
    finally:
        rig.close()


def test_refused_write_mid_transaction_restores_the_snapshot(tmp_path):
    rig = Rig(tmp_path)
    snapshot = _drive_raw(rig.emulator)
    refused = []

    def refuse_new_speed_gain(value) -> None:
        if value != snapshot["spd_gain1"]:
            refused.append(value)
            raise SdoAbortError(0x08000022, 0x3101, 0)

    rig.emulator.dictionary.on_write((0x3101, 0), refuse_new_speed_gain)
    try:
        with pytest.raises(SessionError, match=r"0x08000022.*starting parameters were restored"):
            rig.session(tmp_path / "s", window=200, max_windows=4)
        assert refused, "the tuner never tried to change the speed gain"
        assert _drive_raw(rig.emulator) == snapshot
        assert rig.emulator.axis.params.spd_gain1_hz == pytest.approx(75.0)
    finally:
        rig.close()


def test_sigint_to_a_running_demo_rolls_the_drive_back(tmp_path):
    out = tmp_path / "demo"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "demo", "--method", "paper", "--scenario", "constant", "--window", "200",
         "--max-windows", "20", "--out", str(out)],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    decisions = out / "constant" / "decisions.jsonl"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            if decisions.exists() and any(json.loads(l).get("changed")
                                          for l in decisions.read_text().splitlines() if l):
                break
            time.sleep(0.2)
        else:
            pytest.fail("the demo applied no new set within 120 s")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    before = json.loads((out / "constant" / "params_before.json").read_text())
    after = json.loads((out / "constant" / "params_after.json").read_text())
    assert after["interrupted"] is True
    assert after["raw"] == before["raw"]


# ---- several plants ----------------------------------------------------------------------------

# Plants whose factory set is poor (the tuner must improve them), over the grid's range of inertia
# ratios and resonances; and plants with a soft 80 Hz coupling whose factory set is already good,
# where the session must not leave anything worse (it rolls back) and still estimates the inertia.
PLANTS = [(50.0, 175.0), (300.0, 175.0), (1000.0, 175.0), (90.0, 400.0), (1000.0, 400.0)]
SOFT_PLANTS = [(90.0, 80.0), (1000.0, 80.0)]


def _plant(ratio: float, resonance: float) -> Plant:
    import dataclasses

    base = Plant.default()
    return dataclasses.replace(base, load=dataclasses.replace(
        base.load, inertia_ratio_pct=ratio, resonance_hz=resonance))


def _tune_plant(tmp_path, ratio, resonance):
    rig = Rig(tmp_path, plant=_plant(ratio, resonance))
    try:
        result = rig.session(tmp_path / "s", window=1000, max_windows=12)
        counters = rig.emulator.counters
    finally:
        rig.close()
    assert result["status"] != "drive_fault", result["error"]
    assert counters.emcys == 0, "the drive raised an emergency (a fault) during tuning"
    assert counters.handler_errors == 0
    assert result["lost_records"] == 0
    raw = json.loads((tmp_path / "s" / "params_after.json").read_text())["raw"]
    _assert_within_drive_limits(raw)
    est = result["inertia_estimate_pct"]
    assert est is not None and abs(est - ratio) <= 0.15 * ratio, (
        f"estimated {est} % for a true {ratio} %")
    return result


@pytest.mark.slow
@pytest.mark.parametrize("ratio,resonance", PLANTS,
                         ids=[f"J{int(r)}-f{int(f)}" for r, f in PLANTS])
def test_session_improves_every_plant_and_estimates_its_inertia(tmp_path, ratio, resonance):
    result = _tune_plant(tmp_path, ratio, resonance)
    assert result["status"] in ("converged", "max_windows", "guard")
    assert result["after"]["mae_vel"] < 0.8 * result["before"]["mae_vel"]
    if result["status"] == "converged":
        # the set left on the drive carries the estimate (after the guard it is the best
        # measured set, whose inertia setting may be one of the estimates on the way)
        assert abs(result["params_after"]["inertia_ratio_pct"] - ratio) <= 0.15 * ratio


@pytest.mark.slow
@pytest.mark.parametrize("ratio,resonance", SOFT_PLANTS,
                         ids=[f"J{int(r)}-f{int(f)}" for r, f in SOFT_PLANTS])
def test_session_never_leaves_a_good_plant_worse(tmp_path, ratio, resonance):
    result = _tune_plant(tmp_path, ratio, resonance)
    if result["status"] == "restored_start":
        assert result["params_after"] == result["params_before"]
    else:
        assert result["after"]["mae_vel"] <= result["before"]["mae_vel"] + 0.5


@pytest.mark.slow
def test_log_overrun_costs_the_overwritten_records_and_the_session_goes_on(tmp_path):
    # A 1 ms log period fills the drive's 20,000-record ring in 20 s of drive time: after 25 s,
    # records 0..~4,999 are gone. The link reports the overrun; the session's fetch counts
    # the lost records and reads on from the oldest record held.
    from tools.links.base import LogOverrun
    from tools.links.canopen import CanopenLink
    from tools.session.loop import TuningSession

    channel = f"e2e-{uuid.uuid4().hex}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    emu = DriveEmulator(drive_bus, node_id=1, timing="sync", seed=1, log_period_ms=1)
    emu.start()
    link = CanopenLink(master_bus, 1, DriveProfile.default(), lockstep=True)
    try:
        link.connect()
        link.advance(25.0)
        oldest, newest = link.log_bounds()
        assert oldest > 0 and newest - oldest + 1 == 20000
        with pytest.raises(LogOverrun, match="overwritten"):
            link.read_log(0, 10)
        session = TuningSession(link, DriveProfile.default(), SessionOptions(method="paper"), tmp_path / "s")
        session.out.mkdir(parents=True)
        session._open_log()
        recs = session._fetch()
        assert session.lost_records >= oldest
        assert int(recs["seq"][0]) == session.lost_records
        assert np.all(np.diff(recs["seq"].astype(np.int64)) == 1)
        assert int(recs["seq"][-1]) >= newest
    finally:
        link.close()
        emu.stop()
        master_bus.shutdown()
        drive_bus.shutdown()
