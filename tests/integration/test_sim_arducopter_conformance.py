"""The simulator refuses what ArduCopter refuses and its modes mean what ArduCopter's mean.

Each test names the ArduPilot function it mirrors (ArduPilot master; docs/sim.md has the
conformance table). A plain pymavlink ground station over real UDP, the simulator in lockstep.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from markercli import geodesy
from markercli.mavlink.protocol import CopterMode
from sim_gcs import M, Lockstep, world


def _airborne(run: Lockstep, alt_m: float = 5.0) -> None:
    assert run.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100000) == 0
    assert run.until(lambda: run.sim.ap.ekf_ready, 5.0)
    assert run.set_mode("GUIDED")
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == M.MAV_RESULT_ACCEPTED
    assert run.until(lambda: run.rel_alt() > alt_m - 0.1 and np.linalg.norm(run.sim.truth().v_ned_mps) < 0.1, 30.0)


def _upload_square(run: Lockstep, alt_m: float = 5.0) -> None:
    from sim_gcs import upload
    h = run.sim.home
    items = [(*geodesy.offset_ned(h.lat_deg, h.lon_deg, n, e), alt_m) for n, e in ((6, 0), (6, 6))]
    assert upload(run, items) == M.MAV_MISSION_ACCEPTED


@pytest.fixture
def run():
    r = Lockstep(world())
    yield r
    r.close()


def test_mission_start_with_nonzero_params_is_denied_before_the_mode_is_looked_at(run):
    """GCS_MAVLINK_Copter::handle_MAV_CMD_MISSION_START (ArduCopter/GCS_MAVLink_Copter.cpp):
    non-zero param1/param2 ("first-item/last item not supported") -> DENIED, in GUIDED and in AUTO;
    NaN counts as non-zero (is_zero)."""
    _airborne(run)
    _upload_square(run)
    assert run.command(M.MAV_CMD_MISSION_START, 1, 0) == M.MAV_RESULT_DENIED
    assert run.command(M.MAV_CMD_MISSION_START, 0, 2) == M.MAV_RESULT_DENIED
    assert run.command(M.MAV_CMD_MISSION_START, math.nan, 0) == M.MAV_RESULT_DENIED
    assert run.sim.ap.mode == CopterMode.GUIDED
    assert run.set_mode("AUTO")
    assert run.command(M.MAV_CMD_MISSION_START, 1, 0) == M.MAV_RESULT_DENIED


def test_mission_start_zero_in_guided_switches_to_auto_and_flies_item_1(run):
    """handle_MAV_CMD_MISSION_START with 0, 0: copter.set_mode(AUTO), set_auto_armed(true),
    mission.start_or_resume() (libraries/AP_Mission/AP_Mission.cpp) -> ACCEPTED, flies item 1."""
    _airborne(run)
    _upload_square(run)
    assert run.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
    assert run.until(lambda: run.hb().custom_mode == CopterMode.AUTO, 1.5)
    assert run.until(lambda: any(m.seq == 1 for m in run.client.of("MISSION_ITEM_REACHED")), 20.0)
    assert np.linalg.norm(run.sim.truth().p_ned_m[:2] - [6.0, 0.0]) < 0.5


def test_mission_start_without_a_mission_fails(run):
    """handle_MAV_CMD_MISSION_START: set_mode(AUTO) refused (ModeAuto::init: no mission) -> FAILED."""
    _airborne(run)
    assert run.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_FAILED
    assert run.sim.ap.mode == CopterMode.GUIDED


def _sink_rate(run: Lockstep, seconds: float) -> tuple[float, float]:
    """(height lost, final descent rate m/s) over `seconds`."""
    h0 = -run.sim.truth().p_ned_m[2]
    run.sim.run_for(seconds)
    t = run.sim.truth()
    return h0 + t.p_ned_m[2], float(t.v_ned_mps[2])


@pytest.mark.parametrize("mode", ["LOITER", "ALT_HOLD", "POSHOLD"])
def test_pilot_throttle_modes_descend_and_land_without_rc(mode):
    """ModeLoiter::run / ModeAltHold::run / ModePosHold::run take the climb rate from
    Copter::get_pilot_desired_climb_rate (ArduCopter/Attitude.cpp): no RC = throttle 0 =
    -PILOT_SPEED_UP (2.5 m/s, PILOT_SPEED_DN 0); the copter descends and lands, like SITL with RC3 = 1000."""
    run = Lockstep(world())
    try:
        _airborne(run, 10.0)
        assert run.set_mode(mode)
        lost, vz = _sink_rate(run, 3.0)
        assert lost > 3.0 and 2.2 < vz <= 2.55, (lost, vz)
        assert run.until(lambda: run.sim.ap.landed, 10.0)
        assert -run.sim.truth().p_ned_m[2] < 0.2
    finally:
        run.close()


def test_loiter_holds_height_with_mid_throttle_override_and_sinks_when_it_lapses(run):
    """GCS_MAVLINK::handle_rc_channels_override (libraries/GCS_MAVLink/GCS_Common.cpp) from
    SYSID_MYGCS: RC3 = 1500 is mid stick (inside THR_DZ): no climb; an override lapses after
    RC_OVERRIDE_TIME (3 s, libraries/RC_Channel/RC_Channels.cpp) and the throttle drops to low."""
    _airborne(run, 8.0)
    assert run.set_mode("LOITER")
    for _ in range(40):   # 4 s of 10 Hz overrides
        run.mav.rc_channels_override_send(1, 1, 1500, 1500, 1500, 1500, 65535, 65535, 65535, 65535)
        run.sim.run_for(0.1)
    lost, vz = _sink_rate(run, 0.5)
    assert abs(lost) < 0.1 and abs(vz) < 0.1
    run.sim.run_for(3.5)   # no more overrides: lapsed
    lost, vz = _sink_rate(run, 1.0)
    assert vz > 1.5


def test_rc_channels_reports_sitls_idle_receiver_then_the_override(run):
    """GCS_MAVLINK::send_rc_channels: chancount RC_Channels::get_valid_channel_count, the values of
    rc().get_radio_in; ArduCopter SITL with nobody on the sticks reports 8 channels
    1500 1500 1000 1500 1800 1000 1000 1800 and rssi 255 (measured)."""
    assert run.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_RC_CHANNELS, 100000) == 0
    run.sim.run_for(0.3)
    run.pump()
    rc = run.client.last["RC_CHANNELS"]
    assert rc.chancount == 8 and rc.rssi == 255
    assert [getattr(rc, f"chan{i}_raw") for i in range(1, 9)] == [1500, 1500, 1000, 1500, 1800, 1000, 1000, 1800]
    run.mav.rc_channels_override_send(1, 1, 1500, 1500, 1200, 1500, 65535, 65535, 65535, 65535)
    run.sim.run_for(0.3)
    run.pump()
    rc = run.client.last["RC_CHANNELS"]
    assert rc.chancount == 8 and rc.chan3_raw == 1200 and rc.chan5_raw == 1800
    run.mav.rc_channels_override_send(1, 1, 65535, 65535, 0, 65535, 65535, 65535, 65535, 65535)  # 0 releases
    run.sim.run_for(0.3)
    run.pump()
    assert run.client.last["RC_CHANNELS"].chan3_raw == 1000


def test_guided_with_no_target_holds_position_and_height(run):
    """ModeGuided::init -> pva_control_start / pos hold at the stopping point (ArduCopter/mode_guided.cpp):
    without sticks and without a new target GUIDED holds."""
    _airborne(run, 5.0)
    p0 = run.sim.truth().p_ned_m.copy()
    run.sim.run_for(20.0)
    assert np.linalg.norm(run.sim.truth().p_ned_m - p0) < 0.15


def test_brake_stops_and_holds_height(run):
    """ModeBrake::run (ArduCopter/mode_brake.cpp): desired velocity zero, height held. ArduCopter SITL
    from 2.8 m/s: mode 17 ACCEPTED, under 0.3 m/s after 3.3 s in 4.2 m, height within 0.01 m."""
    _airborne(run, 5.0)
    for _ in range(60):  # 6 s of 2.8 m/s north (velocity targets in GUIDED)
        run.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111000111,
                                                   0, 0, 0, 2.8, 0, 0, 0, 0, 0, 0, 0)
        run.sim.run_for(0.1)
    t0 = run.sim.truth()
    assert abs(t0.v_ned_mps[0] - 2.8) < 0.2
    assert run.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 17) == M.MAV_RESULT_ACCEPTED
    start = run.sim.time_s
    assert run.sim.run_until(lambda s: np.linalg.norm(s.truth().v_ned_mps) < 0.3, 10.0)
    stop_s = run.sim.time_s - start
    dist = float(np.linalg.norm(run.sim.truth().p_ned_m[:2] - t0.p_ned_m[:2]))
    assert 3.3 * 0.7 < stop_s < 3.3 * 1.3 and 4.2 * 0.7 < dist < 4.2 * 1.3, (stop_s, dist)
    run.sim.run_for(10.0)
    t = run.sim.truth()
    assert np.linalg.norm(t.v_ned_mps) < 0.05 and abs(t.p_ned_m[2] - t0.p_ned_m[2]) < 0.1
    assert run.sim.ap.mode == CopterMode.BRAKE


def test_mode_changes_refused_like_arducopter(run):
    """GCS_MAVLINK::_set_mode_common (GCS_Common.cpp): no MAV_MODE_FLAG_CUSTOM_MODE_ENABLED -> DENIED;
    Copter::set_mode refusing (a mode it does not fly, AUTO with no mission) -> FAILED;
    armed without a position, a mode that requires_GPS -> FAILED."""
    assert run.until(lambda: run.sim.ap.booted, 3.0)
    assert run.command(M.MAV_CMD_DO_SET_MODE, 0, 4) == M.MAV_RESULT_DENIED
    assert run.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 99) == M.MAV_RESULT_FAILED
    assert run.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3) == M.MAV_RESULT_FAILED
    assert not run.sim.ap.ekf_ready
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED     # STABILIZE
    assert run.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5) == M.MAV_RESULT_FAILED


def test_arming_and_takeoff_refused_like_arducopter(run):
    """Mode::allows_arming false for AUTO/RTL/LAND/BRAKE (ArduCopter/mode.h) -> arming FAILED;
    Mode::do_user_takeoff (ArduCopter/takeoff.cpp): not armed, a mode without user take-off
    (STABILIZE), or already flying -> handle_MAV_CMD_NAV_TAKEOFF answers FAILED."""
    assert run.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100000) == 0
    assert run.until(lambda: run.sim.ap.ekf_ready, 5.0)
    assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4) == M.MAV_RESULT_FAILED       # disarmed
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4) == M.MAV_RESULT_FAILED       # STABILIZE
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    assert run.set_mode("BRAKE")
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED               # not armable
    assert run.set_mode("GUIDED")
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3) == M.MAV_RESULT_ACCEPTED
    assert run.until(lambda: run.rel_alt() > 1.0, 10.0)
    assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3) == M.MAV_RESULT_FAILED       # flying


def test_takeoff_timing_is_arducopters_within_20_percent(run):
    """Mode::auto_takeoff_run (ArduCopter/takeoff.cpp): spool-up (MOT_SPOOL_TIME), throttle ramp
    (TKOFF_SLEW_TIME), climb at WPNAV_SPEED_UP / WPNAV_ACCEL_Z, ending on AC_PosControl's
    sqrt_controller (PSC_POSZ_P). ArduCopter SITL: NAV_TAKEOFF 4 m ACCEPTED -> 3.8 m in 7.0 s."""
    assert run.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 50000) == 0
    assert run.until(lambda: run.sim.ap.ekf_ready, 5.0)
    assert run.set_mode("GUIDED")
    assert run.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert run.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4.0) == M.MAV_RESULT_ACCEPTED
    t0 = run.sim.time_s
    assert run.until(lambda: run.rel_alt() >= 3.8, 20.0)
    assert 7.0 * 0.8 <= run.sim.time_s - t0 <= 7.0 * 1.2, run.sim.time_s - t0


def test_vehicle_link_hold_brakes_then_holds_in_guided():
    """VehicleLink.hold: BRAKE (ModeBrake::run) until still, then GUIDED (ModeGuided::init holds at
    the stopping point): a stop that needs no RC, flown by the client against the threaded simulator."""
    from markercli.mavlink_link import VehicleLink
    from sim.runner import EmbeddedSim

    link = VehicleLink("udpin:127.0.0.1:0", time_scale=4.0)
    port = link.conn.port.getsockname()[1]
    es = EmbeddedSim(world(), connection=f"udpout:127.0.0.1:{port}", speedup=4.0, camera=False)
    es.start()
    try:
        link.connect(20)
        link.wait_ready(20)
        link.wait_for(link.ekf_ready, 20, "EKF", resend=link.request_streams)
        link.set_mode("GUIDED")
        link.arm()
        link.takeoff(5.0)
        link.wait_for(lambda: link.telemetry().rel_alt_m > 4.8, 20, "5 m")
        lat, lon, _ = link.home()
        far = geodesy.offset_ned(lat, lon, 40.0, 0.0)
        link.goto_global(far[0], far[1], 5.0)
        link.wait_for(lambda: link.telemetry().ground_speed_mps > 3.0, 20, "speed")
        link.hold()
        assert link.mode == "GUIDED"
        link.sleep(5.0)
        t = es.truth()
        assert np.linalg.norm(t.v_ned_mps) < 0.1 and abs(-t.p_ned_m[2] - 5.0) < 0.3 and t.armed
    finally:
        link.close()
        es.stop()


def test_reposition_outside_guided_needs_the_change_mode_flag(run):
    """GCS_MAVLINK_Copter::handle_command_int_do_reposition: not in GUIDED and no
    MAV_DO_REPOSITION_FLAGS_CHANGE_MODE -> DENIED before the location is looked at; with the flag
    it switches to GUIDED and flies there."""
    _airborne(run, 5.0)
    assert run.set_mode("LOITER")
    h = run.sim.home
    lat, lon = geodesy.offset_ned(h.lat_deg, h.lon_deg, 5.0, 0.0)

    def reposition(flags: int) -> int | None:
        n0 = len(run.client.log)
        run.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                 -1, flags, 0, 0, int(lat * 1e7), int(lon * 1e7), 5.0)
        run.until(lambda: any(m.get_type() == "COMMAND_ACK" for m in run.client.log[n0:]), 2.0)
        acks = [m for m in run.client.log[n0:] if m.get_type() == "COMMAND_ACK"]
        return acks[0].result if acks else None

    assert reposition(0) == M.MAV_RESULT_DENIED
    assert reposition(M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE) == M.MAV_RESULT_ACCEPTED
    assert run.sim.ap.mode == CopterMode.GUIDED
    assert run.sim.run_until(lambda s: abs(s.truth().p_ned_m[0] - 5.0) < 0.3, 15.0)
