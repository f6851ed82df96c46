"""A factory set that trips at once is tuned from a safe start (issue 13; slow: one session)."""

import dataclasses

import pytest

from drive_emulator.plant import Plant
from tools.emulated.evaluate import run_sim_session

pytestmark = pytest.mark.slow


def tripping_plant() -> Plant:
    """Noisy (2 % rated), a lightly damped 500 Hz resonance: the factory set (level 10) trips
    over-speed within 0.2 s (measured with the factory set alone before this test was written).
    Not a member of the design seed's family."""
    base = Plant.default()
    return dataclasses.replace(
        base, load=dataclasses.replace(base.load, resonance_hz=500.0, damping_ratio=0.01),
        disturbance=dataclasses.replace(base.disturbance, noise_pct=2.0))


def test_factory_set_that_trips_at_once_is_tuned_from_a_safe_start(tmp_path):
    res = run_sim_session(tripping_plant(), "constant", method="product", out_dir=tmp_path / "s")
    assert res["status"] == "converged" and res["windows"] >= 3
    assert res["before"]["start_set_faulted"] is True
    faults = res["product"]["faults"]
    assert faults[0]["stiffness"] == 10            # the factory set tripped ...
    assert all(f["stiffness"] < 10 for f in faults[1:])
    after = res["after"]
    assert after is not None and after["samples"] > 100
    # the tuned set against the first window the session could measure (the safe set)
    assert after["mae_pos"] < 0.5 * res["before"]["mae_pos"]
    assert after["mae_vel"] <= res["before"]["mae_vel"]
    assert (tmp_path / "s" / "log.csv").stat().st_size > 10000
