"""Tuning a drive that is not ours over SocketCAN (issue 15): the emulated drive in `generic`
and `vendor-b` mode in one process, `servotune tune --profile ...` in another.

1. generic: `emulate --objects generic --timing sync`, `tune --lockstep --profile
   generic.toml`: the session's SYNCs are the drive's clock; it ends and reports its figures;
2. vendor-b, the same with `vendor_b.toml`, while a bounded `cangen` flood of frames no CANopen
   node reads fills the bus: the session ends, and every SYNC period is either a sample or
   counted as lost (never fed as data).

Lockstep, with SDO and heartbeat timeouts of 5 s: in the VM's software emulation the Python
drive cannot sample 3 TPDOs at 100 SYNC/s in real time (a realtime drive fell behind its
receive queue until an SDO answer took longer than 1.5 s), while in lockstep it takes the
time it needs.

Every process is bounded in time, the flood in frame count. The subprocesses get this
checkout on PYTHONPATH, so they run the code under test whatever `servotune` is installed.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.vcan.conftest import (CHANNEL, ROOT, SERVOTUNE_START_S, Peers, servotune_argv,
                                 wait_until)

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(1200)]

PROFILES = ROOT / "tools" / "profiles"
ENV = {"PYTHONPATH": str(ROOT)}
# one window and the validation window of 50 records each: in the VM's software emulation a
# lockstep SYNC period costs about 0.1 s of wall time (measured: the two-window sessions of
# generic and vendor-b took 547 s and 203 s, the first with the guest's cold caches)
SESSION = ("--method", "paper", "--window", "50", "--max-windows", "1", "--poll", "1", "--quiet", "--json",
           "--lockstep", "--sdo-timeout", "5", "--heartbeat-timeout", "5")
SESSION_S = 400.0


def _bus(node: int) -> list[str]:
    return ["--interface", "socketcan", "--channel", CHANNEL, "--node-id", str(node)]


def _run(peers: Peers, name: str, node: int, objects: str, timing: str, profile: Path,
         tune_extra: tuple[str, ...], out: Path, flood: bool = False) -> dict:
    drive = peers.start(f"emulate-{name}", servotune_argv(
        "emulate", *_bus(node), "--objects", objects, "--timing", timing), env=ENV)
    drive.wait_output(f"servotune emulate: node {node} on socketcan:{CHANNEL}",
                      timeout_s=SERVOTUNE_START_S)
    tune = peers.start(f"tune-{name}", servotune_argv(
        "tune", *_bus(node), "--profile", str(profile), *tune_extra, *SESSION,
        "--out", str(out)), env=ENV)
    if flood:
        # once the session reads its records (the data path, not the set-up, is what the flood
        # is for): 29-bit frames, which a CANopen node reads none of, whatever their id bits
        log = out / "log.csv"
        wait_until(lambda: log.is_file() and len(log.read_text().splitlines()) > 1,
                   "the session to build its first records", timeout_s=SERVOTUNE_START_S + 60,
                   watch=[tune, drive])
        gen = peers.start("cangen", ["cangen", CHANNEL, "-e", "-n", "1500", "-g", "4"])
    rc = tune.wait(timeout_s=SERVOTUNE_START_S + SESSION_S)
    assert rc == 0, tune.describe()
    if flood:
        assert gen.wait(timeout_s=60) == 0, gen.describe()
    assert drive.running(), drive.describe()
    [result] = json.loads(tune.stdout())["scenarios"]
    return result


def _check(result: dict, out: Path) -> None:
    assert result["windows"] >= 1 and result["before"]["samples"] == 50
    assert result["after"]["samples"] == 50
    fig = result["sampling"]
    assert fig["sync_period_ms"] == 10 and fig["tpdo_per_s"] == 300.0
    # every SYNC period is a sample (3 TPDOs) or a lost sample
    assert fig["tpdo_frames"] >= 3 * (fig["syncs"] - fig["lost_samples"])
    assert result["lost_records"] <= fig["lost_records"]
    rows = (out / "log.csv").read_text().splitlines()[1:]
    seqs = [int(r.split(",")[0]) for r in rows]
    assert seqs == sorted(set(seqs))                # no record twice, none made up
    after = json.loads((out / "params_after.json").read_text())
    assert set(after["raw"]) == set(json.loads((out / "params_before.json").read_text())["raw"])


def test_generic_drive_tuned_in_lockstep_over_vcan(tmp_path):
    peers = Peers(tmp_path)
    try:
        out = tmp_path / "generic"
        result = _run(peers, "generic", 5, "generic", "sync", PROFILES / "generic.toml",
                      (), out)
    finally:
        peers.stop_all()
    _check(result, out)


def test_vendor_b_drive_tuned_in_lockstep_under_a_bounded_cangen_flood(tmp_path):
    peers = Peers(tmp_path)
    try:
        out = tmp_path / "vendor-b"
        result = _run(peers, "vendor-b", 6, "vendor-b", "sync", PROFILES / "vendor_b.toml",
                      (), out, flood=True)
    finally:
        peers.stop_all()
    _check(result, out)
