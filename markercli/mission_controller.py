"""The fly mission's decisions: a pure controller, ``step(observation) -> decision``.

Every state, threshold, retry, fence and failsafe rule of `markercli fly` lives
here; nothing here opens a socket, reads a clock, sleeps or speaks MAVLink.
The runner (:mod:`markercli.fly`) owns the tick loop, the link, the camera and
the logs: each tick it hands :meth:`MissionController.step` an
:class:`Observation` (vehicle time, telemetry, the markers geolocated from a new
frame, the answer to the last command) and carries out the returned
:class:`Decision` (commands to send, log rows, notes).

    CONNECT -> TAKEOFF -> SEARCH -> APPROACH_GPS -> APPROACH_VISUAL -> ALIGN -> DESCEND | LAND -> DONE
                             \\-> RTL (marker never found)      REACQUIRE (target lost) -> RTL

    a survey (``survey=True``): CONNECT -> TAKEOFF -> SEARCH (one pass, every marker seen into
    :attr:`MissionController.survey`) -> RTL -> DONE

The mission reads as a sequence (take off, search, approach, ...), so it is
written as one generator: each ``yield`` hands the runner this tick's commands
and receives the next observation. :meth:`step` resumes it. Time passes only as
``Observation.time_s`` (vehicle seconds), so a test drives a whole flight in
microseconds with made-up observations.

Safety rules (all here):

- a command the vehicle refuses (or never answers), a bad mission upload, an
  internal error: the mission aborts with ``on_abort`` (default ``hold``);
- Ctrl-C / SIGTERM: ``on_interrupt`` (default ``hold``);
- link lost: no more motion commands; when it comes back, ``failsafe``
  (default ``hold``; ``rtl`` if it was returning already);
- a state over its timeout, or the marker not found: RTL (the thesis: "if the
  drone does not detect the visual marker, it returns to the home position");
- geofence: nothing beyond ``max_distance_m`` of home, below ``min_altitude_m``
  or above ``max_altitude_m`` is ever commanded, and a search plan that
  the fence cannot hold is refused before arming;
- someone else changes the mode (the pilot, a vehicle failsafe): no further commands;
- the camera watchdog: a newest frame older than the camera's ``max_frame_age_s`` (1 s) in a
  state that flies on the camera (CAMERA_STATES) holds at once (CAMERA_HOLD) and asks the
  runner to reopen the source; frames back within ``reopen_timeout_s`` resume the approach,
  else ``on_abort``.

``hold`` needs no pilot: BRAKE (ArduCopter ``ModeBrake::init`` targets the
stopping point and the current altitude; ``ModeBrake::run`` holds them with
zero climb rate and no stick input), then GUIDED (``ModeGuided::init`` starts
the velocity controller at zero velocity: it stops and stays) and one
position target at the point where the vehicle stopped (``pos_control_run``
holds it). ``loiter`` follows the throttle stick (``ModeLoiter::run``): a copter
without RC descends, so it is only used when asked for.
"""

from __future__ import annotations

import enum
import math
import statistics
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any, Iterator

import numpy as np

from markercli import frames, geodesy
from markercli import survey as surveymod
from markercli.config import Camera, MissionConfig
from markercli.vehicle_state import VehicleState  # noqa: F401  (part of the controller's interface)
from markercli.missions import (
    Waypoint,
    WplItem,
    camera_footprint_m,
    fence_problem,
    plan_fence_problem,
    plan_for,
    plan_ne,
    research_plan,
    research_shift_m,
    wpl_items,
)

#: the final centring (DESCEND, the hover that ends the mission) aims at this fraction of
#: tolerance_m: the offset the camera accepts is the final error, and a GPS-only hover wanders
#: (GPS drift, gusts: bench/approach_realistic.py), so the accepted offset must leave room for it
FINAL_AIM = 0.4
#: vehicle seconds of the final centring spent aiming at FINAL_AIM x tolerance_m before the full
#: tolerance_m is accepted (the state's own timeout still ends it): accuracy bought with mission time
TIGHT_S = 20.0
#: fresh frames (taken after the last correction, vehicle still) whose median offset must be
#: within the goal for convergence; the offset those frames predict ACCEPT_HORIZON_S after the
#: newest of them (their median plus their rate in the image times that) must be within it too:
#: the vehicle's own velocity comes from the EKF, which moves with the GPS drift it follows, so
#: a vehicle "still" by telemetry can be sliding over the ground, and the camera sees it
CONVERGE_FRAMES = 4
ACCEPT_HORIZON_S = 0.3
#: in the last this many seconds before a visual state's timeout, convergence takes the old,
#: looser rule (3 fresh frames within tolerance_m, no prediction): tolerance_m met late is a
#: success, a timeout is a return to launch
LAST_CHANCE_S = 20.0
#: ground speed (m/s) under which the vehicle counts as still for convergence: at 0.25 m/s it
#: moves 2.5 cm during a 100 ms camera latency
SETTLED_MPS = 0.1
#: shortest time between two visual corrections (vehicle s)
SERVO_PERIOD_S = 0.3
#: a new visual target is sent when the marker's estimated place moved more than this (m), or
#: half the current goal if that is smaller (a deadband as wide as the goal could stall the loop)
DEADBAND_M = 0.04
#: an unchanged visual target is sent again after this long (vehicle s): packets get lost
RESEND_S = 1.5
#: largest altitude change of one correction (m): the marker stays in view while descending
MAX_ALT_STEP_M = 0.6
#: times the target may be lost (and re-acquired) during one approach
MAX_LOSSES = 3
#: yaw rate asked for in CONDITION_YAW (deg/s)
YAW_RATE_DPS = 30.0
#: re-alignments after the descent before the end is reported as not aligned
FINAL_ALIGNS = 3
#: uploads of the search plan before giving up (each one times out on its own)
UPLOAD_TRIES = 3
#: longest wait (vehicle s) in BRAKE for the vehicle to stop before GUIDED takes the hold
BRAKE_WAIT_S = 6.0
#: "stopped" for the hold: horizontal and vertical speed below this (m/s)
STOPPED_MPS = 0.3
#: LOITER holds height only with the throttle stick near mid (ArduCopter THR_DZ around 1500 us)
RC_THROTTLE_MID_US = (1400, 1600)
#: vehicle seconds to wait for RC_CHANNELS before saying no RC is seen
RC_WAIT_S = 2.0

SAFE_ACTIONS = ("hold", "rtl", "land", "loiter")


class State(str, enum.Enum):
    CONNECT = "CONNECT"
    TAKEOFF = "TAKEOFF"
    SEARCH = "SEARCH"
    APPROACH_GPS = "APPROACH_GPS"
    APPROACH_VISUAL = "APPROACH_VISUAL"
    REACQUIRE = "REACQUIRE"
    CAMERA_HOLD = "CAMERA_HOLD"
    ALIGN = "ALIGN"
    DESCEND = "DESCEND"
    LAND = "LAND"
    RTL = "RTL"
    DONE = "DONE"
    ABORTED = "ABORTED"

    def __str__(self) -> str:
        return self.value


#: the states that fly on the camera: a stale frame there holds the vehicle (the camera watchdog)
CAMERA_STATES = frozenset({State.APPROACH_VISUAL, State.ALIGN, State.DESCEND, State.LAND})

# ---------------------------------------------------------------------------
# Observations
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class MarkerFix:
    """A wanted marker with a pose in one frame, geolocated by the runner.

    vehicle_lat_deg/lon_deg: the vehicle at the frame's time; p_ned_marker_m: the
    marker from the vehicle, metres north/east; p_level_marker_m: the same along the
    heading (forward, right), levelled; height_m: below the camera (levelled);
    p_body_marker_m: as measured, body FRD. info: extra columns for the detections log.
    """

    time_s: float
    marker_id: int
    vehicle_lat_deg: float
    vehicle_lon_deg: float
    p_ned_marker_m: tuple[float, float]
    p_level_marker_m: tuple[float, float]
    height_m: float
    yaw_to_align_deg: float
    lat_deg: float
    lon_deg: float
    p_body_marker_m: tuple[float, float, float] | None = None
    info: dict = field(default_factory=dict)
    #: the marker's altitude (m AMSL) from the vehicle's at the frame's time; None: unknown
    alt_m: float | None = None


@dataclass(frozen=True)
class Ack:
    """The answer to the last command that needs one. kind: 'ok', 'refused' (the vehicle said
    no), 'timeout' (no answer in time), 'link' (link lost), 'interrupted' (Ctrl-C)."""

    command: Any
    kind: str = "ok"
    error: str = ""

    @property
    def ok(self) -> bool:
        return self.kind == "ok"


@dataclass(frozen=True)
class Observation:
    """What the runner saw this tick.

    time_s: vehicle seconds. vehicle: None until position and attitude arrive.
    armed/mode: from HEARTBEAT. fixes: the wanted markers of a new camera frame
    (None: no new frame this tick). rc_throttle_us: RC_CHANNELS throttle (None: no RC seen).
    gps_h_acc_m: the receiver's reported horizontal accuracy (GPS_RAW_INT h_acc; None: unknown).
    error: an error of the runner's own work this tick (ends the mission safely).
    """

    time_s: float
    vehicle: VehicleState | None = None
    armed: bool = False
    mode: str = "UNKNOWN"
    home: tuple[float, float, float] | None = None
    ekf_ready: bool = False
    link_lost: bool = False
    link_timeout_s: float = 3.0
    heartbeats: int = 0
    interrupted: bool = False
    mission_current: int | None = None
    mission_reached: frozenset = frozenset()
    rc_throttle_us: int | None = None
    fixes: tuple[MarkerFix, ...] | None = None
    ack: Ack | None = None
    error: str | None = None
    gps_h_acc_m: float | None = None
    #: vehicle seconds since the newest frame's capture (None: no frame yet); the camera watchdog's input
    frame_age_s: float | None = None


# ---------------------------------------------------------------------------
# Commands (the runner turns each into MAVLink). Those with `needs_ack` block the
# runner until done or failed; the next observation carries the Ack.
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Connect:
    """Wait for the vehicle's HEARTBEAT, ask for the streams, wait for telemetry, fix and home."""
    heartbeat_timeout_s: float
    ready_timeout_s: float
    needs_ack = True


@dataclass(frozen=True)
class SetMode:
    mode: str
    needs_ack = True


@dataclass(frozen=True)
class Arm:
    timeout_s: float
    needs_ack = True


@dataclass(frozen=True)
class Disarm:
    needs_ack = True


@dataclass(frozen=True)
class Takeoff:
    alt_m: float
    timeout_s: float
    needs_ack = True


@dataclass(frozen=True)
class UploadMission:
    """Items of the mission (item 0 = home), as written to plan.waypoints."""
    items: tuple[WplItem, ...]
    timeout_s: float
    needs_ack = True


@dataclass(frozen=True)
class StartMission:
    """AUTO from item 1."""
    needs_ack = True


@dataclass(frozen=True)
class ConditionYaw:
    delta_deg: float
    rate_dps: float
    needs_ack = True


@dataclass(frozen=True)
class GotoGlobal:
    """A GUIDED position target: lat/lon degrees, altitude above home (m); yaw_rad: the heading
    to hold there (rad, clockwise from north), None: the vehicle's own yaw behaviour (WP_YAW_BEHAVIOR)."""
    lat_deg: float
    lon_deg: float
    rel_alt_m: float
    yaw_rad: float | None = None
    needs_ack = False


@dataclass(frozen=True)
class MoveBody:
    """A GUIDED position offset along the current heading (forward, right, down metres); yaw_rad:
    the heading to hold (rad, clockwise from north, absolute), None: the vehicle's own yaw behaviour."""
    forward_m: float
    right_m: float
    down_m: float
    yaw_rad: float | None = None
    needs_ack = False


@dataclass(frozen=True)
class ReopenCamera:
    """Close and reopen the camera source (its frames stopped); no answer."""

    needs_ack = False


@dataclass(frozen=True)
class LandingTarget:
    """LANDING_TARGET (MAV_FRAME_BODY_FRD): angles from the camera centre, distance, FRD offset."""
    angle_x_rad: float
    angle_y_rad: float
    distance_m: float
    p_body_marker_m: tuple[float, float, float]
    needs_ack = False


@dataclass
class Decision:
    """The controller's answer to one observation."""

    commands: list = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    detections: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    done: bool = False
    #: a survey (``survey=True``): the markers surveyed for the first time this tick (markercli.survey.SurveyMarker)
    surveyed: list = field(default_factory=list)


# ---------------------------------------------------------------------------
# Small pure decisions
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Sighting:
    """A wanted marker seen in one frame, geolocated.

    time_s: frame time (vehicle s). north_m, east_m: the marker relative to
    home. p_level_marker_m: horizontal offset of the marker from the vehicle along
    its current heading (forward, right), levelled with roll and pitch.
    height_m: how far below the camera the marker is (levelled).
    yaw_to_align_deg: heading change that aligns the body with the marker +X.
    """

    time_s: float
    marker_id: int
    north_m: float
    east_m: float
    p_level_marker_m: tuple[float, float]
    height_m: float
    yaw_to_align_deg: float
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    p_body_marker_m: tuple[float, float, float] | None = None  # as measured, body FRD (not levelled)

    @property
    def horizontal_m(self) -> float:
        return math.hypot(*self.p_level_marker_m)


@dataclass
class TargetTracker:
    """Confirms a target: `confirm_frames` consecutive frames with a wanted marker whose
    geolocations stay within `gate_m` of their running mean. Frames without a
    consistent sighting restart the count. After confirmation the estimate is the mean
    of the last `window` consistent sightings (robust to the GPS noise of single frames)."""

    confirm_frames: int = 3
    gate_m: float = 1.0
    window: int = 15
    streak: list[Sighting] = field(default_factory=list)
    confirmed_id: int | None = None
    recent: deque = field(default_factory=lambda: deque(maxlen=15))
    misses: int = 0

    def _mean(self, rows) -> tuple[float, float]:
        return (float(np.mean([s.north_m for s in rows])), float(np.mean([s.east_m for s in rows])))

    @property
    def confirmed(self) -> bool:
        return self.confirmed_id is not None

    def estimate_ne(self) -> tuple[float, float] | None:
        if self.recent:
            return self._mean(self.recent)
        if self.streak:
            return self._mean(self.streak)
        return None

    def _closest(self, cands: list[Sighting]) -> Sighting | None:
        ref = self.estimate_ne()
        if not cands or ref is None:
            return cands[0] if cands else None
        return min(cands, key=lambda s: math.hypot(s.north_m - ref[0], s.east_m - ref[1]))

    def update(self, sightings: list[Sighting]) -> Sighting | None:
        """Feed one frame's wanted sightings (possibly empty). Returns the sighting
        accepted for this frame (the consistent one), or None."""
        cands = [s for s in sightings if not self.confirmed or s.marker_id == self.confirmed_id]
        ref = self.estimate_ne()
        chosen = self._closest(cands)
        if chosen is not None and ref is not None and \
                math.hypot(chosen.north_m - ref[0], chosen.east_m - ref[1]) > self.gate_m:
            if self.confirmed:
                self.misses += 1
                return None  # an outlier: the confirmed estimate stands
            self.streak = [chosen]  # not consistent with the streak: it starts a new one
            return None
        if chosen is None:
            self.misses += 1
            if not self.confirmed:
                self.streak = []
            return None
        self.misses = 0
        if self.confirmed:
            self.recent.append(chosen)
            return chosen
        if self.streak and chosen.marker_id != self.streak[-1].marker_id:
            self.streak = []
        self.streak.append(chosen)
        if len(self.streak) >= self.confirm_frames:
            self.confirmed_id = chosen.marker_id
            self.recent = deque(self.streak, maxlen=self.window)
        return chosen

    def reset_confirmation(self) -> None:
        """Forget the confirmation (target lost): it has to be confirmed again."""
        self.confirmed_id = None
        self.streak = []
        self.recent.clear()
        self.misses = 0


@dataclass(frozen=True)
class VisualStep:
    """What the visual approach does next: done, or move by (forward, right, down) metres."""

    done: bool
    forward_m: float = 0.0
    right_m: float = 0.0
    down_m: float = 0.0
    reason: str = ""


def visual_step(p_level_markers_m: list[tuple[float, float]], tolerance_m: float, max_step_m: float,
                rel_alt_m: float, target_alt_m: float, alt_tolerance_m: float = 0.15) -> VisualStep:
    """Next closed-loop step from the fresh (post-settle) horizontal offsets of the marker.

    Uses their median (one bad frame does not move the vehicle). Done when the
    median horizontal offset is within `tolerance_m` and the altitude within
    `alt_tolerance_m` of `target_alt_m`; otherwise a move by the offset
    (clipped to `max_step_m` horizontally) and the altitude difference.
    """
    if not p_level_markers_m:
        raise ValueError("visual_step needs at least one offset")
    f = statistics.median(o[0] for o in p_level_markers_m)
    r = statistics.median(o[1] for o in p_level_markers_m)
    h = math.hypot(f, r)
    dz = rel_alt_m - target_alt_m  # positive: too high, move down
    if h <= tolerance_m and abs(dz) <= alt_tolerance_m:
        return VisualStep(True, reason=f"horizontal offset {h:.3f} m <= tolerance {tolerance_m:g} m")
    if h > max_step_m:
        f, r = f * max_step_m / h, r * max_step_m / h
    return VisualStep(False, f, r, dz, reason=f"horizontal offset {h:.3f} m, altitude error {dz:+.2f} m")


def offset_velocity_fr(sightings: list[Sighting]) -> tuple[float, float]:
    """How fast the marker moves in the (levelled) camera offsets of `sightings` (forward,
    right m/s): the least-squares slope of each over frame time. That is the vehicle's true
    motion over the marker (reversed), which no GPS drift hides. (0, 0) for fewer than 2 frames
    or no time between them."""
    if len(sightings) < 2:
        return 0.0, 0.0
    t = np.array([s.time_s for s in sightings], dtype=float)
    t = t - t.mean()
    den = float(t @ t)
    if den <= 0:
        return 0.0, 0.0
    o = np.array([s.p_level_marker_m for s in sightings], dtype=float)
    v = (t @ (o - o.mean(axis=0))) / den
    return float(v[0]), float(v[1])


def offset_rate_mps(sightings: list[Sighting]) -> float:
    """The speed of :func:`offset_velocity_fr` (m/s)."""
    return math.hypot(*offset_velocity_fr(sightings))


def predicted_offset_m(sightings: list[Sighting], horizon_s: float) -> float:
    """The horizontal offset `horizon_s` after the newest of `sightings`: their median offset
    (at their median time) moved along their rate in the image."""
    vf, vr = offset_velocity_fr(sightings)
    f = statistics.median(s.p_level_marker_m[0] for s in sightings)
    r = statistics.median(s.p_level_marker_m[1] for s in sightings)
    dt = sightings[-1].time_s - statistics.median(s.time_s for s in sightings) + horizon_s
    return math.hypot(f + vf * dt, r + vr * dt)


def search_finished(reached: set[int], current_seq: int | None, last_seq: int, near_last: bool) -> bool:
    """The AUTO search is over: the last item was reached (MISSION_ITEM_REACHED), or the
    vehicle is on the last item and within reach of it (a lost MISSION_ITEM_REACHED)."""
    return last_seq in reached or (current_seq == last_seq and near_last)


def heading_error_deg(yaw_rad: float, target_yaw_rad: float) -> float:
    return frames.wrap_180(math.degrees(yaw_rad - target_yaw_rad))


def landing_target_of(p_body_marker_m: tuple[float, float, float]) -> LandingTarget | None:
    """LANDING_TARGET for a marker at `p_body_marker_m` (body FRD, metres), as ArduPilot's
    precision landing reads it (AC_PrecLand_Companion: the line of sight
    (-tan(angle_y), tan(angle_x), 1) ~ (forward, right, down) / down). None above the horizon."""
    fwd, right, down = p_body_marker_m
    if down <= 0:
        return None
    return LandingTarget(math.atan2(right, down), math.atan2(-fwd, down),
                         math.sqrt(fwd * fwd + right * right + down * down), (fwd, right, down))


def rc_problem(rc_throttle_us: int | None) -> str | None:
    """Why LOITER would not hold height (ModeLoiter::run takes the climb rate from the
    throttle stick): no RC seen, or the throttle far from mid. None: RC looks usable."""
    if rc_throttle_us is None:
        return "no RC seen (RC_CHANNELS)"
    lo, hi = RC_THROTTLE_MID_US
    if not lo <= rc_throttle_us <= hi:
        return f"the RC throttle is at {rc_throttle_us} us, not near mid"
    return None


# ---------------------------------------------------------------------------
# Flow control inside the mission generator
# ---------------------------------------------------------------------------


class MissionAbort(Exception):
    """A refused or failed command, a bad plan, an internal error: abort with on_abort."""


class PreflightRefused(MissionAbort):
    """A pre-flight check failed: nothing was armed."""


class Interrupted(Exception):
    """Ctrl-C / SIGTERM."""


class LinkLost(Exception):
    pass


class CameraStale(Exception):
    """The newest frame is older than the camera's max_frame_age_s while the mission flies on it."""


class StateTimeout(Exception):
    pass


class PilotOverride(Exception):
    """Someone else changed the flight mode: stop commanding the vehicle at once."""


Gen = Iterator  # a mission step: yields command lists, receives observations


# long: the mission is one generator sequence over one shared state (home, plan, tracker, expected mode)
class MissionController:
    """The mission as a pure state machine. camera: the frame geometry (for the lawnmower
    line spacing). land: land on the marker instead of hovering (default: mission.land).
    survey: fly the search plan only (one pass, no approach), geolocate every marker of the
    dictionary seen into :attr:`survey` (markercli.survey.Survey), then return to launch.

    Longer than 300 lines on purpose: the mission is one generator sequence over one
    shared state (home, plan, tracker, the mode it expects); splitting it would scatter
    that state. The pure rules it uses (tracker, visual step, fence, RC check) and the
    visual servo loop (:class:`_VisualLoop`) live outside it.
    """

    def __init__(self, mission: MissionConfig, camera: Camera, *, land: bool | None = None,
                 connect_timeout_s: float | None = None, survey: bool = False):
        if mission.auto_altitude:
            raise ValueError("mission altitude_m is 'auto': resolve it first (markercli.search_altitude.resolve)")
        self.m = mission
        self.camera = camera
        self.search_flown_m = 0.0  # horizontal metres flown in SEARCH (summary.json's search area per minute)
        self.land = mission.land if land is None else land
        self.surveying = survey
        self.survey: surveymod.Survey | None = None  # made at CONNECT (its origin is home)
        self.connect_timeout_s = connect_timeout_s or mission.timeouts.connect_s
        self.tracker = TargetTracker(mission.confirm_frames, mission.gate_m)
        self.state = State.CONNECT
        self.state_t0 = 0.0
        self.state_times: list[dict] = [{"state": "CONNECT", "t_s": 0.0, "reason": "start"}]
        self.home: tuple[float, float, float] | None = None
        self.plan: list[Waypoint] = []
        self.obs: Observation | None = None
        self.last_sighting: Sighting | None = None
        self.final_sighting: Sighting | None = None
        self.converged: list[Sighting] = []
        self.frames_seen = 0
        self.frames_without_target = 0
        self.airborne = False
        self.connected = False
        self.link_was_lost = False
        self.expected_mode: str | None = None
        self.losses = 0
        self.success = False
        self.reason = ""
        self.safe_action: str | None = None  # what the vehicle was told on the way out
        self._stopping = False
        self._accepted: Sighting | None = None
        #: the heading (rad, clockwise from north) ALIGN turned to: every later position target holds it
        self.hold_yaw_rad: float | None = None
        #: the heading error left at DONE or after landing (deg; None: not measured), and whether within yaw_tolerance_deg
        self.final_yaw_error_deg: float | None = None
        self._out = Decision()
        self._gen = self._main()
        next(self._gen)
        self.finished = False

    # ---- the interface ------------------------------------------------------

    def step(self, obs: Observation) -> Decision:
        """Feed one observation; returns this tick's commands, log rows and notes."""
        if self.finished:
            return Decision(done=True)
        self._out = Decision()
        try:
            self._out.commands = list(self._gen.send(obs))
        except StopIteration:
            self.finished = True
            self._out.done = True
        return self._out

    @property
    def stopping(self) -> bool:
        """Making the vehicle safe (a second Ctrl-C must not cut that short)."""
        return self._stopping

    @property
    def now(self) -> float:
        return self.obs.time_s if self.obs is not None else 0.0

    def ne_of(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        n, e, _ = geodesy.ned_from_geodetic(lat_deg, lon_deg, self.home[2], *self.home)
        return float(n), float(e)

    def target_distance_m(self) -> float | None:
        """Horizontal distance from the vehicle to the confirmed marker's estimate."""
        tel = self.obs.vehicle if self.obs else None
        est = self.tracker.estimate_ne() if self.tracker.confirmed else None
        if est is None or tel is None or self.home is None:
            return None
        n, e = self.ne_of(tel.lat_deg, tel.lon_deg)
        return math.hypot(est[0] - n, est[1] - e)

    # ---- plumbing -------------------------------------------------------------

    def _event(self, row: dict) -> None:
        self._out.events.append({"t_s": self.now, **row})

    def _note(self, line: str) -> None:
        self._out.notes.append(line)

    def _transition(self, new: State, reason: str) -> None:
        self._event({"from": str(self.state), "to": str(new), "reason": reason})
        self.state_times.append({"state": str(new), "t_s": self.now, "reason": reason})
        self._note(f"{self.state} -> {new}: {reason}")
        self.state = new
        self.state_t0 = self.now

    def _observe(self, obs: Observation) -> None:
        """Take in one observation: the safety checks first, then the camera's markers."""
        self.obs = obs
        self._accepted = None
        if obs.error is not None and not self._stopping:
            raise MissionAbort(obs.error)
        if obs.interrupted and not self._stopping:
            raise Interrupted()
        if obs.link_lost and not self._stopping:
            raise LinkLost(f"link lost in {self.state}: nothing heard from the vehicle for "
                           f"{obs.link_timeout_s:g} s")
        tel = obs.vehicle
        if tel is not None and self.expected_mode is not None and tel.mode != self.expected_mode:
            raise PilotOverride(f"the vehicle switched to {tel.mode} in {self.state} (expected "
                                f"{self.expected_mode}): the pilot or a vehicle failsafe has control")
        self._watch_camera(obs)
        if obs.fixes is not None and self.home is not None:
            self._take_frame(obs.fixes)

    def _take_frame(self, fixes: tuple[MarkerFix, ...]) -> None:
        self.frames_seen += 1
        sightings = []
        for fx in fixes:
            vn, ve = self.ne_of(fx.vehicle_lat_deg, fx.vehicle_lon_deg)
            s = Sighting(fx.time_s, fx.marker_id, vn + fx.p_ned_marker_m[0], ve + fx.p_ned_marker_m[1], fx.p_level_marker_m,
                         fx.height_m, fx.yaw_to_align_deg, fx.lat_deg, fx.lon_deg, fx.p_body_marker_m)
            why = fence_problem(s.north_m, s.east_m, self.m.altitude_m, self.m.max_distance_m, 0.0)
            self._out.detections.append({
                "t_s": fx.time_s, "state": str(self.state), "marker_id": fx.marker_id, "marker_north_m": s.north_m,
                "marker_east_m": s.east_m, "marker_lat": fx.lat_deg, "marker_lon": fx.lon_deg,
                "offset_forward_m": fx.p_level_marker_m[0], "offset_right_m": fx.p_level_marker_m[1], "height_m": fx.height_m,
                "yaw_to_align_deg": fx.yaw_to_align_deg, **fx.info, "vehicle_north_m": vn, "vehicle_east_m": ve,
                "discarded": why})
            if why is None:
                sightings.append(s)
                self._survey_take(s, fx)
        accepted = self.tracker.update(sightings)
        self._accepted = accepted
        if accepted is not None:
            self.last_sighting = accepted
            self.frames_without_target = 0
        else:
            self.frames_without_target += 1

    def _survey_take(self, s: Sighting, fx: MarkerFix) -> None:
        """A survey: the sighting into :attr:`survey`; a marker surveyed by it goes into the decision."""
        if self.survey is None:
            return
        down = None if fx.alt_m is None else self.home[2] - fx.alt_m
        new = self.survey.add(surveymod.SurveySighting(
            fx.time_s, fx.marker_id, s.north_m, s.east_m, down, fx.info.get("distance_m"), self.obs.gps_h_acc_m))
        if new is not None:
            self._out.surveyed.append(new)
            self._event({"state": str(self.state), "surveyed": new.row()})

    def _tick(self, commands: list | None = None) -> Gen:
        """One tick: send `commands`, take the next observation. Returns its accepted sighting.
        Once aligned, every position target carries the aligned heading (:meth:`_with_heading`)."""
        obs = yield [self._with_heading(c) for c in commands or []]
        self._observe(obs)
        return self._accepted

    def _with_heading(self, cmd):
        """A position target with the held heading: without one, ArduCopter's GUIDED falls back to
        WP_YAW_BEHAVIOR (ModeGuided::set_yaw_state_rad) and undoes the alignment."""
        if self.hold_yaw_rad is not None and isinstance(cmd, (GotoGlobal, MoveBody)) and cmd.yaw_rad is None:
            return replace(cmd, yaw_rad=self.hold_yaw_rad)
        return cmd

    def _call(self, cmd, must: bool = True) -> Gen:
        """Send a command that needs an answer; returns the Ack (MissionAbort if refused and `must`)."""
        obs = yield [cmd]
        ack = obs.ack if obs.ack is not None else Ack(cmd, "timeout", "no answer")
        if ack.kind == "interrupted" and not self._stopping:
            raise Interrupted()
        if ack.kind == "link" and not self._stopping:
            raise LinkLost(ack.error)
        self._observe(obs)
        if not ack.ok and must:
            raise MissionAbort(ack.error)
        return ack

    def _set_mode(self, mode: str) -> Gen:
        """Command a mode and remember it: a different mode later means the pilot (or the
        vehicle's own failsafe) took over, and the mission stops commanding."""
        self.expected_mode = None
        yield from self._call(SetMode(mode))
        self.expected_mode = mode

    def _wait_s(self, seconds: float) -> Gen:
        t_end = self.now + seconds
        while self.now < t_end:
            yield from self._tick()

    def _wait_until(self, cond, limit_s: float, what: str) -> Gen:
        t0 = self.now
        while not cond():
            yield from self._tick()
            if self.now - t0 > limit_s:
                raise StateTimeout(f"timed out after {limit_s:g} s waiting for {what}")

    def _tel(self) -> VehicleState:
        return self.obs.vehicle

    # ---- the mission -----------------------------------------------------------

    def _main(self) -> Gen:
        obs = yield []
        self.obs = obs
        success, reason = False, ""
        try:
            yield from self._connect()
            self._preflight()
            yield from self._takeoff()
            if self.surveying:
                yield from self._search_pass(self.plan, "")
                found = self.survey.markers()
                yield from self._rtl(f"survey: the search plan is flown, {len(found)} markers surveyed")
                success, reason = True, f"survey: {len(found)} markers surveyed, returned to launch"
                self._transition(State.DONE, reason)
            elif not (yield from self._search()):
                yield from self._rtl("marker not found during the search")
                reason = "marker not found: returned to launch"
            else:
                reason = yield from self._approach_watched()
                why = self.not_aligned()
                success = why is None
                if why is not None:
                    reason = f"{why}; {reason}"
                self._transition(State.DONE if success else State.ABORTED, reason)
        except Interrupted:
            reason = yield from self._safe_stop(self.m.on_interrupt, "interrupted (Ctrl-C / SIGTERM)")
        except LinkLost as exc:
            if self.home is None:
                self._transition(State.ABORTED, str(exc))
                reason = str(exc)
            else:
                reason = yield from self._on_link_lost(str(exc))
        except StateTimeout as exc:
            reason = yield from self._timed_out(str(exc))
        except PilotOverride as exc:
            self.expected_mode = None
            self._transition(State.ABORTED, str(exc))
            reason = f"{exc}; markercli sent no further commands"
        except Exception as exc:  # noqa: BLE001 - a refusal or a bug mid-flight must still leave the vehicle safe
            what = str(exc) if isinstance(exc, MissionAbort) else f"internal error: {type(exc).__name__}: {exc}"
            reason = yield from self._safe_stop(self.m.on_abort, f"mission aborted: {what}")
        self.success, self.reason = success, reason

    def _connect(self) -> Gen:
        yield from self._call(Connect(self.connect_timeout_s, self.m.timeouts.connect_s))
        self.connected = True
        self.home = self.obs.home
        self._event({"home": list(self.home)})
        if self.surveying:
            self.survey = surveymod.Survey(self.home, min_sightings=self.m.confirm_frames)
        tel = self._tel()
        if tel is not None and tel.armed and tel.rel_alt_m > 0.5:
            self.airborne = True
        if "loiter" in (self.m.failsafe, self.m.on_interrupt, self.m.on_abort):
            yield from self._wait_until_or(lambda: self.obs.rc_throttle_us is not None, RC_WAIT_S)
            why = rc_problem(self.obs.rc_throttle_us)
            if why:
                self._note(f"warning: loiter is chosen as a safe action but {why}: ArduCopter's LOITER "
                           f"follows the throttle stick and a copter without RC descends (use hold)")
        self._transition(State.TAKEOFF, f"vehicle ready, home {self.home[0]:.7f}, {self.home[1]:.7f}")

    def _wait_until_or(self, cond, limit_s: float) -> Gen:
        t0 = self.now
        while not cond() and self.now - t0 <= limit_s:
            yield from self._tick()

    def _preflight(self) -> None:
        """The search plan and the fence checks, before anything is armed."""
        m = self.m
        if m.altitude_m > m.max_altitude_m:
            raise PreflightRefused(f"pre-flight check: the mission altitude {m.altitude_m:g} m is above "
                                   f"max_altitude_m {m.max_altitude_m:g} m")
        tel = self._tel()
        start = self.ne_of(tel.lat_deg, tel.lon_deg) if tel is not None else (0.0, 0.0)
        self.plan = plan_for(m, self.home[0], self.home[1], self.camera, start)
        why = plan_fence_problem(self.plan, m.max_distance_m, m.min_altitude_m, m.max_altitude_m)
        if why:
            raise PreflightRefused(f"pre-flight check: the search plan is outside the geofence: {why}")

    def _takeoff(self) -> Gen:
        lim, alt = self.m.timeouts.takeoff_s, self.m.altitude_m
        tel = self._tel()
        flying = bool(tel and tel.armed and tel.rel_alt_m > 0.8 * alt)
        if not flying and not self.obs.armed and not self.obs.ekf_ready:
            # GUIDED and arming only once the EKF uses GPS: ArduCopter refuses GUIDED without a
            # position and the take-off before, and disarms again after DISARM_DELAY
            self._note("waiting for the vehicle's EKF to use GPS (EKF_STATUS_REPORT)")
            yield from self._wait_until(lambda: self.obs.ekf_ready, self.m.timeouts.connect_s,
                                        "the EKF to use GPS")
        yield from self._set_mode("GUIDED")
        if not flying:
            yield from self._arm_and_take_off(alt, lim)
            self.airborne = True
            yield from self._wait_until(lambda: (t := self._tel()) is not None and t.rel_alt_m >= 0.92 * alt,
                                        lim, f"take-off to {alt:g} m")
        self.airborne = True
        self._transition(State.SEARCH, f"at {self._tel().rel_alt_m:.1f} m")

    def _arm_and_take_off(self, alt: float, lim: float) -> Gen:
        for attempt in range(3):
            if not self.obs.armed:
                yield from self._call(Arm(lim))
            ack = yield from self._call(Takeoff(alt, lim), must=False)
            if ack.ok:
                return
            # ArduPilot disarms DISARM_DELAY after arming without a take-off (a lost
            # command, a slow link): arm again; any other refusal stands
            yield from self._wait_s(0.5)
            tel = self._tel()
            if self.obs.armed or attempt == 2 or tel is None or tel.rel_alt_m > 0.3:
                raise MissionAbort(ack.error)
            self._note(f"the vehicle disarmed before taking off ({ack.error}): arming again")

    def _upload(self, items: tuple[WplItem, ...]) -> Gen:
        for attempt in range(UPLOAD_TRIES):
            ack = yield from self._call(UploadMission(items, 20.0), must=False)
            if ack.ok:
                return
            if ack.kind != "timeout" or attempt == UPLOAD_TRIES - 1:
                raise MissionAbort(ack.error)
            self._note(f"mission upload: {ack.error}; uploading again")

    def _search(self) -> Gen:
        """The planned search; when it ends without the marker, a second pass with the tracks
        shifted by half a line spacing (missions.research_plan), then give up (False)."""
        if (yield from self._search_pass(self.plan, "")):
            return True
        tel = self._tel()
        plan2 = research_plan(self.m, self.home[0], self.home[1], self.camera, self.ne_of(tel.lat_deg, tel.lon_deg))
        why = plan_fence_problem(plan2, self.m.max_distance_m, self.m.min_altitude_m, self.m.max_altitude_m)
        if why:
            self._note(f"no second search pass: it would leave the geofence ({why})")
            return False
        shift_m = research_shift_m(self.m, self.camera)
        h_acc = self.obs.gps_h_acc_m
        self._event({"state": "SEARCH", "second_pass": len(plan2), "shift_m": shift_m, "gps_h_acc_m": h_acc})
        said = f"; the receiver reports {h_acc:.2f} m, a drift does not show in it" if h_acc else ""
        self._note(f"marker not seen in the first pass: searching again with the tracks shifted {shift_m:.2f} m "
                   f"(half a line spacing) to both sides, for a GPS error{said} ({len(plan2)} waypoints)")
        yield from self._set_mode("GUIDED")  # stop and hold while the new plan goes up
        yield from self._tick([self._hold_here_cmd()])
        return (yield from self._search_pass(plan2, " (second pass)"))

    def _search_pass(self, plan: list[Waypoint], what: str) -> Gen:
        """Fly one search plan in AUTO until the marker is confirmed (True) or the plan is over (False)."""
        items = tuple(wpl_items(self.home[0], self.home[1], self.home[2], plan, self.m.speed_mps))
        yield from self._upload(items)
        self._note(f"search plan{what}: {len(plan)} waypoints uploaded ({self.m.pattern})")
        self.expected_mode = None
        yield from self._call(StartMission())
        self.expected_mode = "AUTO"
        last = len(items) - 1
        reached_before = set(self.obs.mission_reached)  # MISSION_ITEM_REACHED of an earlier pass
        was = None
        while True:
            yield from self._tick()
            if (t := self._tel()) is not None:
                ne = self.ne_of(t.lat_deg, t.lon_deg)
                if was is not None:
                    self.search_flown_m += math.hypot(ne[0] - was[0], ne[1] - was[1])
                was = ne
            if self.tracker.confirmed and not self.surveying:
                est = self.tracker.estimate_ne()
                self._transition(State.APPROACH_GPS, f"marker {self.tracker.confirmed_id} confirmed in "
                                 f"{self.m.confirm_frames} frames at {est[0]:.2f} N, {est[1]:.2f} E of home{what}")
                return True
            tel, lw = self._tel(), plan[-1]
            n, e = self.ne_of(tel.lat_deg, tel.lon_deg)
            near = math.hypot(n - lw.north_m, e - lw.east_m) < 0.7 and tel.ground_speed_mps < 0.5
            if search_finished(set(self.obs.mission_reached) - reached_before, self.obs.mission_current, last, near):
                # one more moment for a streak in progress
                yield from self._wait_until_or(lambda: self.tracker.confirmed and not self.surveying, 1.0)
                if self.tracker.confirmed and not self.surveying:
                    continue
                return False
            if self.now - self.state_t0 > self.m.timeouts.search_s:
                return False

    def _hold_here_cmd(self) -> GotoGlobal:
        tel = self._tel()
        return GotoGlobal(tel.lat_deg, tel.lon_deg, max(tel.rel_alt_m, self.m.min_altitude_m))

    def _goto_ne(self, n: float, e: float, alt: float) -> GotoGlobal | None:
        why = fence_problem(n, e, alt, self.m.max_distance_m, self.m.min_altitude_m, self.m.max_altitude_m)
        if why:
            self._event({"discarded_target": [n, e, alt], "reason": why})
            return None
        lat, lon = geodesy.offset_ned(self.home[0], self.home[1], n, e)
        return GotoGlobal(lat, lon, alt)

    def _approach(self) -> Gen:
        yield from self._set_mode("GUIDED")
        while True:
            yield from self._approach_gps()
            if not (yield from self._approach_visual(self.m.altitude_m, State.APPROACH_VISUAL)):
                yield from self._reacquire()
                continue
            self._transition(State.ALIGN, "centred over the marker")
            if not (yield from self._align()):
                continue
            if self.land:
                self._transition(State.LAND, "landing on the marker with LANDING_TARGET")
                return (yield from self._land())
            done = yield from self._descend()
            if done is not None:
                return done

    def _descend(self) -> Gen:
        """DESCEND to final_altitude_m, re-aligning (at most FINAL_ALIGNS times) while the frames that
        showed convergence see the yaw off by more than half yaw_tolerance_deg. None: lost, start over."""
        self._transition(State.DESCEND, f"descending to {self.m.final_altitude_m:g} m")
        if not (yield from self._approach_visual(self.m.final_altitude_m, State.DESCEND)):
            yield from self._reacquire()
            return None
        for _ in range(FINAL_ALIGNS):
            # the frames that showed convergence also tell the yaw: no extra wait (drift)
            err = statistics.median(x.yaw_to_align_deg for x in self.converged)
            if abs(err) <= 0.5 * self.m.yaw_tolerance_deg:
                break
            self._transition(State.ALIGN, f"yaw off by {err:.1f} deg after the descent")
            if not (yield from self._align()):
                return None
            self._transition(State.DESCEND, "re-centring after the final alignment")
            if not (yield from self._approach_visual(self.m.final_altitude_m, State.DESCEND)):
                yield from self._reacquire()
                return None
        c = self.converged  # the frames that showed convergence: their median
        last = c[-1]
        med = statistics.median
        s = Sighting(last.time_s, last.marker_id, med(x.north_m for x in c), med(x.east_m for x in c),
                     (med(x.p_level_marker_m[0] for x in c), med(x.p_level_marker_m[1] for x in c)),
                     med(x.height_m for x in c), med(x.yaw_to_align_deg for x in c), last.lat_deg, last.lon_deg)
        self.final_sighting = s
        self.final_yaw_error_deg = s.yaw_to_align_deg
        return (f"hovering {self._tel().rel_alt_m:.2f} m above home over marker {self.tracker.confirmed_id}, "
                f"offset {s.horizontal_m:.3f} m, yaw to align {s.yaw_to_align_deg:+.1f} deg")

    def not_aligned(self) -> str | None:
        """Why the end is not DONE: the heading left is off by more than yaw_tolerance_deg (None: aligned,
        or not measured)."""
        e, tol = self.final_yaw_error_deg, self.m.yaw_tolerance_deg
        if e is None or abs(e) <= tol:
            return None
        return f"not aligned: the heading is {e:+.1f} deg off the marker's +X axis (yaw_tolerance_deg {tol:g})"

    def _approach_gps(self) -> Gen:
        lim = self.m.timeouts.approach_gps_s
        t0, nxt = self.now, -math.inf
        cmds: list = []
        while True:
            yield from self._tick(cmds)
            cmds = []
            est = self.tracker.estimate_ne()
            tel = self._tel()
            n, e = self.ne_of(tel.lat_deg, tel.lon_deg)
            if self.now >= nxt:
                nxt = self.now + 1.0
                goto = self._goto_ne(est[0], est[1], self.m.altitude_m)
                if goto is None:
                    raise MissionAbort("the marker's estimated position is outside the geofence")
                cmds = [goto]
            d = math.hypot(est[0] - n, est[1] - e)
            if d < 0.5 and tel.ground_speed_mps < 0.3 and abs(tel.rel_alt_m - self.m.altitude_m) < 0.4:
                self._transition(State.APPROACH_VISUAL, f"over the GPS estimate ({d:.2f} m)")
                return
            if self.now - t0 > lim:
                raise StateTimeout(f"APPROACH_GPS took longer than {lim:g} s")

    def _fresh_sightings(self, after_t: float, n: int, limit_s: float) -> Gen:
        """Collect `n` accepted sightings from frames taken after `after_t` (None: target lost)."""
        got: list[Sighting] = []
        t0 = self.now
        while len(got) < n:
            s = yield from self._tick()
            if s is not None and s.time_s > after_t:
                got.append(s)
            if self.frames_without_target >= self.m.lost_frames:
                return None
            if self.now - t0 > limit_s:
                return got or None
        return got

    def _settled(self) -> bool:
        tel = self._tel()
        return tel is not None and tel.ground_speed_mps < SETTLED_MPS and abs(tel.v_ned_mps[2]) < 0.2

    def _approach_visual(self, target_alt: float, state: State) -> Gen:
        """Closed loop to within tolerance_m at target_alt. False: the target was lost.

        The marker's place in the vehicle's own local frame is the median geolocation of the
        newest frames (each from the pose interpolated at its frame's time, so the vehicle's
        motion does not matter). The vehicle is sent there with a body-frame offset whenever
        that place moves by more than DEADBAND_M from the last target (GPS drift, wind), the
        altitude stepping by at most MAX_ALT_STEP_M so the marker stays in view. Converged when
        the measured offsets of the newest frames (camera only, no GPS) are within the goal,
        the altitude within 0.15 m, and the vehicle has stopped.
        """
        lim = self.m.timeouts.approach_visual_s if state is State.APPROACH_VISUAL else self.m.timeouts.descend_s
        loop = _VisualLoop(self, target_alt, state, lim)
        t0 = self.now
        cmds: list = []
        while True:
            if self.now - t0 > lim:
                raise StateTimeout(f"{state} took longer than {lim:g} s")
            s = yield from self._tick(cmds)
            cmds = []
            if self.frames_without_target >= self.m.lost_frames:
                self._transition(State.REACQUIRE, f"marker lost in {state} ({self.frames_without_target} "
                                 f"frames without it)")
                yield from self._tick([self._hold_here_cmd()])
                return False
            if s is None:
                continue
            verdict = loop.take(s)
            if verdict is True:
                return True
            if verdict is not None:
                cmds = [verdict]

    def _reacquire(self) -> Gen:
        """Hold, climb to the search altitude over the last estimate, wait for re-confirmation.
        Gives up (-> RTL) after timeouts.reacquire_s, or when the marker was lost MAX_LOSSES times."""
        self.losses += 1
        if self.losses > MAX_LOSSES:
            raise StateTimeout(f"marker lost {self.losses} times during the approach: giving up")
        lim = self.m.timeouts.reacquire_s
        est = self.tracker.estimate_ne()
        self.tracker.reset_confirmation()
        t0, nxt = self.now, -math.inf
        cmds: list = []
        while not self.tracker.confirmed:
            if self.now >= nxt:
                nxt = self.now + 1.0
                goto = self._goto_ne(est[0], est[1], self.m.altitude_m) if est is not None else None
                cmds = [goto or self._hold_here_cmd()]
            yield from self._tick(cmds)
            cmds = []
            if self.now - t0 > lim:
                raise StateTimeout(f"marker not re-acquired within {lim:g} s")
        self._transition(State.APPROACH_GPS, f"marker {self.tracker.confirmed_id} re-acquired")

    def _yaw_error_now(self, n: int = 3) -> Gen:
        fresh = yield from self._fresh_sightings(self.now, n, 4.0)
        if not fresh:
            return None
        return statistics.median(s.yaw_to_align_deg for s in fresh)

    def _align(self) -> Gen:
        """CONDITION_YAW relative by the measured yaw_to_align_deg; ATTITUDE checks the turn;
        repeated (3 tries) until the camera agrees within half the yaw tolerance.
        False: the marker went out of view (re-acquired here, the caller starts over)."""
        lim = self.m.timeouts.align_s
        t0 = self.now
        for _attempt in range(3):
            delta = yield from self._yaw_error_now()
            if delta is None:
                self._transition(State.REACQUIRE, "marker out of view while aligning")
                yield from self._tick([self._hold_here_cmd()])
                yield from self._reacquire()
                return False
            if abs(delta) <= self.m.yaw_tolerance_deg * 0.5:
                self._event({"state": "ALIGN", "aligned_deg": delta})
                self.hold_yaw_rad = frames.wrap_pi(self._tel().yaw_rad + math.radians(delta))
                return True
            target = self._tel().yaw_rad + math.radians(delta)
            self.hold_yaw_rad = frames.wrap_pi(target)
            ack = yield from self._call(ConditionYaw(delta, YAW_RATE_DPS), must=False)
            if ack.kind == "timeout":
                # no COMMAND_ACK (lost packets): the turn may or may not have happened, and a
                # relative turn must not be repeated blindly: measure again with the camera
                self._event({"state": "ALIGN", "condition_yaw_deg": delta, "unanswered": ack.error})
                yield from self._wait_s(abs(delta) / YAW_RATE_DPS + 1.0)
                continue
            if not ack.ok:
                raise MissionAbort(ack.error)
            self._event({"state": "ALIGN", "condition_yaw_deg": delta})
            t_turn, turn_s = self.now, abs(delta) / YAW_RATE_DPS + 1.0

            def turned(target=target, t_turn=t_turn, turn_s=turn_s) -> bool:
                # ATTITUDE: at the expected heading, or the turn is over (the vehicle may count a
                # relative turn from its yaw target rather than its yaw); the camera then re-checks
                tel = self._tel()
                still = tel.yaw_rate_rps is None or abs(tel.yaw_rate_rps) < math.radians(2)
                return still and (abs(heading_error_deg(tel.yaw_rad, target)) < 1.0 or self.now - t_turn > turn_s)

            yield from self._wait_until(turned, max(1.0, lim - (self.now - t0)), "the yaw turn (ATTITUDE)")
        self._event({"state": "ALIGN", "note": "3 turns done"})
        return True

    def _land(self) -> Gen:
        """LAND with LANDING_TARGET (MAV_FRAME_BODY_FRD) from every fresh detection."""
        yield from self._set_mode("LAND")
        lim = self.m.timeouts.land_s
        t0 = self.now
        cmds: list = []
        while self.obs.armed or self._tel().rel_alt_m > 0.3:
            s = yield from self._tick(cmds)
            cmds = []
            if s is not None and s.p_body_marker_m is not None and (lt := landing_target_of(s.p_body_marker_m)):
                cmds = [lt]
            if self.now - t0 > lim:
                raise StateTimeout(f"LAND took longer than {lim:g} s")
            if not self.obs.armed and self._tel().rel_alt_m < 0.5:
                break
        if self.hold_yaw_rad is not None:  # LAND holds the heading ALIGN left: how far it drifted
            self.final_yaw_error_deg = heading_error_deg(self._tel().yaw_rad, self.hold_yaw_rad)
        return self._landed_where()

    def _landed_where(self) -> str:
        """What is known of the landing: where (the vehicle's own estimate, m from home), how far from
        the marker's estimate, and that precision landing was not verified (PLND_* are not read)."""
        tel = self._tel()
        n, e = self.ne_of(tel.lat_deg, tel.lon_deg)
        est = self.tracker.estimate_ne()
        off = ""
        if est is not None:
            off = f", {math.hypot(est[0] - n, est[1] - e):.2f} m from marker {self.tracker.confirmed_id}'s estimate"
        return (f"landed at {n:.2f} N, {e:.2f} E of home (the vehicle's estimate){off}; precision landing not "
                "verified (PLND_ENABLED was not read: LANDING_TARGET was sent, the vehicle may have ignored it)")

    def _rtl(self, reason: str) -> Gen:
        self._transition(State.RTL, reason)
        yield from self._set_mode("RTL")
        self.safe_action = "rtl"
        lim = self.m.timeouts.rtl_s
        t0 = self.now
        while self.now - t0 < lim:
            yield from self._tick()
            tel = self._tel()
            if not tel.armed and tel.rel_alt_m < 0.5:
                self._event({"state": "RTL", "landed": True})
                return
            n, e = self.ne_of(tel.lat_deg, tel.lon_deg)
            if math.hypot(n, e) < 0.5 and tel.rel_alt_m < 0.3:
                return
        self._event({"state": "RTL", "note": f"still returning after {lim:g} s"})

    # ---- failures ----------------------------------------------------------------

    def _watch_camera(self, obs: Observation) -> None:
        """The camera watchdog: CameraStale when the newest frame is older than the camera's
        max_frame_age_s in a state that flies on the camera (not while stopping or holding)."""
        bound = self.camera.capture.max_frame_age_s
        if (self.state in CAMERA_STATES and not self._stopping and obs.frame_age_s is not None
                and obs.frame_age_s > bound):
            raise CameraStale(f"camera: no new frame for {obs.frame_age_s:.1f} s in {self.state} "
                              f"(max_frame_age_s {bound:g})")

    def _approach_watched(self) -> Gen:
        """The approach under the camera watchdog: a stale camera holds the vehicle at once;
        frames back within reopen_timeout_s resume the approach from APPROACH_GPS (the marker's
        estimate is kept), else the mission aborts (MissionAbort: on_abort)."""
        while True:
            try:
                return (yield from self._approach())
            except CameraStale as exc:
                yield from self._camera_hold(str(exc))

    def _camera_hold(self, why: str) -> Gen:
        """Hold (BRAKE, then GUIDED at the stop) and reopen the camera; return once frames flow again."""
        cap = self.camera.capture
        t0, age0 = self.now, self.obs.frame_age_s or 0.0
        self._transition(State.CAMERA_HOLD, f"{why}: holding, reopening the camera")
        self._event({"camera": "stale", "frame_age_s": round(age0, 3)})
        self.expected_mode = None  # BRAKE is ours, not the pilot's
        yield from self._tick([ReopenCamera()])
        yield from self._hold()
        self.expected_mode = "GUIDED"
        while True:
            age = self.obs.frame_age_s
            if age is not None and age <= cap.max_frame_age_s and self.now - age > t0 - age0:
                self._event({"camera": "back", "after_s": round(self.now - t0, 3)})
                self._transition(State.APPROACH_GPS, f"camera back after {self.now - t0:.1f} s: "
                                 f"resuming the approach")
                return
            if self.now - t0 > cap.reopen_timeout_s:
                self._event({"camera": "gave_up", "after_s": round(self.now - t0, 3)})
                raise MissionAbort(f"{why}; no frame within reopen_timeout_s {cap.reopen_timeout_s:g} s "
                                   f"of holding")
            yield from self._tick()

    def _timed_out(self, reason: str) -> Gen:
        """A state over its timeout: RTL when flying (the vehicle returns on its own)."""
        if not self.airborne:
            self._transition(State.ABORTED, reason)
            return reason
        try:
            yield from self._rtl(reason)
            return reason + ": returned to launch"
        except Interrupted:
            return reason + f"; interrupted while returning (vehicle left in {self.obs.mode})"
        except Exception as exc:  # noqa: BLE001 - the summary must still be written
            return reason + f"; RTL failed too ({exc})"

    def _safe_stop(self, action: str, reason: str) -> Gen:
        """Leave the vehicle safe: `action` (hold/rtl/land/loiter) when flying; disarm on the ground."""
        self.expected_mode = None
        self._stopping = True  # the safe-stop commands must not be cut short by Ctrl-C
        self._transition(State.ABORTED, reason)
        if not self.connected:
            return reason
        tel = self._tel()
        if tel is not None and tel.armed and tel.rel_alt_m > 0.3:
            self.airborne = True  # whatever we thought: it is flying
        try:
            if not self.airborne:
                if self.obs.armed:
                    yield from self._call(Disarm())
                return reason
            done = yield from self._apply(action)
            return f"{reason}; {done}"
        except Exception as exc:  # noqa: BLE001 - a failing safe mode is reported, never raised
            return f"{reason}; could not make the vehicle safe with '{action}' ({exc})"

    def _apply(self, action: str) -> Gen:
        """Carry out a safe action; returns what the vehicle was told, as a phrase."""
        self.safe_action = action
        if action == "hold":
            return (yield from self._hold())
        mode = {"rtl": "RTL", "land": "LAND", "loiter": "LOITER"}[action]
        yield from self._call(SetMode(mode))
        if action == "loiter" and (why := rc_problem(self.obs.rc_throttle_us)):
            self._note(f"warning: LOITER with {why}: the vehicle will descend unless a pilot holds it")
        return f"vehicle switched to {mode}"

    def _hold(self) -> Gen:
        """BRAKE until stopped, then GUIDED holding the point where it stopped (see the module doc).
        A vehicle without BRAKE (it refuses mode 17) goes to GUIDED at once: GUIDED stops too."""
        ack = yield from self._call(SetMode("BRAKE"), must=False)
        braked = ack.ok
        if braked:
            def stopped() -> bool:
                t = self._tel()
                return t is not None and t.ground_speed_mps < STOPPED_MPS and abs(t.v_ned_mps[2]) < STOPPED_MPS
            yield from self._wait_until_or(stopped, BRAKE_WAIT_S)
        yield from self._call(SetMode("GUIDED"))
        goto = self._hold_here_cmd()
        for _ in range(3):  # streamed, no answer: sent a few times (GUIDED holds meanwhile anyway)
            yield from self._tick([goto])
        n, e = self.ne_of(goto.lat_deg, goto.lon_deg)
        self._event({"hold": [n, e, goto.rel_alt_m], "braked": braked})
        return (f"vehicle holding position in GUIDED{' after BRAKE' if braked else ''} "
                f"({n:.2f} N, {e:.2f} E of home, {goto.rel_alt_m:.1f} m)")

    def _on_link_lost(self, why: str) -> Gen:
        """No motion commands any more; wait for the link; on its return apply the failsafe."""
        self.link_was_lost = True
        self._stopping = True
        was_returning = self.state is State.RTL
        self.expected_mode = None
        self._transition(State.ABORTED, why)
        self._note(f"{why}: motion commands stopped, waiting for the link")
        wait_s = max(3 * self.m.link_timeout_s, 10.0)
        t0, hb0 = self.now, self.obs.heartbeats
        while self.now - t0 < wait_s:
            yield from self._tick()
            if self.obs.interrupted:
                break
            if self.obs.heartbeats > hb0 and not self.obs.link_lost:
                tel = self._tel()
                if tel is not None and tel.armed and tel.rel_alt_m > 0.3:
                    self.airborne = True
                if not self.airborne:  # lost before the take-off: nothing to hold
                    return f"{why}; link came back, the vehicle is on the ground"
                action = "rtl" if was_returning else self.m.failsafe
                try:
                    done = yield from self._apply(action)
                except Exception as exc:  # noqa: BLE001
                    return f"{why}; link came back but '{action}' failed ({exc})"
                self._event({"link": "back", "failsafe": action})
                return f"{why}; link came back, {done}"
        return f"{why}; link did not come back within {wait_s:g} s: the vehicle is on its own failsafe"

    # ---- result --------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        """The mission's part of summary.json."""
        est = self.tracker.estimate_ne()
        s = self.final_sighting or self.last_sighting
        out: dict[str, Any] = {
            "success": self.success, "final_state": str(self.state), "reason": self.reason,
            "marker_id": self.tracker.confirmed_id, "mission": self.m.model_dump(),
            "states": self.state_times, "home": list(self.home) if self.home else None,
            "frames": self.frames_seen, "link_lost": self.link_was_lost, "safe_action": self.safe_action,
            "mission_time_s": self.now - (self.state_times[1]["t_s"] if len(self.state_times) > 1 else 0.0),
            "held_yaw_deg": frames.wrap_360(math.degrees(self.hold_yaw_rad)) if self.hold_yaw_rad is not None else None,
            "final_yaw_error_deg": self.final_yaw_error_deg,
            "aligned": None if self.final_yaw_error_deg is None else self.not_aligned() is None,
        }
        out["search"] = self.search_summary()
        if self.survey is not None:
            out["survey"] = self.survey.summary()
        if est is not None:
            out["marker_estimate"] = {"north_m": est[0], "east_m": est[1]}
        if s is not None:
            out["final_offset"] = {"forward_m": s.p_level_marker_m[0], "right_m": s.p_level_marker_m[1],
                                   "horizontal_m": s.horizontal_m, "height_m": s.height_m,
                                   "yaw_to_align_deg": s.yaw_to_align_deg}
        return out


    def search_time_s(self) -> float:
        """Vehicle seconds spent in SEARCH (both passes)."""
        t, st = 0.0, self.state_times
        for i, x in enumerate(st):
            if x["state"] == str(State.SEARCH):
                t += (st[i + 1]["t_s"] if i + 1 < len(st) else self.now) - x["t_s"]
        return t

    def search_summary(self) -> dict[str, Any]:
        """summary.json's search: the altitude and the area searched per minute (m^2/min: the first plan's
        footprint strip, the camera's narrower footprint side wide, per metre of its track, times the
        metres flown in SEARCH, over the SEARCH time; markercli.search_altitude.searched_rate)."""
        from markercli import search_altitude

        strip = min(camera_footprint_m(self.camera, self.m.altitude_m))
        return {"altitude_m": self.m.altitude_m, "pattern": self.m.pattern,
                **search_altitude.searched_rate(plan_ne(self.plan) if self.plan else np.zeros((0, 2)), strip,
                                                self.search_flown_m, self.search_time_s())}


class _VisualLoop:
    """One closed visual approach (APPROACH_VISUAL or DESCEND): takes each accepted sighting
    and says True (converged), a command to send, or None (nothing to do yet).

    The goal: tolerance_m, except in the final centring (DESCEND), which aims at
    FINAL_AIM x tolerance_m for its first TIGHT_S seconds. APPROACH_VISUAL only brings the
    marker under the camera for the yaw turn; DESCEND re-centres anyway, and its offset is the
    mission's final error."""

    def __init__(self, ctl: MissionController, target_alt: float, state: State, limit_s: float = math.inf):
        self.c = ctl
        self.target_alt = target_alt
        self.state = state
        self.t0 = ctl.now
        self.limit_s = limit_s
        self.t_cmd = -math.inf
        self.steps = 0
        self.window: deque = deque(maxlen=5)
        self.last_target: tuple[float, float, float] | None = None
        self.alt_cmd: float | None = None

    def _last_chance(self) -> bool:
        """Within LAST_CHANCE_S (at most a third of the state's time) of the state's timeout."""
        return self.c.now - self.t0 > self.limit_s - min(LAST_CHANCE_S, self.limit_s / 3.0)

    def goal_m(self) -> float:
        """The horizontal offset accepted now (m). The final centring (DESCEND) aims at
        FINAL_AIM x tolerance_m for its first TIGHT_S (at most half the state's time), then
        the goal rises evenly to tolerance_m, reached where the last chance starts (a hover that
        cannot hold the aim takes the best moment it gets, not the first under tolerance_m);
        APPROACH_VISUAL takes tolerance_m."""
        tol = self.c.m.tolerance_m
        if self.state is not State.DESCEND:
            return tol
        t = self.c.now - self.t0
        t_aim = min(TIGHT_S, 0.5 * self.limit_s)
        t_full = self.limit_s - min(LAST_CHANCE_S, self.limit_s / 3.0)
        if t < t_aim:
            return tol * FINAL_AIM
        if t >= t_full or t_full <= t_aim:
            return tol
        return tol * (FINAL_AIM + (1.0 - FINAL_AIM) * (t - t_aim) / (t_full - t_aim))

    def _converged(self, tel: VehicleState, goal: float) -> bool:
        c = self.c
        last_chance = self._last_chance()
        n_frames = 3 if last_chance else CONVERGE_FRAMES
        recent = [x for x in self.window if x.time_s > self.t_cmd][-n_frames:]
        # the final hover (DESCEND) must also hold its heading: a swinging yaw is a yaw error
        yaw_rate_max = math.radians(1.5 if goal < c.m.tolerance_m else 3.0)
        still_yaw = self.state is not State.DESCEND or tel.yaw_rate_rps is None or abs(tel.yaw_rate_rps) < yaw_rate_max
        if len(recent) >= n_frames and c._settled() and still_yaw:
            step = visual_step([x.p_level_marker_m for x in recent], goal, c.m.max_step_m, tel.rel_alt_m, self.target_alt)
            if step.done and (last_chance or predicted_offset_m(recent, ACCEPT_HORIZON_S) <= goal):
                aim = "" if goal == c.m.tolerance_m else \
                    f" (aiming at {FINAL_AIM:g} x tolerance_m {c.m.tolerance_m:g} m for the first {TIGHT_S:g} s, then rising)"
                if last_chance:
                    aim += f" (within {LAST_CHANCE_S:g} s of the timeout: 3 frames, no prediction)"
                c._event({"state": str(self.state), "converged": step.reason + aim, "tolerance_m": c.m.tolerance_m,
                          "goal_m": goal, "corrections": self.steps, "centring_s": c.now - self.t0,
                          "last_chance": last_chance})
                c.converged = recent
                return True
        return False

    def take(self, s: Sighting):
        c, m = self.c, self.c.m
        self.window.append(s)
        tel = c._tel()
        goal = self.goal_m()
        if self._converged(tel, goal):
            return True
        if len(self.window) < 3 or c.now - self.t_cmd < SERVO_PERIOD_S:
            return None
        mn = statistics.median(x.north_m for x in self.window)
        me = statistics.median(x.east_m for x in self.window)
        # altitude: step toward the target altitude once the last step is done
        if self.alt_cmd is None or abs(tel.rel_alt_m - self.alt_cmd) < 0.2:
            ta = self.target_alt
            self.alt_cmd = max(ta, tel.rel_alt_m - MAX_ALT_STEP_M) if tel.rel_alt_m > ta else \
                min(ta, tel.rel_alt_m + MAX_ALT_STEP_M)
        lt = self.last_target
        # unchanged target: no new command, except a re-send now and then (a lost packet)
        if lt is not None and math.hypot(mn - lt[0], me - lt[1]) < DEADBAND_M \
                and abs(self.alt_cmd - lt[2]) < 0.05 and c.now - self.t_cmd < RESEND_S:
            return None
        n, e = c.ne_of(tel.lat_deg, tel.lon_deg)
        fwd, right, _ = frames.level_from_ned([mn - n, me - e, 0.0], tel.yaw_rad)
        h = math.hypot(fwd, right)
        if h > m.max_step_m:
            fwd, right = fwd * m.max_step_m / h, right * m.max_step_m / h
        down = tel.rel_alt_m - self.alt_cmd
        why = fence_problem(mn, me, self.alt_cmd, m.max_distance_m, m.min_altitude_m, m.max_altitude_m)
        if why:
            c._event({"discarded_step": [fwd, right, down], "reason": why})
            self.window.clear()
            return None
        c._event({"state": str(self.state), "move_body_offset_frd_m": [fwd, right, down],
                  "why": f"marker {h:.3f} m away, altitude {tel.rel_alt_m:.2f} m -> {self.alt_cmd:.2f} m"})
        self.t_cmd = c.now
        self.last_target = (mn, me, self.alt_cmd)
        self.steps += 1
        return MoveBody(fwd, right, down)
