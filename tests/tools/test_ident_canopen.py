"""Identification over CANopen: the sweep client against the emulated drive on the virtual bus.

The drive runs in sync timing, so the sweep is deterministic. The truth the zhao identification
is compared with is the drive model's own transfer function (drive_emulator.zhao), computed from
its parameters, not from anything the sweep produced.
"""

from __future__ import annotations

import json
import math

import can
import numpy as np
import pytest

from drive_emulator import DriveEmulator
from drive_emulator.plant import Plant
from drive_emulator.zhao import ZhaoParams, frequency_response
from protocol.od import DataType
from tools.cli import main
from tools.ident.jobs import identify_job
from tools.model.document import default_datasheet
from tools.model.pipeline import SweepConfig
from tools.ident.sweep_canopen import SweepRefused, prepare_drive, sweep_over_canopen
from tools.model.tffit import true_groups
from tools.links.canopen import CanopenLink
from tools.profiles.profile import DriveProfile

NODE = 1


def zhao_plant(noise_radps: float = 0.05) -> Plant:
    return Plant.from_dict({"model": {"kind": "zhao"}, "zhao": {"noise_radps": noise_radps}})


class Rig:
    def __init__(self, channel: str, plant: Plant | None = None, seed: int = 5) -> None:
        self.channel = channel
        self.drive_bus = can.Bus(interface="virtual", channel=self.channel)
        self.master_bus = can.Bus(interface="virtual", channel=self.channel,
                                  receive_own_messages=True)
        self.emulator = DriveEmulator(self.drive_bus, node_id=NODE, plant=plant, timing="sync",
                                      seed=seed).start()
        self.link = CanopenLink(self.master_bus, NODE, DriveProfile.default(),
                                interface_desc=f"virtual:{self.channel}", lockstep=True)
        self.link.connect()

    def close(self) -> None:
        try:
            self.link.close()
        finally:
            self.emulator.stop()
            self.master_bus.shutdown()
            self.drive_bus.shutdown()


@pytest.fixture
def rig(new_channel):
    r = Rig(new_channel("ident-canopen"))
    yield r
    r.close()


@pytest.fixture(scope="module")
def zhao_identified(tmp_path_factory, new_channel):
    r = Rig(new_channel("ident-canopen"), zhao_plant(0.05), seed=9)
    out = tmp_path_factory.mktemp("identify")
    try:
        ds, st = default_datasheet()
        doc = identify_job(r.link, out, SweepConfig(), ds, st)
        sw = r.link.statusword()
    finally:
        r.close()
    return doc, out, sw


def test_zhao_sweep_over_canopen_recovers_the_true_transfer_function(zhao_identified):
    doc, _, _ = zhao_identified
    num, den = np.array(doc["model"]["num"]), np.array(doc["model"]["den"])
    f = np.logspace(0, math.log10(50.0), 200)
    s = 2j * np.pi * f
    h_fit = np.polyval(num, s) / np.polyval(den, s)
    h_true = frequency_response(ZhaoParams(), f)
    assert np.max(np.abs(20 * np.log10(np.abs(h_fit / h_true)))) < 0.5
    assert np.max(np.abs(np.degrees(np.angle(h_fit / h_true)))) < 6.0
    assert doc["fit"]["max_amp_err_db"] < 0.5 and doc["fit"]["max_phase_err_deg"] < 6.0


def test_zhao_sweep_over_canopen_gives_the_groups_within_5_percent(zhao_identified):
    doc, _, _ = zhao_identified
    truth = true_groups(ZhaoParams())
    for k in ("alpha_ratio", "drive_gain_per_v_s3", "emf_gain_per_s2", "elec_pole_per_s"):
        assert doc["groups"][k] == pytest.approx(getattr(truth, k), rel=0.05), k
    assert doc["physical"]["solved"]["stator_inductance_h"] == pytest.approx(
        ZhaoParams().stator_inductance_h, rel=0.05)


def test_identify_writes_model_and_bode_and_leaves_the_drive_switched_off(zhao_identified):
    doc, out, statusword = zhao_identified
    on_disk = json.loads((out / "model.json").read_text())
    assert on_disk["model"] == doc["model"]
    assert (out / "bode.png").stat().st_size > 1000
    assert doc["sweep"]["frequencies"] == 20 and doc["sweep"]["trace_rate_hz"] == 2000
    assert statusword & 0x6F != 0x27            # not OPERATION ENABLED after the job


def test_sweep_on_a_drive_not_enabled_is_refused_with_its_state(rig):
    with pytest.raises(SweepRefused, match="OPERATION ENABLED") as e:
        sweep_over_canopen(rig.link, SweepConfig(count=2))
    assert "SWITCH ON DISABLED" in str(e.value)


def test_sweep_in_a_position_mode_is_refused_by_the_drive_with_a_clear_message(rig):
    rig.link.write_object(0x6060, 0, 1, DataType.INTEGER8)      # profile position
    rig.link.enable()
    with pytest.raises(SweepRefused, match="velocity mode") as e:
        sweep_over_canopen(rig.link, SweepConfig(count=2, f_min_hz=5.0, f_max_hz=10.0))
    assert "0x08000022" in str(e.value)


def test_sweep_above_the_trace_nyquist_limit_is_refused_before_it_starts(rig):
    prepare_drive(rig.link)
    with pytest.raises(SweepRefused, match="Nyquist limit 500 Hz"):
        sweep_over_canopen(rig.link, SweepConfig(f_max_hz=600.0), rate_hz=1000)
    assert rig.link.read_object(0x2F20, 5, DataType.UNSIGNED8) == 0     # never started


def test_sweep_point_longer_than_the_trace_buffer_is_refused_before_it_starts(rig):
    prepare_drive(rig.link)
    capacity = rig.link.read_object(0x2F30, 4, DataType.UNSIGNED32)
    # two periods of 0.05 Hz at 2 kHz are 80,000 samples
    with pytest.raises(SweepRefused, match=f"trace buffer holds \\({capacity}\\)"):
        sweep_over_canopen(rig.link, SweepConfig(f_min_hz=0.05, f_max_hz=1.0, count=3))
    assert rig.link.read_object(0x2F20, 5, DataType.UNSIGNED8) == 0


def test_trace_rate_that_does_not_divide_the_servo_rate_is_refused(rig):
    prepare_drive(rig.link)
    with pytest.raises(SweepRefused, match="divide the drive's servo rate"):
        sweep_over_canopen(rig.link, SweepConfig(count=2), rate_hz=1999)


def test_identify_command_with_f_max_above_nyquist_exits_2_and_names_the_limit(
        capsys, emulated_drive):
    drive = emulated_drive("ident-cli", node_id=NODE, plant=zhao_plant(), timing="sync")
    rc = main(["identify", "-i", "virtual", "-c", drive.channel, "--lockstep", "--f-max", "1500",
               "--quiet"])
    drive.emulator.stop()
    err = capsys.readouterr().err
    assert rc == 2
    assert "Nyquist limit 1000 Hz" in err and "Traceback" not in err
    assert drive.emulator.state.name != "OPERATION_ENABLED"      # switched off again


def test_identify_interrupted_mid_sweep_leaves_the_generator_stopped_and_the_drive_off(
        rig, tmp_path):
    calls = []

    def interrupt_at_second_point(line: str) -> None:
        calls.append(line)
        if line.startswith("sweep 2/"):
            raise KeyboardInterrupt            # what Ctrl-C raises in the main thread

    ds, st = default_datasheet()
    with pytest.raises(KeyboardInterrupt):
        identify_job(rig.link, tmp_path, SweepConfig(count=4, f_min_hz=5.0), ds, st,
                     progress=interrupt_at_second_point)
    assert rig.link.read_object(0x2F20, 5, DataType.UNSIGNED8) in (0, 3, 4)   # not running
    assert rig.link.read_object(0x60FF, 0, DataType.INTEGER32) == 0
    assert rig.link.statusword() & 0x6F != 0x27                              # not enabled
    assert not (tmp_path / "model.json").exists()                            # no half result
