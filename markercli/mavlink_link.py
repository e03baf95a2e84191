"""The one vehicle interface: MAVLink over pymavlink (ArduPilot Copter semantics).

Everything the fly mission says to a vehicle goes through :class:`VehicleLink`, made of one
class per job:

- this module: the connection, heartbeat tracking and link-loss detection, vehicle time, the
  newest telemetry (the receive queue is drained on every poll, so stale queued messages never
  steer the vehicle) and its interpolation;
- :class:`markercli.mavlink.commands.CommandsMixin`: stream requests, COMMAND_LONG / ACK,
  modes, arming, take-off, yaw, position targets, LANDING_TARGET;
- :class:`markercli.mavlink.mission_transfer.MissionTransferMixin`: the mission protocol;
- :class:`markercli.mavlink.tlog.TlogWriter`: the .tlog.

Field meanings come from :mod:`markercli.mavlink.protocol`, which the simulator shares.

Time: every wait has a timeout measured in *vehicle seconds*: the vehicle's
own clock (``time_boot_ms`` of its messages) extrapolated by wall time x
the measured clock rate between messages (first guess ``time_scale``). Against a real vehicle ``time_scale`` is 1;
against the embedded simulator running N x real time it is N, so one set of
timeouts works for both, and a dead link still times out.

Failures raise :class:`~markercli.errors.LinkError` (no vehicle, link lost) or
:class:`~markercli.errors.MissionError` (a command or upload refused).
"""

from __future__ import annotations

import math
import time
from collections import deque
from pathlib import Path
from typing import Any, Callable

from markercli import frames
from markercli.vehicle_state import VehicleState
from markercli.errors import LinkError, MissionError
from markercli.mavlink import identity as ident
from markercli.mavlink import protocol as proto
from markercli.mavlink import signing
from markercli.mavlink.commands import STREAMS_HZ, CommandsMixin
from markercli.mavlink.connections import open_connection
from markercli.mavlink.mission_transfer import MissionTransferMixin
from markercli.mavlink.vehicle_check import VehicleCheckMixin
from markercli.mavlink.protocol import (CopterMode, MissionItem, command_name, mavlink, mission_result_name,
                                        result_name)
from markercli.mavlink.reboot import RebootWatch
from markercli.mavlink.tlog import TlogWriter
from markercli.vehicle_clock import VehicleClock

#: ArduCopter flight modes (HEARTBEAT custom_mode), from protocol.CopterMode
COPTER_MODES: dict[str, int] = {m.name: int(m) for m in CopterMode}
COPTER_MODE_NAMES: dict[int, str] = {int(m): m.name for m in CopterMode}

#: a wait that re-sends its request gives up only after this many sends
MIN_SENDS = 6

_PROTOCOL_TYPES = {"COMMAND_ACK", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK",
                   "MISSION_ITEM_REACHED", "STATUSTEXT", "PARAM_VALUE"}
#: a vehicle whose HEARTBEATs fly cannot accept (signing) is reported after this many of them
REFUSED_HEARTBEATS = 3

__all__ = ["VehicleLink", "Telemetry", "MissionItem", "WaitInterrupted", "mavlink", "COPTER_MODES",
           "COPTER_MODE_NAMES", "STREAMS_HZ", "result_name", "command_name", "mission_result_name"]


class WaitInterrupted(Exception):
    """A wait ended early because `VehicleLink.interrupt` was set (Ctrl-C, SIGTERM)."""


#: the link's telemetry is the state the mission reads (markercli.vehicle_state)
Telemetry = VehicleState


# long: the connection, its clock and the telemetry accessors belong together; commands and the mission protocol are mixins
class VehicleLink(CommandsMixin, MissionTransferMixin, VehicleCheckMixin):
    """A MAVLink connection to one vehicle: the first flight controller (component
    MAV_COMP_ID_AUTOPILOT1) that sends a HEARTBEAT; ground stations' and companions' heartbeats
    are ignored, and so is every message addressed to another system or component.

    (Just over 300 lines: the connection, its clock and the telemetry accessors stay together;
    commands and the mission protocol are the mixins.)

    connection: see :mod:`markercli.mavlink.connections` (``udpin:0.0.0.0:14550``,
    ``udpout:host:port``, ``udp:`` (= udpin), ``tcp:host:port``, ``/dev/ttyUSB0,57600``,
    ``serial:/dev/ttyACM0:115200``); baud: for a serial device that names none. tlog_path: write a MAVLink telemetry log (both directions, the
    8-byte timestamp + packet layout MAVProxy/MAVExplorer read).
    time_scale: vehicle seconds per wall second (speed-up of a simulator).
    link_timeout_s: vehicle seconds without a message -> the link is lost.
    identity: fly's own ids (default: the vehicle's system id, component 191, an onboard
    controller: see :mod:`markercli.mavlink.identity`). signing_key: 32 bytes: sign everything
    sent and accept only what the vehicle signed with it (:mod:`markercli.mavlink.signing`).
    """

    def __init__(self, connection: str, *, tlog_path: str | Path | None = None, time_scale: float = 1.0,
                 link_timeout_s: float = 3.0, baud: int | None = None,
                 identity: ident.Identity = ident.Identity(), signing_key: bytes | None = None,
                 log: Callable[[str], None] | None = None):
        if time_scale <= 0:
            raise LinkError(f"time scale must be positive, got {time_scale}")
        self.connection = connection
        self.time_scale = float(time_scale)
        self.link_timeout_s = float(link_timeout_s)
        self._log = log or (lambda s: None)
        identity.check()
        self.identity = identity
        self.conn = open_connection(connection, baud=baud, source_system=identity.sysid or ident.PROVISIONAL_SYSID,
                                    source_component=identity.compid)
        self.signing = signing_key is not None
        if signing_key is not None:
            signing.enable(self.conn, signing_key)
        self._tlog = TlogWriter(tlog_path) if tlog_path is not None else None
        if self._tlog is not None:
            # our own writer: pymavlink's logfile option is skipped by its UDP reader
            self.conn.mav.set_send_callback(self._tlog.write)
        self.target_system = 0
        self.target_component = 0
        self.vehicle_refusal: str | None = None  # why fly will not fly the target (identity.vehicle_refusal)
        self.vehicle_kind = ""                     # identity.describe of the target's HEARTBEAT
        self.vehicle_signs = False                 # the target's messages carry a signature
        self.refused_heartbeats: deque = deque(maxlen=10)  # (sysid, why) of autopilot HEARTBEATs not taken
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
        self._reached: set[int] = set()
        self.clock = VehicleClock(self.time_scale)  # wall -> vehicle seconds (TIMESYNC), for camera frames
        #: set once the vehicle is seen to reboot (see :meth:`_check_reboot`): what was seen, for the summary
        self.rebooted: dict | None = None
        self._reboot = RebootWatch()

    # ---- low level ------------------------------------------------------

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self.conn.close()
            except Exception:
                pass
            if self._tlog is not None:
                self._tlog.close()

    def _wall(self) -> float:
        """The wall clock, seconds (LockstepLink's is the simulation's: its waits, link-loss
        checks and vehicle-time extrapolation then run on simulation time)."""
        return time.monotonic()

    def now(self) -> float:
        """Vehicle time in seconds (extrapolated between messages by wall time x time_scale)."""
        wall = self._wall()
        if self._vt is None:
            return (wall - self._wall0) * self.rate
        vt, w = self._vt
        return vt + (wall - w) * self.rate

    def poll(self) -> int:
        """Drain every queued message; keep the newest of each type. Returns how many were read.

        Also sends fly's onboard-controller HEARTBEAT once a vehicle second once connected (it
        does not feed ArduPilot's GCS failsafe: that counts only SYSID_MYGCS's heartbeats)."""
        n = 0
        if self.target_system and not self.closed:
            now = self.now()
            if now >= self._next_gcs_hb:
                self._next_gcs_hb = now + 1.0
                self._heartbeat()
            if (ts1 := self.clock.request_due(self._wall())) is not None:
                self.conn.mav.timesync_send(0, ts1)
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
        if self._tlog is not None:
            self._tlog.write(msg)  # the .tlog holds both directions, same layout
        src = msg.get_srcSystem()
        if t == "HEARTBEAT":
            if not ident.is_autopilot_heartbeat(msg):
                return  # a ground station, another companion, a gimbal: never the target
            problem = signing.heartbeat_signature(msg, self.signing)
            if problem is not None:  # with a key: never taken, not even as a sign of life
                self.refused_heartbeats.append((src, problem))
                return
            if self.target_system == 0:
                self._adopt(msg)
        if not self.target_system or src != self.target_system or msg.get_srcComponent() != self.target_component:
            return  # not from the autopilot we fly (another vehicle, a gimbal, a camera, a companion)
        if t in _PROTOCOL_TYPES and not self._for_us(msg):
            return  # an answer to another station on the same link (a ground station's ACK, its mission)
        if signing.is_signed(msg):
            self.vehicle_signs = True
        if self._check_reboot(msg):
            return  # a rebooted vehicle is not the one the mission flew: its state is not taken in
        wall = self._wall()
        self._last_rx_wall = wall
        if t == "HEARTBEAT":
            self._last_hb_wall = wall
            self.heartbeats += 1
        self.clock.on_message(msg, wall)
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

    def _check_reboot(self, msg) -> bool:
        """True for a message not to take in (see :mod:`markercli.mavlink.reboot`): late, held back,
        or of a rebooted vehicle; once it rebooted, :meth:`link_lost` says the link is lost for good."""
        if msg.get_srcComponent() != self.target_component:
            return False  # another component's clock (a gimbal, a companion computer)
        skip = self._reboot.skip(msg, self._vt[0] if self._vt is not None else None, self.latest)
        if self._reboot.rebooted is not None and self.rebooted is None:
            self.rebooted = self._reboot.rebooted
            self._log(f"the vehicle rebooted: its boot clock went back from {self.rebooted['boot_clock_before_s']:.1f}"
                      f" s to {self.rebooted['boot_clock_after_s']:.1f} s")
        if self._reboot.probe:
            self._reboot.probe = False
            self._send(proto.request_message(mavlink.MAVLINK_MSG_ID_SYSTEM_TIME))
        if not skip and (hb := self._reboot.release()) is not None:
            self.latest["HEARTBEAT"] = hb  # a disarm of the same boot: taken in now
            self._last_hb_wall = self._wall()
            self.heartbeats += 1
        return skip

    def tlog_problem(self) -> str | None:
        """Why the .tlog stopped being written (a full disk), or None."""
        return self._tlog.problem if self._tlog is not None else None

    def _adopt(self, hb) -> None:
        """Take the sender of an autopilot HEARTBEAT as the target. Without a --sysid, fly takes the
        vehicle's system id as its own."""
        self.target_system, self.target_component = hb.get_srcSystem(), hb.get_srcComponent()
        if self.identity.sysid is None:
            self.conn.mav.srcSystem = self.target_system
        self.vehicle_kind = ident.describe(hb.autopilot, hb.type)
        self.vehicle_refusal = ident.vehicle_refusal(hb.autopilot, hb.type, self.target_system)

    def _for_us(self, msg) -> bool:
        """A message that names a target (ACKs, mission requests) names fly's ids, or none (0)."""
        ts, tc = getattr(msg, "target_system", 0), getattr(msg, "target_component", 0)
        return ts in (0, self.conn.mav.srcSystem) and tc in (0, self.conn.mav.srcComponent)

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

    def vehicle_time_of(self, wall_s: float) -> float:
        """Vehicle seconds at wall time `wall_s` of this link's clock (a camera frame's capture)."""
        v = self.clock.vehicle_s(wall_s)
        return self.now() - (self._wall() - wall_s) * self.rate if v is None else v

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
        w0 = self._wall()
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
            now, wall = self.now(), self._wall()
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
        if self.rebooted is not None:
            return True  # the vehicle flown is gone for good
        silent_wall = self._wall() - self._last_rx_wall
        return silent_wall * self.rate > self.link_timeout_s and silent_wall > min(self.min_wall_s, self.link_timeout_s)

    def connect(self, timeout_s: float = 30.0) -> None:
        """Wait for the vehicle's HEARTBEAT (LinkError if none within timeout_s vehicle seconds), then
        check it is an ArduCopter multicopter: LinkError naming what it is otherwise, before any
        command is sent. HEARTBEATs fly cannot accept (signing) end the wait with the reason."""
        def hb():
            if len(self.refused_heartbeats) >= REFUSED_HEARTBEATS:
                sysid, why = self.refused_heartbeats[-1]
                raise LinkError(f"vehicle {sysid} {why}")
            return self._last_hb_wall is not None and self.target_system != 0
        self.wait_for(hb, timeout_s, f"a HEARTBEAT on {self.connection}", on_timeout=LinkError,
                      resend=self._heartbeat, resend_every_s=1.0, check_link=False)
        if self.vehicle_refusal is not None:
            raise LinkError(self.vehicle_refusal)
        self.conn.target_system = self.target_system
        self.conn.target_component = self.target_component

    def _heartbeat(self) -> None:
        """fly's HEARTBEAT: an onboard controller, no autopilot (also tells a udpin-style vehicle
        endpoint where fly is)."""
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                     mavlink.MAV_STATE_ACTIVE)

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
            time_s=g.time_boot_ms / 1000.0, lat_deg=proto.e7_to_deg(g.lat), lon_deg=proto.e7_to_deg(g.lon),
            alt_amsl_m=proto.mm_to_m(g.alt), rel_alt_m=proto.mm_to_m(g.relative_alt),
            v_ned_mps=(proto.cmps_to_mps(g.vx), proto.cmps_to_mps(g.vy), proto.cmps_to_mps(g.vz)),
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
            time_s=time_s, lat_deg=proto.e7_to_deg(lerp(g0.lat, g1.lat, fg)), lon_deg=proto.e7_to_deg(lerp(g0.lon, g1.lon, fg)),
            alt_amsl_m=proto.mm_to_m(lerp(g0.alt, g1.alt, fg)), rel_alt_m=proto.mm_to_m(lerp(g0.relative_alt, g1.relative_alt, fg)),
            v_ned_mps=tuple(proto.cmps_to_mps(lerp(getattr(g0, k), getattr(g1, k), fg)) for k in ("vx", "vy", "vz")),
            roll_rad=lerp(a0.roll, a1.roll, fa), pitch_rad=lerp(a0.pitch, a1.pitch, fa), yaw_rad=a0.yaw + dyaw * fa,
            mode=now.mode, armed=now.armed)

    def home(self) -> tuple[float, float, float] | None:
        """(lat_deg, lon_deg, alt_amsl_m) of HOME_POSITION, or None."""
        h = self.latest.get("HOME_POSITION")
        if h is None:
            return None
        return proto.e7_to_deg(h.latitude), proto.e7_to_deg(h.longitude), proto.mm_to_m(h.altitude)

    def gps_fix(self) -> int:
        g = self.latest.get("GPS_RAW_INT")
        return int(g.fix_type) if g is not None else 0

    def ekf_ready(self) -> bool:
        """EKF_STATUS_REPORT says attitude, velocity and absolute position are good
        (True when the vehicle does not send EKF_STATUS_REPORT but has a 3D fix)."""
        e = self.latest.get("EKF_STATUS_REPORT")
        if e is None:
            return self.gps_fix() >= 3
        return proto.ekf_uses_gps(e.flags)  # const-pos mode: not using GPS yet

    # ---- readiness ----------------------------------------------------------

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

    # ---- for the fly runner ------------------------------------------------------

    def yaw_rate_rps(self) -> float | None:
        """Body yaw rate from the newest ATTITUDE (rad/s), None before one arrived."""
        a = self.latest.get("ATTITUDE")
        return float(a.yawspeed) if a is not None else None
