"""The plant's own noise seed: `demo` and `emulate` use a plant file's [disturbance] seed unless
--seed is given, and say which seed they used and where it came from (issue 13)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from drive_emulator.plant import Plant
from tools.cli import main
from tools.emulated.plantfile import plant_seed

ROOT = Path(__file__).resolve().parents[2]
SHORT = ["--scenario", "constant", "--json", "--max-windows", "1", "--window", "50"]


def plant_file(tmp_path, seed: int):
    """A plant file that differs from the default plant only in its seed."""
    path = tmp_path / f"plant_seed{seed}.toml"
    path.write_text(f"[disturbance]\nseed = {seed}\n", encoding="utf-8")
    return path


def demo(tmp_path, capsys, *argv) -> dict:
    out = tmp_path / f"out{len(list(tmp_path.iterdir()))}"
    assert main(["demo", *SHORT, "--out", str(out), "--quiet", *argv]) == 0
    doc = json.loads(capsys.readouterr().out)
    (scenario,) = doc["scenarios"]
    scenario["report_md"] = (out / "constant" / "report.md").read_text(encoding="utf-8")
    return scenario


def test_plant_seed_is_the_plant_files_unless_an_option_is_given():
    plant = Plant.from_dict({"disturbance": {"seed": 42}})
    assert plant_seed(plant, None) == (42, "plant file")
    assert plant_seed(plant, 5) == (5, "--seed")
    assert plant_seed(Plant.default(), None) == (Plant.default().disturbance.seed, "plant file")


@pytest.mark.slow      # two demo runs with their plots: about 10 s
def test_demo_uses_the_plant_files_seed_and_says_so(tmp_path, capsys):
    a = demo(tmp_path, capsys, "--plant", str(plant_file(tmp_path, 7)))
    b = demo(tmp_path, capsys, "--plant", str(plant_file(tmp_path, 8)))
    assert (a["seed"], a["seed_source"]) == (7, "plant file")
    assert (b["seed"], b["seed_source"]) == (8, "plant file")
    # the same plant but another seed: other noise, so other errors in the same window
    assert a["before"]["mae_vel"] != b["before"]["mae_vel"]
    assert "noise seed 7 (plant file)" in a["report_md"]


@pytest.mark.slow      # two demo runs with their plots: about 10 s
def test_demo_seed_option_overrides_the_plant_file(tmp_path, capsys):
    a = demo(tmp_path, capsys, "--plant", str(plant_file(tmp_path, 7)), "--seed", "3")
    b = demo(tmp_path, capsys, "--plant", str(plant_file(tmp_path, 8)), "--seed", "3")
    assert (a["seed"], a["seed_source"]) == (b["seed"], b["seed_source"]) == (3, "--seed")
    assert a["before"] == b["before"]           # the files differ only in the seed it overrides
    assert "noise seed 3 (--seed)" in a["report_md"]


@pytest.mark.parametrize("argv, expect", [([], "seed 9 (plant file)"),
                                          (["--seed", "4"], "seed 4 (--seed)")])
def test_emulate_start_line_says_which_seed_it_runs(tmp_path, argv, expect):
    """`servotune emulate` in its own process (as a user starts it), stopped with SIGINT."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "emulate", "--interface", "virtual", "--channel",
         f"seed-{tmp_path.name}", "--node-id", "3", "--timing", "sync", "--plant",
         str(plant_file(tmp_path, 9)), *argv],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert f", {expect}," in first or f", {expect} " in first, first
    assert proc.returncode == 0
