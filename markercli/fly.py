"""`markercli fly`: search for a marker, confirm it, approach it, align with it (thesis ch. 3.5, 4.3.3, 5).

The runner of the mission. Every decision (states, thresholds, retries, the
fence, the failsafes) is made by the pure
:class:`~markercli.mission_controller.MissionController`; this module owns
what touches the world:

- the tick loop: each tick it reads the link (:class:`~markercli.mavlink_link.VehicleLink`
  or anything with its methods), reads the newest camera frame, detects and
  geolocates the wanted markers in it (from the telemetry interpolated at the
  frame's time), hands all that to ``controller.step`` and carries out the
  answer (MAVLink commands, log rows, notes);
- the frame sources of the simulators (the embedded simulator's camera, frames rendered
  from telemetry); the live ones (a video device, file, stream, pipeline) are in
  :mod:`markercli.frame_sources`;
- the logs (:class:`~markercli.flight_log.FlightLog`) and ``summary.json``.

Time passes only through ``link.now()`` and ``link.sleep()`` (vehicle
seconds), so a link whose ``sleep`` steps a simulator flies in lockstep. It
knows nothing of simulator worlds: ground truth for ``summary.json`` comes
from an optional ``truth`` object the caller passes in (see :class:`FlightTruth`).
"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from markercli import frames, geodesy
from markercli.config import Camera, MarkersConfig, MissionConfig
from markercli.errors import LinkError, MarkercliError, MissionError
from markercli.flight_log import FlightLog
from markercli.frame_sources import (  # noqa: F401  (the live sources, re-exported for callers)
    DeviceFrames,
    FileFrames,
    Frame,
    FrameSource,
    PipeFrames,
    open_frames,
)
from markercli.fly_outputs import FlightOutputs
from markercli.geolocate import geolocate_offset
from markercli.mavlink_link import MissionItem, WaitInterrupted, mavlink
from markercli.mission_controller import (  # noqa: F401  (the decisions, re-exported for callers)
    Ack,
    Arm,
    ConditionYaw,
    Connect,
    Decision,
    Disarm,
    GotoGlobal,
    LandingTarget,
    MarkerFix,
    MissionController,
    MoveBody,
    Observation,
    ReopenCamera,
    SetMode,
    Sighting,
    StartMission,
    State,
    Takeoff,
    TargetTracker,
    UploadMission,
    VehicleState,
    heading_error_deg,
    search_finished,
    visual_step,
)
from markercli.missions import MAV_FRAME_GLOBAL, plan_ne

STATES = tuple(s.value for s in State)

#: a world.yaml home farther than this from the vehicle's HOME_POSITION is named (m)
HOME_NOTE_M = 0.5
#: shortest wall time (s) a mission upload may take before it counts as timed out
MIN_UPLOAD_WALL_S = 5.0


# ---------------------------------------------------------------------------
# Camera frames
# ---------------------------------------------------------------------------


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
        return Frame(f.image, float(f.time_s))

    def close(self) -> None:
        pass


class TelemetryRenderFrames:
    """Synthetic frames rendered from the vehicle's own telemetry (GLOBAL_POSITION_INT +
    ATTITUDE), at `rate_hz` vehicle time: flies ArduPilot SITL with a simulated camera.

    render(p_ned_m, R_ned_body) -> image, p_ned_m metres from the world's origin.
    world_home = (lat, lon, alt_amsl) of world.yaml's home. The world is placed on the
    vehicle's own HOME_POSITION once it is known (:meth:`on_home`), so the rendered
    markers sit where world.yaml puts them relative to home, wherever SITL started.
    """

    def __init__(self, render: Callable[[np.ndarray, np.ndarray], np.ndarray], camera: Camera,
                 link, world_home: tuple[float, float, float], rate_hz: float = 10.0):
        self.render = render
        self.camera = camera
        self.link = link
        self.world_home = world_home
        self.home: tuple[float, float, float] | None = None
        self.period = 1.0 / rate_hz
        self._next = -math.inf

    def on_home(self, vehicle_home: tuple[float, float, float]) -> dict:
        """Place the world on the vehicle's home; what was done, with a note when world.yaml's
        home is more than HOME_NOTE_M away."""
        out = self._place(vehicle_home, "the vehicle's HOME_POSITION", "the vehicle's HOME_POSITION")
        return {**out, "vehicle_home": list(vehicle_home)}

    def _place(self, home: tuple[float, float, float], placed_on: str, where: str) -> dict:
        """Put the world's origin on `home` (lat, lon, alt_amsl): summary.json's world_home, with a
        note when world.yaml's home is more than HOME_NOTE_M away (`where` names `home` in it)."""
        self.home = tuple(home)
        d = geodesy.inverse(home[0], home[1], self.world_home[0], self.world_home[1])[0]
        out = {"placed_on": placed_on, "world_yaml_home": list(self.world_home),
               "world_yaml_home_offset_m": round(float(d), 3)}
        if d > HOME_NOTE_M:
            out["note"] = (f"note: world.yaml's home is {d:.2f} m from {where} ({home[0]:.7f}, {home[1]:.7f}): "
                           f"the rendered world is placed there (start SITL with --home at world.yaml's home "
                           f"to match)")
        return out

    def read(self) -> Frame | None:
        tel = self.link.telemetry()
        if tel is None or self.home is None:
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


# ---------------------------------------------------------------------------
# The runner
# ---------------------------------------------------------------------------


class FlightTruth(Protocol):
    """Ground truth of a simulated flight, for the logs (never for decisions)."""

    def row(self) -> dict:
        """true_* columns for one telemetry.jsonl row."""

    def summary(self, marker_id: int | None, estimate_ne: tuple[float, float] | None) -> dict:
        """summary.json's 'truth' section: true final errors against the marker flown to."""

    def markers_ne(self) -> list[tuple[float, float]]:
        """The true markers, metres north/east of home (for flight.png)."""


@dataclass
class FlyResult:
    success: bool
    state: str
    reason: str
    summary: dict
    log_dir: str


class FlyMission:
    """Flies the mission on a connected-or-connectable `link` with camera `frames_src`.

    detector: a MarkerDetector (markers + camera + vehicle). truth: a
    :class:`FlightTruth` in a simulator, else None. status: called with a one-line
    status (state, altitude, distance). note: called with lines for the user. stop: a
    threading.Event set by the signal handler (Ctrl-C, SIGTERM); quit: one set by a second Ctrl-C
    (stop waiting for the safe action, write the summary). info: extra
    summary.json fields (which camera, which world home). survey: fly the search plan only and
    survey every marker seen (survey.geojson, survey.csv and summary.json's survey in the log);
    surveyed: called with each markercli.survey.SurveyMarker when first surveyed. The safety
    rules are the controller's (:mod:`markercli.mission_controller`).
    """

    def __init__(self, link, frames_src: FrameSource, detector, mission: MissionConfig, log: FlightLog, *,
                 markers: MarkersConfig, land: bool | None = None, truth: FlightTruth | None = None,
                 status: Callable[[str], None] | None = None, note: Callable[[str], None] | None = None,
                 stop: threading.Event | None = None, connect_timeout_s: float | None = None,
                 info: dict | None = None, quit: threading.Event | None = None, survey: bool = False,
                 surveyed: Callable[[Any], None] | None = None):
        self.link = link
        self.frames = frames_src
        self.detector = detector
        self.m = mission
        self.log = log
        self.markers = markers
        self.truth = truth
        self.status_cb = status or (lambda s: None)
        self.note = note or (lambda s: None)
        self.stop = stop or threading.Event()
        self.info = dict(info or {})
        self.ctl = MissionController(mission, frames_src.camera, land=land, connect_timeout_s=connect_timeout_s,
                                     survey=survey)
        self.surveyed_cb = surveyed or (lambda m: None)
        self._next_tel_log = -math.inf
        self._next_status = 0.0
        self._home_placed = False
        self._plans: list = []  # the search plans uploaded (items), for the log's plan files
        self._frame_t: float | None = None  # capture time (vehicle s) of the newest frame read
        self.quit = quit or threading.Event()
        self.out = FlightOutputs(log, link, self.note)

    # ---- compatibility views of the controller's state -------------------------

    @property
    def state(self) -> str:
        return str(self.ctl.state)

    @property
    def state_times(self) -> list[dict]:
        return self.ctl.state_times

    @property
    def tracker(self) -> TargetTracker:
        return self.ctl.tracker

    # ---- the loop ----------------------------------------------------------------

    def run(self) -> FlyResult:
        """Fly until the controller is done (or a second Ctrl-C, :attr:`quit`); the result, with
        summary.json written when it can be. A log that cannot be written (a full disk) never stops
        this loop: the mission ends with ``on_abort`` and the summary says the log is incomplete."""
        ack: Ack | None = None
        while True:
            obs = self._observation(ack)
            try:
                dec = self.ctl.step(obs)
            except Exception as exc:  # noqa: BLE001 - a bug must still end in a summary, not a traceback
                self.ctl.finished = True
                self.ctl.reason = f"internal error in the mission controller: {type(exc).__name__}: {exc}"
                self.note(self.ctl.reason)
                break
            self._record(dec)
            if dec.done:
                break
            if self.quit.is_set():
                self._quit_now()
                break
            # the safe-stop commands are cut short only by a second Ctrl-C
            self.link.interrupt = self.quit if self.ctl.stopping else self.stop
            ack = self._execute(dec.commands)
            self._after_tick()
            self.link.sleep(0.01)
        return self._finish()

    def _quit_now(self) -> None:
        """A second Ctrl-C: stop waiting for the vehicle; the summary says what it was last told."""
        ctl = self.ctl
        told = f" while commanding '{ctl.safe_action}'" if ctl.safe_action else ""
        ctl.finished = True
        ctl.reason = (f"quit by a second Ctrl-C in {self.state}{told}: markercli stopped waiting, the vehicle "
                      f"may not have finished the safe action ({ctl.reason or 'no reason yet'})")

    def _observation(self, ack: Ack | None) -> Observation:
        link = self.link
        error = None
        link.poll()
        self.out.reboot_seen(self.state)
        tel = link.telemetry()
        vs = None
        if tel is not None:
            vs = dataclasses.replace(tel, v_ned_mps=tuple(tel.v_ned_mps), yaw_rate_rps=link.yaw_rate_rps())
        fixes = None
        if self.ctl.home is not None and tel is not None:
            try:
                if not self._home_placed:
                    self._place_world(self.ctl.home)
                f = self.frames.read()
                self._camera_events()
                if f is not None:
                    self._frame_t = f.time_s if self._frame_t is None else max(self._frame_t, f.time_s)
                    fixes = marker_fixes(f, self.link.telemetry_at(f.time_s), self.frames.camera,
                                         self.detector, self.markers, any_id=self.ctl.surveying)
            except MarkercliError as exc:
                error = str(exc)
            except Exception as exc:  # noqa: BLE001 - a bug in the camera path still ends the flight safely
                error = f"internal error: {type(exc).__name__}: {exc}"
        now = link.now()
        return Observation(
            time_s=now, vehicle=vs, armed=link.armed, mode=link.mode, home=link.home(),
            ekf_ready=link.ekf_ready(), link_lost=link.link_lost(), link_timeout_s=link.link_timeout_s,
            heartbeats=link.heartbeats, interrupted=self.stop.is_set(), mission_current=link.mission_current(),
            mission_reached=frozenset(link.reached_items()), rc_throttle_us=link.rc_throttle_us(),
            gps_h_acc_m=_gps_h_acc_m(link),
            fixes=fixes, ack=ack, error=error or self.out.trouble(),
            frame_age_s=None if self._frame_t is None else now - self._frame_t)

    def _camera_events(self) -> None:
        """The live frame source's own events (stopped, reopened) into the event log."""
        events = getattr(self.frames, "events", None)
        while events:
            self.log.event({"t_s": self.link.now(), **events.popleft()})

    def _place_world(self, home: tuple[float, float, float]) -> None:
        """Tell a frame source that renders a world where the vehicle's home is."""
        self._home_placed = True
        on_home = getattr(self.frames, "on_home", None)
        placed = on_home(home) if on_home is not None else None
        if placed:
            self.info["world_home"] = placed
            if placed.get("note"):
                self.note(placed["note"])

    def _record(self, dec: Decision) -> None:
        """The decision's log rows and notes (the log never raises: a failed write is a log problem)."""
        for line in dec.notes:
            self.note(line)
        for m in dec.surveyed:
            self.surveyed_cb(m)
        try:
            for row in dec.events:
                self.log.event(row)
            for row in dec.detections:
                self.log.detections.write(row)
        except Exception as exc:  # noqa: BLE001 - a bad row must not stop the flight either
            self.log.add_problem(f"internal error writing the log: {type(exc).__name__}: {exc}")

    # ---- commands ------------------------------------------------------------------

    def _execute(self, commands: list) -> Ack | None:
        ack = None
        for c in commands:
            if not c.needs_ack:
                self._send(c)
                continue
            try:
                self._do(c)
                ack = Ack(c)
            except WaitInterrupted as exc:
                ack = Ack(c, "interrupted", str(exc))
            except LinkError as exc:
                ack = Ack(c, "link", str(exc))
            except MissionError as exc:
                timed_out = "timed out" in str(exc) or "no COMMAND_ACK" in str(exc)
                ack = Ack(c, "timeout" if timed_out else "refused", str(exc))
            except MarkercliError as exc:
                ack = Ack(c, "refused", str(exc))
        return ack

    def _send(self, c) -> None:
        """Commands without an answer (streamed position targets, LANDING_TARGET)."""
        if isinstance(c, GotoGlobal):
            self.link.goto_global(c.lat_deg, c.lon_deg, c.rel_alt_m, c.yaw_rad)
        elif isinstance(c, MoveBody):
            self.link.move_body_offset(c.forward_m, c.right_m, c.down_m, c.yaw_rad)
        elif isinstance(c, LandingTarget):  # from this tick's frame: stamped with its capture (vehicle us)
            t_us = 0 if self._frame_t is None else max(0, int(round(self._frame_t * 1e6)))
            self.link.landing_target(c.angle_x_rad, c.angle_y_rad, c.distance_m, c.p_body_marker_m, time_usec=t_us)
        elif isinstance(c, ReopenCamera):
            reopen = getattr(self.frames, "reopen", None)
            if reopen is not None:
                reopen()
        else:
            raise TypeError(f"unknown command {c!r}")

    def _do(self, c) -> None:
        """Commands with an answer: each raises the link's error when refused or unanswered."""
        link = self.link
        if isinstance(c, Connect):
            link.connect(c.heartbeat_timeout_s)
            link.request_streams()
            link.request_streams({"RC_CHANNELS": 2.0})  # only for the 'loiter needs RC' warning
            link.wait_ready(c.ready_timeout_s)
        elif isinstance(c, SetMode):
            link.set_mode(c.mode)
        elif isinstance(c, Arm):
            link.arm(timeout_s=c.timeout_s)
        elif isinstance(c, Disarm):
            link.disarm()
        elif isinstance(c, Takeoff):
            link.takeoff(c.alt_m, timeout_s=c.timeout_s)
        elif isinstance(c, UploadMission):
            # a second search pass is another plan: plan.waypoints keeps the first, plan_2.waypoints the next
            plans = self._plans
            if not plans or plans[-1] != c.items:  # (an upload retried is the same plan)
                plans.append(c.items)
            self.out.write_plan(c.items, len(plans))
            # a sped-up simulator makes 20 vehicle s a fraction of a wall second; on a busy machine
            # the vehicle may not even be scheduled in that: give every upload a few wall seconds
            timeout_s = max(c.timeout_s, MIN_UPLOAD_WALL_S * getattr(link, "rate", 1.0))
            link.upload_mission([_mission_item(it) for it in c.items], timeout_s=timeout_s)
        elif isinstance(c, StartMission):
            link.start_mission(1)
        elif isinstance(c, ConditionYaw):
            link.condition_yaw_relative(c.delta_deg, c.rate_dps)
        else:
            raise TypeError(f"unknown command {c!r}")

    # ---- logs -------------------------------------------------------------------------

    def _after_tick(self) -> None:
        now = self.link.now()
        tel = self.link.telemetry()
        if tel is not None and self.ctl.home is not None and now >= self._next_tel_log:
            self._next_tel_log = now + 0.2
            self._log_telemetry(tel)
        if now >= self._next_status:
            self._next_status = now + 0.5
            self.status_cb(self.status_line())
        self.log.maybe_sync()

    def status_line(self) -> str:
        tel = self.link.telemetry()
        alt = f"{tel.rel_alt_m:5.1f} m" if tel else "  -  "
        d = self.ctl.target_distance_m()
        mode = tel.mode if tel else self.link.mode
        return f"{self.state:<15} alt {alt}  mode {mode:<7} target {'-' if d is None else f'{d:.2f} m'}"

    def _log_telemetry(self, tel) -> None:
        n, e = self.ctl.ne_of(tel.lat_deg, tel.lon_deg)
        row = {"t_s": round(tel.time_s, 3), "lat": tel.lat_deg, "lon": tel.lon_deg, "rel_alt_m": tel.rel_alt_m,
               "north_m": n, "east_m": e, "yaw_deg": frames.wrap_360(math.degrees(tel.yaw_rad)),
               "mode": tel.mode, "state": self.state, "armed": tel.armed}
        if self.truth is not None:
            row.update(self.truth.row())
        self.log.telemetry.write(row)

    def _finish(self) -> FlyResult:
        """The summary, the closed log, summary.json and flight.png. Never raises for the log: what
        could not be written is in summary.json (log_complete, log_problems) or, failing that, a note."""
        ctl = self.ctl
        try:
            self.link.poll()  # a reboot whose messages came last
        except Exception:  # noqa: BLE001 - the link may be gone; the summary is still written
            pass
        self.out.reboot_seen(self.state)
        est = ctl.tracker.estimate_ne()
        summary = ctl.summary()
        summary["vehicle_left"] = vehicle_where(self.link, ctl)
        if ctl.home is not None:
            summary["home_source"] = "the vehicle's HOME_POSITION"
        summary.update(self.info)
        summary["camera_timing"] = _camera_timing_of(self.frames, self.link)
        if self.quit.is_set():
            summary["quit_early"] = "a second Ctrl-C: the summary was written without waiting for the vehicle"
        ctl.reason = self.out.reboot_summary(summary, ctl.reason)
        summary["detector"] = {"backend": self.detector.backend_name,
                               "min_marker_side_px": self.detector.min_marker_side_px,
                               "search_scale": self.detector.search_scale}
        truth_ne = None
        if self.truth is not None and ctl.connected:
            summary["truth"] = self.truth.summary(ctl.tracker.confirmed_id, est)
            truth_ne = self.truth.markers_ne()

        if ctl.survey is not None:
            self.out.write_survey(summary, ctl.survey)

        def plot() -> None:
            self.log.plot(plan_ne(ctl.plan) if ctl.plan else np.zeros((0, 2)), est, truth_ne,
                          title=f"markercli fly: {'success' if ctl.success else 'no success'} ({self.state})")

        self.out.close_and_write(summary, plot)
        return FlyResult(ctl.success, self.state, ctl.reason, summary, str(self.log.dir))


def marker_fixes(f: Frame, tel, camera, detector, markers: MarkersConfig,
                 any_id: bool = False) -> tuple[MarkerFix, ...]:
    """The wanted markers (any_id: every marker of the dictionary, a survey) detected in frame `f`,
    geolocated from `tel` (the vehicle's pose at the frame's capture time, VehicleState; the
    marker's altitude from its alt_amsl_m); the frame's size is checked against `camera` first."""
    h, w = f.image.shape[:2]
    camera.check_image_size(w, h, "the camera source's frames")
    out = []
    for d in detector.detect(f.image, attitude_rad=(tel.roll_rad, tel.pitch_rad)):
        if not d.has_pose or not (any_id or markers.is_wanted(d.id)):
            continue
        fix = geolocate_offset(d.marker_offset_frd_m, tel.lat_deg, tel.lon_deg, tel.roll_rad,
                               tel.pitch_rad, tel.yaw_rad, alt_m=getattr(tel, "alt_amsl_m", None))
        fwd, right, down = frames.level_from_body(d.marker_offset_frd_m, tel.roll_rad, tel.pitch_rad)
        out.append(MarkerFix(
            f.time_s, int(d.id), tel.lat_deg, tel.lon_deg, (fix.north_m, fix.east_m), (fwd, right), down,
            float(d.yaw_to_align_deg), fix.lat_deg, fix.lon_deg, tuple(float(x) for x in d.marker_offset_frd_m),
            {"distance_m": d.distance_m, "reprojection_error_px": d.reprojection_error_px,
             "ambiguity": d.ambiguity}, alt_m=fix.alt_m))
    return tuple(out)


def vehicle_where(link, ctl) -> dict:
    """summary.json's vehicle_left: the newest telemetry (lat/lon deg, m above and north/east of home,
    mode, armed); {} before telemetry and home."""
    tel = link.telemetry()
    if tel is None or ctl.home is None:
        return {}
    n, e = ctl.ne_of(tel.lat_deg, tel.lon_deg)
    return {"lat": tel.lat_deg, "lon": tel.lon_deg, "rel_alt_m": tel.rel_alt_m, "north_m": n, "east_m": e,
            "mode": tel.mode, "armed": tel.armed}


def _camera_timing_of(frames_src, link) -> dict:
    """summary.json's camera_timing: how frames were stamped (the source's stamp, latency_s), the
    vehicle clock they were put on (TIMESYNC, message stamps) and the watchdog's bound."""
    cam = frames_src.camera
    out = {"latency_s": cam.latency_s, "max_frame_age_s": cam.capture.max_frame_age_s,
           "stamp": getattr(frames_src, "stamp", "the simulator's capture time")}
    clock = getattr(link, "clock", None)
    if clock is not None:
        out["vehicle_clock"] = clock.source
        out["timesync_round_trip_s"] = clock.round_trip_s
    return out


def _gps_h_acc_m(link) -> float | None:
    """GPS_RAW_INT h_acc (mm, MAVLink 2; 0: unknown) in metres, or None (the search's GPS error budget)."""
    g = getattr(link, "latest", {}).get("GPS_RAW_INT")
    h = getattr(g, "h_acc", 0) if g is not None else 0
    return h / 1000.0 if h else None


def _mission_item(it) -> MissionItem:
    frame = mavlink.MAV_FRAME_GLOBAL_INT if it.frame == MAV_FRAME_GLOBAL else mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    return MissionItem(it.command, it.lat_deg, it.lon_deg, it.alt_m, frame=frame, param1=it.params[0],
                       param2=it.params[1], param3=it.params[2], param4=it.params[3])

