"""Whole tuning sessions through Cia402Link: the session loop unchanged, the data path the
master's. Unit: a short session over generic with frames dropped on the way. Slow: the demo's
sessions (the paper's method) on the default plant and seed in generic and vendor-b mode against
the native-log sessions, within 10 % (issue 15's "Done when")."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.tools.dropshim import DroppingBus
from tools.profiles.profile import DriveProfile
from tools.links.cia402 import Cia402Link
from tools.session.loop import SessionOptions, TuningSession

PROFILES = Path(__file__).resolve().parents[2] / "tools" / "profiles"


def test_a_short_generic_session_counts_dropped_samples_and_tunes(emulated_drive, tmp_path):
    drive = emulated_drive("session-generic", timing="sync", objects="generic")
    shim = DroppingBus(drive.bus(receive_own_messages=True),
                       lambda msg, n: msg.arbitration_id == 0x481 and n % 53 == 7)
    options = SessionOptions(name="constant", program="constant", max_windows=2, window=60,
                             poll_s=1.0, method="paper")
    link = Cia402Link(shim, 1, DriveProfile.load(PROFILES / "generic.toml"), lockstep=True,
                      interface_desc="virtual:shim")
    try:
        link.connect()
        session = TuningSession(link, link.profile, options, tmp_path / "s")
        result = session.run()          # the loop of every session, no report or plots here
        result["sampling"] = link.figures()
    finally:
        link.close()
        shim.shutdown()
    assert result["windows"] == 2 and result["before"]["samples"] == 60
    assert result["after"]["samples"] == 60
    figures = result["sampling"]
    assert figures["sync_period_ms"] == 10 and figures["tpdo_per_s"] == 300.0
    assert figures["lost_samples"] == len(shim.dropped) > 0
    assert 0 < result["lost_records"] <= figures["lost_records"]
    # every record fed was a whole one: log.csv has no seq of a lost record
    rows = (tmp_path / "s" / "log.csv").read_text().splitlines()[1:]
    seqs = [int(r.split(",")[0]) for r in rows]
    assert len(seqs) == len(set(seqs)) and seqs == sorted(seqs)
    gaps = seqs[-1] - seqs[0] + 1 - len(seqs)          # lost between the records fed
    assert gaps > 0 and gaps <= result["lost_records"] <= gaps + seqs[0]  # + before the first
    assert json.loads((tmp_path / "s" / "params_after.json").read_text())["raw"]


def _demo(objects: str, scenario: str, out: Path) -> dict:
    from drive_emulator.plant import Plant
    from tools.commands.demo import run_scenario, shipped_profile
    from tools.commands.tune import load_profile

    from tools.cli import build_parser

    # the paper's method: its windows are the same records on every data path; the product
    # method's fast look differs by path (the drive's 2 kHz capture against the master's SYNC
    # stream at 100 Hz), see the issue 15 note
    from tests.tools.test_tuner_plants import CALIBRATION_FLAGS

    flags = [a for k, v in CALIBRATION_FLAGS.items() for a in ("--tuner", f"{k}={v}")]
    args = build_parser().parse_args(["demo", "--objects", objects, "--method", "paper",
                                      *flags, "--quiet", "--json"])
    return run_scenario(scenario, Plant.default(), args, out,
                        load_profile(shipped_profile(objects)))


@pytest.fixture(scope="module")
def native(tmp_path_factory):
    out = tmp_path_factory.mktemp("native")
    return {s: _demo("native", s, out) for s in ("constant", "variable")}


@pytest.mark.slow
@pytest.mark.parametrize("objects", ["generic", "vendor-b"])
@pytest.mark.parametrize("scenario", ["constant", "variable"])
def test_sessions_on_generic_and_vendor_b_agree_with_native_within_10_pct(
        native, objects, scenario, tmp_path):
    ref = native[scenario]
    got = _demo(objects, scenario, tmp_path)
    assert got["status"] == ref["status"] == "converged"
    for metric in ("mae_vel", "mae_pos"):
        assert got["after"][metric] == pytest.approx(ref["after"][metric], rel=0.10), metric
    # every parameter both profiles map (the shipped generic/vendor-b profiles leave the
    # optional velocity feed-forward out; the paper's method never changes it)
    from tools.profiles.profile import LOGICAL_PARAMS, OPTIONAL_PARAMS

    assert set(LOGICAL_PARAMS) - set(OPTIONAL_PARAMS) <= set(got["params_after"])
    for name, value in ref["params_after"].items():
        if name not in got["params_after"] and name in OPTIONAL_PARAMS:
            continue
        assert got["params_after"][name] == pytest.approx(value, rel=0.10, abs=1e-9), name
    assert got["sampling"]["lost_samples"] == 0 and got["lost_records"] == 0
