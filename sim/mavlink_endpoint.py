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

Every answer (COMMAND_ACK, the mission protocol) goes to the system and component that asked,
as ArduPilot's do, so a ground station and a companion computer can share the link. Only traffic
from SYSID_MYGCS (255) keeps the GCS failsafe quiet (sim.gcs_traffic). With a signing key in the
world (sim.signing_passphrase / signing_key_file) everything sent is signed and anything received
unsigned or wrongly signed is dropped except RADIO_STATUS and RADIO (sim.signing).

Garbage bytes, bad CRCs and malformed messages are dropped. With
``packet_loss`` P every datagram in and out is dropped with probability P
(seeded), for testing clients.
"""

from __future__ import annotations

import math
import struct
from collections import deque

import numpy as np

from markercli import frames
from markercli.mavlink import protocol as proto
from markercli.mavlink.protocol import CopterMode, mavlink
from sim import gcs_traffic, signing
from sim.autopilot import Autopilot
from sim.mission_protocol import MissionProtocol
from sim.param_protocol import ParamProtocol
from sim.telemetry import TRUTH_SENDERS, send_telemetry
from sim.udp_link import UdpLink, _Writer, parse_connection  # noqa: F401  (re-exported)

M = mavlink
#: messages that can be streamed or requested, by id
STREAMABLE = {
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_VFR_HUD, M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_MISSION_CURRENT,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    M.MAVLINK_MSG_ID_RC_CHANNELS, *TRUTH_SENDERS,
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


# long: the receive loop and every COMMAND_LONG/INT and GUIDED target; telemetry, missions and parameters live elsewhere
class MavlinkEndpoint:
    """MAVLink server for one Autopilot. Call :meth:`poll` often (every outer-loop tick).

    (Just over 300 lines: the receive loop, every COMMAND_LONG/INT and the GUIDED targets;
    telemetry, missions and parameters are in sim.telemetry / mission_protocol / param_protocol.)
    """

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
        signing.require(self.mav, self.parser, ap.spec.signing_key())
        self.posing = gcs_traffic.PosedHeartbeat.of(ap.spec.heartbeat_as)
        self.intervals: dict[int, float] = {M.MAVLINK_MSG_ID_HEARTBEAT: 1.0}
        self.next_due: dict[int, float] = {}
        #: who sent the message being handled: its answers go there
        self.sender: tuple[int, int] = (gcs_traffic.SYSID_MYGCS, M.MAV_COMP_ID_MISSIONPLANNER)
        self.missions = MissionProtocol(ap, self.mav, self.send_message)
        self.params = ParamProtocol(ap, self.mav, self.sysid)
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
        self.missions.upload_timeouts()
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
        if msgid == M.MAVLINK_MSG_ID_HEARTBEAT and self.posing is not None:
            self.posing.send(self.mav, self.ap)
            return True
        return send_telemetry(self.mav, self.ap, msgid)

    def _ack(self, command: int, result: int) -> None:
        self.mav.command_ack_send(command, result, 0, 0, *self.sender)

    # ------------------------------------------------------------------ receiving
    def _for_us(self, msg) -> bool:
        """Addressed to this vehicle's autopilot or broadcast (MAVLink_routing::check_and_forward:
        a message for another component of the system is not the autopilot's)."""
        ts, tc = getattr(msg, "target_system", 0), getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    def _handle(self, msg) -> None:
        t = msg.get_type()
        ap = self.ap
        if gcs_traffic.counts_as_gcs(msg, self.sysid):
            ap.gcs_heartbeat()
        if t == "HEARTBEAT":
            return
        if not self._for_us(msg):
            return
        self.sender = (msg.get_srcSystem(), msg.get_srcComponent())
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
            self.missions.handle(msg, t, self.sender)
        elif t == "REQUEST_DATA_STREAM":
            self._request_data_stream(msg)
        elif t == "TIMESYNC" and msg.tc1 == 0:  # GCS_MAVLINK::handle_timesync: boot clock (ns) at reception
            self.mav.timesync_send(int(ap.time_s * 1e9), msg.ts1)
        elif t in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self.params.handle(msg, t)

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
        """GCS_MAVLINK_Copter::handle_command_int_do_reposition: outside GUIDED without the
        CHANGE_MODE flag DENIED (checked first), a bad location DENIED, then GUIDED (FAILED if refused)."""
        ap = self.ap
        change_mode = math.isfinite(flags) and bool(int(flags) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
        if ap.mode != CopterMode.GUIDED and not change_mode:
            return M.MAV_RESULT_DENIED
        if not loc.valid_latlon() or not math.isfinite(loc.alt_m):
            return M.MAV_RESULT_DENIED
        target = ap.local_target(loc.lat_deg, loc.lon_deg, loc.alt_m, loc.frame)
        if target is None or target[2] > ap.home_ned[2]:
            return M.MAV_RESULT_DENIED
        if ap.mode != CopterMode.GUIDED and ap.set_mode(CopterMode.GUIDED) != M.MAV_RESULT_ACCEPTED:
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



__all__ = ["MavlinkEndpoint", "UdpLink", "parse_connection"]
