"""The fast look (DriveLink.fast_look -> FastLook) over SimLink and over CANopen.

Over CANopen the emulated drive runs in sync timing on a python-can virtual bus in this process
(tests/conftest.py's emulated_drive); the link is lockstep, so both links simulate the same
servo cycles in the same order and must give the same float32 samples. The physics references
are the plant file's own resonance and a quiet rigid plant; a drive without the capture object
is the canopen library's LocalNode, an independent CANopen server.
"""

from __future__ import annotations

from pathlib import Path

import canopen
import numpy as np
import pytest

from drive_emulator.plant import Plant
from tools.emulated.simlink import SimLink
from tools.links.base import DriveLink, FastLook, LinkError, fast_look_plan
from tools.links.canopen import CanopenLink
from tools.links.modbus import ModbusLink
from tools.profiles.profile import DriveProfile

ROOT = Path(__file__).resolve().parents[2]
RESONANT = Plant.from_toml(ROOT / "drive_emulator" / "resonant_plant.toml")
QUIET = Plant.from_dict({"load": {"resonance_hz": 0.0}})       # rigid: no mode to ring


def running(link: DriveLink, lead_s: float = 2.0) -> DriveLink:
    """The constant-speed test run, ``lead_s`` into it (on the 400 mm/s plateau)."""
    link.start_program("constant")
    link.enable()
    link.advance(lead_s)
    return link


@pytest.fixture
def canopen_link(emulated_drive):
    made = []

    def make(plant: Plant) -> CanopenLink:
        drive = emulated_drive("fastlook", node_id=1, timing="sync", seed=1, plant=plant)
        link = CanopenLink(drive.bus(), 1, DriveProfile.default(), lockstep=True,
                           interface_desc=f"virtual:{drive.channel}")
        link.connect()
        made.append(link)
        return link

    yield make
    for link in made:
        link.close()


def test_fast_look_over_simlink_and_canopen_gives_the_same_samples(canopen_link):
    sim = running(SimLink(RESONANT, seed=1)).fast_look(1.0)
    bus = running(canopen_link(RESONANT)).fast_look(1.0)
    assert sim.rate_hz == bus.rate_hz == 2000.0 and sim.n_samples == bus.n_samples == 2000
    for name in ("vel_err_mm_s", "torque_pct", "cmd_vel_mm_s"):
        assert np.array_equal(getattr(sim, name), getattr(bus, name)), name
    assert sim.vel_err_rms_mm_s == bus.vel_err_rms_mm_s
    assert sim.dominant_hz == bus.dominant_hz
    assert sim.torque_ripple_pct == bus.torque_ripple_pct


def test_fast_look_finds_the_resonant_plant_oscillation_at_its_resonance():
    look = running(SimLink(RESONANT, seed=1)).fast_look(1.0)
    f_res = RESONANT.load.resonance_hz
    # the factory set rings the 300 Hz mode (docs/emulator_physics.md); the closed loop's
    # oscillation sits a few per cent above the free two-mass resonance
    assert look.dominant_hz == pytest.approx(f_res, rel=0.06)
    assert look.vel_err_rms_mm_s > 100.0
    assert look.torque_ripple_pct > 50.0                    # the torque swings with it
    # cross-check against a plain FFT of the same samples: the strongest bin above 5 Hz
    e = look.vel_err_mm_s - look.vel_err_mm_s.mean()
    spec = np.abs(np.fft.rfft(e * np.hanning(e.size)))
    freqs = np.fft.rfftfreq(e.size, 1.0 / look.rate_hz)
    k = 5 + int(np.argmax(spec[5:]))
    assert abs(look.dominant_hz - freqs[k]) <= 0.5 * (freqs[1] - freqs[0])


def test_fast_look_on_a_quiet_plant_gives_a_small_rms_and_ripple():
    look = running(SimLink(QUIET, seed=1)).fast_look(1.0)
    assert look.vel_err_rms_mm_s < 0.01 * 400.0              # under 1 % of the speed
    assert look.torque_ripple_pct < 1.0
    assert abs(float(np.mean(look.cmd_vel_mm_s)) - 400.0) < 1e-3     # on the plateau


@pytest.mark.parametrize("side", ["sim", "bus"])
def test_fast_look_advances_like_advance_and_the_log_keeps_its_sequence(side, canopen_link):
    """A fast look of 2 s is 2 s of drive time: 20 new 100 ms records, contiguous, the same
    records as a twin link that only advanced."""
    def make():
        return SimLink(RESONANT, seed=1) if side == "sim" else canopen_link(RESONANT)

    looked, plain = running(make()), running(make())
    _, newest = looked.log_bounds()
    assert looked.fast_look(2.0).n_samples == 4000
    plain.advance(2.0)
    looked.advance(0.5)
    plain.advance(0.5)
    recs = looked.read_log(0, 1000)
    twin = plain.read_log(0, 1000)
    assert np.array_equal(np.diff(recs["seq"].astype(np.int64)), np.ones(len(recs) - 1))
    assert recs["seq"][-1] == newest + 25
    assert np.all(np.diff(recs["t_ms"].astype(np.int64)) == 100)
    assert np.array_equal(recs, twin)


def test_fast_look_plan_uses_the_servo_rate_or_a_whole_hz_fraction_that_fits():
    assert fast_look_plan(1.0, 2000.0, 16384) == (2000, 2000)
    assert fast_look_plan(10.0, 2000.0, 16384) == (1000, 10000)      # 20000 do not fit
    assert fast_look_plan(100.0, 2000.0, 16384) == (125, 12500)      # 2000/16 fits
    assert fast_look_plan(0.5, 8000.0, 16384) == (8000, 4000)
    with pytest.raises(LinkError):
        fast_look_plan(0.0, 2000.0, 16384)
    with pytest.raises(LinkError):
        fast_look_plan(1.0, 2000.5, 16384)          # no whole-Hz fraction of it exists


def test_fast_look_of_a_drive_without_the_capture_object_is_none(new_channel):
    """A CANopen server with no 0x2F31 (the canopen library's LocalNode) aborts the read;
    the link says it has no fast look, once and for all."""
    channel = new_channel("nocapture")
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    od = canopen.ObjectDictionary()
    od.add_object(canopen.objectdictionary.ODVariable("Device type", 0x1000))
    od[0x1000].data_type = canopen.objectdictionary.UNSIGNED32
    network.create_node(4, od)
    import can
    bus = can.Bus(interface="virtual", channel=channel)
    link = CanopenLink(bus, 4, DriveProfile.default())
    try:
        assert link.fast_look(0.5) is None
        assert link.fast_look(0.5) is None
    finally:
        link._port.close()
        bus.shutdown()
        network.disconnect()


def test_modbus_link_has_no_fast_look():
    # the register map carries no capture window (docs/modbus.md): the default None
    assert ModbusLink.fast_look is DriveLink.fast_look


def test_fast_look_record_refuses_arrays_of_different_lengths():
    with pytest.raises(ValueError):
        FastLook(2000.0, np.zeros(3), np.zeros(2), np.zeros(3))


def test_fast_look_over_canopen_against_a_wall_clock_drive(emulated_drive):
    """Not lockstep: the link asks for seconds x servo rate samples, waits that long on the
    wall clock (as ``advance`` does) and then for the drive's DONE. The drive runs 10 times
    faster than real time here, so it is done before the wait is over."""
    drive = emulated_drive("fastlook-rt", node_id=1, timing="realtime", speed=10.0,
                           plant=RESONANT)
    link = CanopenLink(drive.bus(), 1, DriveProfile.default(), lockstep=False,
                       interface_desc=f"virtual:{drive.channel}")
    link.connect()
    try:
        link.start_program("constant")
        link.enable()
        look = link.fast_look(0.2)
    finally:
        link.close()
    assert look.rate_hz == 2000.0 and look.n_samples == 400
    assert np.all(np.isfinite(look.vel_err_mm_s)) and look.vel_err_rms_mm_s > 0.0
