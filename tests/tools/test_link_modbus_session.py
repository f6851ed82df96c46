"""The whole tuning session over Modbus gives a result of the same quality as over CANopen.

Same plant (the embedded default), same seed, same session options; one session through
ModbusLink, one through CanopenLink, each on a fresh emulated drive. The drive runs in realtime
timing sped up 40 times (its own clock, paced, so a session takes seconds instead of the minutes
of real time, and no link is outrun as by "free" timing on a loaded machine); for the links that
is a drive with its own time, as a real one (neither link drives its clock). The final MAE of the two sessions are compared with a margin,
because when the parameter sets land in drive time depends on the machine's load.
"""

from __future__ import annotations

import uuid

import can
import pytest

from drive_emulator.device import DriveEmulator
from drive_emulator.modbus_server import start_drive_modbus_server
from tools.links.canopen import CanopenLink
from tools.links.modbus import ModbusLink
from tools.profiles.profile import DriveProfile
from tools.session.loop import SessionOptions, TuningSession

NODE = 1
# Realtime timing sped up: the drive's own clock, 40 simulated s per wall s (a session takes
# seconds), but paced, so a link is never outrun by a drive that runs as fast as the CPU allows.
SPEED = 40.0
# the paper's method with the calibration flags the profile carried until issue 13 (a 4-window
# session that must improve: what this test compares is the link, not the method)
from tests.tools.test_tuner_plants import CALIBRATION_FLAGS  # noqa: E402
OPTIONS = dict(max_windows=4, window=200, poll_s=0.2, method="paper",  # wall s between reads
               tuner_overrides=dict(CALIBRATION_FLAGS))


def _session(kind: str, out_dir) -> dict:
    channel = f"session-{kind}-{uuid.uuid4().hex}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel)
    drive = DriveEmulator(drive_bus, NODE, timing="realtime", speed=SPEED, seed=1).start()
    handle = start_drive_modbus_server(drive, "127.0.0.1", 0)
    profile = DriveProfile.default()
    if kind == "modbus":
        link = ModbusLink("127.0.0.1", handle.port, NODE, profile, timeout_s=2.0)
    else:
        # generous timeouts: a drive in free timing on a loaded 2-core machine answers late
        link = CanopenLink(master_bus, NODE, profile, interface_desc="virtual", sdo_timeout_s=2.0,
                           consumer_timeout_ms=5000, drive_consumer_ms=5000)
    try:
        link.connect()
        return TuningSession(link, profile, SessionOptions(**OPTIONS), out_dir).run()
    finally:
        link.close()
        handle.stop()
        drive.stop()
        master_bus.shutdown()
        drive_bus.shutdown()


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    return {kind: _session(kind, tmp_path_factory.mktemp(kind)) for kind in ("modbus", "canopen")}


def test_session_over_modbus_reads_the_log_losslessly(results):
    assert results["modbus"]["lost_records"] == 0
    assert results["modbus"]["windows"] >= 2


def test_session_over_modbus_improves_the_velocity_error_like_canopen(results):
    for kind in ("modbus", "canopen"):
        r = results[kind]
        assert r["after"]["mae_vel"] < 0.6 * r["before"]["mae_vel"], (kind, r)


def test_session_final_mae_over_modbus_is_of_the_same_quality_as_over_canopen(results):
    m, c = results["modbus"]["after"], results["canopen"]["after"]
    assert m["mae_vel"] <= 1.6 * c["mae_vel"] + 0.5 and c["mae_vel"] <= 1.6 * m["mae_vel"] + 0.5
    assert m["mae_pos"] <= 1.6 * c["mae_pos"] + 0.5 and c["mae_pos"] <= 1.6 * m["mae_pos"] + 0.5
    # the same plant and seed start from the same error
    before_m, before_c = results["modbus"]["before"], results["canopen"]["before"]
    assert abs(before_m["mae_vel"] - before_c["mae_vel"]) < 0.25 * before_c["mae_vel"]
