"""The shared MAVLink contract (markercli.mavlink.protocol): both ends encode and decode through it."""

from __future__ import annotations

import math

import pytest
from pymavlink import mavutil

from markercli.mavlink import protocol as proto
from markercli.mavlink.protocol import CopterMode, MissionItem, mavlink


def _roundtrip(msg):
    packer = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    return mavlink.MAVLink(None).parse_buffer(msg.pack(packer))[0]


def test_copter_modes_match_pymavlinks_independent_table():
    """ArduCopter/mode.h Mode::Number, cross-checked with pymavlink's mode_mapping_acm (which also
    keeps retired numbers 8 POSITION and 10 OF_LOITER that mode.h no longer has)."""
    for m in CopterMode:
        assert mavutil.mode_mapping_acm[int(m)] == m.name
    assert CopterMode.of("brake") == 17 and CopterMode.of(5) == CopterMode.LOITER
    with pytest.raises(ValueError):
        CopterMode.of("HOVER")


def test_pilot_throttle_and_no_pilot_modes():
    assert proto.PILOT_THROTTLE_MODES == {CopterMode.LOITER, CopterMode.ALT_HOLD, CopterMode.POSHOLD}
    assert proto.NO_PILOT_HOLD_MODES == {CopterMode.GUIDED, CopterMode.BRAKE}


@pytest.mark.parametrize("groups", [dict(position=True), dict(velocity=True), dict(position=True, velocity=True),
                                    dict(velocity=True, yaw_rate=True), dict(position=True, yaw=True)])
def test_type_mask_built_and_decoded_in_one_place(groups):
    use = proto.decode_type_mask(proto.type_mask(**groups))
    for g in ("position", "velocity", "acceleration", "yaw", "yaw_rate"):
        assert getattr(use, g) == groups.get(g, False)
    assert not use.force


def test_position_only_mask_is_common_xml_bits():
    # ignore vx vy vz ax ay az yaw yaw_rate: bits 3-8, 10, 11
    assert proto.TYPE_MASK_POSITION_ONLY == 0b110111111000


def test_unit_codecs():
    assert proto.deg_to_e7(-35.3632611) == -353632611
    assert proto.e7_to_deg(proto.deg_to_e7(149.1652299)) == pytest.approx(149.1652299, abs=1e-7)
    assert proto.m_to_mm(584.071) == 584071 and proto.mm_to_m(1500) == 1.5
    assert proto.mps_to_cmps(-1.234) == -123 and proto.cmps_to_mps(250) == 2.5
    assert proto.rad_to_cdeg(-math.pi / 2) == 27000 and proto.rad_to_cdeg(2 * math.pi - 1e-9) == 0


def test_mission_item_int_roundtrip_and_legacy_float_item():
    it = MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, -35.36, 149.16, 4.0, param1=2.0, seq=3)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    sent = []
    mav.send = lambda m, force_mavlink1=False: sent.append(m)
    proto.send_mission_item_int(mav, 1, 1, it, current=0)
    back = MissionItem.from_message(_roundtrip(sent[0]))
    assert back == it
    legacy = mavlink.MAVLink_mission_item_message(1, 1, 3, it.frame, it.command, 0, 1, 2.0, 0, 0, 0,
                                                  -35.36, 149.16, 4.0)
    assert MissionItem.from_message(legacy).lat_deg == pytest.approx(-35.36)
    assert not MissionItem(mavlink.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0).has_location()


def test_commands_fly_sends_parse_back_on_the_vehicle_side():
    assert proto.parse_arm_disarm(proto.arm_disarm(True)) == proto.ArmRequest(True, False)
    assert proto.parse_arm_disarm(proto.arm_disarm(False, force=True)) == proto.ArmRequest(False, True)
    assert proto.parse_takeoff_alt_m(proto.takeoff(4.0)) == 4.0
    assert proto.parse_set_mode(proto.set_mode("LOITER")) == CopterMode.LOITER
    ms = proto.mission_start()
    assert ms.params[:2] == (0.0, 0.0) and proto.mission_start_params_supported(ms)
    assert not proto.mission_start_params_supported(proto._cmd(mavlink.MAV_CMD_MISSION_START, 1, 0))
    assert not proto.mission_start_params_supported(proto._cmd(mavlink.MAV_CMD_MISSION_START, math.nan, 0))
    y = proto.parse_condition_yaw(proto.condition_yaw(30, 20, -1, True))
    assert (y.angle_deg, y.rate_dps, y.direction, y.relative) == (30, 20, -1, True)


def test_command_int_carries_degE7_and_parses_to_degrees():
    c = proto._cmd(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, -35.36, 149.16, 5.0)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    sent = []
    mav.send = lambda m, force_mavlink1=False: sent.append(m)
    c.send_int(mav, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    got = proto.Command.from_message(_roundtrip(sent[0]))
    loc = proto.command_location(got)
    assert got.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert loc.lat_deg == pytest.approx(-35.36) and loc.lon_deg == pytest.approx(149.16) and loc.valid_latlon()


def test_landing_target_encode_decode():
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    sent = []
    mav.send = lambda m, force_mavlink1=False: sent.append(m)
    proto.send_landing_target(mav, 0.1, -0.2, 5.0)
    proto.send_landing_target(mav, 0.0, 0.0, 5.0, (1.0, 0.5, 4.8))
    a, b = (proto.decode_landing_target(_roundtrip(m)) for m in sent)
    # AC_PrecLand_Companion::handle_msg: (-tan(angle_y), tan(angle_x), 1) without a position
    assert a.los_frd == pytest.approx((math.tan(0.2), math.tan(0.1), 1.0)) and a.distance_m == pytest.approx(5.0)
    assert b.los_frd == pytest.approx((1.0, 0.5, 4.8))
    bad = _roundtrip(sent[1])
    bad.distance = 0.0       # position_valid needs a positive distance
    assert proto.decode_landing_target(bad) is None
    bad.distance, bad.angle_x = 5.0, math.nan
    assert proto.decode_landing_target(bad) is None


def test_ekf_flags():
    assert proto.ekf_uses_gps(proto.EKF_NAV_FLAGS)
    assert not proto.ekf_uses_gps(proto.EKF_NO_GPS_FLAGS)
    assert not proto.ekf_uses_gps(proto.EKF_NAV_FLAGS | mavlink.EKF_CONST_POS_MODE)
    h = proto.sys_status_health(True, False, True)
    assert h & mavlink.MAV_SYS_STATUS_SENSOR_GPS and not h & mavlink.MAV_SYS_STATUS_AHRS


def test_importing_the_protocol_sets_no_environment(monkeypatch):
    import importlib
    import os
    monkeypatch.delenv("MAVLINK20", raising=False)
    importlib.reload(proto)
    import markercli.mavlink_link as link_mod
    importlib.reload(link_mod)
    assert "MAVLINK20" not in os.environ
