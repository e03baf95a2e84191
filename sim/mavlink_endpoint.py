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

import errno
import math
import socket
import struct
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from markercli import frames
from markercli.errors import InputError, LinkError
from sim.autopilot import FORCE_MAGIC, MODE_NAMES, MODES, Autopilot, MissionItem, check_mission_item

M = mavlink
_SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
            | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
            | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_PREARM_CHECK)
#: messages that can be streamed or requested, by id
STREAMABLE = {
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_VFR_HUD, M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_MISSION_CURRENT,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
}
REQUEST_ONLY = {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
#: REQUEST_DATA_STREAM groups as ArduPilot maps them (subset)
DATA_STREAMS = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: [M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
                                        M.MAVLINK_MSG_ID_MISSION_CURRENT],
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
    """("udpout" | "udpin", host, port) from 'udpout:127.0.0.1:14550' (udp: means udpin)."""
    try:
        kind, host, port_s = connection.split(":")
        port = int(port_s)
    except ValueError:
        raise InputError(f"connection {connection!r}: expected udpout:HOST:PORT or udpin:HOST:PORT") from None
    kind = {"udp": "udpin"}.get(kind, kind)
    if kind not in ("udpout", "udpin"):
        raise InputError(f"connection {connection!r}: only udpout: and udpin: are supported")
    if not 0 < port < 65536:
        raise InputError(f"connection {connection!r}: port must be 1 to 65535")
    return kind, host, port


class UdpLink:
    """A non-blocking UDP socket with seeded packet loss both ways."""

    def __init__(self, connection: str, packet_loss: float = 0.0, seed: int = 0):
        if not 0.0 <= packet_loss < 1.0:
            raise InputError(f"packet loss must be in [0, 1), got {packet_loss}")
        self.kind, host, port = parse_connection(connection)
        self.loss = packet_loss
        self.rng = np.random.default_rng([seed, 0x1055])
        try:
            host = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
        except (socket.gaierror, UnicodeError):
            raise InputError(f"connection {connection!r}: {host!r} is not an IPv4 address or a known host name") from None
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
            if exc.errno == errno.EADDRINUSE:
                raise InputError(f"{connection}: UDP port {port} is already in use on {host} (another simulator "
                                 "or ground station?)") from None
            if exc.errno == errno.EADDRNOTAVAIL:
                raise InputError(f"{connection}: {host} is not an address of this machine") from None
            raise LinkError(f"{connection}: cannot open the UDP socket ({exc.strerror})") from None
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
            if ap.mode in ("AUTO", "GUIDED", "LOITER", "RTL"):
                base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
            if ap.armed:
                base |= M.MAV_MODE_FLAG_SAFETY_ARMED
            state = M.MAV_STATE_CRITICAL if ap.failsafe_gcs else (
                M.MAV_STATE_STANDBY if ap.landed else M.MAV_STATE_ACTIVE)
            mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, ap.custom_mode, state)
        elif msgid == M.MAVLINK_MSG_ID_SYS_STATUS:
            health = _SENSORS & ~(M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_PREARM_CHECK)
            if ap.booted:
                health |= M.MAV_SYS_STATUS_SENSOR_GPS
            if ap.ekf_ready:
                health |= M.MAV_SYS_STATUS_AHRS
            if ap.arming_problem() is None or ap.armed:
                health |= M.MAV_SYS_STATUS_PREARM_CHECK
            mav.sys_status_send(_SENSORS, _SENSORS, health, 200, 12600, 1000 if ap.armed else 0, 95,
                                0, 0, 0, 0, 0, 0)
        elif msgid == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            fix = M.GPS_FIX_TYPE_3D_FIX if ap.booted else M.GPS_FIX_TYPE_NO_FIX
            lat, lon, alt = ap.geodetic(ap.est_p_ned)
            v = s.v_ned_mps
            cog = int(round(math.degrees(math.atan2(v[1], v[0])) % 360 * 100)) if math.hypot(v[0], v[1]) > 0.2 else 0
            mav.gps_raw_int_send(int(ap.time_s * 1e6), fix, int(round(lat * 1e7)) if ap.booted else 0,
                                 int(round(lon * 1e7)) if ap.booted else 0, int(round(alt * 1000)) if ap.booted else 0,
                                 121 if ap.booted else 9999, 200 if ap.booted else 9999,
                                 int(math.hypot(v[0], v[1]) * 100), cog, 10 if ap.booted else 0)
        elif msgid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = ap.geodetic(ap.est_p_ned)
            v = s.v_ned_mps
            hdg = int(round(math.degrees(ap.yaw_rad) % 360 * 100)) % 36000
            mav.global_position_int_send(tb, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                         int(round(ap.height_above_home_m() * 1000)),
                                         int(round(v[0] * 100)), int(round(v[1] * 100)), int(round(v[2] * 100)), hdg)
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
            mav.home_position_send(int(round(ap.home_lat_deg * 1e7)), int(round(ap.home_lon_deg * 1e7)),
                                   int(round(ap.home_alt_m * 1000)), h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0],
                                   0.0, 0.0, 0.0, int(ap.time_s * 1e6))
        elif msgid == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            total = max(len(ap.mission) - 1, 0)
            state = M.MISSION_STATE_NO_MISSION if total == 0 else (
                M.MISSION_STATE_COMPLETE if ap._mission_done else (
                    M.MISSION_STATE_ACTIVE if ap.mode == "AUTO" else M.MISSION_STATE_NOT_STARTED))
            mav.mission_current_send(ap.mission_current, total, state, 1 if ap.mode == "AUTO" else 0)
        elif msgid == M.MAVLINK_MSG_ID_EKF_STATUS_REPORT:
            if ap.ekf_ready:
                flags = (M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT | M.EKF_POS_HORIZ_REL
                         | M.EKF_POS_HORIZ_ABS | M.EKF_POS_VERT_ABS | M.EKF_POS_VERT_AGL | M.EKF_PRED_POS_HORIZ_REL
                         | M.EKF_PRED_POS_HORIZ_ABS)
                var = 0.05
            else:
                flags = M.EKF_ATTITUDE | M.EKF_VELOCITY_VERT | M.EKF_POS_VERT_ABS | M.EKF_CONST_POS_MODE
                if ap.booted:
                    flags |= M.EKF_PRED_POS_HORIZ_REL | M.EKF_PRED_POS_HORIZ_ABS
                var = 0.8
            mav.ekf_status_report_send(flags, var, var, 0.02, 0.02, 0.0)
        elif msgid == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            mav.system_time_send(int(time.time() * 1e6) if ap.booted else 0, tb)
        elif msgid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed = M.MAV_LANDED_STATE_ON_GROUND if ap.landed else M.MAV_LANDED_STATE_IN_AIR
            mav.extended_sys_state_send(M.MAV_VTOL_STATE_UNDEFINED, landed)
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
        if t == "COMMAND_LONG":
            self._command(msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                                        msg.param7], None)
        elif t == "COMMAND_INT":
            self._command(msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z],
                          msg.frame)
        elif t == "SET_MODE":
            if not ap.booted:
                return  # start-up: ignored, the client re-sends until HEARTBEAT shows the mode
            if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self._ack(M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_UNSUPPORTED)
                return
            name = MODE_NAMES.get(msg.custom_mode)
            self._ack(M.MAVLINK_MSG_ID_SET_MODE, ap.set_mode(name) if name else M.MAV_RESULT_UNSUPPORTED)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self._set_position_target_local(msg)
        elif t == "SET_POSITION_TARGET_GLOBAL_INT":
            self._set_position_target_global(msg)
        elif t == "LANDING_TARGET":
            self._landing_target(msg)
        elif t in ("MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST", "MISSION_REQUEST",
                   "MISSION_REQUEST_INT", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_ACK"):
            self._mission(msg, t)
        elif t == "REQUEST_DATA_STREAM":
            self._request_data_stream(msg)
        elif t in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self._param(msg, t)

    # ------------------------------------------------------------------ commands
    def _command(self, cmd: int, p: list, frame: int | None) -> None:
        try:
            self._command_inner(cmd, p, frame)
        except (ValueError, OverflowError):   # NaN / inf where a number is needed: out of range
            self._ack(cmd, M.MAV_RESULT_DENIED)

    def _command_inner(self, cmd: int, p: list, frame: int | None) -> None:
        ap = self.ap
        is_int = frame is not None
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - FORCE_MAGIC) < 0.5
            if p[0] == 1.0:
                self._ack(cmd, ap.arm(force))
            elif p[0] == 0.0:
                self._ack(cmd, ap.disarm(force))
            else:
                self._ack(cmd, M.MAV_RESULT_DENIED)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            self._ack(cmd, ap.takeoff(float(p[6])))
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            if not ap.booted:
                return  # ignored during start-up, like SET_MODE
            name = MODE_NAMES.get(int(p[1])) if int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None
            self._ack(cmd, ap.set_mode(name) if name else M.MAV_RESULT_UNSUPPORTED)
        elif cmd == M.MAV_CMD_CONDITION_YAW:
            self._ack(cmd, ap.condition_yaw(p[0], p[1], p[2], p[3]))
        elif cmd == M.MAV_CMD_MISSION_START:
            self._ack(cmd, ap.mission_start())
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._ack(cmd, ap.set_mode("RTL") if ap.booted else M.MAV_RESULT_TEMPORARILY_REJECTED)
        elif cmd == M.MAV_CMD_NAV_LAND:
            self._ack(cmd, ap.set_mode("LAND") if ap.booted else M.MAV_RESULT_TEMPORARILY_REJECTED)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(cmd, self._set_interval(int(p[0]) if math.isfinite(p[0]) else -1, float(p[1])))
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            msgid = int(p[0])
            if msgid in STREAMABLE or msgid in REQUEST_ONLY:
                self._ack(cmd, M.MAV_RESULT_ACCEPTED)
                self._send_safely(msgid)
            else:
                self._ack(cmd, M.MAV_RESULT_FAILED)
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(cmd, M.MAV_RESULT_ACCEPTED)
            self.send_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        elif cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            self._ack(cmd, M.MAV_RESULT_ACCEPTED if ap.set_mission_current(int(p[0])) else M.MAV_RESULT_DENIED)
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if not (math.isfinite(p[1]) and 0 < p[1] <= 20):
                self._ack(cmd, M.MAV_RESULT_DENIED)
            else:
                ap.fc.ref.speed_xy = float(p[1])
                self._ack(cmd, M.MAV_RESULT_ACCEPTED)
        elif cmd == M.MAV_CMD_DO_REPOSITION:
            self._ack(cmd, self._reposition(p, frame if is_int else M.MAV_FRAME_GLOBAL_RELATIVE_ALT, is_int))
        elif cmd == M.MAV_CMD_DO_SET_HOME:
            self._ack(cmd, self._set_home(p, is_int))
        else:
            self._ack(cmd, M.MAV_RESULT_UNSUPPORTED)

    def _latlon(self, p: list, is_int: bool) -> tuple[float, float]:
        return (p[4] / 1e7, p[5] / 1e7) if is_int else (float(p[4]), float(p[5]))

    def _reposition(self, p: list, frame: int, is_int: bool) -> int:
        ap = self.ap
        lat, lon = self._latlon(p, is_int)
        alt = float(p[6])
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180
                and math.isfinite(alt)):
            return M.MAV_RESULT_DENIED
        target = self._global_to_local(lat, lon, alt, frame)
        if target is None or target[2] > ap.home_ned[2]:
            return M.MAV_RESULT_DENIED
        if ap.mode != "GUIDED":
            if not int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE or ap.set_mode("GUIDED") != M.MAV_RESULT_ACCEPTED:
                return M.MAV_RESULT_FAILED
        ap.guided_target(target, None)
        return M.MAV_RESULT_ACCEPTED

    def _set_home(self, p: list, is_int: bool) -> int:
        ap = self.ap
        if p[0] == 1.0:
            ap._set_home_here()
            return M.MAV_RESULT_ACCEPTED
        lat, lon = self._latlon(p, is_int)
        if not (-90 <= lat <= 90 and -180 <= lon <= 180) or not (math.isfinite(p[6]) and -500 <= p[6] <= 9000):
            return M.MAV_RESULT_DENIED
        ap.home_lat_deg, ap.home_lon_deg, ap.home_alt_m = lat, lon, float(p[6])
        ap.home_ned = ap.local_of(lat, lon)
        ap.home_ned[2] = -(ap.home_alt_m - ap.world.home.alt_m)
        ap.home_set = True
        ap.events.home_changed = True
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
        ap = self.ap
        if ap.mode != "GUIDED":
            return
        f = msg.coordinate_frame
        if f not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                     M.MAV_FRAME_BODY_OFFSET_NED):
            ap._guided_stop()
            return
        mask = msg.type_mask
        pos_ignore = bool(mask & 0b111)
        vel_ignore = bool(mask & 0b111000)
        acc_ignore = bool(mask & 0b111000000)
        force_set = bool(mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET)
        yaw_ignore = bool(mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
        rate_ignore = bool(mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        if force_set and not acc_ignore:
            ap._guided_stop()
            return
        body = f in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        Rz = frames.rot_z(ap.yaw_rad)   # rotate_body_frame_to_NE: heading only
        pos = vel = None
        if not pos_ignore:
            pos = np.array([msg.x, msg.y, msg.z], dtype=float)
            if not np.all(np.isfinite(pos)):
                ap._guided_stop()
                return
            if body:
                pos = np.array([*(Rz[:2, :2] @ pos[:2]), pos[2]])
            if f != M.MAV_FRAME_LOCAL_NED:
                pos = pos + ap.est_p_ned
        if not vel_ignore:
            vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
            if not np.all(np.isfinite(vel)) or np.any(np.abs(vel) > 1000):
                ap._guided_stop()
                return
            if body:
                vel = np.array([*(Rz[:2, :2] @ vel[:2]), vel[2]])
        yaw = None if yaw_ignore else float(msg.yaw)
        rate = None if rate_ignore else float(msg.yaw_rate)
        if pos is not None:
            ap.guided_target(pos, None, yaw, rate, yaw_relative=body)
        elif vel is not None:
            ap.guided_target(None, vel, yaw, rate, yaw_relative=body)
        else:
            ap._guided_stop()   # acceleration-only targets are not simulated

    def _global_to_local(self, lat: float, lon: float, alt: float, frame: int) -> np.ndarray | None:
        ap = self.ap
        loc = ap.local_of(lat, lon)
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            down = -(alt - ap.world.home.alt_m)
        elif frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            down = ap.home_ned[2] - alt
        elif frame in (M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            down = -alt          # the simulated ground is flat at the world's home altitude
        else:
            return None
        return np.array([loc[0], loc[1], down])

    def _set_position_target_global(self, msg) -> None:
        ap = self.ap
        if ap.mode != "GUIDED":
            return
        mask = msg.type_mask
        pos_ignore = bool(mask & 0b111)
        vel_ignore = bool(mask & 0b111000)
        acc_ignore = bool(mask & 0b111000000)
        if mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET and not acc_ignore:
            ap._guided_stop()
            return
        pos = vel = None
        if not pos_ignore:
            lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                ap._guided_stop()
                return
            pos = self._global_to_local(lat, lon, float(msg.alt), msg.coordinate_frame)
            if pos is None:
                ap._guided_stop()
                return
        if not vel_ignore:
            vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
            if not np.all(np.isfinite(vel)) or np.any(np.abs(vel) > 1000):
                ap._guided_stop()
                return
        yaw = None if mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE else float(msg.yaw)
        rate = None if mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else float(msg.yaw_rate)
        if pos is not None:
            ap.guided_target(pos, None, yaw, rate)
        elif vel is not None:
            ap.guided_target(None, vel, yaw, rate)
        else:
            ap._guided_stop()

    def _landing_target(self, msg) -> None:
        ap = self.ap
        if not ap.spec.precland_enabled:
            return
        values = [msg.angle_x, msg.angle_y, msg.distance, msg.x, msg.y, msg.z]
        if not all(math.isfinite(v) for v in values) or msg.distance < 0:
            return     # a malformed measurement is dropped, like a target not seen
        if not (abs(msg.angle_x) < math.pi / 2 and abs(msg.angle_y) < math.pi / 2):
            return
        if getattr(msg, "position_valid", 0) == 1:
            if msg.frame != M.MAV_FRAME_BODY_FRD:
                return
            los = np.array([msg.x, msg.y, msg.z], dtype=float)
            dist = float(msg.distance) if msg.distance > 0 else float(np.linalg.norm(los))
        else:
            los = np.array([-math.tan(msg.angle_y), math.tan(msg.angle_x), 1.0])
            dist = float(msg.distance)
        ap.landing_target(los, dist)

    # ------------------------------------------------------------------ mission protocol
    def _item_from(self, msg, t: str) -> MissionItem:
        if t == "MISSION_ITEM":
            bad = 2**31 - 1      # a NaN/inf/huge degree value becomes an out-of-range one (refused)
            x = int(round(msg.x * 1e7)) if math.isfinite(msg.x) and abs(msg.x) < 1000 else bad
            y = int(round(msg.y * 1e7)) if math.isfinite(msg.y) and abs(msg.y) < 1000 else bad
        else:
            x, y = int(msg.x), int(msg.y)
        frame = msg.frame
        # MISSION_ITEM (float) frames and their _INT twins mean the same here
        return MissionItem(msg.seq, frame, msg.command, msg.param1, msg.param2, msg.param3, msg.param4, x, y,
                           float(msg.z), msg.autocontinue)

    def _send_item(self, seq: int, as_int: bool) -> None:
        ap = self.ap
        item = ap.home_item() if seq == 0 else ap.mission[seq]
        current = 1 if seq == ap.mission_current else 0
        if as_int:
            self.mav.mission_item_int_send(self.gcs_sysid, self.gcs_compid, seq, item.frame, item.command, current,
                                           item.autocontinue, item.param1, item.param2, item.param3, item.param4,
                                           item.x, item.y, item.z, M.MAV_MISSION_TYPE_MISSION)
        else:
            self.mav.mission_item_send(self.gcs_sysid, self.gcs_compid, seq, item.frame, item.command, current,
                                       item.autocontinue, item.param1, item.param2, item.param3, item.param4,
                                       item.x / 1e7, item.y / 1e7, item.z, M.MAV_MISSION_TYPE_MISSION)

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
            item = self._item_from(msg, t)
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
                    self.ap.fc.ref.speed_xy = float(value)
            except Exception:  # noqa: BLE001 - pydantic ValidationError: out of range
                self.ap.text(f"Param {pid}: value out of range", M.MAV_SEVERITY_WARNING)
        plist = self._param_list()
        names = [p[0] for p in plist]
        if pid in names:
            self._send_param(names.index(pid), plist)


__all__ = ["MavlinkEndpoint", "UdpLink", "parse_connection", "MODES"]
