"""Validation of gain sets over CANopen (tools.ident.validate) on the emulated drive.

The drive runs in sync timing on python-can's virtual bus, so the figures are deterministic.
Only directions are asserted (which set settles faster, tracks better), never times.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drive_emulator.plant import Plant
from drive_emulator.zhao import ZhaoParams
from tools.master.cyclic import CyclicCsvRuntime
from tools.model import IdentError
from tools.emulated.offline import run_offline
from tools.model.pipeline import default_trajectories
from tools.model.simulate import Gains, move_345
from tools.ident.validate import validate_over_canopen

NODE = 4


@pytest.fixture
def make_runtime(emulated_drive):
    made = []

    def make(plant=None, **kwargs):
        drive = emulated_drive("validate", node_id=NODE, timing="sync", plant=plant, start=False)
        mbus, lbus = drive.bus(), drive.bus()
        drive.start()
        rt = CyclicCsvRuntime(mbus, NODE, interface_desc=f"virtual:{drive.channel}", **kwargs)
        made.append(rt)
        rt.setup()
        return rt, drive.emulator, lbus

    yield make
    for rt in made:          # before emulated_drive stops the drives
        rt.teardown()
        rt.close()


def _drain(bus) -> list[int]:
    ids = []
    while (msg := bus.recv(0.0)) is not None:
        ids.append(msg.arbitration_id)
    return ids


def test_cascade_stiffer_set_settles_faster_and_tracks_better_than_a_soft_one(make_runtime):
    rt, emulator, _ = make_runtime()
    sets = {"stiff": Gains(40.0, 0.1, 0.01), "soft": Gains(10.0, 0.0, 0.0)}
    trajs = [move_345("a", 0.5, 0.4, dwell_s=0.1, weight=0.5),
             move_345("b", -0.3, 0.3, dwell_s=0.1, weight=0.5)]
    responses = {}
    rows = validate(rt, sets, trajs, responses)
    by = {r["name"]: r for r in rows}
    assert [r["name"] for r in rows] == ["stiff", "soft"]
    assert by["stiff"]["settling_ms"] < by["soft"]["settling_ms"]
    assert by["stiff"]["tracking_mse"] < by["soft"]["tracking_mse"]
    assert by["stiff"]["kp_per_s"] == 40.0 and by["soft"]["kaff_s"] == 0.0
    # the soft set's following error is about v / Kp: its cost is of the order of
    # sum w mean (v / Kp)^2 over the moves (within a factor 3 either way)
    rough = sum(t.weight * np.mean((t.vel_radps / 10.0) ** 2) for t in trajs)
    assert rough / 3 < by["soft"]["tracking_mse"] < 3 * rough
    # the step responses start at the origin and end at the step
    for name, r in responses.items():
        assert r.act_pos_rad[0] == 0.0
        assert abs(r.act_pos_rad[-1] - 0.1) < 0.1 * 0.1, name      # within 10 % after 0.3 s
    assert emulator.dictionary.get(0x603F) == 0


def validate(rt, sets, trajs, responses=None):
    return validate_over_canopen(rt, sets, trajs, step_rad=0.1, settle_s=0.3,
                                 responses=responses)


@pytest.mark.parametrize("sets, match", [
    ({}, "at least one"),
    ({"bad": Gains(-1.0, 0.0, 0.0)}, "gain set bad"),
    ({"ok": Gains(10.0, 0.0, 0.0), "nan": Gains(10.0, math.nan, 0.0)}, "gain set nan"),
])
def test_bad_gain_sets_are_refused_before_any_frame(make_runtime, sets, match):
    rt, _, lbus = make_runtime()
    _drain(lbus)
    with pytest.raises(IdentError, match=match):
        validate(rt, sets, [move_345("a", 0.5, 0.1)])
    master = {0x080, 0x400 + NODE, 0x600 + NODE}
    assert not master.intersection(_drain(lbus))


def test_zhao_fibonacci_set_settles_faster_than_ziegler_nichols_over_canopen(make_runtime,
                                                                            tmp_path):
    doc = run_offline(include_stroke=False)
    sets = {c["name"]: Gains(c["kp_per_s"], c["kd"], c["kaff_s"]) for c in doc["comparison"]}
    assert set(sets) == {"fibonacci", "ziegler_nichols"}
    section = dataclasses.asdict(ZhaoParams())       # the drive run_offline identifies
    section.update(load_inertia_kgm2=doc["validation_load_inertia_kgm2"])   # noise on (0.05)
    plant = Plant.from_dict({"model": {"kind": "zhao"}, "zhao": section})
    rt, emulator, _ = make_runtime(plant=plant)
    responses = {}
    rows = validate_over_canopen(rt, sets, default_trajectories(), step_rad=0.1, settle_s=0.3,
                                 plot_path=tmp_path / "fig12.png", responses=responses)
    fib, zn = ({r["name"]: r for r in rows}[n] for n in ("fibonacci", "ziegler_nichols"))
    # tracking is not compared: ZN's error is lower with twice the Kp and no margin to speak of
    assert fib["settling_ms"] < zn["settling_ms"]
    assert fib["overshoot_pct"] < zn["overshoot_pct"]
    assert (tmp_path / "fig12.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(responses) == set(sets)
    assert emulator.dictionary.get(0x603F) == 0
