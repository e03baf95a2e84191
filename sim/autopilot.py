"""ArduCopter-like flight modes, arming, missions and failsafes on top of the
flight controller and the rigid-body dynamics.

Modes (copter custom_mode numbers): STABILIZE 0, AUTO 3, GUIDED 4, LOITER 5,
RTL 6, LAND 9. Behaviour follows ArduCopter where a MAVLink client can see it:

- start-up: before ``boot_s`` mode changes are ignored and arming fails
  (no GPS fix, no home); after it arming is accepted in STABILIZE, GUIDED and
  LOITER; take-off FAILs until the EKF uses GPS (``ekf_ready_s``);
- GUIDED: take-off, position / velocity targets (velocity targets time out
  after 3 s like GUID_TIMEOUT), CONDITION_YAW;
- AUTO: mission item 0 is home; NAV_WAYPOINT (hold time, lat/lon/alt 0 =
  current), NAV_TAKEOFF, NAV_LOITER_TIME, NAV_LOITER_UNLIM,
  NAV_RETURN_TO_LAUNCH, NAV_LAND, CONDITION_YAW, DO_CHANGE_SPEED; at the end
  of the mission the vehicle holds position in AUTO (or disarms if landed);
- RTL: climb to RTL_ALT (or keep a higher altitude), fly home, loiter, land;
- LAND: descend at WPNAV_SPEED_DN down to LAND_ALT_LOW then LAND_SPEED, over
  the precision-landing target when LANDING_TARGET messages arrive
  (PLND_TYPE=1 style); landing detection then disarms;
- auto-disarm DISARM_DELAY after arming if the vehicle never took off;
- GCS failsafe (FS_GCS_ENABLE=1): RTL when ground-station heartbeats stop.

Positions are local NED metres relative to the world's home (the EKF
origin); heights "above home" are relative to the home the vehicle set.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from markercli import frames, geodesy
from markercli.config import WorldConfig
from sim.control import FlightController
from sim.dynamics import QuadDynamics

MODES: dict[str, int] = {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
MODE_NAMES: dict[int, str] = {v: k for k, v in MODES.items()}
ARMABLE_MODES = {"STABILIZE", "GUIDED", "LOITER"}
#: ArduPilot's magic number in COMPONENT_ARM_DISARM param2 that forces (dis)arming
FORCE_MAGIC = 21196.0
GUIDED_VEL_TIMEOUT_S = 3.0
PRECLAND_TIMEOUT_S = 1.0
WPNAV_YAW_DIST_MIN_M = 2.0

R = mavlink  # MAV_RESULT_* etc.
NAV_COMMANDS = {
    mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_LAND,
}
DO_COMMANDS = {mavlink.MAV_CMD_CONDITION_YAW, mavlink.MAV_CMD_DO_CHANGE_SPEED}
GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
ABSOLUTE_ALT_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT}


@dataclass
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it (x, y: degE7 for global frames)."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: int = 1


@dataclass
class YawState:
    """Heading target (rad, clockwise from north) and how it moves."""

    target: float = 0.0
    mode: str = "hold"          # hold | fixed | look | rate
    remaining: float = 0.0      # fixed: what is left to turn (signed, rad)
    rate: float = math.radians(60.0)
    rate_cmd: float = 0.0       # rate mode: rad/s
    rate_until: float = 0.0
    look: float = 0.0           # look mode: the bearing to face (rad)


@dataclass
class Events:
    """What happened since the endpoint last looked (it drains these)."""

    statustext: deque = field(default_factory=deque)          # (severity, text)
    reached: deque = field(default_factory=deque)              # mission seq
    home_changed: bool = False
    mission_current_changed: bool = False


def check_mission_item(item: MissionItem) -> int:
    """MAV_MISSION_RESULT for an uploaded item (MAV_MISSION_ACCEPTED if it is usable)."""
    if item.command not in NAV_COMMANDS and item.command not in DO_COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.command in NAV_COMMANDS and item.seq > 0:
        if item.frame not in GLOBAL_FRAMES and item.command != mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        lat, lon = item.x / 1e7, item.y / 1e7
        if not (-90.0 <= lat <= 90.0):
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not (-180.0 <= lon <= 180.0):
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        if not math.isfinite(item.z) or (item.frame not in ABSOLUTE_ALT_FRAMES and item.z < 0) or abs(item.z) > 10000:
            return mavlink.MAV_MISSION_INVALID_PARAM7
        if not (math.isfinite(item.param1) and item.param1 >= 0):
            return mavlink.MAV_MISSION_INVALID_PARAM1
    if item.command == mavlink.MAV_CMD_CONDITION_YAW and not (0.0 <= item.param1 <= 360.0):
        return mavlink.MAV_MISSION_INVALID_PARAM1
    return mavlink.MAV_MISSION_ACCEPTED


class Autopilot:
    """The vehicle's brain: modes, commands, mission, estimates, failsafes.

    Call :meth:`physics_step` once per physics step; it runs the outer loops
    every `outer_every` steps. Commands return MAV_RESULT values.
    """

    def __init__(self, world: WorldConfig, dyn: QuadDynamics, rng: np.random.Generator):
        self.world = world
        self.spec = world.sim
        self.dyn = dyn
        self.rng = rng
        self.fc = FlightController(self.spec)
        self.outer_every = max(1, round(self.spec.physics_hz / 80.0))
        self.outer_dt = self.outer_every * dyn.dt
        self.steps = 0
        self.events = Events()
        self.mode = "STABILIZE"
        self.armed = False
        self.landed = True
        self.auto_armed = False
        self._landed_timer = 0.0
        self._armed_at = 0.0
        self._took_off = False
        self.home_set = False
        self.home_lat_deg = world.home.lat_deg
        self.home_lon_deg = world.home.lon_deg
        self.home_alt_m = world.home.alt_m
        self.home_ned = np.zeros(3)     # home in the local frame (EKF origin = world home)
        self.yaw = YawState(target=math.radians(world.home.heading_deg), rate=math.radians(self.spec.yaw_rate_deg_s))
        # GPS error (first-order Gauss-Markov, horizontal), the EKF follows GPS
        self.gps_err = np.zeros(3)
        self._gps_tau_s = 30.0
        self.mission: list[MissionItem] = []
        self.mission_current = 0
        self._nav: dict | None = None       # the running nav command's state
        self._mission_done = False
        self._guided: dict = {"kind": "pos"}
        self._rtl: dict | None = None
        self._land: dict | None = None
        self._precland: dict | None = None
        self._last_gcs_hb: float | None = None
        self.failsafe_gcs = False
        self._booted_msg = False
        self._ekf_msg = False
        s = dyn.state
        self.fc.ref.reset(s.p_ned_m)
        self.fc.level(self.yaw.target, 0.0)

    # ------------------------------------------------------------------ time / status
    @property
    def time_s(self) -> float:
        return self.dyn.time_s

    @property
    def booted(self) -> bool:
        return self.time_s >= self.spec.boot_s

    @property
    def ekf_ready(self) -> bool:
        return self.time_s >= self.spec.ekf_ready_s

    @property
    def custom_mode(self) -> int:
        return MODES[self.mode]

    def text(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self.events.statustext.append((severity, text[:50]))

    # ------------------------------------------------------------------ estimates
    @property
    def est_p_ned(self) -> np.ndarray:
        """The EKF's position (3,) local NED m: truth plus the GPS error."""
        return self.dyn.state.p_ned_m + self.gps_err

    @property
    def est_v_ned(self) -> np.ndarray:
        return self.dyn.state.v_ned_mps

    @property
    def yaw_rad(self) -> float:
        return frames.attitude_from_R_ned_body(self.dyn.state.R_ned_body)[2]

    def height_above_home_m(self) -> float:
        return float(self.home_ned[2] - self.est_p_ned[2])

    def geodetic(self, p_ned: np.ndarray) -> tuple[float, float, float]:
        """(lat, lon, alt AMSL) of a local NED point."""
        h = self.world.home
        return geodesy.geodetic_from_ned(p_ned, h.lat_deg, h.lon_deg, h.alt_m)

    def local_of(self, lat_deg: float, lon_deg: float) -> np.ndarray:
        h = self.world.home
        return geodesy.ned_from_geodetic(lat_deg, lon_deg, h.alt_m, h.lat_deg, h.lon_deg, h.alt_m)

    def _set_home_here(self) -> None:
        p = self.est_p_ned.copy()
        self.home_ned = p
        self.home_lat_deg, self.home_lon_deg, self.home_alt_m = self.geodetic(p)
        self.home_set = True
        self.events.home_changed = True

    # ------------------------------------------------------------------ commands
    def gcs_heartbeat(self) -> None:
        self._last_gcs_hb = self.time_s

    def set_mode(self, name: str) -> int:
        """MAV_RESULT of a mode change (the endpoint ignores requests during start-up)."""
        if name not in MODES:
            return R.MAV_RESULT_UNSUPPORTED
        if name == self.mode:
            return R.MAV_RESULT_ACCEPTED
        if name == "AUTO":
            if len(self.mission) <= 1:
                self.text("Auto: mission empty", mavlink.MAV_SEVERITY_WARNING)
                return R.MAV_RESULT_FAILED
            if self.armed and self.landed and self.mission[1].command != mavlink.MAV_CMD_NAV_TAKEOFF:
                self.text("Auto: Missing Takeoff Cmd", mavlink.MAV_SEVERITY_CRITICAL)
                return R.MAV_RESULT_FAILED
        self._enter(name)
        return R.MAV_RESULT_ACCEPTED

    def _enter(self, name: str) -> None:
        self.mode = name
        self.text(f"Mode {name}")
        p, v = self.est_p_ned, self.est_v_ned
        self._rtl = self._land = None
        self.fc.ref.speed_xy = self.spec.wpnav_speed_mps
        if name in ("GUIDED", "LOITER", "AUTO", "RTL", "LAND"):
            self.fc.ref.reset(p, v)
            self.fc.ref.set_destination(self._stopping_point(p, v))
            self.yaw.mode, self.yaw.target = "hold", self.yaw_rad
        if name == "GUIDED":
            self._guided = {"kind": "pos"}
        elif name == "AUTO":
            self.auto_armed = not self.landed
            self._mission_done = False
            if self.mission_current < 1 or self.mission_current >= len(self.mission):
                self.mission_current = 1
                self.events.mission_current_changed = True
            self._nav = None
        elif name == "RTL":
            self._rtl = {"state": "climb"}
        elif name == "LAND":
            self._land = {"xy": p[:2].copy()}

    def _stopping_point(self, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        a = self.spec.wpnav_accel_mps2
        return p + v * np.abs(v) / (2.0 * a)

    def arming_problem(self) -> str | None:
        if not self.booted:
            return "PreArm: GPS: waiting for 3D fix"
        if not self.home_set:
            return "PreArm: home not set"
        if self.mode not in ARMABLE_MODES:
            return "Arm: Mode not armable"
        return None

    def arm(self, force: bool = False) -> int:
        if self.armed:
            return R.MAV_RESULT_ACCEPTED
        problem = None if force else self.arming_problem()
        if problem:
            self.text(problem, mavlink.MAV_SEVERITY_CRITICAL)
            return R.MAV_RESULT_FAILED
        self.armed = True
        self._armed_at = self.time_s
        self._took_off = False
        if self.landed:
            self._set_home_here()
        self.fc.pos.reset()
        self.fc.ref.reset(self.est_p_ned)
        self.yaw.mode, self.yaw.target = "hold", self.yaw_rad
        self.text("Arming motors")
        return R.MAV_RESULT_ACCEPTED

    def disarm(self, force: bool = False, reason: str = "") -> int:
        if not self.armed:
            return R.MAV_RESULT_ACCEPTED
        if not force and not self.landed:
            self.text("Disarm: not landed (force with 21196)", mavlink.MAV_SEVERITY_CRITICAL)
            return R.MAV_RESULT_FAILED
        self.armed = False
        self.auto_armed = False
        self.text("Disarming motors" + (f": {reason}" if reason else ""))
        return R.MAV_RESULT_ACCEPTED

    def takeoff(self, alt_m: float) -> int:
        """GUIDED take-off to alt_m above home (MAV_CMD_NAV_TAKEOFF param7)."""
        if not math.isfinite(alt_m) or alt_m <= 0 or alt_m > 1000:
            return R.MAV_RESULT_DENIED
        if not self.armed or self.mode != "GUIDED":
            return R.MAV_RESULT_DENIED
        if not self.ekf_ready:
            self.text("Takeoff: EKF not using GPS yet", mavlink.MAV_SEVERITY_WARNING)
            return R.MAV_RESULT_FAILED
        if not self.landed:
            return R.MAV_RESULT_FAILED     # ArduCopter: already flying
        self._start_takeoff(alt_m)
        self._guided = {"kind": "takeoff", "alt": alt_m}
        return R.MAV_RESULT_ACCEPTED

    def _start_takeoff(self, alt_m: float) -> None:
        p = self.est_p_ned
        self.fc.pos.reset()
        self.fc.ref.reset(p)
        self.fc.ref.set_destination(np.array([p[0], p[1], self.home_ned[2] - alt_m]))
        self.landed = False
        self._took_off = True
        self._landed_timer = 0.0

    def condition_yaw(self, angle_deg: float, rate_deg_s: float, direction: float, relative: float) -> int:
        """MAV_CMD_CONDITION_YAW like ArduCopter's auto_yaw.set_fixed_yaw."""
        if not (math.isfinite(angle_deg) and 0.0 <= angle_deg <= 360.0) or relative not in (0.0, 1.0):
            return R.MAV_RESULT_FAILED
        if not math.isfinite(rate_deg_s) or rate_deg_s < 0 or not math.isfinite(direction):
            return R.MAV_RESULT_FAILED
        self._fixed_yaw(math.radians(angle_deg), math.radians(rate_deg_s), int(np.sign(direction)), bool(relative))
        return R.MAV_RESULT_ACCEPTED

    def _fixed_yaw(self, angle_rad: float, rate_rad_s: float, direction: int, relative: bool) -> None:
        if relative:
            offset = angle_rad * (-1.0 if direction < 0 else 1.0)
        else:
            offset = frames.wrap_pi(angle_rad - self.yaw.target)
            if direction < 0 and offset > 0:
                offset -= 2 * math.pi
            elif direction > 0 and offset < 0:
                offset += 2 * math.pi
        self.yaw.mode = "fixed"
        self.yaw.remaining = offset
        self.yaw.rate = rate_rad_s if rate_rad_s > 0 else math.radians(self.spec.yaw_rate_deg_s)

    def guided_target(self, p_ned: np.ndarray | None, v_ned: np.ndarray | None,
                      yaw_rad: float | None = None, yaw_rate: float | None = None,
                      yaw_relative: bool = False) -> bool:
        """A SET_POSITION_TARGET_* in GUIDED (already in local NED). False if ignored."""
        if self.mode != "GUIDED":
            return False
        if p_ned is not None and (not np.all(np.isfinite(p_ned)) or p_ned[2] > self.home_ned[2] + 0.01):
            self.text("Guided: target below home ignored", mavlink.MAV_SEVERITY_WARNING)
            self._guided_stop()
            return False
        if p_ned is not None:       # also replaces a running take-off, as in ArduCopter
            self.fc.ref.set_destination(p_ned)
            self._guided = {"kind": "pos"}
            d = p_ned[:2] - self.est_p_ned[:2]
            if yaw_rad is None and yaw_rate is None and self.spec.wp_yaw_behavior in (1, 2, 3) and \
                    math.hypot(*d) >= WPNAV_YAW_DIST_MIN_M:
                self._look_at(math.atan2(d[1], d[0]))
        elif v_ned is not None:
            if not np.all(np.isfinite(v_ned)):
                self._guided_stop()
                return False
            self.fc.ref.set_velocity(v_ned)
            self._guided = {"kind": "vel", "until": self.time_s + GUIDED_VEL_TIMEOUT_S}
        if yaw_rad is not None and not math.isfinite(yaw_rad):
            yaw_rad = None
        if yaw_rate is not None and not math.isfinite(yaw_rate):
            yaw_rate = None
        if yaw_rad is not None:
            target = self.yaw_rad + yaw_rad if yaw_relative else yaw_rad
            self._fixed_yaw(frames.wrap_pi(target) % (2 * math.pi), 0.0, 0, False)
        elif yaw_rate is not None:
            lim = math.radians(self.spec.yaw_rate_deg_s)
            self.yaw.mode, self.yaw.rate_cmd = "rate", min(max(yaw_rate, -lim), lim)
            self.yaw.rate_until = self.time_s + GUIDED_VEL_TIMEOUT_S
        return True

    def _guided_stop(self) -> None:
        """Hold where the reference can stop (ArduCopter's guided init on a bad target)."""
        self.fc.ref.set_destination(self._stopping_point(self.fc.ref.p, self.fc.ref.v))
        self._guided = {"kind": "pos"}

    def mission_start(self) -> int:
        if self.mode != "AUTO":
            return R.MAV_RESULT_FAILED
        if self.landed and not self.ekf_ready:
            return R.MAV_RESULT_FAILED
        self.auto_armed = True
        if self._mission_done:
            self._mission_done = False
            self.mission_current = 1
            self.events.mission_current_changed = True
            self._nav = None
        return R.MAV_RESULT_ACCEPTED

    def set_mission_current(self, seq: int) -> bool:
        if not 0 <= seq < max(len(self.mission), 1):
            return False
        self.mission_current = max(seq, 1) if len(self.mission) > 1 else seq
        self.events.mission_current_changed = True
        self._nav = None
        self._mission_done = False
        return True

    def set_mission(self, items: list[MissionItem]) -> None:
        self.mission = items
        if self.mission_current >= len(items):
            self.mission_current = 0 if len(items) <= 1 else 1
            self.events.mission_current_changed = True
        self._nav = None

    def home_item(self) -> MissionItem:
        return MissionItem(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT,
                           x=int(round(self.home_lat_deg * 1e7)), y=int(round(self.home_lon_deg * 1e7)),
                           z=float(self.home_alt_m))

    def landing_target(self, los_body_frd: np.ndarray, distance_m: float) -> None:
        """A LANDING_TARGET: line of sight (3,) body FRD (any length) and distance (0 = unknown)."""
        s = self.dyn.state
        los = np.asarray(los_body_frd, dtype=float)
        n = float(np.linalg.norm(los))
        if not np.all(np.isfinite(los)) or n < 1e-9 or not math.isfinite(distance_m):
            return
        los_ned = s.R_ned_body @ (los / n)
        if distance_m > 0:
            rel = los_ned * distance_m
        else:
            if los_ned[2] < 0.05:
                return
            rel = los_ned * max(self.height_above_home_m(), 0.0) / los_ned[2]
        target = self.est_p_ned + rel
        if not np.all(np.isfinite(target)):
            return
        if self._precland is None or self.time_s - self._precland["t"] > PRECLAND_TIMEOUT_S:
            self.text("PrecLand: Target Found")
            self._precland = {"xy": target[:2].copy(), "t": self.time_s}
        else:
            self._precland["xy"] += 0.5 * (target[:2] - self._precland["xy"])
            self._precland["t"] = self.time_s

    # ------------------------------------------------------------------ stepping
    def physics_step(self) -> None:
        """One physics step: outer loops when due, then the rate loop and the rigid body."""
        if self.steps % self.outer_every == 0:
            self._outer(self.outer_dt)
        self.steps += 1
        s = self.dyn.state
        if not self.armed:
            motors = np.zeros(4)
        elif self.landed and not self._took_off_now():
            motors = np.full(4, 0.08 * self.spec.quad.max_thrust_per_motor_n)  # spin when armed
        else:
            thrust, torque = self.fc.body_command(s.R_ned_body, s.w_body_rps)
            motors = self.dyn.mix(thrust, torque)
        self.dyn.step(motors)

    def _took_off_now(self) -> bool:
        return not self.landed

    def _outer(self, dt: float) -> None:
        self._update_gps(dt)
        if not self._booted_msg and self.booted:
            self._booted_msg = True
            self._set_home_here()
            self.text("GPS 1: detected as u-blox, 3D fix")
            self.text("EKF3 IMU0 initialised")
        if not self._ekf_msg and self.ekf_ready:
            self._ekf_msg = True
            self.text("EKF3 IMU0 is using GPS")
        p, v = self.est_p_ned, self.est_v_ned
        if self.armed:
            self._failsafes()
            self._run_mode(dt, p, v)
            self._update_yaw(dt)
            if self.mode == "STABILIZE":
                self.fc.level(self.yaw.target, 0.0)
            else:
                self.fc.update_position(dt, p, v, self.yaw.target, self._yaw_rate_ff())
            self._land_detector(dt)
            self._auto_disarm()
        else:
            self.fc.ref.reset(p)
            self.yaw.target = self.yaw_rad
            self.yaw.mode = "hold"

    def _update_gps(self, dt: float) -> None:
        sigma = self.world.gps_noise_m
        if sigma <= 0:
            return
        phi = math.exp(-dt / self._gps_tau_s)
        w = sigma * math.sqrt(1 - phi * phi) * self.rng.standard_normal(2)
        self.gps_err[:2] = phi * self.gps_err[:2] + w

    def _look_at(self, bearing_rad: float) -> None:
        """WP_YAW_BEHAVIOR: 1/2 face the next waypoint, 3 face along the course flown."""
        self.yaw.mode = "course" if self.spec.wp_yaw_behavior == 3 else "look"
        self.yaw.look = bearing_rad
        self.yaw.rate = math.radians(self.spec.yaw_rate_deg_s)

    def _yaw_rate_ff(self) -> float:
        y = self.yaw
        if y.mode == "fixed" and abs(y.remaining) > 1e-3:
            return math.copysign(y.rate, y.remaining)
        if y.mode == "rate":
            return y.rate_cmd
        return 0.0

    def _update_yaw(self, dt: float) -> None:
        y = self.yaw
        if self.landed:
            y.target = self.yaw_rad
            return
        if y.mode == "fixed" and y.remaining != 0.0:
            step = min(abs(y.remaining), y.rate * dt)
            step = math.copysign(step, y.remaining)
            y.target = frames.wrap_pi(y.target + step)
            y.remaining -= step
            if abs(y.remaining) < 1e-9:
                y.remaining = 0.0
        elif y.mode in ("look", "course"):
            # turn toward the leg's bearing (or the course, when moving) at the yaw slew rate
            v = self.fc.ref.v
            if y.mode == "course" and math.hypot(v[0], v[1]) > 1.0:
                y.look = math.atan2(v[1], v[0])
            err = frames.wrap_pi(y.look - y.target)
            step = min(abs(err), y.rate * dt)
            y.target = frames.wrap_pi(y.target + math.copysign(step, err))
        elif y.mode == "rate":
            if self.time_s > y.rate_until:
                y.mode = "hold"
            else:
                y.target = frames.wrap_pi(y.target + y.rate_cmd * dt)

    def _failsafes(self) -> None:
        if self.spec.fs_gcs_enable and self._last_gcs_hb is not None and not self.failsafe_gcs:
            if self.time_s - self._last_gcs_hb > self.spec.fs_gcs_timeout_s:
                self.failsafe_gcs = True
                self.text("GCS Failsafe", mavlink.MAV_SEVERITY_CRITICAL)
                if self.landed:
                    self.disarm(force=True, reason="GCS failsafe")
                elif self.mode not in ("RTL", "LAND"):
                    self._enter("RTL")
        elif self.failsafe_gcs and self._last_gcs_hb is not None and \
                self.time_s - self._last_gcs_hb < self.spec.fs_gcs_timeout_s:
            self.failsafe_gcs = False
            self.text("GCS Failsafe Cleared")

    def _land_detector(self, dt: float) -> None:
        if self.landed:
            return
        s = self.dyn.state
        descending = self._commanding_descent()
        if descending and self.dyn.on_ground() and float(np.linalg.norm(s.v_ned_mps)) < 0.3:
            self._landed_timer += dt
            if self._landed_timer >= 1.0:
                self.landed = True
                self.text("Land complete" if self.mode in ("LAND", "RTL", "AUTO") else "Landed")
        else:
            self._landed_timer = 0.0

    def _commanding_descent(self) -> bool:
        if self.mode == "STABILIZE":
            return True
        r = self.fc.ref
        return r.dest is None and r.vel_target[2] > 0 or (r.dest is not None and r.dest[2] >= -0.05) \
            or self._land is not None

    def _auto_disarm(self) -> None:
        if not self.armed or not self.landed:
            return
        if self.mode == "LAND":          # LAND disarms as soon as it is on the ground
            self.disarm(force=True, reason="landed")
            return
        if self._took_off:
            if self.mode in ("LAND", "RTL") or (self.mode == "AUTO" and self._nav is not None and
                                                 self._nav.get("landing")):
                if self.mode == "AUTO":
                    self.events.reached.append(self._nav["item"].seq)
                    self._nav = None
                    self._mission_done = True
                self.disarm(force=True, reason="landed")
            else:
                # landed in GUIDED/LOITER/STABILIZE: DISARM_DELAY counts from the touch-down
                self._took_off = False
                self._armed_at = self.time_s
        elif self.time_s - self._armed_at > self.spec.disarm_delay_s:
            self.disarm(force=True, reason="auto-disarm (DISARM_DELAY)")

    # ------------------------------------------------------------------ modes
    def _run_mode(self, dt: float, p: np.ndarray, v: np.ndarray) -> None:
        m = self.mode
        if m == "GUIDED":
            g = self._guided
            if g.get("kind") == "vel" and self.time_s > g["until"]:
                self.fc.ref.set_velocity(np.zeros(3))
                g["kind"] = "vel_stopped"
        elif m == "AUTO":
            self._run_auto(p)
        elif m == "RTL":
            self._run_rtl(p)
        elif m == "LAND":
            self._run_land(p)
        elif m == "LOITER":
            pass

    def _land_step(self, p: np.ndarray, xy: np.ndarray) -> None:
        """Descend over xy (or the precision-landing target) at the landing speeds."""
        if self.landed:
            return
        if self.spec.precland_enabled and self._precland is not None and \
                self.time_s - self._precland["t"] <= PRECLAND_TIMEOUT_S:
            xy = self._precland["xy"]
        height = self.height_above_home_m()
        vz = self.spec.wpnav_speed_dn_mps if height > self.spec.land_alt_low_m else self.spec.land_speed_mps
        err = xy - self.fc.ref.p[:2]
        kp = 1.0
        vxy = err * kp
        n = float(np.linalg.norm(vxy))
        if n > self.spec.wpnav_speed_mps:
            vxy *= self.spec.wpnav_speed_mps / n
        self.fc.ref.set_velocity(np.array([vxy[0], vxy[1], vz]))

    def _run_land(self, p: np.ndarray) -> None:
        if self.landed:
            return
        self._land_step(p, self._land["xy"])

    def _run_rtl(self, p: np.ndarray) -> None:
        r = self._rtl
        if r is None:
            return
        ref = self.fc.ref
        if self.landed:
            return
        home = self.home_ned
        if r["state"] == "climb":
            alt = max(self.spec.rtl_alt_m, self.height_above_home_m())
            r["alt"] = alt
            ref.set_destination(np.array([ref.p[0], ref.p[1], home[2] - alt]))
            r["state"] = "climbing"
        elif r["state"] == "climbing" and ref.reached(0.1):
            ref.set_destination(np.array([home[0], home[1], home[2] - r["alt"]]))
            d = home[:2] - p[:2]
            if math.hypot(*d) >= WPNAV_YAW_DIST_MIN_M and self.spec.wp_yaw_behavior in (1, 3):
                self._look_at(math.atan2(d[1], d[0]))
            r["state"] = "return"
        elif r["state"] == "return" and ref.reached(0.1):
            r["state"], r["until"] = "loiter", self.time_s + self.spec.rtl_loiter_s
        elif r["state"] == "loiter" and self.time_s >= r["until"]:
            r["state"] = "land"
            self._land = {"xy": home[:2].copy()}
        elif r["state"] == "land":
            self._land_step(p, home[:2])

    # ------------------------------------------------------------------ AUTO
    def _item_target(self, item: MissionItem, p: np.ndarray) -> np.ndarray:
        """Local NED of a mission item's location (0 lat/lon/alt = the current one)."""
        if item.x == 0 and item.y == 0:
            north, east = p[0], p[1]
        else:
            loc = self.local_of(item.x / 1e7, item.y / 1e7)
            north, east = loc[0], loc[1]
        if item.z == 0 and item.command != mavlink.MAV_CMD_NAV_TAKEOFF:
            down = p[2]
        elif item.frame in ABSOLUTE_ALT_FRAMES:
            down = -(item.z - self.world.home.alt_m)
        else:
            down = self.home_ned[2] - item.z
        return np.array([north, east, down])

    def _run_auto(self, p: np.ndarray) -> None:
        if self._mission_done or not self.auto_armed:
            return
        while self._nav is None:
            if self.mission_current >= len(self.mission):
                self._mission_done = True
                self.text("Mission complete")
                ref = self.fc.ref
                if not self.landed:
                    ref.set_destination(self._stopping_point(ref.p, ref.v))
                return
            item = self.mission[self.mission_current]
            if item.command in DO_COMMANDS:
                self._do_command(item)
                self._advance()
                continue
            self._nav = self._start_nav(item, p)
        self._continue_nav(p)

    def _advance(self) -> None:
        self.mission_current += 1
        self.events.mission_current_changed = True
        self._nav = None

    def _do_command(self, item: MissionItem) -> None:
        if item.command == mavlink.MAV_CMD_CONDITION_YAW:
            rate = math.radians(item.param2) if math.isfinite(item.param2) and item.param2 > 0 else 0.0
            direction = int(np.sign(item.param3)) if math.isfinite(item.param3) else 0
            self._fixed_yaw(math.radians(item.param1), rate, direction, item.param4 == 1.0)
        elif item.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and item.param2 > 0:
            self.fc.ref.speed_xy = min(float(item.param2), 20.0)

    def _start_nav(self, item: MissionItem, p: np.ndarray) -> dict:
        ref = self.fc.ref
        c = item.command
        if c == mavlink.MAV_CMD_NAV_TAKEOFF:
            target = self._item_target(item, p)
            target[:2] = p[:2]
            if self.landed:
                self._start_takeoff(max(self.home_ned[2] - target[2], 0.5))
            ref.set_destination(np.array([ref.p[0], ref.p[1], min(target[2], ref.p[2])]))
            return {"item": item, "kind": "goto"}
        if c in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_CMD_NAV_LOITER_UNLIM):
            target = self._item_target(item, p)
            ref.set_destination(target)
            d = target[:2] - ref.p[:2]
            if self.spec.wp_yaw_behavior in (1, 2, 3) and math.hypot(*d) >= WPNAV_YAW_DIST_MIN_M:
                self._look_at(math.atan2(d[1], d[0]))
            return {"item": item, "kind": "goto"}
        if c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._rtl = {"state": "climb"}
            return {"item": item, "kind": "rtl", "landing": True}
        if c == mavlink.MAV_CMD_NAV_LAND:
            target = self._item_target(item, p)
            if item.x == 0 and item.y == 0:
                target[:2] = ref.p[:2]
            ref.set_destination(np.array([target[0], target[1], ref.p[2]]))
            return {"item": item, "kind": "land_goto", "xy": target[:2].copy(), "landing": True}
        return {"item": item, "kind": "goto"}

    def _continue_nav(self, p: np.ndarray) -> None:
        n = self._nav
        item: MissionItem = n["item"]
        ref = self.fc.ref
        c = item.command
        if n["kind"] == "goto":
            if "hold_until" not in n:
                dist = float(np.linalg.norm(p - ref.dest)) if ref.dest is not None else 0.0
                if ref.reached(0.05) and dist < self.spec.wpnav_radius_m:
                    self.events.reached.append(item.seq)
                    if c == mavlink.MAV_CMD_NAV_TAKEOFF:
                        self.text("Takeoff complete")
                    hold = item.param1 if c in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME) else 0.0
                    if c == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
                        hold = math.inf
                    n["hold_until"] = self.time_s + hold
            if "hold_until" in n and self.time_s >= n["hold_until"]:
                self._advance()
        elif n["kind"] == "rtl":
            self._run_rtl(p)
        elif n["kind"] == "land_goto":
            if ref.reached(0.1):
                n["kind"] = "landing"
                self._land = {"xy": n["xy"]}
        elif n["kind"] == "landing":
            self._land_step(p, n["xy"])


def hover_fraction(dyn: QuadDynamics) -> float:
    """Hover throttle as a fraction of full thrust (VFR_HUD throttle)."""
    return dyn.hover_thrust_n() / (4 * dyn.quad.max_thrust_per_motor_n)


__all__ = ["Autopilot", "MissionItem", "MODES", "MODE_NAMES", "check_mission_item", "hover_fraction"]
