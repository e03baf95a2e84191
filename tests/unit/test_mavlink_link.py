"""VehicleLink against a real pymavlink peer over UDP on 127.0.0.1 (no simulator)."""

from __future__ import annotations

import math
import socket
import threading
import time

import pytest

from markercli.errors import LinkError, MissionError
from markercli.mavlink_link import COPTER_MODES, VehicleLink, mavlink
from pymavlink import mavutil


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def pair():
    port = _free_port()
    link = VehicleLink(f"udpin:127.0.0.1:{port}", link_timeout_s=0.5)
    link.min_wall_s = 0.3
    vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    yield link, vehicle
    link.close()
    vehicle.close()


def _hb(v, mode="GUIDED", armed=False):
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    v.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                         COPTER_MODES[mode], mavlink.MAV_STATE_ACTIVE)


def _pose(v, t_ms, north_e7=0, yaw=0.0):
    v.mav.attitude_send(t_ms, 0.0, 0.0, yaw, 0, 0, 0)
    v.mav.global_position_int_send(t_ms, -353632610 + north_e7, 1491652300, 588000, 4000, 0, 0, 0, 0)


def test_connect_newest_telemetry_and_interpolation(pair):
    link, v = pair
    _hb(v, "AUTO", armed=True)
    link.connect(timeout_s=5)
    assert link.target_system == 1 and link.mode == "AUTO" and link.armed
    for k in range(10):  # queued: the poll drains them all and keeps the newest
        _pose(v, 1000 + 100 * k, north_e7=10 * k, yaw=0.1 * k)
    time.sleep(0.05)
    link.poll()
    tel = link.telemetry()
    assert tel.time_s == pytest.approx(1.9) and tel.yaw_rad == pytest.approx(0.9)
    assert tel.rel_alt_m == pytest.approx(4.0)
    mid = link.telemetry_at(1.45)
    assert mid.yaw_rad == pytest.approx(0.45) and mid.lat_deg == pytest.approx((-353632610 + 45) * 1e-7)
    assert link.telemetry_at(99.0).time_s == pytest.approx(1.9)  # outside: the newest
    assert link.now() >= 1.9


def test_link_lost_after_silence(pair):
    link, v = pair
    _hb(v)
    link.connect(timeout_s=5)
    assert not link.link_lost()
    time.sleep(0.7)
    link.poll()
    assert link.link_lost()
    _hb(v)
    time.sleep(0.05)
    link.poll()
    assert not link.link_lost()


def test_a_rebooted_vehicle_is_a_lost_link_not_the_same_vehicle(pair):
    """Issue 26.6: the vehicle's boot clock going back (the simulator killed and restarted) is a reboot:
    the link is lost for good and the new vehicle's state (disarmed, STABILIZE, at home) is not taken in."""
    link, v = pair
    _hb(v, "GUIDED", armed=True)
    link.connect(timeout_s=5)
    for k in range(5):
        _pose(v, 120_000 + 100 * k, north_e7=500)
    time.sleep(0.05)
    link.poll()
    _pose(v, 100_000)  # one late packet out of order: not a reboot
    _pose(v, 120_600, north_e7=500)
    time.sleep(0.05)
    link.poll()
    assert link.rebooted is None and not link.link_lost()
    _hb(v, "STABILIZE", armed=False)  # the rebooted vehicle
    for k in range(3):
        _pose(v, 300 + 100 * k)
        _hb(v, "STABILIZE", armed=False)
    time.sleep(0.05)
    link.poll()
    assert link.rebooted == {"boot_clock_before_s": 120.6, "boot_clock_after_s": 0.3}  # a held disarm + one message behind
    assert link.link_lost()
    tel = link.telemetry()
    assert tel.armed and tel.mode == "GUIDED" and tel.time_s == pytest.approx(120.6)  # the vehicle flown, as last seen
    assert tel.lat_deg == pytest.approx((-353632610 + 500) * 1e-7)


def test_a_disarm_of_the_same_boot_is_taken_in_at_its_next_timed_message(pair):
    """A disarming HEARTBEAT is held back until the boot clock says it is the same vehicle (a landing)."""
    link, v = pair
    _hb(v, "LAND", armed=True)
    link.connect(timeout_s=5)
    _pose(v, 50_000)
    time.sleep(0.05)
    link.poll()
    _hb(v, "LAND", armed=False)
    time.sleep(0.05)
    link.poll()
    assert link.armed  # held: a rebooted vehicle's first HEARTBEAT looks the same
    _pose(v, 50_100)
    time.sleep(0.05)
    link.poll()
    assert not link.armed and link.rebooted is None and not link.link_lost()


def test_connect_times_out_without_a_vehicle():
    link = VehicleLink(f"udpin:127.0.0.1:{_free_port()}")
    try:
        t0 = time.monotonic()
        with pytest.raises(LinkError, match="HEARTBEAT"):
            link.connect(timeout_s=0.5)
        assert time.monotonic() - t0 < 5
    finally:
        link.close()


def _responder(v, result, stop, seen):
    while not stop.is_set():
        m = v.recv_match(type=["COMMAND_LONG"], blocking=True, timeout=0.05)
        if m is not None and m.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            seen.append(m)
            v.mav.command_ack_send(m.command, result)


@pytest.mark.parametrize("result,ok", [(mavlink.MAV_RESULT_ACCEPTED, True), (mavlink.MAV_RESULT_DENIED, False)])
def test_command_ack(pair, result, ok):
    link, v = pair
    _hb(v)
    link.connect(timeout_s=5)
    stop, seen = threading.Event(), []
    t = threading.Thread(target=_responder, args=(v, result, stop, seen), daemon=True)
    t.start()
    try:
        if ok:
            link.condition_yaw_relative(-25.0, 20.0)
            m = seen[-1]
            assert (m.command, m.param1, m.param2, m.param3, m.param4) == (mavlink.MAV_CMD_CONDITION_YAW, 25.0, 20.0, -1.0, 1.0)
        else:
            with pytest.raises(MissionError, match="refused MAV_CMD_CONDITION_YAW: DENIED"):
                link.condition_yaw_relative(10.0)
    finally:
        stop.set()
        t.join(1)


def test_position_targets_on_the_wire(pair):
    link, v = pair
    _hb(v)
    link.connect(timeout_s=5)
    link.move_body_offset(1.5, -0.5, 0.25)
    link.goto_global(-35.0, 149.0, 4.0)
    link.landing_target(0.1, -0.2, 3.0, (1.0, 0.5, 3.0))
    got = {}
    t0 = time.monotonic()
    while len(got) < 3 and time.monotonic() - t0 < 2:
        m = v.recv_match(type=["SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "LANDING_TARGET"],
                         blocking=True, timeout=0.1)
        if m is not None:
            got[m.get_type()] = m
    loc = got["SET_POSITION_TARGET_LOCAL_NED"]
    assert loc.coordinate_frame == 9 and (loc.x, loc.y, loc.z) == (1.5, -0.5, 0.25)
    assert loc.type_mask & 0b111 == 0 and loc.type_mask & 0b111111000 == 0b111111000  # position only
    glo = got["SET_POSITION_TARGET_GLOBAL_INT"]
    assert glo.coordinate_frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and glo.lat_int == -350000000
    lt = got["LANDING_TARGET"]
    assert lt.frame == mavlink.MAV_FRAME_BODY_FRD and lt.distance == pytest.approx(3.0) and lt.position_valid == 1
    assert math.isclose(lt.angle_y, -0.2, rel_tol=1e-6)


def test_rc_channel_count(pair):
    link, v = pair
    _hb(v, "GUIDED")
    link.connect(timeout_s=5)
    assert link.rc_channel_count() is None
    v.mav.rc_channels_send(1000, 0, *([0] * 18), 0)
    time.sleep(0.05)
    link.poll()
    assert link.rc_channel_count() == 0
