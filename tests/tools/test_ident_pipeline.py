"""The offline flow on the zhao model: the tuned set beats Ziegler-Nichols (directions only)."""

import math

import pytest

from tools.model import IdentError
from tools.emulated.offline import run_offline, sweep
from tools.model.pipeline import SweepConfig
from drive_emulator.zhao import ZhaoDrive


@pytest.fixture(scope="module")
def doc(tmp_path_factory):
    return run_offline(plot_dir=tmp_path_factory.mktemp("plots"))


def test_pipeline_document_has_the_documented_keys(doc):
    for key in ("fit.max_amp_err_db", "fit.max_phase_err_deg", "gains.kp", "gains.kd", "gains.kaff"):
        assert math.isfinite(doc[key])
    assert [c["name"] for c in doc["comparison"]] == ["fibonacci", "ziegler_nichols"]
    for c in doc["comparison"]:
        assert set(c) >= {"name", "settling_ms", "overshoot_pct", "tracking_mse"}


def test_pipeline_fit_within_paper_bounds(doc):
    assert doc["fit.max_amp_err_db"] < 0.5
    assert doc["fit.max_phase_err_deg"] < 6.0


def test_tuned_set_settles_faster_and_overshoots_less_than_ziegler_nichols(doc):
    # not on tracking: ZN's Kp is about twice the tuned one and the following error is about
    # v / Kp, but ZN keeps neither 6 dB nor 30 deg, so its lower error is not on offer
    fib, zn = doc["comparison"]
    assert math.isfinite(fib["settling_ms"])
    assert fib["settling_ms"] < zn["settling_ms"]
    assert fib["overshoot_pct"] < zn["overshoot_pct"]


def test_tuning_rounds_recorded_in_the_papers_order(doc):
    assert [r["parameter"] for r in doc["tuning"]["rounds"][:3]] == ["kp", "kd", "kaff"]


def test_plots_are_written(doc):
    from pathlib import Path
    for p in doc["plots"]:
        assert Path(p).stat().st_size > 1000


def test_sweep_above_trace_nyquist_is_refused():
    with pytest.raises(IdentError, match="Nyquist"):
        sweep(ZhaoDrive(rate_hz=80.0), SweepConfig(f_max_hz=50.0))
