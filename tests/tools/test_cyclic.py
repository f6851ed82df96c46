"""The cyclic CSV runtime (tools.master.cyclic) against the emulated drive on python-can's virtual bus.

The drive runs in sync timing (each SYNC advances it by 0x1006), so every run is deterministic.
Expected values come from outside the runtime: the `canopen` library reads the drive's PDO
set-up, a separate listener bus sees the frames, the RPDO values are converted by hand, the
commands are recomputed by firmware_py.pdff.pdff_reference from the positions in the TPDOs.
"""

from __future__ import annotations

import dataclasses
import math
import threading

import can
import canopen
import numpy as np
import pytest

from drive_emulator import DriveEmulator
from drive_emulator.device import State
from drive_emulator.plant import Plant
from drive_emulator.zhao import ZhaoDrive, ZhaoParams
from firmware_py.pdff import PdffError, pdff_reference
from tools.master.cyclic import (BlockStopped, CyclicCsvRuntime, CyclicError, DriveFault, GainError,
                          SetupError)
from tools.emulated.offline import run_on_drive
from tools.model.simulate import Gains, Trajectory, move_345
from tools.links.base import DriveLost

NODE = 3
LEAD_MM = 20.0                    # the default plant's screw lead (the drive has no 0x6092 yet)
FEED_UM = LEAD_MM * 1000.0
SYNC_ID, TPDO4_ID, RPDO3_ID = 0x080, 0x480 + NODE, 0x400 + NODE
MASTER_IDS = {0x000, 0x080, 0x200 + NODE, 0x300 + NODE, 0x400 + NODE, 0x500 + NODE, 0x600 + NODE}
MODERATE = Gains(kp_per_s=40.0, kd=0.1, kaff_s=0.01)   # stable on the default plant


class Rig:
    """An emulated drive, the runtime's bus and a listener bus on one fresh virtual channel."""

    def __init__(self, channel: str, timing: str = "sync", plant=None) -> None:
        self.channel = channel
        self.drive_bus = can.Bus(interface="virtual", channel=self.channel)
        self.emulator = DriveEmulator(self.drive_bus, node_id=NODE, timing=timing, plant=plant)
        self.master_bus = can.Bus(interface="virtual", channel=self.channel)
        self.listen_bus = can.Bus(interface="virtual", channel=self.channel)
        self.emulator.start()

    def runtime(self, **kwargs) -> CyclicCsvRuntime:
        kwargs.setdefault("interface_desc", f"virtual:{self.channel}")
        return CyclicCsvRuntime(self.master_bus, NODE, **kwargs)

    def frames(self) -> list[tuple[int, bytes]]:
        """Every frame the listener received since the last call."""
        out = []
        while True:
            msg = self.listen_bus.recv(0.0)
            if msg is None:
                return out
            out.append((msg.arbitration_id, bytes(msg.data)))

    def close(self) -> None:
        self.emulator.stop()
        for bus in (self.listen_bus, self.master_bus, self.drive_bus):
            bus.shutdown()


@pytest.fixture
def rig(new_channel):
    r = Rig(new_channel("cyclic"))
    yield r
    r.close()


def _by_hand_um_per_s(radps: float) -> int:
    return int(round(radps * FEED_UM / (2.0 * math.pi)))


# ---- PDO set-up seen by an independent peer ---------------------------------------------------

def test_setup_maps_tpdo4_to_0x6063_type_1_and_teardown_restores_it_seen_by_canopen(rig):
    network = canopen.Network()
    network.connect(interface="virtual", channel=rig.channel)
    try:
        peer = network.add_node(NODE, canopen.ObjectDictionary())

        def u32(index, sub):
            return int.from_bytes(peer.sdo.upload(index, sub), "little")

        def u8(index, sub):
            return peer.sdo.upload(index, sub)[0]

        keys = [(0x1A03, 0), (0x1A03, 1), (0x1803, 1), (0x1803, 2), (0x1006, 0), (0x6060, 0)]
        before = {k: u32(*k) if k[0] not in (0x6060,) else u8(*k) for k in keys}
        assert before[(0x1803, 1)] & (1 << 31)          # TPDO4 is free and not valid
        rt = rig.runtime()
        rt.setup()
        # The peer's SDO client hears the runtime's SDO answers too (same COB-IDs); canopen
        # drops what is queued when it sends its next request, but its notifier thread may
        # still be delivering the runtime's last answer: let it arrive before the peer asks.
        threading.Event().wait(0.2)
        try:
            assert u8(0x1A03, 0) == 1
            assert u32(0x1A03, 1) == 0x60630020          # 0x6063 sub 0, 32 bits
            assert u8(0x1803, 2) == 1                    # synchronous, every SYNC
            assert u32(0x1803, 1) & 0x7FF == 0x480 + NODE
            assert not u32(0x1803, 1) & (1 << 31)        # valid
            assert u32(0x1006, 0) == 1000                # 1 ms in us
            assert u32(0x1602, 1) == 0x60FF0020 and u8(0x1402, 2) == 1
            assert peer.sdo.upload(0x6061, 0)[0] == 9    # CSV
            assert int.from_bytes(peer.sdo.upload(0x6041, 0), "little") & 0x6F == 0x27
        finally:
            rt.teardown()
            rt.close()
        threading.Event().wait(0.2)          # as above, after the runtime's teardown
        after = {k: u32(*k) if k[0] not in (0x6060,) else u8(*k) for k in keys}
        assert after == before
        sw = int.from_bytes(peer.sdo.upload(0x6041, 0), "little")
        assert sw & 0x6F == 0x21                         # READY TO SWITCH ON
        assert rig.emulator.nmt_state == 0x7F            # pre-operational, as found
    finally:
        network.disconnect()


def test_teardown_leaves_an_operational_drive_operational(rig):
    rig.master_bus.send(can.Message(arbitration_id=0, data=bytes([0x01, NODE]),
                                    is_extended_id=False))
    for _ in range(200):
        if rig.emulator.nmt_state == 0x05:
            break
        threading.Event().wait(0.005)
    assert rig.emulator.nmt_state == 0x05
    with rig.runtime():
        pass
    assert rig.emulator.nmt_state == 0x05


# ---- the cycle ------------------------------------------------------------------------------

def test_lockstep_cycle_is_sync_tpdo4_rpdo3_and_rpdo_is_the_block_command_by_hand(rig):
    traj = move_345("m", 0.5, 0.05, dwell_s=0.01)
    with rig.runtime() as rt:
        rig.frames()
        res = rt.run(traj, MODERATE)
        frames = [f for f in rig.frames() if f[0] in (SYNC_ID, TPDO4_ID, RPDO3_ID)]
    n = traj.pos_rad.size
    ids = [f[0] for f in frames]
    # n cycles of SYNC, TPDO4, RPDO3, then the closing command 0
    assert ids == [SYNC_ID, TPDO4_ID, RPDO3_ID] * n + [RPDO3_ID]
    tpdo = [int.from_bytes(frames[3 * k + 1][1], "little", signed=True) for k in range(n)]
    rpdo = [int.from_bytes(frames[3 * k + 2][1], "little", signed=True) for k in range(n)]
    assert all(len(frames[3 * k + 2][1]) == 4 for k in range(n))
    # positions: counts relative to the first TPDO, 2^20 counts per revolution
    act = (np.array(tpdo) - tpdo[0]) * 2.0 * math.pi / 2 ** 20
    np.testing.assert_array_equal(res.act_pos_rad, act)
    # the block's commands recomputed by the reference law, and converted by hand
    ref, _ = pdff_reference(traj.pos_rad, traj.vel_radps, traj.acc_radps2, act, MODERATE.kp_per_s,
                            MODERATE.kd, MODERATE.kaff_s, 0.001, 300.0)
    np.testing.assert_allclose(res.vel_cmd_radps, ref, rtol=0, atol=1e-9)
    assert rpdo == [_by_hand_um_per_s(v) for v in res.vel_cmd_radps]
    assert int.from_bytes(frames[-1][1], "little", signed=True) == 0
    assert rt.stats.cycles == n and rt.stats.tpdo_missing == 0


def test_cascade_move_of_half_a_radian_follows_and_ends_disabled_with_command_zero(rig):
    # PD + Kaff has no velocity feed-forward: the lag is about v / Kp (peak 2.3 rad/s here)
    traj = move_345("move", 0.5, 0.4, dwell_s=0.1)
    with rig.runtime() as rt:
        res = rt.run(traj, MODERATE)
        assert rig.emulator.state is State.OPERATION_ENABLED      # no fault during the run
        second = rt.run(move_345("back", -0.5, 0.4, dwell_s=0.1), MODERATE)
    err = np.max(np.abs(res.error_rad))
    assert err < 0.2 * 0.5                                        # well below the move
    assert abs(res.act_pos_rad[-1] - 0.5) < 0.01
    assert res.act_pos_rad[0] == 0.0
    # the second run's origin is where the first one stopped
    assert second.act_pos_rad[0] == 0.0 and abs(second.act_pos_rad[-1] + 0.5) < 0.01
    od = rig.emulator.dictionary
    assert rig.emulator.state is State.READY_TO_SWITCH_ON
    assert od.get(0x60FF) == 0 and od.get(0x603F) == 0
    assert not rig.emulator.axis.enabled


# ---- errors ---------------------------------------------------------------------------------

@pytest.mark.parametrize("gains, name", [
    (Gains(-1.0, 0.5, 0.0), "kp_per_s"),
    (Gains(50.0, math.nan, 0.0), "kd"),
    (Gains(50.0, 0.5, math.inf), "kaff_s"),
])
def test_run_with_negative_or_nonfinite_gain_is_refused_before_any_frame(rig, gains, name):
    with rig.runtime() as rt:
        rig.frames()
        with pytest.raises(GainError, match=name):
            rt.run(move_345("m", 0.5, 0.05), gains)
        sent = [f for f in rig.frames() if f[0] in MASTER_IDS]
        assert sent == []
        assert rt.stats.cycles == 0


def test_following_error_stops_the_run_at_its_cycle_with_command_zero(rig):
    traj = move_345("m", 0.5, 0.15)
    # all gains 0: the axis stands (to within its noise, microradians), so the error is the
    # set-point itself; the limit lies halfway between two set-points over 3 mrad apart
    expected = 45
    limit = 0.5 * (traj.pos_rad[expected - 1] + traj.pos_rad[expected])
    assert traj.pos_rad[expected] - traj.pos_rad[expected - 1] > 0.003
    with rig.runtime(max_following_error_rad=limit) as rt:
        with pytest.raises(BlockStopped) as exc:
            rt.run(traj, Gains(0.0, 0.0, 0.0))
        assert rig.emulator.dictionary.get(0x60FF) == 0
    assert exc.value.error_id is PdffError.FOLLOWING_ERROR
    assert exc.value.cycle == expected
    assert "FOLLOWING_ERROR" in str(exc.value) and f"cycle {expected}" in str(exc.value)


def test_nonfinite_set_point_stops_the_run_with_nonfinite_input_at_that_cycle(rig):
    base = move_345("m", 0.2, 0.05)
    pos = base.pos_rad.copy()
    pos[17] = math.nan
    traj = Trajectory("nan", base.period_s, pos, base.vel_radps, base.acc_radps2)
    with rig.runtime() as rt:
        rig.frames()
        with pytest.raises(BlockStopped) as exc:
            rt.run(traj, MODERATE)
        rpdo = [f for f in rig.frames() if f[0] == RPDO3_ID]
    assert exc.value.error_id is PdffError.NONFINITE_INPUT and exc.value.cycle == 17
    assert len(rpdo) == 17 + 1 and rpdo[-1][1] == bytes(4)        # 17 commands, then 0


@pytest.mark.timeout(60)
def test_drive_stopped_mid_run_raises_drive_lost_naming_node_and_interface(rig):
    syncs = []

    def killer() -> None:
        while True:
            msg = rig.listen_bus.recv(1.0)
            if msg is None:
                return
            if msg.arbitration_id == SYNC_ID:
                syncs.append(1)
                if len(syncs) == 40:
                    rig.emulator.stop()
                    return

    rt = rig.runtime(tpdo_timeout_s=0.1, lost_after_cycles=5)
    rt.setup()
    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    try:
        with pytest.raises(DriveLost) as exc:
            rt.run(move_345("long", 1.0, 5.0), MODERATE)
    finally:
        rt.teardown()          # a lost drive: nothing to restore, returns at once
        rt.close()
        thread.join(2.0)
    text = str(exc.value)
    assert f"node {NODE}" in text and rig.channel in text
    assert 40 <= rt.stats.cycles < 5000
    assert rt.stats.tpdo_missing >= 5


def test_periodic_mode_runs_every_cycle_against_a_realtime_drive(new_channel):
    r = Rig(new_channel("cyclic"), timing="realtime")
    try:
        traj = move_345("m", 0.3, 0.1, dwell_s=0.05)
        with r.runtime(lockstep=False, lost_after_cycles=100) as rt:
            res = rt.run(traj, MODERATE)
        assert rt.stats.cycles == traj.pos_rad.size
        assert rt.stats.tpdo_missing < traj.pos_rad.size // 2
        assert res.act_pos_rad[-1] > 0.15                 # it moved most of the way
    finally:
        r.close()


def test_drive_fault_mid_run_raises_drive_fault_with_the_emcy_code_and_restores_on_teardown(rig):
    # 0.3 rad step with Kp 3000 /s: the block asks for 900 rad/s, above the drive's
    # over-speed limit (6000 rpm = 628 rad/s), so the drive faults with EMCY 0x8400
    step = Trajectory("step", 0.001, np.full(200, 0.3), np.zeros(200), np.zeros(200))
    od = rig.emulator.dictionary
    keys = [(0x1803, 1), (0x1803, 2), (0x1A03, 0), (0x1A03, 1), (0x1006, 0)]
    before = [od.get(k) for k in keys]
    rt = rig.runtime(vel_limit_radps=900.0)
    rt.setup()
    try:
        with pytest.raises(DriveFault) as exc:
            rt.run(step, Gains(3000.0, 0.0, 0.0))
        assert exc.value.code == 0x8400 and "0x8400" in str(exc.value)
        assert 0 < exc.value.cycle < 200
        with pytest.raises(SetupError, match="FAULT"):
            rt.run(step, MODERATE)
    finally:
        rt.teardown()
        rt.close()
    assert od.get(0x60FF) == 0
    assert [od.get(k) for k in keys] == before


# ---- the zhao plant: the CANopen loop equals the in-process reference ------------------------

ZHAO_LOAD_KGM2 = 1.6e-3
Q_RAD = 2.0 * math.pi / 2 ** 20           # one encoder count (0x6063)
DU_RADPS = 2.0 * math.pi / FEED_UM        # one um/s of 0x60FF, in rad/s at the motor


def zhao_plant(params: ZhaoParams, noise_radps: float, load_kgm2: float) -> Plant:
    section = dataclasses.asdict(params)
    section.update(noise_radps=noise_radps, load_inertia_kgm2=load_kgm2, lead_mm=LEAD_MM)
    return Plant.from_dict({"model": {"kind": "zhao"}, "zhao": section})


def quantisation_bound_rad(params: ZhaoParams, load_kgm2: float, gains: Gains,
                           n: int = 3000) -> float:
    """Worst |measured position over the bus - reference| the two quantisations allow.

    The difference of the two loops is the linear closed loop (drive model at 1 kHz, the PD law,
    one cycle of delay) driven by the measurement error m_k of the encoder (0x6063 floors: m in
    (-q, 0]) and the rounding r_k of the command to 1 um/s (|r| <= du / 2). With h_m and h_r the
    loop's impulse responses from each to the true position, |difference of measured positions|
    <= (sum |h_m| + 1) q + sum |h_r| du / 2 (no saturation, which the test checks).
    """
    def impulse(into_measurement: bool) -> np.ndarray:
        drive = ZhaoDrive(params, rate_hz=1000.0, noise_radps=0.0, load_inertia_kgm2=load_kgm2)
        pending, y_prev, out = 0.0, None, np.empty(n)
        for k in range(n):
            p = drive.position_rad
            y = p + (1.0 if into_measurement and k == 1 else 0.0)
            y_prev = y if y_prev is None else y_prev
            u = -gains.kp_per_s * y - gains.kd * (y - y_prev) / 0.001
            y_prev = y
            out[k] = p
            pending, applied = u + (0.0 if into_measurement or k else 1.0), pending
            drive.step(applied)
        assert abs(out[-1]) < 1e-12                  # decayed: the sum is complete
        return out

    h_m, h_r = impulse(True), impulse(False)
    return (np.sum(np.abs(h_m)) + 1.0) * Q_RAD + np.sum(np.abs(h_r)) * DU_RADPS / 2.0


def test_lockstep_waits_for_a_busy_drive_and_the_loop_still_equals_run_on_drive(new_channel):
    """A TPDO timeout far shorter than the drive needs to answer a SYNC (what a busy machine does
    to the default 0.25 s): in lockstep a drive whose heartbeat comes is waited for, so no TPDO
    is missing and the run is the same run as on a quiet machine."""
    params = ZhaoParams()
    gains = Gains(310.3, 0.762, 0.0)
    r = Rig(new_channel("cyclic"), plant=zhao_plant(params, 0.0, ZHAO_LOAD_KGM2))
    try:
        traj = move_345("m", 1.0, 0.15)
        with r.runtime(tpdo_timeout_s=1e-5) as rt:
            bus = rt.run(traj, gains)
            stats = rt.stats
    finally:
        r.close()
    assert stats.tpdo_missing == 0 and stats.busy_waits > 0
    ref = run_on_drive(ZhaoDrive(params, rate_hz=1000.0, noise_radps=0.0,
                                 load_inertia_kgm2=ZHAO_LOAD_KGM2), gains, traj)
    bound = quantisation_bound_rad(params, ZHAO_LOAD_KGM2, gains)
    assert np.max(np.abs(bus.act_pos_rad - ref.act_pos_rad)) <= bound


@pytest.mark.parametrize("gains", [Gains(386.2, 2.046, 0.00278), Gains(310.3, 0.762, 0.0)])
def test_zhao_loop_over_canopen_equals_run_on_drive_within_bus_quantisation(gains, new_channel):
    params = ZhaoParams()
    r = Rig(new_channel("cyclic"), plant=zhao_plant(params, 0.0, ZHAO_LOAD_KGM2))
    try:
        traj = move_345("m", 1.0, 0.15)
        with r.runtime() as rt:
            assert rt.feed_source == "0x6092" and rt.feed_um_per_rev == FEED_UM
            bus = rt.run(traj, gains)
    finally:
        r.close()
    ref = run_on_drive(ZhaoDrive(params, rate_hz=1000.0, noise_radps=0.0,
                                 load_inertia_kgm2=ZHAO_LOAD_KGM2), gains, traj)
    assert bus.saturated_cycles == 0 and ref.saturated_cycles == 0
    bound = quantisation_bound_rad(params, ZHAO_LOAD_KGM2, gains)
    assert bound < 1e-4                               # a few counts: the comparison is tight
    diff = np.abs(bus.act_pos_rad - ref.act_pos_rad)
    assert np.max(diff) <= bound, (np.max(diff), bound)
    # and the loop moved: the comparison is not between two axes standing still
    assert np.max(np.abs(bus.act_pos_rad)) > 0.9


def test_rpdo3_not_synchronous_is_mapped_for_the_run_and_restored_after(rig):
    od = rig.emulator.dictionary
    od.set((0x1402, 2), 255)                 # a master left RPDO3 event-driven
    with rig.runtime() as rt:
        assert od.get((0x1402, 2)) == 1 and od.get((0x1602, 1)) == 0x60FF0020
        res = rt.run(move_345("m", 0.2, 0.2, dwell_s=0.05), MODERATE)
    assert abs(res.act_pos_rad[-1] - 0.2) < 0.02
    assert od.get((0x1402, 2)) == 255 and not od.get((0x1402, 1)) & (1 << 31)


@pytest.mark.parametrize("kwargs, match", [
    ({"period_s": 0.0}, "period_s"),
    ({"period_s": math.nan}, "period_s"),
    ({"period_s": 1.5e-6}, "whole number of microseconds"),
    ({"lead_mm": -1.0}, "lead_mm"),
    ({"lost_after_cycles": 0}, "lost_after_cycles"),
])
def test_constructor_refuses_bad_settings_with_the_setting_named(kwargs, match, new_channel):
    bus = can.Bus(interface="virtual", channel=new_channel("cyclic-bad"))
    try:
        with pytest.raises(CyclicError, match=match):
            CyclicCsvRuntime(bus, NODE, **kwargs)
    finally:
        bus.shutdown()
