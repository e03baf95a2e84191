"""The vehicle's MAVLink endpoint: MAVLink 2, ardupilotmega dialect, over UDP.

Speaks to one ground station like ArduCopter SITL behind MAVProxy:

- ``udpout:HOST:PORT`` sends to a ground station listening there (SITL +
  MAVProxy's default ``--out``); replies come back to the same socket.
- ``udpin:HOST:PORT`` binds and waits; it answers whoever spoke last.

It sends a 1 Hz HEARTBEAT (QUADROTOR, ARDUPILOTMEGA, armed flag, copter
custom_mode) and otherwise little until asked: SET_MESSAGE_INTERVAL,
REQUEST_DATA_STREAM or REQUEST_MESSAGE switch on SYS_STATUS, GPS_RAW_INT,
GLOBAL_POSITION_INT, ATTITUDE, LOCAL_POSITION_NED, VFR_HUD, HOME_POSITION,
MISSION_CURRENT, EKF_STATUS_REPORT, SYSTEM_TIME, EXTENDED_SYS_STATE.
STATUSTEXT, MISSION_ITEM_REACHED, MISSION_CURRENT (on change) and
HOME_POSITION (when home changes) are sent as they happen.

Rates, heartbeats, timestamps and the mission protocol's retransmissions and
timeouts all run on SIM time, like ArduPilot SITL at a speedup (its clock is
the simulated one).

Garbage bytes, bad CRCs and malformed messages are dropped. With
``packet_loss`` P every datagram in and out is dropped with probability P
(seeded), for testing clients.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from markercli import frames
from markercli.errors import InputError
from markercli.mavlink import protocol as proto
from markercli.mavlink.connections import bind_error, parse_udp_connection, resolve_ipv4
from markercli.mavlink.protocol import CopterMode, MissionItem, mavlink
from sim.autopilot import Autopilot, check_mission_item
from sim.copter_params import PARAM_RANGES, PARAM_TABLE

M = mavlink
#: messages that can be streamed or requested, by id
STREAMABLE = {
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_VFR_HUD, M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_MISSION_CURRENT,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    M.MAVLINK_MSG_ID_RC_CHANNELS,
}
REQUEST_ONLY = {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
#: REQUEST_DATA_STREAM groups as ArduPilot maps them (subset)
DATA_STREAMS = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: [M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
                                        M.MAVLINK_MSG_ID_MISSION_CURRENT],
    M.MAV_DATA_STREAM_RC_CHANNELS: [M.MAVLINK_MSG_ID_RC_CHANNELS],
    M.MAV_DATA_STREAM_POSITION: [M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED],
    M.MAV_DATA_STREAM_EXTRA1: [M.MAVLINK_MSG_ID_ATTITUDE],
    M.MAV_DATA_STREAM_EXTRA2: [M.MAVLINK_MSG_ID_VFR_HUD],
    M.MAV_DATA_STREAM_EXTRA3: [M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, M.MAVLINK_MSG_ID_SYSTEM_TIME],
}
#: mission upload: re-request an item after this long, give up after that long without progress (sim s)
MISSION_RETRY_S = 1.0
MISSION_ABANDON_S = 8.0
MAX_MISSION_ITEMS = 700


def parse_connection(connection: str) -> tuple[str, str, int]:
    """("udpout" | "udpin", host, port) from 'udpout:127.0.0.1:14550' (udp: means udpin);
    the one parser of markercli.mavlink.connections."""
    spec = parse_udp_connection(connection)
    return spec.kind, spec.host, spec.port


class UdpLink:
    """A non-blocking UDP socket with seeded packet loss both ways."""

    def __init__(self, connection: str, packet_loss: float = 0.0, seed: int = 0):
        if not 0.0 <= packet_loss < 1.0:
            raise InputError(f"packet loss must be in [0, 1), got {packet_loss}")
        spec = parse_udp_connection(connection)
        self.kind, port = spec.kind, spec.port
        self.loss = packet_loss
        self.rng = np.random.default_rng([seed, 0x1055])
        host = resolve_ipv4(spec, connection)
        # no SO_REUSEADDR: on Linux it would let two listeners share a UDP port without an error
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if self.kind == "udpin":
                self.sock.bind((host, port))
                self.peer = None
            else:
                loopback = host.startswith("127.")
                self.sock.bind(("127.0.0.1" if loopback else "", 0))
                self.peer = (host, port)
        except OSError as exc:
            self.sock.close()
            raise bind_error(exc, connection, host, port) from None
        self.sock.setblocking(False)
        self.sent = self.dropped_out = self.received = self.dropped_in = 0

    def send(self, data: bytes) -> None:
        if self.peer is None:
            return
        if self.loss and self.rng.random() < self.loss:
            self.dropped_out += 1
            return
        try:
            self.sock.sendto(data, self.peer)
            self.sent += 1
        except OSError:  # nobody listening (ECONNREFUSED) or buffer full: like a lossy radio
            pass

    def receive(self) -> list[bytes]:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ECONNREFUSED from an earlier send: ignore
                continue
            if self.loss and self.rng.random() < self.loss:
                self.dropped_in += 1
                continue
            self.received += 1
            if self.kind == "udpin":
                self.peer = addr
            out.append(data)
        return out

    def close(self) -> None:
        self.sock.close()


class _Writer:
    def __init__(self, link: UdpLink):
        self.link = link

    def write(self, data: bytes) -> None:
        self.link.send(bytes(data))


@dataclass
class _Param:
    name: str
    field: str          # SimSpec field
    scale: float        # parameter value = field value * scale
    ptype: int = M.MAV_PARAM_TYPE_REAL32


PARAMS = [
    _Param("WPNAV_SPEED", "wpnav_speed_mps", 100.0), _Param("WPNAV_SPEED_UP", "wpnav_speed_up_mps", 100.0),
    _Param("WPNAV_SPEED_DN", "wpnav_speed_dn_mps", 100.0), _Param("WPNAV_ACCEL", "wpnav_accel_mps2", 100.0),
    _Param("WPNAV_RADIUS", "wpnav_radius_m", 100.0), _Param("ANGLE_MAX", "angle_max_deg", 100.0),
    _Param("RTL_ALT", "rtl_alt_m", 100.0), _Param("RTL_LOIT_TIME", "rtl_loiter_s", 1000.0),
    _Param("LAND_SPEED", "land_speed_mps", 100.0), _Param("LAND_ALT_LOW", "land_alt_low_m", 100.0),
    _Param("DISARM_DELAY", "disarm_delay_s", 1.0, M.MAV_PARAM_TYPE_INT8),
    _Param("FS_GCS_ENABLE", "fs_gcs_enable", 1.0, M.MAV_PARAM_TYPE_INT8),
    _Param("FS_GCS_TIMEOUT", "fs_gcs_timeout_s", 1.0),
    _Param("WP_YAW_BEHAVIOR", "wp_yaw_behavior", 1.0, M.MAV_PARAM_TYPE_INT8),
    _Param("PLND_ENABLED", "precland_enabled", 1.0, M.MAV_PARAM_TYPE_INT8),
    _Param("ATC_SLEW_YAW", "yaw_rate_deg_s", 100.0),
]
#: ArduCopter parameters beyond SimSpec (sim.copter_params.CopterParams), all REAL32 here
COPTER_PARAMS = {name: (fieldname, scale) for name, (fieldname, scale) in PARAM_TABLE.items()}
_FIXED_PARAMS = {"SYSID_THISMAV": (None, M.MAV_PARAM_TYPE_UINT8), "PLND_TYPE": (1.0, M.MAV_PARAM_TYPE_INT8),
                 "ARMING_CHECK": (1.0, M.MAV_PARAM_TYPE_INT32), "FRAME_CLASS": (1.0, M.MAV_PARAM_TYPE_INT8),
                 "FRAME_TYPE": (1.0, M.MAV_PARAM_TYPE_INT8)}


class MavlinkEndpoint:
    """MAVLink server for one Autopilot. Call :meth:`poll` often (every outer-loop tick)."""

    def __init__(self, ap: Autopilot, connection: str = "udpout:127.0.0.1:14550", packet_loss: float = 0.0,
                 seed: int = 0):
        self.ap = ap
        self.sysid = ap.spec.sysid
        self.compid = M.MAV_COMP_ID_AUTOPILOT1
        self.link = UdpLink(connection, packet_loss, seed)
        self.mav = M.MAVLink(_Writer(self.link), srcSystem=self.sysid, srcComponent=self.compid)
        self.mav.robust_parsing = True
        self.parser = M.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self.parser.robust_parsing = True
        self.intervals: dict[int, float] = {M.MAVLINK_MSG_ID_HEARTBEAT: 1.0}
        self.next_due: dict[int, float] = {}
        self.gcs_sysid = 255
        self.gcs_compid = 190
        self._upload: dict | None = None
        self._last_upload_done: dict | None = None
        self.bad_messages = 0
        self.last_error = ""
        self.errors: deque = deque(maxlen=20)     # the last handler errors, for debugging

    # ------------------------------------------------------------------ loop
    def poll(self) -> None:
        for data in self.link.receive():
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - a malformed datagram must never hurt the vehicle
                self.bad_messages += 1
                continue
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    self.bad_messages += 1
                    continue
                try:
                    self._handle(msg)
                except Exception as exc:  # noqa: BLE001 - same: drop what we cannot handle
                    self.bad_messages += 1
                    self.last_error = f"{msg.get_type()}: {exc!r}"
                    self.errors.append(self.last_error)
        self._mission_upload_timeouts()
        self._events()
        self._streams()

    def close(self) -> None:
        self.link.close()

    # ------------------------------------------------------------------ sending
    def _time_boot_ms(self) -> int:
        return int(self.ap.time_s * 1000) & 0xFFFFFFFF

    def _streams(self) -> None:
        t = self.ap.time_s
        for msgid, interval in list(self.intervals.items()):
            due = self.next_due.get(msgid, t)
            if t + 1e-9 >= due:
                self._send_safely(msgid)
                self.next_due[msgid] = max(due + interval, t + 0.5 * interval)

    def _events(self) -> None:
        ev = self.ap.events
        while ev.statustext:
            sev, text = ev.statustext.popleft()
            self.mav.statustext_send(sev, text.encode())
        while ev.reached:
            self.mav.mission_item_reached_send(ev.reached.popleft())
        if ev.mission_current_changed:
            ev.mission_current_changed = False
            self._send_safely(M.MAVLINK_MSG_ID_MISSION_CURRENT)
        if ev.home_changed:
            ev.home_changed = False
            self._send_safely(M.MAVLINK_MSG_ID_HOME_POSITION)

    def _send_safely(self, msgid: int) -> None:
        """send_message, but a value that does not fit its field skips the message (never crashes)."""
        try:
            self.send_message(msgid)
        except (struct.error, OverflowError, ValueError) as exc:
            self.errors.append(f"sending {msgid}: {exc!r}")

    def send_message(self, msgid: int) -> bool:
        """Send one message by id now; False if this vehicle does not have it."""
        ap = self.ap
        s = ap.dyn.state
        tb = self._time_boot_ms()
        mav = self.mav
        if msgid == M.MAVLINK_MSG_ID_HEARTBEAT:
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            if ap.mode in (CopterMode.AUTO, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL,
                           CopterMode.POSHOLD, CopterMode.BRAKE):
                base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
            if ap.armed:
                base |= M.MAV_MODE_FLAG_SAFETY_ARMED
            state = M.MAV_STATE_CRITICAL if ap.failsafe_gcs else (
                M.MAV_STATE_STANDBY if ap.landed else M.MAV_STATE_ACTIVE)
            mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, ap.custom_mode, state)
        elif msgid == M.MAVLINK_MSG_ID_SYS_STATUS:
            health = proto.sys_status_health(ap.booted, ap.ekf_ready, ap.arming_problem() is None or ap.armed)
            sensors = proto.SYS_STATUS_SENSORS
            mav.sys_status_send(sensors, sensors, health, 200, 12600, 1000 if ap.armed else 0, 95,
                                0, 0, 0, 0, 0, 0)
        elif msgid == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            fix = M.GPS_FIX_TYPE_3D_FIX if ap.booted else M.GPS_FIX_TYPE_NO_FIX
            lat, lon, alt = ap.geodetic(ap.est_p_ned)
            v = s.v_ned_mps
            cog = proto.rad_to_cdeg(math.atan2(v[1], v[0])) if math.hypot(v[0], v[1]) > 0.2 else 0
            ok = ap.booted
            mav.gps_raw_int_send(int(ap.time_s * 1e6), fix, proto.deg_to_e7(lat) if ok else 0,
                                 proto.deg_to_e7(lon) if ok else 0, proto.m_to_mm(alt) if ok else 0,
                                 121 if ok else 9999, 200 if ok else 9999,
                                 proto.mps_to_cmps(math.hypot(v[0], v[1])), cog, 10 if ok else 0)
        elif msgid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = ap.geodetic(ap.est_p_ned)
            v = s.v_ned_mps
            mav.global_position_int_send(tb, proto.deg_to_e7(lat), proto.deg_to_e7(lon), proto.m_to_mm(alt),
                                         proto.m_to_mm(ap.height_above_home_m()), *(proto.mps_to_cmps(x) for x in v),
                                         proto.rad_to_cdeg(ap.yaw_rad))
        elif msgid == M.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch, yaw = frames.attitude_from_R_ned_body(s.R_ned_body)
            w = s.w_body_rps
            mav.attitude_send(tb, roll, pitch, yaw, w[0], w[1], w[2])
        elif msgid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            p, v = ap.est_p_ned, s.v_ned_mps
            mav.local_position_ned_send(tb, p[0], p[1], p[2], v[0], v[1], v[2])
        elif msgid == M.MAVLINK_MSG_ID_VFR_HUD:
            v = s.v_ned_mps
            thr = int(round(100 * float(ap.dyn.motor_n.sum()) / (4 * ap.spec.quad.max_thrust_per_motor_n)))
            _, _, alt = ap.geodetic(ap.est_p_ned)
            mav.vfr_hud_send(math.hypot(v[0] - ap.dyn.air_ned[0], v[1] - ap.dyn.air_ned[1]), math.hypot(v[0], v[1]),
                             int(round(math.degrees(ap.yaw_rad) % 360)) % 360, thr, alt, -v[2])
        elif msgid == M.MAVLINK_MSG_ID_HOME_POSITION:
            if not ap.home_set:
                return True
            h = ap.home_ned
            mav.home_position_send(proto.deg_to_e7(ap.home_lat_deg), proto.deg_to_e7(ap.home_lon_deg),
                                   proto.m_to_mm(ap.home_alt_m), h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0],
                                   0.0, 0.0, 0.0, int(ap.time_s * 1e6))
        elif msgid == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            total = max(len(ap.mission) - 1, 0)
            state = M.MISSION_STATE_NO_MISSION if total == 0 else (
                M.MISSION_STATE_COMPLETE if ap.mission_done else (
                    M.MISSION_STATE_ACTIVE if ap.mode == CopterMode.AUTO else M.MISSION_STATE_NOT_STARTED))
            mav.mission_current_send(ap.mission_current, total, state, 1 if ap.mode == CopterMode.AUTO else 0)
        elif msgid == M.MAVLINK_MSG_ID_EKF_STATUS_REPORT:
            if ap.ekf_ready:
                flags = proto.EKF_NAV_FLAGS
                var = 0.05
            else:
                flags = proto.EKF_NO_GPS_FLAGS
                if ap.booted:
                    flags |= M.EKF_PRED_POS_HORIZ_REL | M.EKF_PRED_POS_HORIZ_ABS
                var = 0.8
            mav.ekf_status_report_send(flags, var, var, 0.02, 0.02, 0.0)
        elif msgid == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            mav.system_time_send(int(time.time() * 1e6) if ap.booted else 0, tb)
        elif msgid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed = M.MAV_LANDED_STATE_ON_GROUND if ap.landed else M.MAV_LANDED_STATE_IN_AIR
            mav.extended_sys_state_send(M.MAV_VTOL_STATE_UNDEFINED, landed)
        elif msgid == M.MAVLINK_MSG_ID_RC_CHANNELS:
            count, values = ap.rc.channels(ap.time_s)
            mav.rc_channels_send(tb, count, *values, 0)   # no receiver: rssi 0
        elif msgid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
            mav.autopilot_version_send(caps, (4 << 24) | (5 << 16) | (7 << 8) | 255, 0, 0, 0,
                                       [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
        else:
            return False
        return True

    def _ack(self, command: int, result: int) -> None:
        self.mav.command_ack_send(command, result, 0, 0, self.gcs_sysid, self.gcs_compid)

    # ------------------------------------------------------------------ receiving
    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        return ts in (0, self.sysid)

    def _handle(self, msg) -> None:
        t = msg.get_type()
        ap = self.ap
        if t == "HEARTBEAT":
            if msg.type == M.MAV_TYPE_GCS:
                self.gcs_sysid, self.gcs_compid = msg.get_srcSystem(), msg.get_srcComponent()
                ap.gcs_heartbeat()
            return
        if not self._for_us(msg):
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(proto.Command.from_message(msg))
        elif t == "SET_MODE":
            self._set_mode_message(msg)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self._set_position_target_local(msg)
        elif t == "SET_POSITION_TARGET_GLOBAL_INT":
            self._set_position_target_global(msg)
        elif t == "LANDING_TARGET":
            target = proto.decode_landing_target(msg)
            if target is not None:
                ap.landing_target(np.array(target.los_frd), target.distance_m)
        elif t == "RC_CHANNELS_OVERRIDE":
            ap.rc_override(msg.get_srcSystem(), [getattr(msg, f"chan{i}_raw", 0) for i in range(1, 19)])
        elif t in ("MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST", "MISSION_REQUEST",
                   "MISSION_REQUEST_INT", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_ACK"):
            self._mission(msg, t)
        elif t == "REQUEST_DATA_STREAM":
            self._request_data_stream(msg)
        elif t in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self._param(msg, t)

    def _set_mode_message(self, msg) -> None:
        """SET_MODE (GCS_MAVLINK::handle_set_mode -> _set_mode_common): needs the custom-mode flag."""
        if not self.ap.booted:
            return  # start-up: ignored, the client re-sends until HEARTBEAT shows the mode
        if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._ack(M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_DENIED)
            return
        self._ack(M.MAVLINK_MSG_ID_SET_MODE, self.ap.set_mode(msg.custom_mode))

    # ------------------------------------------------------------------ commands
    def _command(self, c: proto.Command) -> None:
        try:
            result = self._command_result(c)
        except (ValueError, OverflowError):   # NaN / inf where a number is needed: out of range
            result = M.MAV_RESULT_DENIED
        if result is not None:
            self._ack(c.command, result)

    def _command_result(self, c: proto.Command) -> int | None:
        """The MAV_RESULT for one command (None: no answer, e.g. a mode change during start-up)."""
        ap = self.ap
        cmd = c.command
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            req = proto.parse_arm_disarm(c)
            if req.arm is None:
                return M.MAV_RESULT_DENIED
            return ap.arm(req.force) if req.arm else ap.disarm(req.force)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            if c.frame is not None and c.frame != M.MAV_FRAME_GLOBAL_RELATIVE_ALT:
                return M.MAV_RESULT_DENIED     # handle_MAV_CMD_NAV_TAKEOFF: COMMAND_INT in another frame
            return ap.takeoff(proto.parse_takeoff_alt_m(c))
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not ap.booted:
                return None  # ignored during start-up, like SET_MODE
            if not math.isfinite(c.params[0]) or not int(c.params[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return M.MAV_RESULT_DENIED
            mode = proto.parse_set_mode(c)
            return ap.set_mode(mode) if mode is not None else M.MAV_RESULT_FAILED
        if cmd == M.MAV_CMD_CONDITION_YAW:
            return ap.condition_yaw(*c.params[:4])
        if cmd == M.MAV_CMD_MISSION_START:
            if not proto.mission_start_params_supported(c):
                return M.MAV_RESULT_DENIED     # "first-item/last item not supported", before the mode
            return ap.mission_start()
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ap.set_mode(CopterMode.RTL) if ap.booted else M.MAV_RESULT_TEMPORARILY_REJECTED
        if cmd == M.MAV_CMD_NAV_LAND:
            return ap.set_mode(CopterMode.LAND) if ap.booted else M.MAV_RESULT_TEMPORARILY_REJECTED
        return self._command_other(c)

    def _command_other(self, c: proto.Command) -> int | None:
        ap = self.ap
        cmd, p = c.command, c.params
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p[0]) if math.isfinite(p[0]) else -1, float(p[1]))
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            msgid = int(p[0])
            if msgid in STREAMABLE or msgid in REQUEST_ONLY:
                self._ack(cmd, M.MAV_RESULT_ACCEPTED)
                self._send_safely(msgid)
                return None
            return M.MAV_RESULT_FAILED
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(cmd, M.MAV_RESULT_ACCEPTED)
            self.send_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            return None
        if cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            return M.MAV_RESULT_ACCEPTED if ap.set_mission_current(int(p[0])) else M.MAV_RESULT_DENIED
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if not (math.isfinite(p[1]) and 0 < p[1] <= 20):
                return M.MAV_RESULT_DENIED
            ap.set_speed_xy(float(p[1]))
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_DO_REPOSITION:
            return self._reposition(proto.command_location(c), p[1])
        if cmd == M.MAV_CMD_DO_SET_HOME:
            return self._set_home(c)
        return M.MAV_RESULT_UNSUPPORTED

    def _reposition(self, loc: proto.Location, flags: float) -> int:
        ap = self.ap
        if not loc.valid_latlon() or not math.isfinite(loc.alt_m):
            return M.MAV_RESULT_DENIED
        target = ap.local_target(loc.lat_deg, loc.lon_deg, loc.alt_m, loc.frame)
        if target is None or target[2] > ap.home_ned[2]:
            return M.MAV_RESULT_DENIED
        if ap.mode != CopterMode.GUIDED:
            if not int(flags) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE or \
                    ap.set_mode(CopterMode.GUIDED) != M.MAV_RESULT_ACCEPTED:
                return M.MAV_RESULT_FAILED
        ap.guided_target(target, None)
        return M.MAV_RESULT_ACCEPTED

    def _set_home(self, c: proto.Command) -> int:
        ap = self.ap
        if c.params[0] == 1.0:
            ap.set_home_here()
            return M.MAV_RESULT_ACCEPTED
        loc = proto.command_location(c, M.MAV_FRAME_GLOBAL)
        if not loc.valid_latlon() or not (math.isfinite(loc.alt_m) and -500 <= loc.alt_m <= 9000):
            return M.MAV_RESULT_DENIED
        ap.set_home(loc.lat_deg, loc.lon_deg, loc.alt_m)
        return M.MAV_RESULT_ACCEPTED

    def _set_interval(self, msgid: int, interval_us: float) -> int:
        if msgid not in STREAMABLE or not math.isfinite(interval_us):
            return M.MAV_RESULT_FAILED
        if interval_us < 0:
            self.intervals.pop(msgid, None)
        elif interval_us == 0:
            if msgid == M.MAVLINK_MSG_ID_HEARTBEAT:
                self.intervals[msgid] = 1.0
            else:
                self.intervals.pop(msgid, None)
        else:
            self.intervals[msgid] = max(interval_us * 1e-6, 0.005)
            self.next_due[msgid] = self.ap.time_s
        return M.MAV_RESULT_ACCEPTED

    def _request_data_stream(self, msg) -> None:
        groups = list(DATA_STREAMS) if msg.req_stream_id == M.MAV_DATA_STREAM_ALL else [msg.req_stream_id]
        for g in groups:
            for msgid in DATA_STREAMS.get(g, []):
                if msg.start_stop and msg.req_message_rate > 0:
                    self._set_interval(msgid, 1e6 / msg.req_message_rate)
                else:
                    self._set_interval(msgid, -1)

    # ------------------------------------------------------------------ guided targets
    def _set_position_target_local(self, msg) -> None:
        """GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned: GUIDED only; a frame
        it does not take, a bad number or an acceleration target with FORCE_SET stops the vehicle."""
        ap = self.ap
        if ap.mode != CopterMode.GUIDED:
            return
        f = msg.coordinate_frame
        use = proto.decode_type_mask(msg.type_mask)
        if f not in proto.LOCAL_FRAMES or (use.force and use.acceleration):
            ap.reject_guided_target()
            return
        body = f in proto.BODY_FRAMES
        pos = vel = None
        if use.position:
            pos = np.array([msg.x, msg.y, msg.z], dtype=float)
            if not np.all(np.isfinite(pos)):
                ap.reject_guided_target()
                return
            if body:
                pos = frames.ned_from_level(pos, ap.yaw_rad)
            if f != M.MAV_FRAME_LOCAL_NED:
                pos = pos + ap.est_p_ned
        if use.velocity:
            vel = self._velocity(msg)
            if vel is None:
                return
            if body:
                vel = frames.ned_from_level(vel, ap.yaw_rad)
        self._guided_target(use, pos, vel, msg, body)

    def _velocity(self, msg) -> np.ndarray | None:
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        if not np.all(np.isfinite(vel)) or np.any(np.abs(vel) > 1000):
            self.ap.reject_guided_target()
            return None
        return vel

    def _guided_target(self, use: proto.TargetFields, pos, vel, msg, body: bool = False) -> None:
        yaw = float(msg.yaw) if use.yaw else None
        rate = float(msg.yaw_rate) if use.yaw_rate else None
        if pos is not None:
            self.ap.guided_target(pos, None, yaw, rate, yaw_relative=body)
        elif vel is not None:
            self.ap.guided_target(None, vel, yaw, rate, yaw_relative=body)
        else:
            self.ap.reject_guided_target()   # acceleration-only targets are not simulated

    def _set_position_target_global(self, msg) -> None:
        """GCS_MAVLINK_Copter::handle_message_set_position_target_global_int (GUIDED only)."""
        ap = self.ap
        if ap.mode != CopterMode.GUIDED:
            return
        use = proto.decode_type_mask(msg.type_mask)
        if use.force and use.acceleration:
            ap.reject_guided_target()
            return
        pos = vel = None
        if use.position:
            lat, lon = proto.e7_to_deg(msg.lat_int), proto.e7_to_deg(msg.lon_int)
            pos = ap.local_target(lat, lon, float(msg.alt), msg.coordinate_frame) \
                if (-90 <= lat <= 90 and -180 <= lon <= 180) else None
            if pos is None:
                ap.reject_guided_target()
                return
        if use.velocity:
            vel = self._velocity(msg)
            if vel is None:
                return
        self._guided_target(use, pos, vel, msg)

    # ------------------------------------------------------------------ mission protocol
    def _send_item(self, seq: int, as_int: bool) -> None:
        ap = self.ap
        item = ap.home_item() if seq == 0 else ap.mission[seq]
        current = 1 if seq == ap.mission_current else 0
        if as_int:
            proto.send_mission_item_int(self.mav, self.gcs_sysid, self.gcs_compid, item, current)
        else:
            self.mav.mission_item_send(self.gcs_sysid, self.gcs_compid, seq, item.frame, item.command, current,
                                       item.autocontinue, item.param1, item.param2, item.param3, item.param4,
                                       item.lat_deg, item.lon_deg, item.alt_m, M.MAV_MISSION_TYPE_MISSION)

    def _mission_ack(self, result: int, mission_type: int = M.MAV_MISSION_TYPE_MISSION) -> None:
        self.mav.mission_ack_send(self.gcs_sysid, self.gcs_compid, result, mission_type)

    def _request_item(self, seq: int) -> None:
        self.mav.mission_request_int_send(self.gcs_sysid, self.gcs_compid, seq, M.MAV_MISSION_TYPE_MISSION)
        if self._upload is not None:
            self._upload["sent_t"] = self.ap.time_s

    def _mission(self, msg, t: str) -> None:
        ap = self.ap
        mtype = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        if t != "MISSION_ACK" and mtype != M.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if t == "MISSION_COUNT":
            if msg.count == 0:
                ap.set_mission([ap.home_item()])
                self._upload = None
                self._mission_ack(M.MAV_MISSION_ACCEPTED)
            elif msg.count > MAX_MISSION_ITEMS:
                self._mission_ack(M.MAV_MISSION_NO_SPACE)
            else:
                self._upload = {"count": msg.count, "items": [], "progress_t": self.ap.time_s}
                self._last_upload_done = None
                self._request_item(0)
        elif t in ("MISSION_ITEM", "MISSION_ITEM_INT"):
            up = self._upload
            if up is None:
                done = self._last_upload_done
                if done is not None and msg.seq == done["count"] - 1:
                    self._mission_ack(M.MAV_MISSION_ACCEPTED)   # our ACK was lost: say it again
                return
            nxt = len(up["items"])
            if msg.seq != nxt:
                self._request_item(nxt)
                return
            item = MissionItem.from_message(msg)
            result = check_mission_item(item)
            if result != M.MAV_MISSION_ACCEPTED:
                self._upload = None
                self._mission_ack(result)
                ap.text(f"Mission item {item.seq} rejected", M.MAV_SEVERITY_WARNING)
                return
            up["items"].append(item)
            up["progress_t"] = self.ap.time_s
            if len(up["items"]) == up["count"]:
                ap.set_mission(up["items"])
                self._upload = None
                self._last_upload_done = {"count": up["count"]}
                self._mission_ack(M.MAV_MISSION_ACCEPTED)
                ap.text(f"Flight plan received: {up['count'] - 1} items")
            else:
                self._request_item(len(up["items"]))
        elif t == "MISSION_REQUEST_LIST":
            self.mav.mission_count_send(self.gcs_sysid, self.gcs_compid, max(len(ap.mission), 1),
                                        M.MAV_MISSION_TYPE_MISSION)
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if 0 <= msg.seq < max(len(ap.mission), 1):
                self._send_item(msg.seq, t == "MISSION_REQUEST_INT")
            else:
                self._mission_ack(M.MAV_MISSION_INVALID_SEQUENCE)
        elif t == "MISSION_CLEAR_ALL":
            ap.set_mission([ap.home_item()])
            self._upload = None
            self._mission_ack(M.MAV_MISSION_ACCEPTED)
        elif t == "MISSION_SET_CURRENT":
            if ap.set_mission_current(msg.seq):
                self.send_message(M.MAVLINK_MSG_ID_MISSION_CURRENT)
                ap.events.mission_current_changed = False
            else:
                ap.text(f"Mission: no item {msg.seq}", M.MAV_SEVERITY_WARNING)
        # MISSION_ACK from the ground station ends a download: nothing to do

    def _mission_upload_timeouts(self) -> None:
        up = self._upload
        if up is None:
            return
        now = self.ap.time_s
        if now - up["progress_t"] > MISSION_ABANDON_S:
            self._upload = None
            self._mission_ack(M.MAV_MISSION_OPERATION_CANCELLED)
            self.ap.text("Mission upload timed out", M.MAV_SEVERITY_WARNING)
        elif now - up.get("sent_t", 0.0) > MISSION_RETRY_S:
            self._request_item(len(up["items"]))

    # ------------------------------------------------------------------ parameters
    def _param_list(self) -> list[tuple[str, float, int]]:
        spec = self.ap.spec
        out = [(p.name, float(getattr(spec, p.field)) * p.scale, p.ptype) for p in PARAMS]
        for name, (value, ptype) in _FIXED_PARAMS.items():
            out.append((name, float(self.sysid if value is None else value), ptype))
        for name, (fieldname, scale) in COPTER_PARAMS.items():
            out.append((name, float(getattr(self.ap.params, fieldname)) * scale, M.MAV_PARAM_TYPE_REAL32))
        return sorted(out)

    def _send_param(self, index: int, plist: list) -> None:
        name, value, ptype = plist[index]
        self.mav.param_value_send(name.encode(), value, ptype, len(plist), index)

    def _param(self, msg, t: str) -> None:
        plist = self._param_list()
        names = [p[0] for p in plist]
        if t == "PARAM_REQUEST_LIST":
            for i in range(len(plist)):
                self._send_param(i, plist)
            return
        pid = msg.param_id.decode(errors="replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
        pid = pid.rstrip("\x00")
        if t == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index < len(plist):
                    self._send_param(msg.param_index, plist)
            elif pid in names:
                self._send_param(names.index(pid), plist)
            return
        # PARAM_SET: validated by the schema; a rejected value answers with the old one
        if pid in COPTER_PARAMS and math.isfinite(msg.param_value):
            fieldname, scale = COPTER_PARAMS[pid]
            lo, hi = PARAM_RANGES[fieldname]
            value = msg.param_value / scale
            if lo <= value <= hi:
                setattr(self.ap.params, fieldname, type(getattr(self.ap.params, fieldname))(value))
            else:
                self.ap.text(f"Param {pid}: value out of range", M.MAV_SEVERITY_WARNING)
        spec_param = next((p for p in PARAMS if p.name == pid), None)
        if spec_param is not None and math.isfinite(msg.param_value):
            field = type(self.ap.spec).model_fields[spec_param.field]
            value = msg.param_value / spec_param.scale
            if field.annotation is bool:
                value = bool(round(value))
            elif spec_param.ptype != M.MAV_PARAM_TYPE_REAL32:
                value = int(round(value))
            try:
                setattr(self.ap.spec, spec_param.field, value)
                if spec_param.field == "wpnav_speed_mps":
                    self.ap.set_speed_xy(float(value))
            except Exception:  # noqa: BLE001 - pydantic ValidationError: out of range
                self.ap.text(f"Param {pid}: value out of range", M.MAV_SEVERITY_WARNING)
        plist = self._param_list()
        names = [p[0] for p in plist]
        if pid in names:
            self._send_param(names.index(pid), plist)


__all__ = ["MavlinkEndpoint", "UdpLink", "parse_connection"]
