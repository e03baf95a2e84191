"""What the simulated vehicle sends: one function per telemetry message (ArduPilot's
GCS_MAVLINK::send_* counterparts), fields encoded with markercli.mavlink.protocol's codecs."""

from __future__ import annotations

import math
import time

from markercli import frames
from markercli.mavlink import protocol as proto
from markercli.mavlink.protocol import CopterMode, mavlink
from sim.autopilot import Autopilot
from sim.rc import RSSI_SITL

M = mavlink

#: modes whose run() drives the horizontal position controller (AC_PosControl::is_active_NE)
_POS_NE_MODES = (CopterMode.AUTO, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL, CopterMode.POSHOLD,
                 CopterMode.BRAKE, CopterMode.LAND)


def _heartbeat(mav, ap: Autopilot, s, tb: int) -> None:
    # GCS_MAVLINK_Copter::base_mode (ArduCopter/GCS_MAVLink_Copter.cpp): STABILIZE, MANUAL_INPUT and
    # CUSTOM_MODE always, GUIDED_ENABLED while the horizontal position controller runs (flying)
    base = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
    if ap.mode in _POS_NE_MODES and ap.armed and not ap.landed:
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    if ap.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    state = M.MAV_STATE_CRITICAL if ap.failsafe_gcs else (
        M.MAV_STATE_STANDBY if ap.landed else M.MAV_STATE_ACTIVE)
    mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, ap.custom_mode, state)


def _sys_status(mav, ap: Autopilot, s, tb: int) -> None:
    health = proto.sys_status_health(ap.booted, ap.ekf_ready, ap.arming_problem() is None or ap.armed)
    sensors = proto.SYS_STATUS_SENSORS
    mav.sys_status_send(sensors, sensors, health, 200, 12600, 1000 if ap.armed else 0, 95,
                        0, 0, 0, 0, 0, 0)


def _gps_raw_int(mav, ap: Autopilot, s, tb: int) -> None:
    # the receiver's own fix, not the EKF's estimate (AP_GPS::send_mavlink_gps_raw): lagged, noisy
    fix = M.GPS_FIX_TYPE_3D_FIX if ap.booted else M.GPS_FIX_TYPE_NO_FIX
    raw = ap.gps.fix
    lat, lon, alt = ap.geodetic(ap.gps_raw_ned())
    v = s.v_ned_mps
    cog = proto.rad_to_cdeg(math.atan2(v[1], v[0])) if math.hypot(v[0], v[1]) > 0.2 else 0
    ok = ap.booted
    t_us = int((raw.time_s if raw is not None else ap.time_s) * 1e6)
    mav.gps_raw_int_send(t_us, fix, proto.deg_to_e7(lat) if ok else 0,
                         proto.deg_to_e7(lon) if ok else 0, proto.m_to_mm(alt) if ok else 0,
                         121 if ok else 9999, 200 if ok else 9999,
                         proto.mps_to_cmps(math.hypot(v[0], v[1])), cog, 10 if ok else 0,
                         h_acc=proto.m_to_mm(ap.gps.h_acc_m) if ok else 0)


def _global_position_int(mav, ap: Autopilot, s, tb: int) -> None:
    lat, lon, alt = ap.geodetic(ap.est_p_ned)
    v = s.v_ned_mps
    mav.global_position_int_send(tb, proto.deg_to_e7(lat), proto.deg_to_e7(lon), proto.m_to_mm(alt),
                                 proto.m_to_mm(ap.height_above_home_m()), *(proto.mps_to_cmps(x) for x in v),
                                 proto.rad_to_cdeg(ap.yaw_rad))


def _attitude(mav, ap: Autopilot, s, tb: int) -> None:
    roll, pitch, yaw = frames.attitude_from_R_ned_body(s.R_ned_body)
    w = s.w_body_rps
    mav.attitude_send(tb, roll, pitch, yaw, w[0], w[1], w[2])


def _local_position_ned(mav, ap: Autopilot, s, tb: int) -> None:
    p, v = ap.est_p_ned, s.v_ned_mps
    mav.local_position_ned_send(tb, p[0], p[1], p[2], v[0], v[1], v[2])


def _vfr_hud(mav, ap: Autopilot, s, tb: int) -> None:
    v = s.v_ned_mps
    thr = int(round(100 * float(ap.dyn.motor_n.sum()) / (4 * ap.spec.quad.max_thrust_per_motor_n)))
    _, _, alt = ap.geodetic(ap.est_p_ned)
    mav.vfr_hud_send(math.hypot(v[0] - ap.dyn.air_ned[0], v[1] - ap.dyn.air_ned[1]), math.hypot(v[0], v[1]),
                     int(round(math.degrees(ap.yaw_rad) % 360)) % 360, thr, alt, -v[2])


def _home_position(mav, ap: Autopilot, s, tb: int) -> None:
    if not ap.home_set:
        return
    h = ap.home_ned
    mav.home_position_send(proto.deg_to_e7(ap.home_lat_deg), proto.deg_to_e7(ap.home_lon_deg),
                           proto.m_to_mm(ap.home_alt_m), h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0],
                           0.0, 0.0, 0.0, int(ap.time_s * 1e6))


def _mission_current(mav, ap: Autopilot, s, tb: int) -> None:
    total = max(len(ap.mission) - 1, 0)
    state = M.MISSION_STATE_NO_MISSION if total == 0 else (
        M.MISSION_STATE_COMPLETE if ap.mission_done else (
            M.MISSION_STATE_ACTIVE if ap.mode == CopterMode.AUTO else M.MISSION_STATE_NOT_STARTED))
    mav.mission_current_send(ap.mission_current, total, state, 1 if ap.mode == CopterMode.AUTO else 0)


def _ekf_status_report(mav, ap: Autopilot, s, tb: int) -> None:
    if ap.ekf_ready:
        flags = proto.EKF_NAV_FLAGS
        var = 0.05
    else:
        flags = proto.EKF_NO_GPS_FLAGS
        if ap.booted:
            flags |= M.EKF_PRED_POS_HORIZ_REL | M.EKF_PRED_POS_HORIZ_ABS
        var = 0.8
    mav.ekf_status_report_send(flags, var, var, 0.02, 0.02, 0.0)


def _system_time(mav, ap: Autopilot, s, tb: int) -> None:
    mav.system_time_send(int(time.time() * 1e6) if ap.booted else 0, tb)


def _extended_sys_state(mav, ap: Autopilot, s, tb: int) -> None:
    landed = M.MAV_LANDED_STATE_ON_GROUND if ap.landed else M.MAV_LANDED_STATE_IN_AIR
    mav.extended_sys_state_send(M.MAV_VTOL_STATE_UNDEFINED, landed)


def _rc_channels(mav, ap: Autopilot, s, tb: int) -> None:
    count, values = ap.rc.channels(ap.time_s)
    mav.rc_channels_send(tb, count, *values, RSSI_SITL)


def _autopilot_version(mav, ap: Autopilot, s, tb: int) -> None:
    caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
    mav.autopilot_version_send(caps, (4 << 24) | (5 << 16) | (7 << 8) | 255, 0, 0, 0,
                               [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)


def _true_state(ap: Autopilot, s) -> tuple:
    """(roll, pitch, yaw rad; yaw in (-pi, pi]; body accelerations m/s/s: the thrust's specific force,
    drag left out; lat, lon deg, alt m AMSL) of the simulated vehicle itself, not the EKF's estimate."""
    roll, pitch, yaw = frames.attitude_from_R_ned_body(s.R_ned_body)
    zacc = -float(ap.dyn.motor_n.sum()) / ap.spec.quad.mass_kg
    lat, lon, alt = ap.geodetic(s.p_ned_m)
    return roll, pitch, yaw, (0.0, 0.0, zacc), lat, lon, alt


def _simstate(mav, ap: Autopilot, s, tb: int) -> None:
    # ArduPilot SITL's SIM::simstate_send (libraries/SITL/SITL.cpp): the simulator's truth, same
    # fields and units (attitude rad, accelerations m/s/s, body rates rad/s, lat/lng degE7; no altitude)
    roll, pitch, yaw, acc, lat, lon, _alt = _true_state(ap, s)
    w = s.w_body_rps
    mav.simstate_send(roll, pitch, yaw, *acc, float(w[0]), float(w[1]), float(w[2]),
                      proto.deg_to_e7(lat), proto.deg_to_e7(lon))


def _sim_state(mav, ap: Autopilot, s, tb: int) -> None:
    # SIM::sim_state_send: the truth with altitude (m AMSL) and NED velocity; as SITL does, the
    # float lat/lon carry degE7 and lat_int/lon_int the same
    roll, pitch, yaw, acc, lat, lon, alt = _true_state(ap, s)
    w, v = s.w_body_rps, s.v_ned_mps
    q = frames.quat_wxyz_from_R(s.R_ned_body)
    lat_e7, lon_e7 = proto.deg_to_e7(lat), proto.deg_to_e7(lon)
    mav.sim_state_send(*(float(x) for x in q), roll, pitch, yaw, *acc, float(w[0]), float(w[1]), float(w[2]),
                       float(lat_e7), float(lon_e7), float(alt), 0.0, 0.0, float(v[0]), float(v[1]), float(v[2]),
                       lat_int=lat_e7, lon_int=lon_e7)


#: the simulator's truth, for a client that asks (ArduPilot SITL sends these too; a real vehicle does not)
TRUTH_SENDERS = {
    M.MAVLINK_MSG_ID_SIMSTATE: _simstate,
    M.MAVLINK_MSG_ID_SIM_STATE: _sim_state,
}


SENDERS = {
    M.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw_int,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
    M.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
    M.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
    M.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: _mission_current,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: _ekf_status_report,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    M.MAVLINK_MSG_ID_RC_CHANNELS: _rc_channels,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
    **TRUTH_SENDERS,
}


def send_telemetry(mav, ap: Autopilot, msgid: int) -> bool:
    """Send one message by id now; False if this vehicle does not have it."""
    sender = SENDERS.get(msgid)
    if sender is None:
        return False
    sender(mav, ap, ap.dyn.state, int(ap.time_s * 1000) & 0xFFFFFFFF)
    return True
