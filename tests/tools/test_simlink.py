"""SimLink, the in-process DriveLink: what a tuning session sees must be what the device shows
over the bus (raw values and their resolution, staging and the parameter-set counter, the log by
sequence number, the CiA 402 walk, faults as a FAULT statusword)."""

from __future__ import annotations

import numpy as np
import pytest

from drive_emulator.dictionary import PRODUCT_CODE, REVISION, VENDOR_ID
from drive_emulator.params import factory_raw
from tools.emulated.simlink import SimLink
from tools.links.base import ApplyError, DriveLost, LinkError, LogOverrun, state_name
from tools.profiles.profile import LOGICAL_PARAMS, DriveProfile

PROFILE = DriveProfile.default()


def _raw(link: SimLink) -> dict[str, int]:
    return {name: link.read_raw(PROFILE.params[name]) for name in LOGICAL_PARAMS}


def _running(link: SimLink) -> SimLink:
    link.start_program("constant")
    link.enable()
    return link


def test_identify_gives_the_emulated_drives_identity_object():
    ident = SimLink(node_id=3).identify()
    assert (ident.vendor_id, ident.product_code, ident.revision, ident.serial) == (
        VENDOR_ID, PRODUCT_CODE, REVISION, 3)
    assert ident.device_name == "servotune emulated 400 W servo drive"


def test_read_raw_gives_the_factory_set_at_the_profiles_indices():
    factory = factory_raw()
    assert _raw(SimLink()) == {name: factory[PROFILE.params[name].index]
                               for name in LOGICAL_PARAMS}


def test_starting_set_reaches_the_axis_in_engineering_units():
    link = SimLink(params_raw={0x3101: 700, 0x3104: 60})
    assert link.read_raw(PROFILE.params["spd_gain1"]) == 700
    assert link.axis.params.spd_gain1_hz == pytest.approx(70.0)
    assert link.axis.params.trq_filt1_ms == pytest.approx(0.60)


def test_apply_raw_counts_a_waiting_set_and_applies_it_at_the_next_cycle():
    link = _running(SimLink())
    assert link.param_set_counter() == 0
    counter = link.apply_raw({"spd_gain1": 461, "trq_filt1": 91})
    # committed, waiting for the cycle boundary: the counter already counts it (0x3FFF:04)
    assert counter == 1 and link.axis.param_set == 0
    assert link.axis.params.spd_gain1_hz == pytest.approx(75.0)
    link.advance(0.01)
    assert link.axis.param_set == 1 and link.param_set_counter() == 1
    assert link.axis.params.spd_gain1_hz == pytest.approx(46.1)
    assert link.axis.params.trq_filt1_ms == pytest.approx(0.91)
    link.advance(0.2)
    recs = link.read_log(0, 100)
    assert list(recs["param_set"]) == [1, 1]    # both records of 0.21 s under the new set


def test_apply_raw_out_of_range_is_refused_and_changes_nothing():
    link = SimLink()
    before = _raw(link)
    with pytest.raises(ApplyError, match=r"0x3101:00 value 5 outside 10\.\.32767"):
        link.apply_raw({"spd_int1": 300, "spd_gain1": 5})
    assert _raw(link) == before
    assert link.param_set_counter() == 0
    link.advance(0.01)
    assert link.axis.param_set == 0


def test_enable_walks_to_operation_enabled_and_disable_switches_the_power_stage_off():
    link = SimLink()
    assert state_name(link.statusword()) == "SWITCH ON DISABLED"
    _running(link)
    assert state_name(link.statusword()) == "OPERATION ENABLED"
    assert link.axis.enabled and link.axis.program_running
    link.advance(2.0)
    assert link.axis.act_vel_mm_s > 100.0
    link.disable()
    assert state_name(link.statusword()) == "READY TO SWITCH ON"
    assert not link.axis.enabled


def test_unknown_program_names_the_known_ones():
    with pytest.raises(LinkError, match="constant, variable, steps"):
        SimLink().start_program("zigzag")


def test_log_is_read_by_sequence_number_without_gaps():
    link = _running(SimLink())
    assert link.log_bounds() == (-1, -1)
    link.advance(5.0)
    oldest, newest = link.log_bounds()
    assert (oldest, newest) == (0, 49)          # one record per 100 ms
    first = link.read_log(0, 30)
    rest = link.read_log(30, 100)
    seq = np.concatenate([first["seq"], rest["seq"]]).astype(np.int64)
    assert np.array_equal(seq, np.arange(50))
    assert len(link.read_log(50, 10)) == 0
    with pytest.raises(LinkError, match="does not exist yet"):
        link.read_log(52, 10)


def test_log_overrun_when_records_were_overwritten_before_they_were_read():
    link = SimLink(log_period_ms=1)              # 20,000 records fill in 20 s
    link.advance(25.0)
    oldest, newest = link.log_bounds()
    assert oldest > 0 and newest - oldest + 1 == 20000
    with pytest.raises(LogOverrun, match="overwritten"):
        link.read_log(0, 10)


def test_over_speed_shows_fault_reaction_then_fault_and_a_reset_enables_again():
    link = _running(SimLink())
    link.axis.set_overspeed_limit(100.0)         # the program's 400 mm/s trips it
    link.advance(0.5)
    assert state_name(link.statusword()) in ("FAULT REACTION ACTIVE", "FAULT")
    link.advance(1.5)
    assert state_name(link.statusword()) == "FAULT"
    assert not link.axis.enabled
    link.write_controlword(0x0006)               # ignored in FAULT
    assert state_name(link.statusword()) == "FAULT"
    link.axis.set_overspeed_limit(10000.0)
    link.fault_reset()
    assert state_name(link.statusword()) == "SWITCH ON DISABLED"
    link.enable()
    assert state_name(link.statusword()) == "OPERATION ENABLED"


def test_following_error_fault_sets_the_following_error_bit():
    link = _running(SimLink())
    link.axis.set_following_error_window(0.001, 0.0)
    link.advance(1.0)
    sw = link.statusword()
    assert state_name(sw) in ("FAULT REACTION ACTIVE", "FAULT")
    assert sw & 0x2000


def test_closed_link_is_a_lost_drive():
    link = SimLink()
    link.close()
    with pytest.raises(DriveLost):
        link.check_alive()
    with pytest.raises(DriveLost):
        link.advance(0.1)


def test_zhao_plant_is_refused_with_a_reason():
    from drive_emulator.plant import Plant

    with pytest.raises(LinkError, match="no test-run programs"):
        SimLink(Plant.from_dict({"model": {"kind": "zhao"}, "zhao": {}}))
