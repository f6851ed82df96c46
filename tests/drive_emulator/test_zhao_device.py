"""The "zhao" plant kind behind the CANopen device, driven by the `canopen` library.

Independent expectations: the step response and its integral from the partial fractions of the
transfer function of docs/identification.md (numpy roots, no matrix exponential), the Bode
value from ``zhao.frequency_response`` (the polynomial ratio), the mode bits of CiA 402, the
spec's bus units (um/s, 2^20 counts per revolution, 20 mm lead).
"""

from __future__ import annotations

import math

import canopen
import numpy as np
import pytest

from drive_emulator.axis import AxisMode
from drive_emulator.log import decode_records
from drive_emulator.plant import Plant
from drive_emulator.zhao import ZhaoDrive, ZhaoParams, frequency_response, transfer_function
from drive_emulator.zhao_axis import ZHAO_SERVO_RATE_HZ, ZhaoAxis
from tests.drive_emulator.test_scope import GEN, TRACE, Peer, abort_code, phasor

LEAD_MM = 20.0
UM_S_PER_RADPS = LEAD_MM * 1000.0 / (2 * math.pi)


def zhao_plant(**zhao) -> Plant:
    return Plant.from_dict({"model": {"kind": "zhao"}, "zhao": zhao})


@pytest.fixture
def peer():
    made = []

    def make(**zhao) -> Peer:
        p = Peer(plant=zhao_plant(**zhao))
        made.append(p)
        p.write(0x1006, 0, "I", 1000)             # 1 ms per SYNC, as the cyclic runtime
        return p

    yield make
    for p in made:
        p.close()


def step_and_ramp_response(t: np.ndarray, p: ZhaoParams = ZhaoParams()):
    """omega(t) and theta(t) for a unit step of vel_cmd at t = 0, from the residues of
    H(s) / s and H(s) / s^2 at the simple poles of the denominator."""
    num, den = transfer_function(p)
    poles = np.roots(den)
    dden = np.polyder(den)
    dc = num[-1] / den[-1]
    w = np.full(t.shape, dc, dtype=complex)
    th = dc * t.astype(complex)
    for pk in poles:
        r = np.polyval(num, pk) / np.polyval(dden, pk)
        w += r / pk * np.exp(pk * t)
        th += r / pk ** 2 * (np.exp(pk * t) - 1.0)
    # the double pole at 0 adds H(0) t + H'(0); theta(0) = 0 makes H'(0) = -sum r / p^2
    return w.real, th.real


def test_zhao_drive_advertises_pv_and_csv_only_and_the_feed(peer):
    p = peer(noise_radps=0.0)
    assert p.read(0x6502, 0, "I") == (1 << 2) | (1 << 8)         # CiA 402: bit 2 PV, bit 8 CSV
    assert p.read(0x6092, 1, "I") == 20000
    assert p.read(0x6092, 2, "I") == 1


@pytest.mark.parametrize("mode", [1, 8, 10, -1, 6])
def test_zhao_drive_refuses_other_modes_0x06090030(peer, mode):
    p = peer(noise_radps=0.0)
    assert abort_code(lambda: p.write(0x6060, 0, "b", mode)) == 0x06090030
    p.write(0x6060, 0, "b", 3)
    assert p.read(0x6061, 0, "b") == 3


def test_feed_follows_the_zhao_lead_not_the_transmission_section(peer):
    p = peer(lead_mm=5.0)
    assert p.read(0x6092, 1, "I") == 5000


def test_csv_step_follows_the_transfer_function_step_response_with_dc_gain_one(peer):
    p = peer(noise_radps=0.0)
    p.enable(9)
    target_um_s = 50000
    p.write(0x60FF, 0, "i", target_um_s)
    cmd_radps = target_um_s / UM_S_PER_RADPS
    total = 0
    for n in (3, 7, 20, 300):                        # SYNCs of 1 ms
        p.syncs(n - total)
        total = n
        w, th = step_and_ramp_response(np.array([n * 1e-3]))
        vel = p.read(0x606C, 0, "i")
        assert vel == pytest.approx(w[0] * cmd_radps * UM_S_PER_RADPS, abs=1.0)
        counts = p.read(0x6063, 0, "i")
        assert abs(counts - th[0] * cmd_radps * 2 ** 20 / (2 * math.pi)) <= 1.0
    assert p.read(0x606C, 0, "i") == pytest.approx(target_um_s, abs=1)   # DC gain 1
    assert p.read(0x6041, 0, "H") & 0x0400                                # target reached


def test_pv_ramps_the_command_with_profile_acceleration(peer):
    p = peer(noise_radps=0.0)
    p.write(0x6083, 0, "I", 1_000_000)              # 1 m/s^2
    p.enable(3)
    p.write(0x60FF, 0, "i", 40000)
    p.syncs(10)
    assert p.read(0x606B, 0, "i") == 10000           # 1 m/s^2 x 10 ms
    p.syncs(50)
    assert p.read(0x606B, 0, "i") == 40000


def test_zhao_sine_10hz_trace_matches_the_transfer_function(peer):
    p = peer(noise_radps=0.0)
    p.enable(9)
    f = 10.0
    p.write(GEN, 2, "I", 10000)
    p.write(GEN, 3, "H", 500)
    p.write(TRACE, 2, "I", 1000)                     # 0.5 s at 2 kHz: 5 whole periods
    p.write(GEN, 4, "B", 1)
    p.syncs(1000)
    assert p.read(GEN, 5, "B") == 3
    x = p.trace(block=True)
    assert x.shape == (1000, 2)
    t = (np.arange(1000) + 1) / 2000.0
    h = phasor(t, x[:, 1], f) / phasor(t, x[:, 0], f)
    truth = frequency_response(ZhaoParams(), np.array([f]))[0]
    assert 20 * math.log10(abs(h) / abs(truth)) == pytest.approx(0.0, abs=0.05)
    assert math.degrees(np.angle(h / truth)) == pytest.approx(0.0, abs=0.2)


def test_zhao_trace_at_8khz_and_disable_mid_run_aborts(peer):
    p = peer(noise_radps=0.0)
    p.write(TRACE, 1, "I", 8000)
    p.write(GEN, 2, "I", 3_999_999)                  # just below 4 kHz Nyquist: accepted
    assert abort_code(lambda: p.write(GEN, 2, "I", 4_000_000)) == 0x06090031
    p.write(GEN, 2, "I", 50_000)
    p.enable(3)
    p.write(GEN, 3, "H", 0)
    p.write(GEN, 4, "B", 1)
    p.syncs(2)
    assert p.read(TRACE, 3, "I") == 16               # 8 kHz: 8 samples per 1 ms SYNC
    p.write(0x6040, 0, "H", 0x06)                    # shutdown: leaves OPERATION ENABLED
    assert p.read(GEN, 5, "B") == 4


def test_zhao_log_records_every_100ms_with_the_measured_velocity(peer):
    p = peer(noise_radps=0.0)
    p.enable(9)
    p.write(0x60FF, 0, "i", 20000)
    p.syncs(1000)
    recs = decode_records(p.upload(0x2F10, 2, block=True))
    assert recs["t_ms"].tolist()[:10] == [100 * (k + 1) for k in range(10)]
    assert recs["act_vel"][-1] == pytest.approx(20.0, abs=1e-3)      # mm/s
    assert recs["cmd_vel"][-1] == pytest.approx(20.0, abs=1e-9)


# ---- the axis against the model ----------------------------------------------------------------
def test_zhao_axis_equals_zhao_drive_step_by_step_with_noise_and_seed():
    plant = zhao_plant(noise_radps=0.05)
    axis = ZhaoAxis(plant, seed=3)
    drive = ZhaoDrive(ZhaoParams(), rate_hz=ZHAO_SERVO_RATE_HZ, noise_radps=0.05, seed=3)
    axis.set_enabled(True)
    axis.set_mode(AxisMode.VELOCITY)
    mm_per_rad = LEAD_MM / (2 * math.pi)
    for k in range(9000):                             # past one noise block
        cmd_mm_s = 10.0 if k < 4000 else -3.0
        axis.set_velocity_target(cmd_mm_s)
        axis.run_steps(1)
        y = drive.step(cmd_mm_s / mm_per_rad)
        assert axis.act_vel_mm_s == pytest.approx(y * mm_per_rad, rel=1e-9, abs=1e-12)
    assert axis.motor_pos_mm == pytest.approx(drive.position_rad * mm_per_rad, rel=1e-9)


def test_zhao_axis_sine_equals_zhao_drive_run_sine():
    axis = ZhaoAxis(zhao_plant(noise_radps=0.0))
    axis.set_enabled(True)
    axis.set_mode(AxisMode.VELOCITY)
    amp_mm_s, f = 12.0, 37.0
    axis.start_sine(amp_mm_s, f)
    got = []
    for _ in range(400):
        axis.run_steps(1)
        got.append(axis.act_vel_mm_s)
    drive = ZhaoDrive(ZhaoParams(), rate_hz=ZHAO_SERVO_RATE_HZ, noise_radps=0.0)
    mm_per_rad = LEAD_MM / (2 * math.pi)
    _, cmd, meas = drive.run_sine(amp_mm_s / mm_per_rad, f, 400)
    assert np.allclose(got, meas * mm_per_rad, rtol=1e-9, atol=1e-12)
    assert axis.sine_mm_s == pytest.approx(cmd[-1] * mm_per_rad, rel=1e-9)


def test_zhao_axis_refuses_test_run_and_keeps_drive_parameters():
    from drive_emulator.params import DriveParams
    from drive_emulator.programs import ProgramError, TestRunConfig
    axis = ZhaoAxis(zhao_plant())
    with pytest.raises(ProgramError):
        axis.start_program(TestRunConfig())
    axis.set_params(DriveParams())
    axis.run_steps(1)
    assert axis.param_set == 1
    assert axis.servo_dt_s == 1 / 8000


def test_overspeed_fault_during_a_run_aborts_the_generator(peer):
    p = peer(noise_radps=0.0)
    p.enable(9)
    p.write(GEN, 1, "I", 10_000_000)                 # 10 m/s: far above 6000 rpm = 2 m/s
    p.write(GEN, 2, "I", 2000)
    p.write(GEN, 3, "H", 0)
    p.write(GEN, 4, "B", 1)
    p.syncs(100)
    assert p.read(0x603F, 0, "H") == 0x8400
    assert p.read(GEN, 5, "B") == 4
    assert p.read(0x6041, 0, "H") & 0x4F in (0x08, 0x0F)   # FAULT or FAULT REACTION ACTIVE


def test_csv_by_rpdo3_and_counts_by_tpdo4_at_each_sync_one_cycle_apart(peer):
    """The cyclic runtime's contract: RPDO3 (0x60FF) applied at the next SYNC, TPDO4 (0x6063)
    sampled at each SYNC before the drive advances 0x1006 = 1 ms."""
    import struct
    import time
    from tests.drive_emulator.test_scope import NODE
    p = peer(noise_radps=0.0)
    p.write(0x1803, 1, "I", 0x80000480 + NODE)      # TPDO4 invalid while it is mapped
    p.write(0x1A03, 0, "B", 0)
    p.write(0x1A03, 1, "I", 0x60630020)
    p.write(0x1A03, 0, "B", 1)
    p.write(0x1803, 2, "B", 1)                      # synchronous, every SYNC
    p.write(0x1803, 1, "I", 0x480 + NODE)
    p.enable(9)
    got: list[int] = []
    p.network.subscribe(0x480 + NODE, lambda cob, data, ts: got.append(
        struct.unpack("<i", bytes(data))[0]))
    p.network.send_message(0x000, bytes([0x01, NODE]))        # NMT start: PDOs on
    p.read(0x6041, 0, "H")
    target_um_s = 30000
    p.network.send_message(0x400 + NODE, struct.pack("<i", target_um_s))   # RPDO3
    p.syncs(12)
    end = time.monotonic() + 3.0
    while len(got) < 12 and time.monotonic() < end:
        time.sleep(0.005)
    assert len(got) == 12
    cmd_radps = target_um_s / UM_S_PER_RADPS
    _, th = step_and_ramp_response(np.arange(12) * 1e-3)    # SYNC k shows t = (k - 1) ms
    expected = np.floor(th * cmd_radps * 2 ** 20 / (2 * math.pi) + 1e-9)
    assert np.max(np.abs(np.array(got) - expected)) <= 1
    assert got[0] == 0 and got[1] > 0
