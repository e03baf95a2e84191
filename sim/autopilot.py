"""ArduCopter-like flight modes, arming, missions and failsafes on top of the
flight controller and the rigid-body dynamics.

Modes are :class:`~markercli.mavlink.protocol.CopterMode` (ArduCopter/mode.h numbers).
Simulated: STABILIZE, ALT_HOLD, AUTO, GUIDED, LOITER, RTL, LAND, POSHOLD, BRAKE; any other
mode change FAILs (ArduCopter FAILs a mode it does not have). Behaviour follows ArduCopter
where a MAVLink client can see it (docs/sim.md has the conformance table):

- start-up: before ``boot_s`` mode changes are ignored and arming fails (no GPS fix, no
  home); after it arming is accepted in STABILIZE, ALT_HOLD, GUIDED, LOITER, POSHOLD; modes
  that need a position FAIL while armed until the EKF uses GPS (``ekf_ready_s``), and so
  does take-off;
- take-off: the motors spool up (MOT_SPOOL_TIME) before the climb, which is limited by
  WPNAV_SPEED_UP, WPNAV_ACCEL_Z and PSC_JERK_Z; horizontal moves by WPNAV_SPEED,
  WPNAV_ACCEL and WPNAV_JERK (S-curves), see :class:`sim.control.Reference`;
- GUIDED: take-off, position / velocity targets (velocity targets time out after 3 s like
  GUID_TIMEOUT), CONDITION_YAW; with no target it holds position;
- LOITER, POSHOLD, ALT_HOLD: the height follows the pilot's throttle (RC3, from
  RC_CHANNELS_OVERRIDE); with no RC the throttle is low, so the copter descends at
  PILOT_SPEED_UP and lands. LOITER / POSHOLD hold position, ALT_HOLD stays level and drifts;
- BRAKE: stops (the speed decays, brake_tau_s) and holds position and height;
- AUTO: :mod:`sim.auto_mission`; RTL: climb to RTL_ALT (or keep a higher altitude), fly
  home, loiter RTL_LOIT_TIME, land; LAND: descend at WPNAV_SPEED_DN down to LAND_ALT_LOW then
  LAND_SPEED, over the precision-landing target when LANDING_TARGET messages arrive
  (PLND_TYPE=1 style); landing detection then disarms;
- auto-disarm DISARM_DELAY after arming if the vehicle never took off (or after landing in
  a pilot mode); GCS failsafe (FS_GCS_ENABLE=1): RTL when ground-station heartbeats stop.

Positions are local NED metres relative to the world's home (the EKF origin); heights
"above home" are relative to the home the vehicle set.
"""

from __future__ import annotations

import math

import numpy as np

from markercli import frames, geodesy
from sim.config import WorldConfig
from markercli.mavlink.protocol import (FORCE_MAGIC, CopterMode, MissionItem,
                                        mavlink)
from sim.ap_types import (GUIDED_VEL_TIMEOUT_S, PRECLAND_TIMEOUT_S, Events, GuidedKind, GuidedState,  # noqa: F401
                          PrecLandTarget, RtlState, TakeoffState, hover_fraction)
from sim.auto_mission import AutoMission
from sim.autopilot_steps import AutopilotSteps
from sim.control import FlightController
from sim.copter_params import ARMING_DELAY_S, ATC_ACCEL_Y_MAX_DEG_S2, ATC_INPUT_TC_S, CopterParams
from sim.dynamics import QuadDynamics
from sim.rc import RcInput, pilot_climb_rate_mps, throttle_control
from sim.sensors import GpsReceiver
from sim.yaw import YawControl, YawShaper

SIMULATED_MODES = frozenset({CopterMode.STABILIZE, CopterMode.ALT_HOLD, CopterMode.AUTO, CopterMode.GUIDED,
                             CopterMode.LOITER, CopterMode.RTL, CopterMode.LAND, CopterMode.POSHOLD,
                             CopterMode.BRAKE})
#: Mode::allows_arming is false for AUTO, RTL, LAND, BRAKE (ArduCopter/mode.h)
ARMABLE_MODES = frozenset({CopterMode.STABILIZE, CopterMode.ALT_HOLD, CopterMode.GUIDED, CopterMode.LOITER,
                           CopterMode.POSHOLD})
#: Mode::requires_GPS (ArduCopter/mode.h): refused while armed without a position (Copter::set_mode)
REQUIRES_POSITION = frozenset({CopterMode.AUTO, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL,
                               CopterMode.POSHOLD, CopterMode.BRAKE})
#: Mode::has_user_takeoff: NAV_TAKEOFF accepted in these (ArduCopter/mode.h, mode_guided.cpp ...)
USER_TAKEOFF_MODES = frozenset({CopterMode.GUIDED, CopterMode.LOITER, CopterMode.ALT_HOLD, CopterMode.POSHOLD})
GUIDED_LIKE = frozenset({CopterMode.AUTO, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL,
                         CopterMode.POSHOLD, CopterMode.BRAKE})
#: kept for callers that index by name
MODES: dict[str, int] = {m.name: int(m) for m in SIMULATED_MODES}
MODE_NAMES: dict[int, str] = {int(m): m.name for m in SIMULATED_MODES}
WPNAV_YAW_DIST_MIN_M = 2.0


class ReturnToLaunch:
    """ModeRTL's states (ArduCopter/mode_rtl.cpp): climb to RTL_ALT, return, loiter, land."""

    def __init__(self, ap: Autopilot):
        self.ap = ap
        self.state: RtlState | None = None
        self.alt_m = 0.0
        self.until = 0.0

    def start(self) -> None:
        self.state = RtlState.STARTING

    def stop(self) -> None:
        self.state = None

    def run(self, p: np.ndarray) -> None:
        ap, ref, home = self.ap, self.ap.fc.ref, self.ap.home_ned
        if self.state is None or ap.landed:
            return
        if self.state == RtlState.STARTING:
            self.alt_m = max(ap.spec.rtl_alt_m, ap.height_above_home_m())
            ref.set_destination(np.array([ref.p[0], ref.p[1], home[2] - self.alt_m]))
            self.state = RtlState.CLIMB
        elif self.state == RtlState.CLIMB and ref.reached(0.1):
            ref.set_destination(np.array([home[0], home[1], home[2] - self.alt_m]))
            d = home[:2] - p[:2]
            if math.hypot(*d) >= WPNAV_YAW_DIST_MIN_M and ap.spec.wp_yaw_behavior in (1, 3):
                ap.look_at(math.atan2(d[1], d[0]))
            self.state = RtlState.RETURN
        elif self.state == RtlState.RETURN and ref.reached(0.1):
            self.state, self.until = RtlState.LOITER, ap.time_s + ap.spec.rtl_loiter_s
        elif self.state == RtlState.LOITER and ap.time_s >= self.until:
            self.state = RtlState.LAND
            ap.land_xy = home[:2].copy()
        elif self.state == RtlState.LAND:
            ap.land_step(home[:2])


# long: each public method is one thing a MAVLink command asks of the vehicle; AUTO, RTL and the per-tick steps live elsewhere
class Autopilot(AutopilotSteps):
    """The vehicle's brain: modes, commands, mission, estimates, failsafes.

    Call :meth:`physics_step` once per physics step; it runs the outer loops every
    `outer_every` steps. Commands return MAV_RESULT values. (Over 300 lines: every public
    method is one thing a MAVLink command or message asks of the vehicle; AUTO and RTL
    live in their own classes.)
    """

    def __init__(self, world: WorldConfig, dyn: QuadDynamics, rng: np.random.Generator):
        self.world = world
        self.spec = world.sim
        self.params = CopterParams()
        self.dyn = dyn
        self.rng = rng
        self.fc = FlightController(self.spec, self.params)
        self.outer_every = max(1, round(self.spec.physics_hz / 80.0))
        self.outer_dt = self.outer_every * dyn.dt
        self.steps = 0
        self.events = Events()
        self.rc = RcInput()
        self.mode = CopterMode.STABILIZE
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
        self.yaw = YawControl(self.spec, math.radians(world.home.heading_deg))
        self.yaw_shaper = YawShaper(math.radians(world.home.heading_deg), ATC_INPUT_TC_S,
                                    math.radians(ATC_ACCEL_Y_MAX_DEG_S2), self.yaw.slew_rad_s)
        # the GNSS receiver and the EKF's error (sim/sensors.py); the EKF follows GPS
        g = world.gps
        self.gps = GpsReceiver(rng, g.drift_m, g.drift_tau_s, g.noise_m, g.rate_hz, g.lag_s, g.h_acc_m)
        self.auto = AutoMission(self)
        self.rtl = ReturnToLaunch(self)
        self.guided = GuidedState()
        self.takeoff_state: TakeoffState | None = None
        self.land_xy: np.ndarray | None = None     # LAND (or RTL's final phase) is descending over this
        self.precland: PrecLandTarget | None = None
        self._last_gcs_hb: float | None = None
        self.failsafe_gcs = False
        self._booted_msg = False
        self._ekf_msg = False
        self.fc.ref.reset(dyn.state.p_ned_m)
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
        return int(self.mode)

    @property
    def mission(self) -> list[MissionItem]:
        return self.auto.items

    @property
    def mission_current(self) -> int:
        """MISSION_CURRENT.seq: AP_Mission::get_current_nav_index, which stays on the last
        item once the mission is complete (GCS_MAVLINK::send_mission_current)."""
        return min(self.auto.current, max(len(self.mission) - 1, 0))

    @property
    def mission_done(self) -> bool:
        return self.auto.done

    @property
    def taking_off(self) -> bool:
        """Spooling up for a take-off (still on the ground)."""
        return self.takeoff_state is not None and self.time_s < self.takeoff_state.climb_at

    def text(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self.events.statustext.append((severity, text[:50]))

    # ------------------------------------------------------------------ estimates
    @property
    def est_p_ned(self) -> np.ndarray:
        """The EKF's position (3,) local NED m: truth plus its GPS-driven error."""
        return self.dyn.state.p_ned_m + self.gps.ekf_error_ned

    @property
    def gps_err(self) -> np.ndarray:
        """The EKF's position error (3,) NED m (estimate minus truth)."""
        return self.gps.ekf_error_ned

    def gps_raw_ned(self) -> np.ndarray:
        """The receiver's newest fix (3,) local NED m (GPS_RAW_INT): lagged truth + bias + jitter."""
        fix = self.gps.fix
        return fix.p_ned_m if fix is not None else self.est_p_ned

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

    def local_target(self, lat_deg: float, lon_deg: float, alt_m: float, frame: int) -> np.ndarray | None:
        """Local NED of a global target in a MAV_FRAME (None for a frame it cannot take)."""
        from markercli.mavlink.protocol import ABSOLUTE_ALT_FRAMES, RELATIVE_ALT_FRAMES, TERRAIN_ALT_FRAMES
        loc = self.local_of(lat_deg, lon_deg)
        if frame in ABSOLUTE_ALT_FRAMES:
            down = -(alt_m - self.world.home.alt_m)
        elif frame in RELATIVE_ALT_FRAMES:
            down = self.home_ned[2] - alt_m
        elif frame in TERRAIN_ALT_FRAMES:
            down = -alt_m          # the simulated ground is flat at the world's home altitude
        else:
            return None
        return np.array([loc[0], loc[1], down])

    # ------------------------------------------------------------------ home
    def set_home_here(self) -> None:
        """Home = the current position (arming on the ground; DO_SET_HOME param1 = 1)."""
        p = self.est_p_ned.copy()
        self.home_ned = p
        self.home_lat_deg, self.home_lon_deg, self.home_alt_m = self.geodetic(p)
        self.home_set = True
        self.events.home_changed = True

    def set_home(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> None:
        self.home_lat_deg, self.home_lon_deg, self.home_alt_m = lat_deg, lon_deg, float(alt_amsl_m)
        self.home_ned = self.local_of(lat_deg, lon_deg)
        self.home_ned[2] = -(self.home_alt_m - self.world.home.alt_m)
        self.home_set = True
        self.events.home_changed = True

    def home_item(self) -> MissionItem:
        return MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, self.home_lat_deg, self.home_lon_deg, float(self.home_alt_m),
                           frame=mavlink.MAV_FRAME_GLOBAL, seq=0)

    # ------------------------------------------------------------------ modes
    def gcs_heartbeat(self) -> None:
        self._last_gcs_hb = self.time_s

    def set_mode(self, mode: str | int | CopterMode) -> int:
        """MAV_RESULT of a mode change (the endpoint ignores requests during start-up).

        Copter::set_mode (ArduCopter/mode.cpp): an unknown or unavailable mode, a mode
        needing a position while armed without one, or a mode whose init refuses -> FAILED."""
        try:
            new = CopterMode.of(mode)
        except ValueError:
            return mavlink.MAV_RESULT_FAILED
        if new == self.mode:
            return mavlink.MAV_RESULT_ACCEPTED
        if new not in SIMULATED_MODES:
            self.text(f"Mode change to {new.name} failed: not simulated", mavlink.MAV_SEVERITY_WARNING)
            return mavlink.MAV_RESULT_FAILED
        if self.armed and new in REQUIRES_POSITION and not self.ekf_ready:
            self.text(f"Mode change to {new.name} failed: requires position", mavlink.MAV_SEVERITY_WARNING)
            return mavlink.MAV_RESULT_FAILED
        if new == CopterMode.AUTO:
            if len(self.mission) <= 1:
                self.text("Auto: mission empty", mavlink.MAV_SEVERITY_WARNING)
                return mavlink.MAV_RESULT_FAILED
            if self.armed and self.landed and self.mission[1].command != mavlink.MAV_CMD_NAV_TAKEOFF:
                self.text("Auto: Missing Takeoff Cmd", mavlink.MAV_SEVERITY_CRITICAL)
                return mavlink.MAV_RESULT_FAILED
        self._enter(new)
        return mavlink.MAV_RESULT_ACCEPTED

    def _enter(self, mode: CopterMode) -> None:
        self.mode = mode
        self.text(f"Mode {mode.name}")
        p, v = self.est_p_ned, self.est_v_ned
        self.rtl.stop()
        self.land_xy = None
        self.takeoff_state = None       # a take-off belongs to the mode that started it
        self.fc.ref.speed_xy = self.spec.wpnav_speed_mps
        if mode in GUIDED_LIKE or mode in (CopterMode.LAND, CopterMode.ALT_HOLD):
            self.fc.ref.reset(p, v)
            if mode == CopterMode.BRAKE:
                self.fc.ref.set_velocity(np.array([v[0], v[1], 0.0]))
            else:
                self.fc.ref.set_destination(self.stopping_point(p, v))
            self.yaw.hold(self.yaw_rad)
        if mode == CopterMode.GUIDED:
            self.guided = GuidedState()
        elif mode == CopterMode.AUTO:
            self.auto_armed = not self.landed
            self.auto.enter()
        elif mode == CopterMode.RTL:
            self.rtl.start()
        elif mode == CopterMode.LAND:
            self.land_xy = p[:2].copy()

    def stopping_point(self, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        a = self.spec.wpnav_accel_mps2
        return p + v * np.abs(v) / (2.0 * a)

    def hold_here(self) -> None:
        """Hold where the reference can stop (ModeGuided::init on a bad target, end of a mission)."""
        self.fc.ref.set_destination(self.stopping_point(self.fc.ref.p, self.fc.ref.v))
        self.guided = GuidedState()

    # ------------------------------------------------------------------ arming
    def arming_problem(self) -> str | None:
        """Why arming would fail now (None: it would not), also SYS_STATUS's pre-arm bit.

        AP_Arming_Copter::mandatory_gps_checks (ArduCopter/AP_Arming_Copter.cpp): in a mode that
        requires_GPS the pre-arm check fails with "Need Position Estimate" until the EKF has a
        position (copter.position_ok), so a ground station that waits for a healthy pre-arm
        check in GUIDED can arm and take off at once, as on ArduCopter."""
        if not self.booted:
            return "PreArm: GPS: waiting for 3D fix"
        if not self.home_set:
            return "PreArm: home not set"
        if self.mode not in ARMABLE_MODES:
            return "Arm: Mode not armable"
        if self.mode in REQUIRES_POSITION and not self.ekf_ready:
            return "PreArm: Need Position Estimate"
        return None

    def arm(self, force: bool = False) -> int:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        problem = None if force else self.arming_problem()
        if problem:
            self.text(problem, mavlink.MAV_SEVERITY_CRITICAL)
            return mavlink.MAV_RESULT_FAILED
        self.armed = True
        self._armed_at = self.time_s
        self._took_off = False
        if self.landed:
            self.set_home_here()
        self.fc.pos.reset()
        self.fc.ref.reset(self.est_p_ned)
        self.yaw.hold(self.yaw_rad)
        self.text("Arming motors")
        return mavlink.MAV_RESULT_ACCEPTED

    def disarm(self, force: bool = False, reason: str = "") -> int:
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not force and not self.landed:
            self.text("Disarm: not landed (force with 21196)", mavlink.MAV_SEVERITY_CRITICAL)
            return mavlink.MAV_RESULT_FAILED
        self.armed = False
        self.auto_armed = False
        self.takeoff_state = None
        self.text("Disarming motors" + (f": {reason}" if reason else ""))
        return mavlink.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ take-off
    def takeoff(self, alt_m: float) -> int:
        """MAV_CMD_NAV_TAKEOFF to alt_m above home (param7): Mode::do_user_takeoff
        (ArduCopter/takeoff.cpp) FAILs when disarmed, already flying, in a mode without user
        take-off, or for a height not above the current one; GUIDED also needs a position."""
        if not math.isfinite(alt_m) or alt_m <= 0 or alt_m > 1000:
            return mavlink.MAV_RESULT_FAILED
        if not self.armed or self.mode not in USER_TAKEOFF_MODES:
            return mavlink.MAV_RESULT_FAILED
        if not self.ekf_ready:
            self.text("Takeoff: EKF not using GPS yet", mavlink.MAV_SEVERITY_WARNING)
            return mavlink.MAV_RESULT_FAILED
        if not self.landed:
            return mavlink.MAV_RESULT_FAILED     # already flying
        self.start_takeoff(alt_m)
        if self.mode == CopterMode.GUIDED:
            self.guided = GuidedState(GuidedKind.TAKEOFF)
        return mavlink.MAV_RESULT_ACCEPTED

    def start_takeoff(self, alt_m: float) -> None:
        """Once ARMING_DELAY_S has passed since arming, spool up (MOT_SPOOL_TIME) and raise the
        throttle to hover (at 1 / TKOFF_SLEW_TIME per second, Mode::auto_takeoff_run in
        ArduCopter/takeoff.cpp), then climb to alt_m above home."""
        k = self.params
        delay = k.mot_spool_time_s + hover_fraction(self.dyn) * k.tkoff_slew_time_s
        start_s = max(self.time_s, self._armed_at + ARMING_DELAY_S)
        self.takeoff_state = TakeoffState(alt_m, start_s + delay)
        self.fc.pos.reset()
        self.fc.ref.reset(self.est_p_ned)
        self._took_off = True
        self._landed_timer = 0.0

    def _lift_off(self) -> None:
        t = self.takeoff_state
        p = self.est_p_ned
        self.landed = False
        self.fc.pos.reset()
        self.fc.ref.reset(p)
        self.fc.ref.set_destination(np.array([p[0], p[1], self.home_ned[2] - t.alt_m]))

    # ------------------------------------------------------------------ yaw (sim.yaw.YawControl)
    def condition_yaw(self, angle_deg: float, rate_deg_s: float, direction: float, relative: float) -> int:
        """MAV_CMD_CONDITION_YAW like ArduCopter's auto_yaw.set_fixed_yaw."""
        return self.yaw.condition_yaw(angle_deg, rate_deg_s, direction, relative)

    def fixed_yaw(self, angle_rad: float, rate_rad_s: float, direction: int, relative: bool) -> None:
        self.yaw.fixed(angle_rad, rate_rad_s, direction, relative)

    def look_at(self, bearing_rad: float) -> None:
        self.yaw.look_at(bearing_rad)

    # ------------------------------------------------------------------ GUIDED targets
    def guided_target(self, p_ned: np.ndarray | None, v_ned: np.ndarray | None,
                      yaw_rad: float | None = None, yaw_rate: float | None = None,
                      yaw_relative: bool = False) -> bool:
        """A SET_POSITION_TARGET_* in GUIDED (already in local NED). False if ignored."""
        if self.mode != CopterMode.GUIDED:
            return False
        if p_ned is not None and (not np.all(np.isfinite(p_ned)) or p_ned[2] > self.home_ned[2] + 0.01):
            self.text("Guided: target below home ignored", mavlink.MAV_SEVERITY_WARNING)
            self.hold_here()
            return False
        if p_ned is not None:       # also replaces a running take-off, as in ArduCopter
            if self.landed and not self.taking_off:
                return False         # ModeGuided: position targets need the vehicle flying
            self.fc.ref.set_destination(p_ned)
            self.guided = GuidedState()
        elif v_ned is not None:
            if not np.all(np.isfinite(v_ned)):
                self.hold_here()
                return False
            self.fc.ref.set_velocity(v_ned)
            self.guided = GuidedState(GuidedKind.VELOCITY, self.time_s + GUIDED_VEL_TIMEOUT_S)
        if yaw_rad is None and yaw_rate is None and (p_ned is not None or v_ned is not None):
            self.yaw.default_for_target()     # ModeGuided::set_yaw_state_rad without yaw: WP_YAW_BEHAVIOR
        self.yaw.from_target(yaw_rad, yaw_rate, yaw_relative, self.yaw_rad, self.time_s)
        return True

    def reject_guided_target(self) -> None:
        """A malformed or unsupported SET_POSITION_TARGET in GUIDED: stop and hold (ModeGuided::init)."""
        if self.mode == CopterMode.GUIDED:
            self.hold_here()

    def set_speed_xy(self, speed_mps: float) -> None:
        """DO_CHANGE_SPEED / WPNAV_SPEED: the horizontal speed limit from now on."""
        self.fc.ref.speed_xy = float(speed_mps)

    # ------------------------------------------------------------------ mission
    def mission_start(self) -> int:
        """MAV_CMD_MISSION_START after its params were checked: GCS_MAVLINK_Copter::
        handle_MAV_CMD_MISSION_START sets AUTO (FAILED if refused), sets auto_armed and
        starts or resumes the mission (a finished one starts again at item 1)."""
        result = self.set_mode(CopterMode.AUTO)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            return mavlink.MAV_RESULT_FAILED
        self.auto_armed = True
        self.auto.restart_if_complete()
        return mavlink.MAV_RESULT_ACCEPTED

    def set_mission_current(self, seq: int) -> bool:
        if not 0 <= seq < max(len(self.mission), 1):
            return False
        self.auto.set_current(max(seq, 1) if len(self.mission) > 1 else seq)
        return True

    def set_mission(self, items: list[MissionItem]) -> None:
        self.auto.items = items
        if self.auto.current >= len(items):
            self.auto.set_current(0 if len(items) <= 1 else 1)
        self.auto.nav = None

    # ------------------------------------------------------------------ RC, precision landing
    def rc_override(self, sysid: int, values: list[int]) -> None:
        self.rc.override(sysid, values, self.time_s)

    def pilot_climb_rate_mps(self) -> float:
        """The climb rate (m/s, + up) the throttle stick asks for (no RC: throttle 0 = full descent)."""
        k = self.params
        thr = throttle_control(self.rc.pwm(3, self.time_s), k.rc3_min_us, k.rc3_max_us)
        return pilot_climb_rate_mps(thr, k.pilot_speed_up_mps, k.pilot_speed_dn_mps, k.thr_dz)

    def landing_target(self, los_body_frd: np.ndarray, distance_m: float) -> None:
        """A LANDING_TARGET: line of sight (3,) body FRD (any length) and distance (0 = unknown)."""
        if not self.spec.precland_enabled:
            return
        los = np.asarray(los_body_frd, dtype=float)
        n = float(np.linalg.norm(los))
        if not np.all(np.isfinite(los)) or n < 1e-9 or not math.isfinite(distance_m):
            return
        los_ned = self.dyn.state.R_ned_body @ (los / n)
        if distance_m > 0:
            rel = los_ned * distance_m
        else:
            if los_ned[2] < 0.05:
                return
            rel = los_ned * max(self.height_above_home_m(), 0.0) / los_ned[2]
        target = self.est_p_ned + rel
        if not np.all(np.isfinite(target)):
            return
        pl = self.precland
        if pl is None or self.time_s - pl.t > PRECLAND_TIMEOUT_S:
            self.text("PrecLand: Target Found")
            self.precland = PrecLandTarget(target[:2].copy(), self.time_s)
        else:
            pl.xy += 0.5 * (target[:2] - pl.xy)
            pl.t = self.time_s


__all__ = ["Autopilot", "MissionItem", "MODES", "MODE_NAMES", "CopterMode", "hover_fraction",
           "FORCE_MAGIC"]
