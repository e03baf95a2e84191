"""`markercli fly`: search for a marker, confirm it, approach it, align with it (thesis ch. 3.5, 4.3.3, 5).

An explicit state machine over one :class:`~markercli.mavlink_link.VehicleLink`:

    CONNECT -> TAKEOFF -> SEARCH -> APPROACH_GPS -> APPROACH_VISUAL -> ALIGN -> DESCEND | LAND -> DONE
                             \\-> RTL (marker never found)      REACQUIRE (target lost) -> RTL

DETECT runs all through the flight: every new camera frame is searched,
each wanted marker is geolocated (markercli.geolocate) from the telemetry
closest in time to the frame, and :class:`TargetTracker` confirms a target
once it is seen in `confirm_frames` consecutive frames within `gate_m`.

Unlike the thesis's one-shot approach, APPROACH_VISUAL (and DESCEND) is
closed loop: body-frame position offsets (SET_POSITION_TARGET_LOCAL_NED,
MAV_FRAME_BODY_OFFSET_NED) toward the marker's median place in the
vehicle's own local frame, from fresh detections (each geolocated with the
pose interpolated at its frame's time), re-sent when that place moves (GPS
drift, wind), until the camera measures the horizontal offset within
`tolerance_m` with the vehicle still.

Every state has a timeout (vehicle seconds) and every transition is logged
with its reason. Safety: link loss, refused commands, geofence, Ctrl-C and
a lost target are handled as described in :class:`FlyMission`.

The decisions (target confirmation, the next visual step, the fence,
whether the search is over) are pure functions and small dataclasses,
tested without any I/O.
"""

from __future__ import annotations

import math
import statistics
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from markercli import frames, geodesy
from markercli.config import Camera, MarkersConfig, MissionConfig
from markercli.errors import InputError, LinkError, MarkercliError, MissionError
from markercli.flight_log import FlightLog
from markercli.geolocate import geolocate_offset
from markercli.mavlink_link import WaitInterrupted
from markercli.missions import Waypoint, fence_problem, plan_fence_problem, plan_for, plan_ne, wpl_items, write_wpl

#: visual corrections aimed at half the tolerance before the full tolerance is accepted
TIGHT_STEPS = 6
#: shortest time between two visual corrections (vehicle s)
SERVO_PERIOD_S = 0.3
#: a new visual target is sent when the marker's estimated place moved more than this (m)
DEADBAND_M = 0.04
#: an unchanged visual target is sent again after this long (vehicle s): packets get lost
RESEND_S = 1.5
#: largest altitude change of one correction (m): the marker stays in view while descending
MAX_ALT_STEP_M = 0.6
#: times the target may be lost (and re-acquired) during one approach
MAX_LOSSES = 3
#: yaw rate asked for in CONDITION_YAW (deg/s)
YAW_RATE_DPS = 30.0

STATES = ("CONNECT", "TAKEOFF", "SEARCH", "APPROACH_GPS", "APPROACH_VISUAL", "REACQUIRE", "ALIGN",
          "DESCEND", "LAND", "RTL", "DONE", "ABORTED")


# ---------------------------------------------------------------------------
# Pure decision logic
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Sighting:
    """A wanted marker seen in one frame, geolocated.

    time_s: frame time (vehicle s). north_m, east_m: the marker relative to
    home. offset_fr_m: horizontal offset of the marker from the vehicle along
    its current heading (forward, right), levelled with roll and pitch.
    height_m: how far below the camera the marker is (levelled).
    yaw_to_align_deg: heading change that aligns the body with the marker +X.
    """

    time_s: float
    marker_id: int
    north_m: float
    east_m: float
    offset_fr_m: tuple[float, float]
    height_m: float
    yaw_to_align_deg: float
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    offset_frd_m: tuple[float, float, float] | None = None  # as measured, body FRD (not levelled)

    @property
    def horizontal_m(self) -> float:
        return math.hypot(*self.offset_fr_m)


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

    def update(self, sightings: list[Sighting]) -> Sighting | None:
        """Feed one frame's wanted sightings (possibly empty). Returns the sighting
        accepted for this frame (the consistent one), or None."""
        if self.confirmed:
            cands = [s for s in sightings if s.marker_id == self.confirmed_id]
        else:
            cands = list(sightings)
        ref = self.estimate_ne()
        chosen = None
        if cands:
            if ref is None:
                chosen = cands[0]
            else:
                chosen = min(cands, key=lambda s: math.hypot(s.north_m - ref[0], s.east_m - ref[1]))
                if math.hypot(chosen.north_m - ref[0], chosen.east_m - ref[1]) > self.gate_m:
                    if self.confirmed:
                        self.misses += 1
                        return None  # an outlier: the confirmed estimate stands
                    # not consistent with the streak: it starts a new one
                    self.streak = [chosen]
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


def horizontal_offset_fr(offset_frd_m, roll_rad: float, pitch_rad: float) -> tuple[float, float, float]:
    """The marker offset in the heading frame (forward, right, down along the current
    heading, levelled): the body FRD offset rotated by roll and pitch only."""
    v = frames.R_level_body_from_attitude(roll_rad, pitch_rad) @ np.asarray(offset_frd_m, dtype=float).reshape(3)
    return float(v[0]), float(v[1]), float(v[2])


@dataclass(frozen=True)
class VisualStep:
    """What the visual approach does next: done, or move by (forward, right, down) metres."""

    done: bool
    forward_m: float = 0.0
    right_m: float = 0.0
    down_m: float = 0.0
    reason: str = ""


def visual_step(offsets_fr_m: list[tuple[float, float]], tolerance_m: float, max_step_m: float,
                rel_alt_m: float, target_alt_m: float, alt_tolerance_m: float = 0.15) -> VisualStep:
    """Next closed-loop step from the fresh (post-settle) horizontal offsets of the marker.

    Uses their median (one bad frame does not move the vehicle). Done when the
    median horizontal offset is within `tolerance_m` and the altitude within
    `alt_tolerance_m` of `target_alt_m`; otherwise a move by the offset
    (clipped to `max_step_m` horizontally) and the altitude difference.
    """
    if not offsets_fr_m:
        raise ValueError("visual_step needs at least one offset")
    f = statistics.median(o[0] for o in offsets_fr_m)
    r = statistics.median(o[1] for o in offsets_fr_m)
    h = math.hypot(f, r)
    dz = rel_alt_m - target_alt_m  # positive: too high, move down
    if h <= tolerance_m and abs(dz) <= alt_tolerance_m:
        return VisualStep(True, reason=f"horizontal offset {h:.3f} m <= tolerance {tolerance_m:g} m")
    if h > max_step_m:
        f, r = f * max_step_m / h, r * max_step_m / h
    return VisualStep(False, f, r, dz, reason=f"horizontal offset {h:.3f} m, altitude error {dz:+.2f} m")


def search_finished(reached: set[int], current_seq: int | None, last_seq: int, near_last: bool) -> bool:
    """The AUTO search is over: the last item was reached (MISSION_ITEM_REACHED), or the
    vehicle is on the last item and within reach of it (a lost MISSION_ITEM_REACHED)."""
    return last_seq in reached or (current_seq == last_seq and near_last)


def heading_error_deg(yaw_rad: float, target_yaw_rad: float) -> float:
    return frames.wrap_180(math.degrees(yaw_rad - target_yaw_rad))


# ---------------------------------------------------------------------------
# Camera frames
# ---------------------------------------------------------------------------


@dataclass
class Frame:
    """A camera image: (H, W[, 3]) uint8, its time (vehicle s), and in the simulator
    the true body pose when it was taken (p_ned_m (3,), R_ned_body (3, 3))."""

    image: np.ndarray
    time_s: float
    p_ned_m: np.ndarray | None = None
    R_ned_body: np.ndarray | None = None


class FrameSource(Protocol):
    camera: Camera

    def read(self) -> Frame | None:
        """The newest frame not handed out before, or None."""

    def close(self) -> None: ...


class CallbackFrames:
    """Frames from a callable returning an object with image and time_s (e.g. the embedded
    simulator's latest_frame), each handed out once."""

    def __init__(self, latest: Callable[[], Any], camera: Camera):
        self.latest = latest
        self.camera = camera
        self._last_t = None

    def read(self) -> Frame | None:
        f = self.latest()
        if f is None or (self._last_t is not None and f.time_s <= self._last_t):
            return None
        self._last_t = f.time_s
        return Frame(f.image, float(f.time_s), getattr(f, "p_ned_m", None), getattr(f, "R_ned_body", None))

    def close(self) -> None:
        pass


class TelemetryRenderFrames:
    """Synthetic frames rendered from the vehicle's own telemetry (GLOBAL_POSITION_INT +
    ATTITUDE), at `rate_hz` vehicle time: flies ArduPilot SITL with a simulated camera.

    render(p_ned_m, R_ned_body) -> image; home = (lat, lon, alt_amsl) of the world's origin.
    """

    def __init__(self, render: Callable[[np.ndarray, np.ndarray], np.ndarray], camera: Camera,
                 link, home: tuple[float, float, float], rate_hz: float = 10.0):
        self.render = render
        self.camera = camera
        self.link = link
        self.home = home
        self.period = 1.0 / rate_hz
        self._next = -math.inf

    def read(self) -> Frame | None:
        tel = self.link.telemetry()
        if tel is None:
            return None
        now = self.link.now()
        if now < self._next:
            return None
        self._next = now + self.period
        n, e, d = geodesy.ned_from_geodetic(tel.lat_deg, tel.lon_deg, tel.alt_amsl_m, *self.home)
        R = frames.R_ned_body_from_attitude(tel.roll_rad, tel.pitch_rad, tel.yaw_rad)
        return Frame(self.render(np.array([n, e, d]), R), tel.time_s)

    def close(self) -> None:
        pass


class VideoFrames:
    """Frames from cv2.VideoCapture: a device index, a video file or a stream URL.
    A reader thread keeps only the newest frame (no stale queue)."""

    def __init__(self, source: str, camera: Camera, clock: Callable[[], float]):
        from markercli.sources import open_capture  # OpenCV without its multi-line log noise

        self.camera = camera
        self.clock = clock
        self.cap = open_capture(int(source) if source.isdigit() else source)
        if not self.cap.isOpened():
            raise InputError(f"camera source '{source}': OpenCV cannot open it")
        ok, img = self.cap.read()
        if not ok or img is None:
            raise InputError(f"camera source '{source}': no frame could be read")
        camera.check_image_size(img.shape[1], img.shape[0], f"camera source '{source}'")
        self._lock = threading.Lock()
        self._frame: Frame | None = Frame(img, clock())
        self._stop = False
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop:
            ok, img = self.cap.read()
            if not ok:
                time.sleep(0.05)
                continue
            with self._lock:
                self._frame = Frame(img, self.clock())

    def read(self) -> Frame | None:
        with self._lock:
            f, self._frame = self._frame, None
        return f

    def close(self) -> None:
        self._stop = True
        self._t.join(timeout=1.0)
        self.cap.release()


# ---------------------------------------------------------------------------
# The mission
# ---------------------------------------------------------------------------


class Interrupted(Exception):
    """Ctrl-C / SIGTERM during a flight."""


class _StateTimeout(Exception):
    pass


class PilotOverride(MissionError):
    """Someone else changed the flight mode: stop commanding the vehicle at once."""


@dataclass
class TruthMarker:
    """A marker's true place in the simulator: metres from home, yaw of its +X (deg, from north)."""

    marker_id: int
    north_m: float
    east_m: float
    yaw_deg: float


@dataclass
class FlyResult:
    success: bool
    state: str
    reason: str
    summary: dict
    log_dir: str


class FlyMission:
    """Runs the mission on a connected-or-connectable `link` with camera `frames`.

    detector: a MarkerDetector (markers + camera + vehicle). truth: in the
    simulator, a callable returning (time_s, p_ned_m, v_ned_mps, R_ned_body,
    armed, mode) and the true markers, for the true errors in the summary.
    status: called with a one-line status (state, altitude, distance).
    stop: a threading.Event set by the signal handler (Ctrl-C, SIGTERM).

    Safety behaviour:
    - link lost (nothing heard for link_timeout_s): no more motion commands;
      wait for the link; when it returns command the `failsafe` mode and end.
    - a refused command or mission upload: end, vehicle put in a safe mode
      (LOITER when airborne; disarmed on the ground).
    - geofence: a target beyond `max_distance_m` of home or below
      `min_altitude_m` is never commanded; the pose estimate is discarded.
    - Ctrl-C/SIGTERM: command `on_interrupt` (LOITER or RTL) and end.
    - target lost while approaching: hold, climb to the search altitude,
      re-acquire; RTL after `timeouts.reacquire_s`.
    """

    def __init__(self, link, frames_src: FrameSource, detector, mission: MissionConfig, log: FlightLog, *,
                 markers: MarkersConfig, land: bool | None = None,
                 truth: Callable[[], tuple] | None = None, truth_markers: list[TruthMarker] | None = None,
                 status: Callable[[str], None] | None = None, note: Callable[[str], None] | None = None,
                 stop: threading.Event | None = None, connect_timeout_s: float | None = None):
        self.link = link
        self.frames = frames_src
        self.detector = detector
        self.m = mission
        self.log = log
        self.markers = markers
        self.land = mission.land if land is None else land
        self.truth = truth
        self.truth_markers = truth_markers or []
        self.status_cb = status or (lambda s: None)
        self.note = note or (lambda s: None)
        self.stop = stop or threading.Event()
        self.connect_timeout_s = connect_timeout_s or mission.timeouts.connect_s
        self.tracker = TargetTracker(mission.confirm_frames, mission.gate_m)
        self.state = "CONNECT"
        self.state_t0 = 0.0
        self.state_times: list[dict] = []
        self.home: tuple[float, float, float] | None = None
        self.plan: list[Waypoint] = []
        self.tel_hist: deque = deque(maxlen=200)
        self.last_sighting: Sighting | None = None
        self.frames_seen = 0
        self.frames_without_target = 0
        self._next_tel_log = -math.inf
        self._next_status = 0.0
        self.airborne = False
        self.link_was_lost = False
        self.expected_mode: str | None = None  # the mode we last commanded; anything else = someone else's
        self.losses = 0
        self.converged: list[Sighting] = []
        self.final_sighting: Sighting | None = None

    # ---- plumbing ---------------------------------------------------------

    def now(self) -> float:
        return self.link.now()

    def set_mode(self, mode: str) -> None:
        """Command a mode and remember it: a different mode later means the pilot (or the
        vehicle's own failsafe) took over, and the mission stops commanding."""
        self.expected_mode = None
        self.link.set_mode(mode)
        self.expected_mode = mode

    def transition(self, new: str, reason: str) -> None:
        t = self.now()
        self.log.event({"t_s": t, "from": self.state, "to": new, "reason": reason})
        self.state_times.append({"state": new, "t_s": t, "reason": reason})
        self.note(f"{self.state} -> {new}: {reason}")
        self.state = new
        self.state_t0 = t

    def elapsed(self) -> float:
        return self.now() - self.state_t0

    def check_timeout(self, limit_s: float) -> None:
        if self.elapsed() > limit_s:
            raise _StateTimeout(f"{self.state} took longer than {limit_s:g} s")

    def tel(self):
        return self.link.telemetry()

    def ne_of(self, tel) -> tuple[float, float]:
        n, e, _ = geodesy.ned_from_geodetic(tel.lat_deg, tel.lon_deg, tel.alt_amsl_m, *self.home)
        return float(n), float(e)

    def _tel_at(self, t: float):
        at = getattr(self.link, "telemetry_at", None)
        return at(t) if at is not None else self.tel()

    def tick(self) -> Sighting | None:
        """One step of the background work: telemetry, link check, interrupt, camera + detect.
        Returns this tick's accepted sighting, if a frame brought one."""
        if self.stop.is_set():
            raise Interrupted()
        self.link.poll()
        if self.link.link_lost():
            raise LinkError(f"link lost in {self.state}: nothing heard from the vehicle for "
                            f"{self.link.link_timeout_s:g} s")
        tel = self.tel()
        if tel is not None and self.expected_mode is not None and tel.mode != self.expected_mode:
            raise PilotOverride(f"the vehicle switched to {tel.mode} in {self.state} (expected "
                                f"{self.expected_mode}): the pilot or a vehicle failsafe has control")
        if tel is not None and (not self.tel_hist or tel.time_s != self.tel_hist[-1].time_s):
            self.tel_hist.append(tel)
        now = self.now()
        if tel is not None and self.home is not None and now >= self._next_tel_log:
            self._next_tel_log = now + 0.2
            self._log_telemetry(tel)
        accepted = None
        if self.home is not None and tel is not None:
            f = self.frames.read()
            if f is not None:
                accepted = self._process_frame(f)
        if now >= self._next_status:
            self._next_status = now + 0.5
            self.status_cb(self.status_line())
        # keep the loop from spinning: wait for the next packet (vehicle time based)
        self.link.sleep(0.01)
        return accepted

    def status_line(self) -> str:
        tel = self.tel()
        alt = f"{tel.rel_alt_m:5.1f} m" if tel else "  -  "
        d = "-"
        est = self.tracker.estimate_ne() if self.tracker.confirmed else None
        if est is not None and tel is not None and self.home is not None:
            n, e = self.ne_of(tel)
            d = f"{math.hypot(est[0] - n, est[1] - e):.2f} m"
        mode = tel.mode if tel else self.link.mode
        return f"{self.state:<15} alt {alt}  mode {mode:<7} target {d}"

    def _log_telemetry(self, tel) -> None:
        n, e = self.ne_of(tel)
        row = {"t_s": round(tel.time_s, 3), "lat": tel.lat_deg, "lon": tel.lon_deg, "rel_alt_m": tel.rel_alt_m,
               "north_m": n, "east_m": e, "yaw_deg": frames.wrap_360(math.degrees(tel.yaw_rad)),
               "mode": tel.mode, "state": self.state, "armed": tel.armed}
        if self.truth is not None:
            t, p, _v, R, _armed, _mode = _truth_tuple(self.truth())
            row.update(true_t_s=t, true_north_m=p[0], true_east_m=p[1], true_down_m=p[2],
                       true_yaw_deg=frames.wrap_360(math.degrees(frames.attitude_from_R_ned_body(R)[2])))
        self.log.telemetry.write(row)

    def _process_frame(self, f: Frame) -> Sighting | None:
        self.frames_seen += 1
        tel = self._tel_at(f.time_s)
        h, w = f.image.shape[:2]
        self.frames.camera.check_image_size(w, h, "the camera source's frames")
        dets = self.detector.detect(f.image, attitude_rad=(tel.roll_rad, tel.pitch_rad))
        sightings = []
        vn, ve = self.ne_of(tel)
        for d in dets:
            if not d.has_pose or not self.markers.is_wanted(d.id):
                continue
            fix = geolocate_offset(d.marker_offset_frd_m, tel.lat_deg, tel.lon_deg, tel.roll_rad,
                                   tel.pitch_rad, tel.yaw_rad)
            fwd, right, down = horizontal_offset_fr(d.marker_offset_frd_m, tel.roll_rad, tel.pitch_rad)
            s = Sighting(f.time_s, d.id, vn + fix.north_m, ve + fix.east_m, (fwd, right), down,
                         float(d.yaw_to_align_deg), fix.lat_deg, fix.lon_deg,
                         tuple(float(x) for x in d.marker_offset_frd_m))
            why = fence_problem(s.north_m, s.east_m, self.m.altitude_m, self.m.max_distance_m, 0.0)
            row = {"t_s": f.time_s, "state": self.state, "marker_id": d.id, "marker_north_m": s.north_m,
                   "marker_east_m": s.east_m, "marker_lat": fix.lat_deg, "marker_lon": fix.lon_deg,
                   "offset_forward_m": fwd, "offset_right_m": right, "height_m": down,
                   "yaw_to_align_deg": d.yaw_to_align_deg, "distance_m": d.distance_m,
                   "reprojection_error_px": d.reprojection_error_px, "ambiguity": d.ambiguity,
                   "vehicle_north_m": vn, "vehicle_east_m": ve, "discarded": why}
            self.log.detections.write(row)
            if why is None:
                sightings.append(s)
        accepted = self.tracker.update(sightings)
        if accepted is not None:
            self.last_sighting = accepted
            self.frames_without_target = 0
        else:
            self.frames_without_target += 1
        return accepted

    def wait_ticks(self, cond: Callable[[], bool], limit_s: float, what: str, every: Callable[[], None] | None = None,
                   every_s: float = 1.0) -> None:
        """Tick until cond() (MissionError after limit_s vehicle seconds); every() re-sent every every_s."""
        t0 = self.now()
        nxt = t0
        while not cond():
            if every is not None and self.now() >= nxt:
                every()
                nxt = self.now() + every_s
            self.tick()
            if self.now() - t0 > limit_s:
                raise _StateTimeout(f"timed out after {limit_s:g} s waiting for {what}")

    # ---- states -----------------------------------------------------------

    def run(self) -> FlyResult:
        self.link.interrupt = self.stop  # Ctrl-C also ends the link's own waits
        self.state_t0 = 0.0
        self.state_times.append({"state": "CONNECT", "t_s": 0.0, "reason": "start"})
        success, reason = False, ""
        try:
            self.do_connect()
            self.do_takeoff()
            found = self.do_search()
            if not found:
                self.do_rtl("marker not found during the search")
                reason = "marker not found: returned to launch"
            else:
                done_reason = self.do_approach()
                success, reason = True, done_reason
                self.transition("DONE", reason)
        except (Interrupted, WaitInterrupted):
            reason = self._safe_stop(self.m.on_interrupt, "interrupted (Ctrl-C / SIGTERM)")
        except LinkError as exc:
            if self.home is None:
                self.transition("ABORTED", str(exc))
                reason = str(exc)
            else:
                reason = self._on_link_lost(str(exc))
        except _StateTimeout as exc:
            reason = f"{exc}"
            if self.airborne:
                try:
                    self.do_rtl(reason)
                    reason += ": returned to launch"
                except (Interrupted, WaitInterrupted):
                    reason += f"; interrupted while returning (vehicle left in {self.link.mode})"
                except Exception as exc2:  # noqa: BLE001 - the summary must still be written
                    reason += f"; RTL failed too ({exc2})"
            else:
                self.transition("ABORTED", reason)
        except PilotOverride as exc:
            self.expected_mode = None
            self.transition("ABORTED", str(exc))
            reason = f"{exc}; markercli sent no further commands"
        except MissionError as exc:
            reason = self._safe_stop("loiter" if self.airborne else "none", f"mission aborted: {exc}")
        except Exception as exc:  # noqa: BLE001 - a bug or bad input mid-flight must still leave the vehicle safe
            what = str(exc) if isinstance(exc, MarkercliError) else f"internal error: {type(exc).__name__}: {exc}"
            reason = self._safe_stop("loiter" if self.airborne else "none", f"mission aborted: {what}")
        return self._finish(success, reason)

    def do_connect(self) -> None:
        self.link.connect(self.connect_timeout_s)
        self.link.request_streams()
        self.link.wait_ready(self.m.timeouts.connect_s)
        self.home = self.link.home()
        self.log.event({"t_s": self.now(), "home": list(self.home)})
        world_home = getattr(self.frames, "home", None)
        if world_home is not None:
            d = geodesy.inverse(self.home[0], self.home[1], world_home[0], world_home[1])[0]
            if d > 50.0:
                self.note(f"warning: the vehicle's home is {d:.0f} m from the rendered world's home: the "
                          f"synthetic camera will see none of its markers (match the world's home, or "
                          f"sim_vehicle.py -L)")
        tel = self.tel()
        if tel is not None and tel.armed and tel.rel_alt_m > 0.5:
            self.airborne = True
        self.transition("TAKEOFF", f"vehicle {self.link.target_system} ready, home {self.home[0]:.7f}, "
                                   f"{self.home[1]:.7f}")

    def do_takeoff(self) -> None:
        lim = self.m.timeouts.takeoff_s
        self.set_mode("GUIDED")
        tel = self.tel()
        if not (tel and tel.armed and tel.rel_alt_m > 0.8 * self.m.altitude_m):
            if not self.link.armed:
                # arm only once the EKF uses GPS: ArduPilot refuses the take-off before, and
                # disarms again after DISARM_DELAY if the vehicle does not take off
                if not self.link.ekf_ready():
                    self.note("waiting for the vehicle's EKF to use GPS (EKF_STATUS_REPORT)")
                    self.wait_ticks(self.link.ekf_ready, self.m.timeouts.connect_s, "the EKF to use GPS")
            for attempt in range(3):
                if not self.link.armed:
                    self.link.arm(timeout_s=lim)
                try:
                    self.link.takeoff(self.m.altitude_m, timeout_s=lim)
                    break
                except MissionError as exc:
                    # ArduPilot disarms DISARM_DELAY after arming without a take-off (a lost
                    # command, a slow link): arm again; any other refusal stands
                    self.link.sleep(0.5)
                    if self.link.armed or attempt == 2 or (tel := self.tel()) is None or tel.rel_alt_m > 0.3:
                        raise
                    self.note(f"the vehicle disarmed before taking off ({exc}): arming again")
            self.airborne = True
            self.wait_ticks(lambda: (t := self.tel()) is not None and t.rel_alt_m >= 0.92 * self.m.altitude_m,
                            lim, f"take-off to {self.m.altitude_m:g} m")
        self.airborne = True
        self.transition("SEARCH", f"at {self.tel().rel_alt_m:.1f} m")

    def do_search(self) -> bool:
        from markercli.mavlink_link import MissionItem, mavlink

        self.plan = plan_for(self.m, self.home[0], self.home[1], self.frames.camera, self.ne_of(self.tel()))
        why = plan_fence_problem(self.plan, self.m.max_distance_m, self.m.min_altitude_m)
        if why:
            raise MissionError(f"search plan outside the geofence: {why}")
        items = wpl_items(self.home[0], self.home[1], self.home[2], self.plan, self.m.speed_mps)
        write_wpl(self.log.plan_path, items)
        mitems = [MissionItem(it.command, it.lat_deg, it.lon_deg, it.alt_m,
                              frame=mavlink.MAV_FRAME_GLOBAL_INT if it.frame == 0 else mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                              param1=it.params[0], param2=it.params[1], param3=it.params[2], param4=it.params[3])
                  for it in items]
        self.link.upload_mission(mitems, timeout_s=20.0)
        self.note(f"search plan: {len(self.plan)} waypoints uploaded ({self.m.pattern})")
        self.expected_mode = None
        self.link.start_mission(1)
        self.expected_mode = "AUTO"
        last = len(items) - 1
        lim = self.m.timeouts.search_s
        while True:
            self.tick()
            if self.tracker.confirmed:
                est = self.tracker.estimate_ne()
                self.transition("APPROACH_GPS", f"marker {self.tracker.confirmed_id} confirmed in "
                                f"{self.m.confirm_frames} frames at {est[0]:.2f} N, {est[1]:.2f} E of home")
                return True
            tel = self.tel()
            lw = self.plan[-1]
            n, e = self.ne_of(tel)
            near = math.hypot(n - lw.north_m, e - lw.east_m) < 0.7 and tel.ground_speed_mps < 0.5
            if search_finished(self.link.reached_items(), self.link.mission_current(), last, near):
                # one more moment for a streak in progress
                t_end = self.now() + 1.0
                while self.now() < t_end and not self.tracker.confirmed:
                    self.tick()
                if self.tracker.confirmed:
                    continue
                return False
            if self.elapsed() > lim:
                return False

    def _hold_here(self) -> None:
        tel = self.tel()
        self.link.goto_global(tel.lat_deg, tel.lon_deg, max(tel.rel_alt_m, self.m.min_altitude_m))

    def _goto_ne(self, n: float, e: float, alt: float) -> bool:
        why = fence_problem(n, e, alt, self.m.max_distance_m, self.m.min_altitude_m)
        if why:
            self.log.event({"t_s": self.now(), "discarded_target": [n, e, alt], "reason": why})
            return False
        lat, lon = geodesy.offset_ned(self.home[0], self.home[1], n, e)
        self.link.goto_global(lat, lon, alt)
        return True

    def do_approach(self) -> str:
        self.set_mode("GUIDED")
        while True:
            self.approach_gps()
            if not self.approach_visual(self.m.altitude_m, "APPROACH_VISUAL"):
                self.reacquire()
                continue
            self.transition("ALIGN", "centred over the marker")
            if not self.align():
                continue
            if self.land:
                self.transition("LAND", "landing on the marker with LANDING_TARGET")
                return self.do_land()
            self.transition("DESCEND", f"descending to {self.m.final_altitude_m:g} m")
            if not self.approach_visual(self.m.final_altitude_m, "DESCEND"):
                self.reacquire()
                continue
            # the frames that showed convergence also tell the yaw: no extra wait (drift)
            err = statistics.median(x.yaw_to_align_deg for x in self.converged)
            if abs(err) > 0.5 * self.m.yaw_tolerance_deg:
                self.transition("ALIGN", f"yaw off by {err:.1f} deg after the descent")
                if not self.align():
                    continue
                self.transition("DESCEND", "re-centring after the final alignment")
                if not self.approach_visual(self.m.final_altitude_m, "DESCEND"):
                    self.reacquire()
                    continue
            c = self.converged  # the frames that showed convergence: their median
            last = c[-1]
            s = Sighting(last.time_s, last.marker_id, statistics.median(x.north_m for x in c),
                         statistics.median(x.east_m for x in c),
                         (statistics.median(x.offset_fr_m[0] for x in c), statistics.median(x.offset_fr_m[1] for x in c)),
                         statistics.median(x.height_m for x in c), statistics.median(x.yaw_to_align_deg for x in c),
                         last.lat_deg, last.lon_deg)
            self.final_sighting = s
            return (f"hovering {self.tel().rel_alt_m:.2f} m above home over marker {self.tracker.confirmed_id}, "
                    f"offset {s.horizontal_m:.3f} m, yaw to align {s.yaw_to_align_deg:+.1f} deg")

    def approach_gps(self) -> None:
        lim = self.m.timeouts.approach_gps_s
        t0 = self.now()
        nxt = -math.inf
        while True:
            self.tick()
            est = self.tracker.estimate_ne()
            tel = self.tel()
            n, e = self.ne_of(tel)
            if self.now() >= nxt:
                nxt = self.now() + 1.0
                if not self._goto_ne(est[0], est[1], self.m.altitude_m):
                    raise MissionError("the marker's estimated position is outside the geofence")
            d = math.hypot(est[0] - n, est[1] - e)
            if d < 0.5 and tel.ground_speed_mps < 0.3 and abs(tel.rel_alt_m - self.m.altitude_m) < 0.4:
                self.transition("APPROACH_VISUAL", f"over the GPS estimate ({d:.2f} m)")
                return
            if self.now() - t0 > lim:
                raise _StateTimeout(f"APPROACH_GPS took longer than {lim:g} s")

    def _fresh_sightings(self, after_t: float, n: int, limit_s: float) -> list[Sighting] | None:
        """Collect `n` accepted sightings from frames taken after `after_t` (None: target lost)."""
        got: list[Sighting] = []
        t0 = self.now()
        while len(got) < n:
            s = self.tick()
            if s is not None and s.time_s > after_t:
                got.append(s)
            if self.frames_without_target >= self.m.lost_frames:
                return None
            if self.now() - t0 > limit_s:
                return got or None
        return got

    def _settled(self) -> bool:
        tel = self.tel()
        return tel is not None and tel.ground_speed_mps < 0.25 and abs(tel.v_ned_mps[2]) < 0.2

    def approach_visual(self, target_alt: float, name: str) -> bool:
        """Closed loop to within tolerance_m at target_alt. False: the target was lost.

        The marker's place in the vehicle's own local frame is the median geolocation of the
        newest frames (each from the pose interpolated at its frame's time, so the vehicle's
        motion does not matter). The vehicle is sent there with a body-frame offset whenever
        that place moves by more than DEADBAND_M from the last target (GPS drift, wind), the
        altitude stepping by at most MAX_ALT_STEP_M so the marker stays in view. Converged when
        the measured offsets of the newest frames (camera only, no GPS) are within the goal,
        the altitude within 0.15 m, and the vehicle has stopped.
        """
        lim = self.m.timeouts.approach_visual_s if name == "APPROACH_VISUAL" else self.m.timeouts.descend_s
        t0 = self.now()
        t_cmd = -math.inf
        steps = 0
        window: deque = deque(maxlen=5)
        last_target: tuple[float, float, float] | None = None
        alt_cmd = None
        while True:
            if self.now() - t0 > lim:
                raise _StateTimeout(f"{name} took longer than {lim:g} s")
            s = self.tick()
            if self.frames_without_target >= self.m.lost_frames:
                self._hold_here()
                self.transition("REACQUIRE", f"marker lost in {name} ({self.frames_without_target} frames without it)")
                return False
            if s is None:
                continue
            window.append(s)
            tel = self.tel()
            goal = self.m.tolerance_m * (0.5 if steps < TIGHT_STEPS else 1.0)
            recent = [x for x in window if x.time_s > t_cmd][-3:]
            att = self.link.latest.get("ATTITUDE")
            # the final hover (DESCEND) must also hold its heading: a swinging yaw is a yaw error
            yaw_rate_max = math.radians(1.5 if steps < TIGHT_STEPS else 3.0)
            still_yaw = name != "DESCEND" or att is None or abs(att.yawspeed) < yaw_rate_max
            if len(recent) >= 3 and self._settled() and still_yaw:
                step = visual_step([x.offset_fr_m for x in recent], goal, self.m.max_step_m, tel.rel_alt_m, target_alt)
                if step.done:
                    self.log.event({"t_s": self.now(), "state": name, "converged": step.reason})
                    self.converged = recent
                    return True
            if len(window) < 3 or self.now() - t_cmd < SERVO_PERIOD_S:
                continue
            mn = statistics.median(x.north_m for x in window)
            me = statistics.median(x.east_m for x in window)
            # altitude: step toward the target altitude once the last step is done
            if alt_cmd is None or abs(tel.rel_alt_m - alt_cmd) < 0.2:
                alt_cmd = max(target_alt, tel.rel_alt_m - MAX_ALT_STEP_M) if tel.rel_alt_m > target_alt else \
                    min(target_alt, tel.rel_alt_m + MAX_ALT_STEP_M)
            target = (mn, me, alt_cmd)
            # unchanged target: no new command, except a re-send now and then (a lost packet)
            if last_target is not None and math.hypot(mn - last_target[0], me - last_target[1]) < DEADBAND_M \
                    and abs(alt_cmd - last_target[2]) < 0.05 and self.now() - t_cmd < RESEND_S:
                continue
            n, e = self.ne_of(tel)
            dn, de = mn - n, me - e
            fwd, right, _ = frames.level_from_ned([dn, de, 0.0], tel.yaw_rad)
            h = math.hypot(fwd, right)
            if h > self.m.max_step_m:
                fwd, right = fwd * self.m.max_step_m / h, right * self.m.max_step_m / h
            down = tel.rel_alt_m - alt_cmd
            why = fence_problem(n + dn, e + de, alt_cmd, self.m.max_distance_m, self.m.min_altitude_m)
            if why:
                self.log.event({"t_s": self.now(), "discarded_step": [fwd, right, down], "reason": why})
                window.clear()
                continue
            self.link.move_body_offset(fwd, right, down)
            self.log.event({"t_s": self.now(), "state": name, "move_body_offset_frd_m": [fwd, right, down],
                            "why": f"marker {h:.3f} m away, altitude {tel.rel_alt_m:.2f} m -> {alt_cmd:.2f} m"})
            t_cmd = self.now()
            last_target = target
            steps += 1

    def reacquire(self) -> None:
        """Hold, climb to the search altitude over the last estimate, wait for re-confirmation.
        Gives up (-> RTL) after timeouts.reacquire_s, or when the marker was lost MAX_LOSSES times."""
        self.losses += 1
        if self.losses > MAX_LOSSES:
            raise _StateTimeout(f"marker lost {self.losses} times during the approach: giving up")
        lim = self.m.timeouts.reacquire_s
        est = self.tracker.estimate_ne()
        self.tracker.reset_confirmation()
        t0 = self.now()
        nxt = -math.inf
        while not self.tracker.confirmed:
            if self.now() >= nxt:
                nxt = self.now() + 1.0
                if est is not None:
                    self._goto_ne(est[0], est[1], self.m.altitude_m)
                else:
                    self._hold_here()
            self.tick()
            if self.now() - t0 > lim:
                raise _StateTimeout(f"marker not re-acquired within {lim:g} s")
        self.transition("APPROACH_GPS", f"marker {self.tracker.confirmed_id} re-acquired")

    def _yaw_error_now(self, n: int = 3) -> float | None:
        fresh = self._fresh_sightings(self.now(), n, 4.0)
        if not fresh:
            return None
        return statistics.median(s.yaw_to_align_deg for s in fresh)

    def align(self) -> bool:
        """CONDITION_YAW relative by the measured yaw_to_align_deg; ATTITUDE checks the turn;
        repeated (3 tries) until the camera agrees within half the yaw tolerance.
        False: the marker went out of view (the caller re-acquires it)."""
        lim = self.m.timeouts.align_s
        t0 = self.now()
        for _attempt in range(3):
            delta = self._yaw_error_now()
            if delta is None:
                self._hold_here()
                self.transition("REACQUIRE", "marker out of view while aligning")
                self.reacquire()
                return False
            if abs(delta) <= self.m.yaw_tolerance_deg * 0.5:
                self.log.event({"t_s": self.now(), "state": "ALIGN", "aligned_deg": delta})
                return True
            yaw0 = self.tel().yaw_rad
            target = yaw0 + math.radians(delta)
            self.link.condition_yaw_relative(delta, YAW_RATE_DPS)
            self.log.event({"t_s": self.now(), "state": "ALIGN", "condition_yaw_deg": delta})
            t_turn = self.now()
            turn_s = abs(delta) / YAW_RATE_DPS + 1.0

            def turned() -> bool:
                # ATTITUDE: at the expected heading, or the turn is over (the vehicle may count a
                # relative turn from its yaw target rather than its yaw); the camera then re-checks
                still = abs(self.link.latest["ATTITUDE"].yawspeed) < math.radians(2)
                return still and (abs(heading_error_deg(self.tel().yaw_rad, target)) < 1.0
                                  or self.now() - t_turn > turn_s)

            self.wait_ticks(turned, max(1.0, lim - (self.now() - t0)), "the yaw turn (ATTITUDE)")
        self.log.event({"t_s": self.now(), "state": "ALIGN", "note": "3 turns done"})
        return True

    def do_land(self) -> str:
        """LAND with LANDING_TARGET (MAV_FRAME_BODY_FRD) from every fresh detection."""
        self.set_mode("LAND")
        lim = self.m.timeouts.land_s
        t0 = self.now()
        while self.link.armed or self.tel().rel_alt_m > 0.3:
            s = self.tick()
            if s is not None and s.offset_frd_m is not None and s.offset_frd_m[2] > 0:
                # the line of sight in the body frame, as ArduPilot's precision landing reads it:
                # (-tan(angle_y), tan(angle_x), 1) ~ (forward, right, down) / down
                fwd, right, down = s.offset_frd_m
                ax, ay = math.atan2(right, down), math.atan2(-fwd, down)
                self.link.landing_target(ax, ay, math.sqrt(fwd * fwd + right * right + down * down), (fwd, right, down))
            if self.now() - t0 > lim:
                raise _StateTimeout(f"LAND took longer than {lim:g} s")
            if not self.link.armed and self.tel().rel_alt_m < 0.5:
                break
        return f"landed on marker {self.tracker.confirmed_id}"

    def do_rtl(self, reason: str) -> None:
        self.transition("RTL", reason)
        self.set_mode("RTL")
        lim = self.m.timeouts.rtl_s
        t0 = self.now()
        while self.now() - t0 < lim:
            self.tick()
            tel = self.tel()
            if not tel.armed and tel.rel_alt_m < 0.5:
                self.log.event({"t_s": self.now(), "state": "RTL", "landed": True})
                return
            n, e = self.ne_of(tel)
            if math.hypot(n, e) < 0.5 and tel.rel_alt_m < 0.3:
                return
        self.log.event({"t_s": self.now(), "state": "RTL", "note": f"still returning after {lim:g} s"})

    # ---- failures -----------------------------------------------------------

    def _safe_stop(self, mode: str, reason: str) -> str:
        """Put the vehicle in `mode` (loiter/rtl; 'none' on the ground: disarm if armed)."""
        self.expected_mode = None
        self.link.interrupt = None  # the safe-mode commands must not be cut short
        self.transition("ABORTED", reason)
        try:
            self.link.poll()
            tel = self.tel()
            if tel is not None and tel.armed and tel.rel_alt_m > 0.3:
                self.airborne = True  # whatever we thought: it is flying
            if not self.airborne:
                if self.link.armed:
                    self.link.disarm()
                return reason
            self.link.set_mode("RTL" if mode == "rtl" else "LOITER")
            return f"{reason}; vehicle switched to {'RTL' if mode == 'rtl' else 'LOITER'}"
        except MarkercliError as exc:
            return f"{reason}; could not switch the vehicle to a safe mode ({exc})"

    def _on_link_lost(self, why: str) -> str:
        """No motion commands any more; wait for the link; on its return command the failsafe."""
        self.link_was_lost = True
        self.link.interrupt = None
        was_returning = self.state == "RTL"
        self.expected_mode = None
        self.transition("ABORTED", why)
        self.note(f"{why}: motion commands stopped, waiting for the link")
        wait_s = max(3 * self.m.link_timeout_s, 10.0)
        t0 = time.monotonic()
        hb0 = self.link.heartbeats
        while time.monotonic() - t0 < self.link.wall_s(wait_s) + 1.0:
            if self.stop.is_set():
                break
            self.link.sleep(0.05)
            if self.link.heartbeats > hb0 and not self.link.link_lost():
                mode = "RTL" if self.m.failsafe == "rtl" or was_returning else "LOITER"
                try:
                    self.link.set_mode(mode)
                except MarkercliError as exc:
                    return f"{why}; link came back but switching to {mode} failed ({exc})"
                self.log.event({"t_s": self.now(), "link": "back", "failsafe": mode})
                return f"{why}; link came back, vehicle switched to {mode}"
        return f"{why}; link did not come back within {wait_s:g} s: the vehicle is on its own failsafe"

    # ---- result ---------------------------------------------------------------

    def where(self) -> dict:
        tel = self.tel()
        if tel is None or self.home is None:
            return {}
        n, e = self.ne_of(tel)
        return {"lat": tel.lat_deg, "lon": tel.lon_deg, "rel_alt_m": tel.rel_alt_m, "north_m": n, "east_m": e,
                "mode": tel.mode, "armed": tel.armed}

    def _finish(self, success: bool, reason: str) -> FlyResult:
        est = self.tracker.estimate_ne()
        s = self.final_sighting or self.last_sighting
        summary: dict[str, Any] = {
            "success": success, "final_state": self.state, "reason": reason,
            "marker_id": self.tracker.confirmed_id, "mission": self.m.model_dump(),
            "states": self.state_times, "home": list(self.home) if self.home else None,
            "vehicle_left": self.where(), "frames": self.frames_seen,
            "link_lost": self.link_was_lost,
            "mission_time_s": self.now() - (self.state_times[1]["t_s"] if len(self.state_times) > 1 else 0.0),
        }
        if est is not None:
            summary["marker_estimate"] = {"north_m": est[0], "east_m": est[1]}
        if s is not None:
            summary["final_offset"] = {"forward_m": s.offset_fr_m[0], "right_m": s.offset_fr_m[1],
                                       "horizontal_m": s.horizontal_m, "height_m": s.height_m,
                                       "yaw_to_align_deg": s.yaw_to_align_deg}
        truth_ne = None
        if self.truth is not None:
            t, p, _v, R, armed, mode = _truth_tuple(self.truth())
            yaw = math.degrees(frames.attitude_from_R_ned_body(R)[2])
            tr: dict[str, Any] = {"vehicle_north_m": float(p[0]), "vehicle_east_m": float(p[1]),
                                  "vehicle_down_m": float(p[2]), "vehicle_yaw_deg": frames.wrap_360(yaw),
                                  "armed": bool(armed), "mode": mode}
            if self.truth_markers:
                truth_ne = [(tm.north_m, tm.east_m) for tm in self.truth_markers]
                tm = next((m for m in self.truth_markers if m.marker_id == self.tracker.confirmed_id), None)
                if tm is None:
                    tm = min(self.truth_markers, key=lambda m: math.hypot(m.north_m - p[0], m.east_m - p[1]))
                tr.update({
                    "marker_id": tm.marker_id, "marker_north_m": tm.north_m, "marker_east_m": tm.east_m,
                    "horizontal_error_m": float(math.hypot(p[0] - tm.north_m, p[1] - tm.east_m)),
                    "yaw_error_deg": frames.wrap_180(yaw - tm.yaw_deg),
                    "estimate_error_m": (float(math.hypot(est[0] - tm.north_m, est[1] - tm.east_m))
                                         if est is not None else None),
                })
            summary["truth"] = tr
        self.log.close()
        try:
            self.log.plot(plan_ne(self.plan) if self.plan else np.zeros((0, 2)), est, truth_ne,
                          title=f"markercli fly: {'success' if success else 'no success'} ({self.state})")
        except Exception as exc:  # a plot must never hide the flight's result
            summary["plot_error"] = str(exc)
        self.log.write_summary(summary)
        return FlyResult(success, self.state, reason, summary, str(self.log.dir))


# ---------------------------------------------------------------------------
# Simulator helpers (no sim import: they read the world config only)
# ---------------------------------------------------------------------------


def _truth_tuple(t) -> tuple:
    """(time_s, p_ned_m, v_ned_mps, R_ned_body, armed, mode) of a simulator truth record or tuple."""
    if hasattr(t, "p_ned_m"):
        return (t.time_s, np.asarray(t.p_ned_m), np.asarray(t.v_ned_mps), np.asarray(t.R_ned_body), t.armed, t.mode)
    return tuple(t)


def markers_from_world(world) -> MarkersConfig:
    """A markers config matching a simulator world: its first marker's dictionary,
    each marker's size, any id wanted."""
    if not world.markers:
        return MarkersConfig()
    d = world.markers[0].dictionary
    same = [m for m in world.markers if m.dictionary == d]
    return MarkersConfig(dictionary=d, size_m=same[0].size_m, sizes_m={m.id: m.size_m for m in same})


def truth_markers_of(world) -> list[TruthMarker]:
    """The world's markers as TruthMarker (metres from home, yaw of +X from north)."""
    return [TruthMarker(m.id, m.north_m, m.east_m, m.yaw_deg) for m in world.markers]
