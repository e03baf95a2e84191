"""The one vehicle interface: MAVLink over pymavlink (ArduPilot Copter semantics).

Everything the fly mission says to a vehicle goes through :class:`VehicleLink`:
heartbeat tracking and link-loss detection, stream requests
(SET_MESSAGE_INTERVAL), the newest telemetry (the receive queue is drained on
every poll, so stale queued messages never steer the vehicle), modes, arming,
take-off, the mission protocol, position targets, yaw and LANDING_TARGET.

Time: every wait has a timeout measured in *vehicle seconds*: the vehicle's
own clock (``time_boot_ms`` of its messages) extrapolated by wall time x
the measured clock rate between messages (first guess ``time_scale``). Against a real vehicle ``time_scale`` is 1;
against the embedded simulator running N x real time it is N, so one set of
timeouts works for both, and a dead link still times out.

Failures raise :class:`~markercli.errors.LinkError` (no vehicle, link lost) or
:class:`~markercli.errors.MissionError` (a command or upload refused).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # LANDING_TARGET position fields, mission_type need MAVLink 2

import math
import struct
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from pymavlink import mavutil

from markercli import frames
from markercli.errors import InputError, LinkError, MissionError

mavlink = mavutil.mavlink

#: ArduCopter flight modes (HEARTBEAT custom_mode)
COPTER_MODES: dict[str, int] = {name: num for num, name in mavutil.mode_mapping_acm.items()}
COPTER_MODE_NAMES: dict[int, str] = dict(mavutil.mode_mapping_acm)

#: position-only type_mask for SET_POSITION_TARGET_*: ignore velocity, acceleration, yaw, yaw rate
TYPE_MASK_POSITION_ONLY = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
MAV_FRAME_BODY_OFFSET_NED = 9  # deprecated in common.xml, still what ArduPilot expects for body offsets

#: telemetry the mission needs, and the rate asked for (Hz)
STREAMS_HZ: dict[str, float] = {
    "ATTITUDE": 20.0,
    "GLOBAL_POSITION_INT": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "GPS_RAW_INT": 2.0,
    "SYS_STATUS": 1.0,
    "EKF_STATUS_REPORT": 1.0,
    "MISSION_CURRENT": 1.0,
    "HOME_POSITION": 0.5,
    "SYSTEM_TIME": 1.0,
}

#: a wait that re-sends its request gives up only after this many sends
MIN_SENDS = 6

_PROTOCOL_TYPES = {"COMMAND_ACK", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK",
                   "MISSION_ITEM_REACHED", "STATUSTEXT"}

EKF_READY_FLAGS = (mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_POS_HORIZ_ABS
                   | mavlink.EKF_POS_VERT_ABS)


def result_name(result: int) -> str:
    """'ACCEPTED', 'DENIED', ... for a MAV_RESULT value."""
    e = mavlink.enums["MAV_RESULT"].get(result)
    return e.name.replace("MAV_RESULT_", "") if e is not None else f"result {result}"


def command_name(cmd: int) -> str:
    e = mavlink.enums["MAV_CMD"].get(cmd)
    return e.name if e is not None else f"command {cmd}"


def mission_result_name(t: int) -> str:
    e = mavlink.enums["MAV_MISSION_RESULT"].get(t)
    return e.name.replace("MAV_MISSION_", "") if e is not None else f"result {t}"


class WaitInterrupted(Exception):
    """A wait ended early because `VehicleLink.interrupt` was set (Ctrl-C, SIGTERM)."""


@dataclass(frozen=True)
class Telemetry:
    """The newest vehicle state. Angles radians, lat/lon degrees, altitudes metres.

    rel_alt_m: above home (GLOBAL_POSITION_INT.relative_alt). v_ned_mps: (3,)
    ground velocity. time_s: vehicle time (s since boot) of the position.
    """

    time_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    rel_alt_m: float
    v_ned_mps: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    mode: str
    armed: bool

    @property
    def ground_speed_mps(self) -> float:
        return math.hypot(self.v_ned_mps[0], self.v_ned_mps[1])


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT: lat/lon degrees, alt metres in `frame`."""

    command: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    autocontinue: int = 1


class VehicleLink:
    """A MAVLink connection to one vehicle (the first autopilot that sends a HEARTBEAT).

    connection: any pymavlink connection string (``udpin:0.0.0.0:14550``,
    ``udpout:host:port``, ``udp:`` (= udpin), ``tcp:host:port``, ``/dev/ttyUSB0``,
    ...). tlog_path: write a MAVLink telemetry log (both directions, the
    8-byte timestamp + packet layout MAVProxy/MAVExplorer read).
    time_scale: vehicle seconds per wall second (speed-up of a simulator).
    link_timeout_s: vehicle seconds without a message -> the link is lost.
    """

    def __init__(self, connection: str, *, tlog_path: str | Path | None = None, time_scale: float = 1.0,
                 link_timeout_s: float = 3.0, baud: int = 57600, source_system: int = 255,
                 log: Callable[[str], None] | None = None):
        if time_scale <= 0:
            raise LinkError(f"time scale must be positive, got {time_scale}")
        self.connection = connection
        self.time_scale = float(time_scale)
        self.link_timeout_s = float(link_timeout_s)
        self._log = log or (lambda s: None)
        try:
            self.conn = mavutil.mavlink_connection(connection, baud=baud, source_system=source_system,
                                                   source_component=mavlink.MAV_COMP_ID_MISSIONPLANNER,
                                                   autoreconnect=True)
        except Exception as exc:  # pymavlink raises bare OSError/serial errors/ValueError
            # a connection string that does not parse, or a port or device that cannot be opened
            raise InputError(f"cannot open MAVLink connection '{connection}': {exc}") from exc
        self._tlog = None
        if tlog_path is not None:
            # our own writer: pymavlink's logfile option is skipped by its UDP reader
            self._tlog = open(tlog_path, "wb")
            self.conn.mav.set_send_callback(self._log_sent)
        self.target_system = 0
        self.target_component = 0
        self.latest: dict[str, Any] = {}
        #: the last few seconds of ATTITUDE and GLOBAL_POSITION_INT, for the pose at a frame's time
        self.history: dict[str, deque] = {"ATTITUDE": deque(maxlen=200), "GLOBAL_POSITION_INT": deque(maxlen=100)}
        self.protocol: deque = deque(maxlen=500)
        self.statustext: deque = deque(maxlen=50)
        self._vt = None  # (vehicle time s, wall time) of the newest timed message
        self._wall0 = time.monotonic()
        self._last_rx_wall: float | None = None
        self._last_hb_wall: float | None = None
        self.heartbeats = 0
        self.closed = False
        self._next_gcs_hb = -math.inf
        self.rate = self.time_scale  # measured vehicle s per wall s
        #: a threading.Event that, once set, ends any wait with WaitInterrupted (Ctrl-C)
        self.interrupt = None
        self.min_wall_s = 1.0       # a lost link is silent for at least this long (wall s)
        self.min_wait_wall_s = 0.15  # shortest wait for an answer / between re-sends (wall s)
        self._rate_ref: tuple[float, float] | None = None

    # ---- low level ------------------------------------------------------

    def _log_sent(self, msg, *args) -> None:
        """Append one message to the .tlog: big-endian 64-bit microseconds, then the packet."""
        if self._tlog is not None and not self._tlog.closed:
            usec = int(time.time() * 1.0e6) & ~3
            self._tlog.write(struct.pack(">Q", usec) + msg.get_msgbuf())

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self.conn.close()
            except Exception:
                pass
            if self._tlog is not None and not self._tlog.closed:
                self._tlog.close()

    def now(self) -> float:
        """Vehicle time in seconds (extrapolated between messages by wall time x time_scale)."""
        wall = time.monotonic()
        if self._vt is None:
            return (wall - self._wall0) * self.rate
        vt, w = self._vt
        return vt + (wall - w) * self.rate

    def poll(self) -> int:
        """Drain every queued message; keep the newest of each type. Returns how many were read.

        Also sends our GCS HEARTBEAT once a vehicle second once connected (ArduPilot's
        GCS failsafe, FS_GCS_ENABLE, fires when these stop)."""
        n = 0
        if self.target_system and not self.closed:
            now = self.now()
            if now >= self._next_gcs_hb:
                self._next_gcs_hb = now + 1.0
                self._gcs_heartbeat()
        while True:
            try:
                msg = self.conn.recv_match(blocking=False)
            except (OSError, ConnectionError):
                msg = None
            if msg is None:
                return n
            n += 1
            self._handle(msg)

    def _handle(self, msg) -> None:
        t = msg.get_type()
        if t == "BAD_DATA":
            return
        self._log_sent(msg)  # the .tlog holds both directions, same layout
        src = msg.get_srcSystem()
        if t == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return
            if self.target_system == 0:
                self.target_system, self.target_component = src, msg.get_srcComponent()
        if self.target_system and src != self.target_system:
            return
        if t == "HEARTBEAT" and msg.get_srcComponent() != self.target_component:
            return  # another component of the vehicle (gimbal, camera, companion): not the autopilot's mode
        wall = time.monotonic()
        self._last_rx_wall = wall
        if t == "HEARTBEAT":
            self._last_hb_wall = wall
            self.heartbeats += 1
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None and t != "SET_POSITION_TARGET_GLOBAL_INT":
            vt = tb / 1000.0
            # monotonic guard: messages may arrive out of order; a reboot restarts the clock
            if self._vt is None or vt >= self._vt[0] - 1.0 or vt < 5.0:
                self._vt = (vt, wall)
                self._measure_rate(vt, wall)
        self.latest[t] = msg
        if t in ("ATTITUDE", "GLOBAL_POSITION_INT"):
            self.history[t].append(msg)
        if t in _PROTOCOL_TYPES:
            self.protocol.append(msg)
        if t == "STATUSTEXT":
            self.statustext.append(msg.text)
            self._log(f"vehicle: {msg.text}")

    def _measure_rate(self, vt: float, wall: float) -> None:
        """Track how fast the vehicle's clock really runs against the wall clock (a simulator
        asked for N x real time may fall behind on a busy machine)."""
        ref = self._rate_ref
        if ref is None or vt < ref[0]:
            self._rate_ref = (vt, wall)
            return
        dw = wall - ref[1]
        if dw >= 0.5:
            measured = (vt - ref[0]) / dw
            if 0.01 < measured < 1000:
                self.rate = 0.5 * self.rate + 0.5 * measured
            self._rate_ref = (vt, wall)

    def wall_s(self, vehicle_s: float) -> float:
        """Wall seconds that `vehicle_s` vehicle seconds take at the measured rate."""
        return vehicle_s / self.rate

    def sleep(self, dt_s: float) -> None:
        """Keep reading for `dt_s` vehicle seconds."""
        end = time.monotonic() + max(0.0, dt_s) / self.rate
        while True:
            self.poll()
            left = end - time.monotonic()
            if left <= 0:
                return
            try:
                self.conn.select(min(left, 0.02))
            except Exception:
                time.sleep(min(left, 0.02))

    def wait_for(self, pred: Callable[[], Any], timeout_s: float, what: str, *,
                 on_timeout: type[Exception] | None = MissionError, resend: Callable[[], None] | None = None,
                 resend_every_s: float = 1.0, check_link: bool = True):
        """Poll until pred() is truthy (returns its value) or `timeout_s` vehicle seconds pass.

        resend: called at the start and every `resend_every_s` (re-sent commands
        survive packet loss). On timeout: raise `on_timeout` (or return None).
        A lost link raises LinkError when check_link.
        """
        t0 = self.now()
        w0 = time.monotonic()
        wall_deadline = w0 + timeout_s / min(self.rate, self.time_scale) * 2.0 + 2.0
        next_send, next_send_wall = t0, w0
        sends = 0
        while True:
            self.poll()
            v = pred()
            if v:
                return v
            if self.interrupt is not None and self.interrupt.is_set():
                raise WaitInterrupted(f"interrupted while waiting for {what}")
            now, wall = self.now(), time.monotonic()
            if check_link and self.link_lost():
                raise LinkError(f"link lost while waiting for {what} (no message for {self.link_timeout_s:g} s)")
            # a sped-up vehicle still needs real round trips: at least min_wait_wall_s of wall
            # time, and a few re-sends (packets get lost) before giving up
            enough = wall - w0 > self.min_wait_wall_s and (resend is None or sends >= MIN_SENDS)
            if (now - t0 > timeout_s and enough) or wall > wall_deadline:
                if on_timeout is None:
                    return None
                raise on_timeout(f"timed out after {timeout_s:g} s waiting for {what}")
            if resend is not None and now >= next_send and wall >= next_send_wall:
                resend()
                sends += 1
                next_send, next_send_wall = now + resend_every_s, wall + self.min_wait_wall_s
            self.sleep(0.02)

    # ---- link state -----------------------------------------------------

    def seconds_since_message(self) -> float:
        """Vehicle seconds since anything was heard from the vehicle (inf: never)."""
        if self._last_rx_wall is None:
            return math.inf
        return (time.monotonic() - self._last_rx_wall) * self.rate

    def seconds_since_heartbeat(self) -> float:
        if self._last_hb_wall is None:
            return math.inf
        return (time.monotonic() - self._last_hb_wall) * self.rate

    def link_lost(self) -> bool:
        """True when nothing (no HEARTBEAT, no telemetry) came for link_timeout_s.

        Any vehicle message counts as a sign of life besides HEARTBEAT, so that
        heavy packet loss (a few HEARTBEATs in a row dropped) is not mistaken
        for a dead link while telemetry still flows. With a sped-up simulator the
        silence must also last at least `min_wall_s` of wall time, so a busy
        machine's scheduling hiccup is not a lost link.
        """
        if self._last_rx_wall is None:
            return False
        silent_wall = time.monotonic() - self._last_rx_wall
        return silent_wall * self.rate > self.link_timeout_s and silent_wall > min(self.min_wall_s, self.link_timeout_s)

    def connect(self, timeout_s: float = 30.0) -> None:
        """Wait for the vehicle's HEARTBEAT (LinkError if none within timeout_s vehicle seconds)."""
        def hb():
            return self._last_hb_wall is not None and self.target_system != 0
        self.wait_for(hb, timeout_s, f"a HEARTBEAT on {self.connection}", on_timeout=LinkError,
                      resend=self._gcs_heartbeat, resend_every_s=1.0, check_link=False)
        self.conn.target_system = self.target_system
        self.conn.target_component = self.target_component

    def _gcs_heartbeat(self) -> None:
        # also tells a udpin-style vehicle endpoint where we are
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def send_heartbeat(self) -> None:
        self._gcs_heartbeat()

    # ---- telemetry ------------------------------------------------------

    @property
    def mode(self) -> str:
        hb = self.latest.get("HEARTBEAT")
        if hb is None:
            return "UNKNOWN"
        return COPTER_MODE_NAMES.get(hb.custom_mode, f"MODE{hb.custom_mode}")

    @property
    def armed(self) -> bool:
        hb = self.latest.get("HEARTBEAT")
        return bool(hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def telemetry(self) -> Telemetry | None:
        """The newest state (None until GLOBAL_POSITION_INT and ATTITUDE have arrived)."""
        g = self.latest.get("GLOBAL_POSITION_INT")
        a = self.latest.get("ATTITUDE")
        if g is None or a is None:
            return None
        return Telemetry(
            time_s=g.time_boot_ms / 1000.0, lat_deg=g.lat * 1e-7, lon_deg=g.lon * 1e-7,
            alt_amsl_m=g.alt / 1000.0, rel_alt_m=g.relative_alt / 1000.0,
            v_ned_mps=(g.vx / 100.0, g.vy / 100.0, g.vz / 100.0),
            roll_rad=float(a.roll), pitch_rad=float(a.pitch), yaw_rad=float(a.yaw),
            mode=self.mode, armed=self.armed)

    def telemetry_at(self, time_s: float) -> Telemetry | None:
        """The state at vehicle time `time_s`, interpolated between the stored ATTITUDE and
        GLOBAL_POSITION_INT messages around it (the newest when `time_s` is outside them)."""
        now = self.telemetry()
        ga, gg = self.history["ATTITUDE"], self.history["GLOBAL_POSITION_INT"]
        if now is None or len(ga) < 2 or len(gg) < 2:
            return now

        def around(h):
            ts = [m.time_boot_ms / 1000.0 for m in h]
            if not ts[0] <= time_s <= ts[-1]:
                return None
            for i in range(len(ts) - 1, 0, -1):
                if ts[i - 1] <= time_s <= ts[i]:
                    dt = ts[i] - ts[i - 1]
                    return h[i - 1], h[i], (time_s - ts[i - 1]) / dt if dt > 0 else 0.0
            return None

        a = around(ga)
        g = around(gg)
        if a is None or g is None:
            return now

        def lerp(x, y, f):
            return x + (y - x) * f

        a0, a1, fa = a
        g0, g1, fg = g
        dyaw = frames.wrap_pi(a1.yaw - a0.yaw)
        return Telemetry(
            time_s=time_s, lat_deg=lerp(g0.lat, g1.lat, fg) * 1e-7, lon_deg=lerp(g0.lon, g1.lon, fg) * 1e-7,
            alt_amsl_m=lerp(g0.alt, g1.alt, fg) / 1000.0, rel_alt_m=lerp(g0.relative_alt, g1.relative_alt, fg) / 1000.0,
            v_ned_mps=(lerp(g0.vx, g1.vx, fg) / 100.0, lerp(g0.vy, g1.vy, fg) / 100.0, lerp(g0.vz, g1.vz, fg) / 100.0),
            roll_rad=lerp(a0.roll, a1.roll, fa), pitch_rad=lerp(a0.pitch, a1.pitch, fa), yaw_rad=a0.yaw + dyaw * fa,
            mode=now.mode, armed=now.armed)

    def home(self) -> tuple[float, float, float] | None:
        """(lat_deg, lon_deg, alt_amsl_m) of HOME_POSITION, or None."""
        h = self.latest.get("HOME_POSITION")
        if h is None:
            return None
        return h.latitude * 1e-7, h.longitude * 1e-7, h.altitude / 1000.0

    def gps_fix(self) -> int:
        g = self.latest.get("GPS_RAW_INT")
        return int(g.fix_type) if g is not None else 0

    def ekf_ready(self) -> bool:
        """EKF_STATUS_REPORT says attitude, velocity and absolute position are good
        (True when the vehicle does not send EKF_STATUS_REPORT but has a 3D fix)."""
        e = self.latest.get("EKF_STATUS_REPORT")
        if e is None:
            return self.gps_fix() >= 3
        bad = mavlink.EKF_UNINITIALIZED | mavlink.EKF_CONST_POS_MODE  # const-pos: not using GPS yet
        return (e.flags & EKF_READY_FLAGS) == EKF_READY_FLAGS and not e.flags & bad

    # ---- streams ----------------------------------------------------------

    def request_streams(self, streams: dict[str, float] | None = None) -> None:
        """Ask for each message at its rate with MAV_CMD_SET_MESSAGE_INTERVAL (fire and forget:
        call again while a stream is missing), and for HOME_POSITION once."""
        for name, hz in (streams or STREAMS_HZ).items():
            msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            self.conn.mav.command_long_send(self.target_system, self.target_component,
                                            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
        self.conn.mav.command_long_send(self.target_system, self.target_component,
                                        mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                        mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)

    def wait_ready(self, timeout_s: float) -> None:
        """Streams flowing, a 3D GPS fix and HOME_POSITION known (MissionError otherwise)."""
        def ready():
            return (self.telemetry() is not None and self.gps_fix() >= 3 and self.home() is not None)
        try:
            self.wait_for(ready, timeout_s, "telemetry, a 3D GPS fix and HOME_POSITION",
                          resend=self.request_streams, resend_every_s=2.0)
        except MissionError:
            missing = [w for w, ok in (("telemetry", self.telemetry() is not None),
                                       ("GPS fix", self.gps_fix() >= 3),
                                       ("HOME_POSITION", self.home() is not None)) if not ok]
            raise MissionError(f"vehicle not ready after {timeout_s:g} s: no {', '.join(missing)}") from None

    # ---- commands ---------------------------------------------------------

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0, retries: int = 5,
                accept: tuple[int, ...] = (mavlink.MAV_RESULT_ACCEPTED,)) -> int:
        """COMMAND_LONG, re-sent (confirmation field counting up) until a COMMAND_ACK
        for it arrives. Returns the MAV_RESULT; MissionError if none came or it is not in `accept`."""
        p = list(params) + [0.0] * (7 - len(params))
        self._drop_acks(cmd)
        for attempt in range(retries):
            self.conn.mav.command_long_send(self.target_system, self.target_component, cmd, min(attempt, 255), *p)
            ack = self.wait_for(lambda: self._find_ack(cmd), timeout_s / retries if retries > 1 else timeout_s,
                                f"COMMAND_ACK for {command_name(cmd)}", on_timeout=None)
            if ack is not None:
                if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    ack = self.wait_for(lambda: self._find_ack(cmd, final=True), timeout_s,
                                        f"COMMAND_ACK for {command_name(cmd)}", on_timeout=None)
                    if ack is None:
                        continue
                if ack.result not in accept:
                    raise MissionError(f"vehicle refused {command_name(cmd)}: {result_name(ack.result)}"
                                       + self._last_statustext())
                return int(ack.result)
        raise MissionError(f"no COMMAND_ACK for {command_name(cmd)} after {retries} tries")

    def _find_ack(self, cmd: int, final: bool = False):
        """The newest unconsumed COMMAND_ACK for `cmd` (consumed: removed from the queue)."""
        for i in range(len(self.protocol) - 1, -1, -1):
            m = self.protocol[i]
            if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                if final and m.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    continue
                del self.protocol[i]
                return m
        return None

    def _last_statustext(self) -> str:
        return f" ({self.statustext[-1]})" if self.statustext else ""

    def _drop_acks(self, cmd: int) -> None:
        for m in [m for m in self.protocol if m.get_type() == "COMMAND_ACK" and m.command == cmd]:
            self.protocol.remove(m)

    def set_mode(self, mode: str, timeout_s: float = 8.0) -> None:
        """Switch flight mode; MAV_CMD_DO_SET_MODE re-sent until HEARTBEAT.custom_mode shows it."""
        if mode not in COPTER_MODES:
            raise MissionError(f"unknown flight mode {mode}")
        num = COPTER_MODES[mode]
        cmd = mavlink.MAV_CMD_DO_SET_MODE
        self._drop_acks(cmd)

        def send():
            self.conn.mav.command_long_send(self.target_system, self.target_component, cmd, 0,
                                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, num, 0, 0, 0, 0, 0)

        def done():
            ack = self._find_ack(cmd)
            if ack is not None and ack.result not in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS):
                raise MissionError(f"vehicle refused mode {mode}: {result_name(ack.result)}" + self._last_statustext())
            hb = self.latest.get("HEARTBEAT")
            return hb is not None and hb.custom_mode == num

        self.wait_for(done, timeout_s, f"mode {mode}", resend=send, resend_every_s=0.5)

    def arm(self, timeout_s: float = 20.0) -> None:
        """Arm, retrying while the vehicle says FAILED/TEMPORARILY_REJECTED (pre-arm checks,
        EKF not ready); MissionError on DENIED or when it never arms."""
        self._retry_until(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,), lambda: self.armed, timeout_s, "arming")

    def disarm(self, timeout_s: float = 5.0) -> None:
        self._retry_until(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0,), lambda: not self.armed, timeout_s, "disarming")

    def takeoff(self, alt_m: float, timeout_s: float = 20.0) -> None:
        """MAV_CMD_NAV_TAKEOFF to `alt_m` above home, retried while MAV_RESULT_FAILED
        (ArduPilot refuses until the EKF is ready). Returns once accepted."""
        def accepted():
            # ACCEPTED, or (its ACK lost and a re-send refused as "already flying") climbing
            tel = self.telemetry()
            return self._takeoff_ok or (self.armed and tel is not None and tel.rel_alt_m > min(0.5, 0.5 * alt_m))
        self._takeoff_ok = False
        self._retry_until(mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, math.nan, 0, 0, alt_m), accepted, timeout_s,
                          f"take-off to {alt_m:g} m", mark_accept="_takeoff_ok")

    def _retry_until(self, cmd: int, params: tuple, done: Callable[[], bool], timeout_s: float, what: str,
                     mark_accept: str | None = None) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self._drop_acks(cmd)
        state = {"n": 0, "last": None}

        def send():
            self.conn.mav.command_long_send(self.target_system, self.target_component, cmd,
                                            min(state["n"], 255), *p)
            state["n"] += 1

        def check():
            ack = self._find_ack(cmd)
            if ack is not None:
                state["last"] = ack.result
                if ack.result == mavlink.MAV_RESULT_ACCEPTED and mark_accept:
                    setattr(self, mark_accept, True)
                elif ack.result in (mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED):
                    raise MissionError(f"vehicle refused {what}: {result_name(ack.result)}" + self._last_statustext())
            return done()

        try:
            self.wait_for(check, timeout_s, what, resend=send, resend_every_s=1.0)
        except MissionError as exc:
            if "timed out" in str(exc) and state["last"] is not None:
                raise MissionError(f"vehicle did not complete {what} within {timeout_s:g} s "
                                   f"(last answer {result_name(state['last'])}){self._last_statustext()}") from None
            raise

    def condition_yaw_relative(self, delta_deg: float, rate_dps: float = 30.0) -> None:
        """MAV_CMD_CONDITION_YAW relative (param4 = 1): turn by |delta| clockwise (delta > 0)
        or counter-clockwise (delta < 0). Needs GUIDED on ArduPilot."""
        self.command(mavlink.MAV_CMD_CONDITION_YAW, abs(delta_deg), rate_dps, 1 if delta_deg >= 0 else -1, 1)

    def land(self) -> None:
        self.set_mode("LAND")

    def rtl(self) -> None:
        self.set_mode("RTL")

    def loiter(self) -> None:
        self.set_mode("LOITER")

    # ---- position targets (streamed: no ACK) --------------------------------

    def goto_global(self, lat_deg: float, lon_deg: float, rel_alt_m: float) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, position only."""
        self.conn.mav.set_position_target_global_int_send(
            0, self.target_system, self.target_component, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            TYPE_MASK_POSITION_ONLY, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), float(rel_alt_m),
            0, 0, 0, 0, 0, 0, 0, 0)

    def move_body_offset(self, forward_m: float, right_m: float, down_m: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_OFFSET_NED (9): move by this
        offset from the current position, axes along the current heading, position only."""
        self.conn.mav.set_position_target_local_ned_send(
            0, self.target_system, self.target_component, MAV_FRAME_BODY_OFFSET_NED, TYPE_MASK_POSITION_ONLY,
            float(forward_m), float(right_m), float(down_m), 0, 0, 0, 0, 0, 0, 0, 0)

    def landing_target(self, angle_x_rad: float, angle_y_rad: float, distance_m: float,
                       offset_frd_m: tuple[float, float, float] | None = None, time_usec: int = 0) -> None:
        """LANDING_TARGET in MAV_FRAME_BODY_FRD: angles of the target from the camera
        centre (x right, y down, radians), distance > 0, optional FRD position."""
        x, y, z = offset_frd_m if offset_frd_m is not None else (0.0, 0.0, 0.0)
        self.conn.mav.landing_target_send(
            time_usec, 0, mavlink.MAV_FRAME_BODY_FRD, float(angle_x_rad), float(angle_y_rad),
            max(float(distance_m), 0.01), 0.0, 0.0, float(x), float(y), float(z), [1.0, 0.0, 0.0, 0.0],
            mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL, 1 if offset_frd_m is not None else 0)

    # ---- missions ---------------------------------------------------------

    def upload_mission(self, items: list[MissionItem], timeout_s: float = 15.0) -> None:
        """Mission protocol upload. `items[0]` is home (seq 0). Answers MISSION_REQUEST_INT and
        legacy MISSION_REQUEST with MISSION_ITEM_INT; MISSION_COUNT re-sent until the first
        request, items re-sent when asked again (packet loss). MissionError on a refusing
        MISSION_ACK or a timeout."""
        n = len(items)
        for m in [m for m in self.protocol if m.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK")]:
            self.protocol.remove(m)
        state = {"sent_any": False, "last": -1}

        def send_count():
            # nothing asked yet: (re)announce the count; the last item sent but no ACK
            # (lost on the way back): send it again, the vehicle re-ACKs
            if not state["sent_any"]:
                self.conn.mav.mission_count_send(self.target_system, self.target_component, n,
                                                 mavlink.MAV_MISSION_TYPE_MISSION)
            elif state["last"] == n - 1:
                send_item(n - 1)

        def send_item(seq: int):
            it = items[seq]
            self.conn.mav.mission_item_int_send(
                self.target_system, self.target_component, seq, it.frame, it.command, 1 if seq == 0 else 0,
                it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                int(round(it.lat_deg * 1e7)), int(round(it.lon_deg * 1e7)), float(it.alt_m),
                mavlink.MAV_MISSION_TYPE_MISSION)

        def step():
            while True:
                m = next((m for m in self.protocol if m.get_type() in
                          ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK")), None)
                if m is None:
                    return False
                self.protocol.remove(m)
                if getattr(m, "mission_type", 0) != mavlink.MAV_MISSION_TYPE_MISSION:
                    continue
                if m.get_type() == "MISSION_ACK":
                    if m.type != mavlink.MAV_MISSION_ACCEPTED:
                        raise MissionError(f"vehicle refused the mission upload: {mission_result_name(m.type)}"
                                           + self._last_statustext())
                    if state["sent_any"] or n == 0:
                        return True
                    continue  # a stale ACK from an earlier transaction
                if 0 <= m.seq < n:
                    state["sent_any"] = True
                    state["last"] = m.seq
                    send_item(m.seq)

        self.wait_for(step, timeout_s, f"the vehicle to take the {n}-item mission", resend=send_count,
                      resend_every_s=1.0)

    def set_current_mission_item(self, seq: int) -> None:
        self.conn.mav.mission_set_current_send(self.target_system, self.target_component, seq)

    def start_mission(self, first: int = 1, timeout_s: float = 5.0) -> None:
        """AUTO from item `first`: MISSION_SET_CURRENT, mode AUTO, then MAV_CMD_MISSION_START."""
        self.set_current_mission_item(first)
        self.set_mode("AUTO", timeout_s)
        self.command(mavlink.MAV_CMD_MISSION_START, 0, 0, timeout_s=timeout_s,
                     accept=(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_UNSUPPORTED))

    def mission_current(self) -> int | None:
        m = self.latest.get("MISSION_CURRENT")
        return int(m.seq) if m is not None else None

    def reached_items(self) -> set[int]:
        """Sequence numbers of every MISSION_ITEM_REACHED seen so far (kept across polls)."""
        if not hasattr(self, "_reached"):
            self._reached: set[int] = set()
        for m in [m for m in self.protocol if m.get_type() == "MISSION_ITEM_REACHED"]:
            self._reached.add(int(m.seq))
            self.protocol.remove(m)
        return self._reached

    # ---- for the fly runner (added by the fly side) ----------------------------

    def yaw_rate_rps(self) -> float | None:
        """Body yaw rate from the newest ATTITUDE (rad/s), None before one arrived."""
        a = self.latest.get("ATTITUDE")
        return float(a.yawspeed) if a is not None else None

    def rc_throttle_us(self, channel: int = 3) -> int | None:
        """The RC throttle input (RC_CHANNELS chanN_raw, microseconds; ArduCopter's default
        RCMAP_THROTTLE is 3), None when no RC is seen: no RC_CHANNELS, too few channels, or
        a channel value of 0 / UINT16_MAX (unused)."""
        rc = self.latest.get("RC_CHANNELS")
        if rc is None or rc.chancount < channel:
            return None
        v = int(getattr(rc, f"chan{channel}_raw"))
        return None if v in (0, 65535) else v
