"""`markercli fly`: the search-and-approach mission, against the embedded simulator or a vehicle."""

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Optional

import typer

from markercli.cli.app import app, err, out, project_of
from markercli.cli.options import FiniteCommand
from markercli.errors import ConfigError, InputError

@app.command(cls=FiniteCommand)
def fly(
    ctx: typer.Context,
    sitl: Annotated[Optional[str], typer.Option("--connect", "--sitl", metavar="CONNECTION",
        help="Fly this vehicle (a real one, or ArduCopter SITL) instead of the embedded simulator: udpin:HOST:PORT "
             "(udp: the same), udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyUSB0[,BAUD] or serial:DEVICE[:BAUD] "
             "(57600 by default). --sitl is the same option.")] = None,
    mission: Annotated[Optional[Path], typer.Option("--mission", help="mission.yaml (default: ./mission.yaml or the thesis defaults).", dir_okay=False)] = None,
    world: Annotated[Optional[Path], typer.Option("--world", help="Simulator world (default: ./world.yaml or the shipped thesis scenario).", dir_okay=False)] = None,
    camera: Annotated[Optional[Path], typer.Option("--camera", help="Camera calibration; default in the simulator: its own camera model.", dir_okay=False)] = None,
    markers: Annotated[Optional[Path], typer.Option("--markers", help="markers.yaml (default: ./markers.yaml, or the world's markers in the simulator).", dir_okay=False)] = None,
    vehicle: Annotated[Optional[Path], typer.Option("--vehicle", help="vehicle.yaml: the camera mount (default: the thesis's down-looking camera).", dir_okay=False)] = None,
    camera_source: Annotated[Optional[str], typer.Option("--camera-source", metavar="SOURCE",
        help="'sim': render the world from where the vehicle really is (its SIMSTATE: ArduPilot SITL, "
             "markercli sim); a video device index or /dev/videoN; a video file (played at its own frame "
             "rate); a stream URL; 'pipe:COMMAND' reading raw frames from a GStreamer or libcamera command. "
             "Default: the embedded simulator's camera (without --connect), else camera.yaml's source: "
             "device, else 'sim'.")] = None,
    camera_size: Annotated[Optional[str], typer.Option("--camera-size", metavar="WxH",
        help="Frame size to ask of the camera (pixels, e.g. 1280x720; a pipe's raw frame size). "
             "Default: camera.yaml's source: block, else what the device opens in.")] = None,
    camera_rate_hz: Annotated[Optional[float], typer.Option("--camera-rate-hz", metavar="HZ", min=0.1, max=1000,
        help="Frame rate to ask of the camera, frames per second (default: source: block, else the device's).")] = None,
    camera_fourcc: Annotated[Optional[str], typer.Option("--camera-fourcc", metavar="FOURCC",
        help="Pixel format to ask of the camera, four letters such as MJPG or YUYV (default: source: block).")] = None,
    camera_from_estimate: Annotated[bool, typer.Option("--camera-from-estimate",
        help="With --camera-source sim: render from the vehicle's own estimate (GLOBAL_POSITION_INT, "
             "ATTITUDE) instead of its truth, for a vehicle that sends no SIMSTATE. Such a camera moves "
             "with the GPS error, so it cannot show it: the approach then corrects nothing.")] = False,
    log_dir: Annotated[Optional[Path], typer.Option("--log-dir", help="Output folder (default: ./flights/<timestamp>).", file_okay=False)] = None,
    speedup: Annotated[Optional[float], typer.Option("--speedup", min=0.05, max=200,
        help="The embedded simulator runs N x real time (default 4); with --connect: the vehicle's speedup (default 1).")] = None,
    land: Annotated[bool, typer.Option("--land", help="Land on the marker (LANDING_TARGET) instead of hovering at final_altitude_m.")] = False,
    survey: Annotated[bool, typer.Option("--survey",
        help="Fly the search plan only (no approach), geolocate every marker of the dictionary seen, then "
             "return to launch: survey.geojson and survey.csv in the log folder (each id's sightings fused, "
             "with sigma_m, its 1-sigma horizontal uncertainty).")] = False,
    packet_loss: Annotated[float, typer.Option("--packet-loss", min=0.0, max=0.9,
        help="Embedded simulator only: drop this fraction of MAVLink packets each way (testing).")] = 0.0,
    gcs: Annotated[Optional[list[str]], typer.Option("--gcs", metavar="CONNECTION",
        help="Also share the vehicle's MAVLink with a ground station (QGroundControl, Mission Planner, "
             "MAVProxy): udpout:HOST:PORT sends to one listening there (QGroundControl: 14550), "
             "udpin:HOST:PORT waits for one. Repeat for several. A mode change from it stops the mission.")] = None,
    sysid: Annotated[Optional[int], typer.Option("--sysid", metavar="N", min=1, max=254,
        help="fly's MAVLink system id (default: the vehicle's own, as an onboard computer; never 255, "
             "the ground station's).")] = None,
    compid: Annotated[int, typer.Option("--compid", metavar="N", min=2, max=255,
        help="fly's MAVLink component id (default 191, MAV_COMP_ID_ONBOARD_COMPUTER).")] = 191,
    signing_key: Annotated[Optional[Path], typer.Option("--signing-key", metavar="FILE", dir_okay=False,
        help="MAVLink 2 signing: a file (readable by you only) holding the vehicle's signing passphrase; "
             "the key is its SHA-256, as MAVProxy's 'signing setup'. Default: signing_passphrase in markercli.yaml.")] = None,
) -> None:
    """Search for the marker, confirm it, fly to it and align with it (thesis ch. 5).

    Without --connect (--sitl) the embedded simulator is started and flown over MAVLink on
    127.0.0.1 exactly like an external vehicle. Outputs (telemetry, .tlog,
    detections, plan.waypoints, summary.json, flight.png) go to --log-dir.
    """
    project = project_of(ctx)
    plan = _plan(project, sitl, mission, world, camera, markers, vehicle, camera_source, log_dir,
                 speedup, land, packet_loss)
    plan.gcs = list(gcs or [])
    _camera_settings(plan, camera_size, camera_rate_hz, camera_fourcc)
    plan.identity, plan.signing_key = _identity(project, sysid, compid, signing_key)
    plan.from_estimate = _from_estimate(plan, camera_from_estimate)
    if survey and land:
        raise InputError("--survey flies the search only and returns to launch: it cannot --land on a marker")
    plan.survey = survey
    result = _fly_run(plan)
    _print_result(result)
    if result.summary.get("quit_early"):
        raise typer.Exit(130)
    if not result.success:
        raise typer.Exit(1)


# ---------------------------------------------------------------------------------------------------------------
# parse: the files and options, checked before anything is opened, bound or written
# ---------------------------------------------------------------------------------------------------------------

#: camera sources whose frames the simulator renders (its own camera model unless --camera names another)
SIMULATED = ("embedded", "sim")


@dataclass
class _FlyPlan:
    """One fly run, parsed and checked: the configs (markercli.config models), where the frames come from,
    the vehicle's connection (sitl None: the embedded simulator) and the log folder."""

    sitl: str | None
    source: str  # "embedded", "sim", or a video device / file / stream
    scale: float  # vehicle seconds per wall second
    packet_loss: float
    mission: object
    vehicle: object
    world: object
    markers: object
    camera_path: Path | None
    given_camera: object  # a markercli Camera or None
    folder: Path
    gcs: list = field(default_factory=list)  # ground-station endpoints the link is shared with (--gcs)
    identity: object = None  # markercli.mavlink.identity.Identity (--sysid, --compid)
    signing_key: bytes | None = None  # MAVLink 2 signing (--signing-key, markercli.yaml signing_passphrase)
    from_estimate: bool = False  # --camera-from-estimate: 'sim' frames from the vehicle's estimate, not its truth
    survey: bool = False  # --survey: the search plan only, every marker seen surveyed

    @property
    def embedded(self) -> bool:
        return self.sitl is None


def _load_configs(project, mission_p, vehicle_p, world_p):
    """(MissionConfig, VehicleConfig, WorldConfig): the files found, else the defaults and the shipped world."""
    import yaml

    from markercli.config import MissionConfig, VehicleConfig, load_mission, load_vehicle, parse_model
    from sim.config import WorldConfig, load_world
    from markercli.project_init import example_text

    mp = project.path_for("mission", mission_p)
    mcfg = load_mission(mp) if mp is not None else MissionConfig()
    vp = project.path_for("vehicle", vehicle_p)
    vcfg = load_vehicle(vp) if vp is not None else VehicleConfig()
    wp = project.path_for("world", world_p)
    if wp is not None:
        return mcfg, vcfg, load_world(wp)
    return mcfg, vcfg, parse_model(WorldConfig, yaml.safe_load(example_text("world.yaml")),
                                   "shipped examples/world.yaml")


def _source_of(sitl, camera_source, packet_loss) -> str:
    embedded = sitl is None
    if embedded and camera_source not in (None, "embedded"):
        raise InputError("--camera-source needs --connect: the embedded simulator brings its own camera")
    if packet_loss and not embedded:
        raise InputError("--packet-loss is for the embedded simulator only")
    return "embedded" if embedded else (camera_source or "sim")


def _device_of(camera_path) -> str | None:
    """camera.yaml's ``source: device:`` (None: no file, an OpenCV calibration, or no device named)."""
    from markercli.config import load_camera

    return load_camera(camera_path).capture.device if camera_path is not None else None


def _markers_for(project, markers_p, source: str, wcfg):
    """The markers to fly to: the markers file, else (simulated camera) the world's."""
    from markercli.config import load_markers
    from markercli.sim_truth import markers_from_world

    kp = project.path_for("markers", markers_p)
    if kp is None:
        if source in SIMULATED:
            return markers_from_world(wcfg)  # a world with no markers flies the search and returns
        raise ConfigError("no markers file: give --markers FILE (dictionary, size_m, target_ids) or put a markers.yaml here")
    mk = load_markers(kp)
    unsized = [i for i in mk.target_ids if mk.size_of(i) is None] if mk.target_ids else ([] if mk.has_size else ["any"])
    if unsized:
        raise ConfigError(f"{kp}: no size_m: fly cannot fly to a marker of unknown size (give size_m in metres)")
    if source in SIMULATED:
        for wm in wcfg.markers:
            if mk.is_wanted(wm.id) and abs(mk.size_of(wm.id) - wm.size_m) > 1e-6:
                err.print(f"warning: {kp} says marker {wm.id} is {mk.size_of(wm.id):g} m but the world's is "
                          f"{wm.size_m:g} m: distances to it will be off by x{wm.size_m / mk.size_of(wm.id):.2f}",
                          markup=False)
    return mk


def _identity(project, sysid, compid, key_file):
    """(Identity, signing key or None) from the options and markercli.yaml; InputError on a bad one."""
    from markercli.mavlink import signing
    from markercli.mavlink.identity import Identity

    identity = Identity(sysid, compid)
    identity.check()
    if key_file is not None:
        return identity, signing.load_key_file(key_file)
    passphrase = project.config.signing_passphrase
    if passphrase is None:
        return identity, None
    if project.source is not None:
        signing.check_private(project.source, "project file (it holds signing_passphrase)")
    return identity, signing.key_from_passphrase(passphrase)


def _plan(project, sitl, mission_p, world_p, camera_p, markers_p, vehicle_p, camera_source, log_dir,
          speedup, land, packet_loss) -> _FlyPlan:
    from markercli.config import load_camera
    from markercli.flight_log import default_log_dir

    mcfg, vcfg, wcfg = _load_configs(project, mission_p, vehicle_p, world_p)
    source = _source_of(sitl, camera_source, packet_loss)
    if sitl is not None and camera_source is None:  # camera.yaml's source: device, when it names one
        source = _device_of(project.path_for("camera", camera_p)) or source
    scale = speedup if speedup is not None else (4.0 if sitl is None else 1.0)
    mk = _markers_for(project, markers_p, source, wcfg)
    if land:
        mcfg = mcfg.model_copy(update={"land": True})
    # a simulated camera is the simulator's own unless --camera names another: a ./camera.yaml
    # found in the folder is usually the user's real camera, wrong for the simulator's images
    cp = camera_p if source in SIMULATED else project.path_for("camera", camera_p)
    given_cam = load_camera(cp) if cp is not None else None
    if source not in SIMULATED and given_cam is None:
        raise ConfigError(f"camera source '{source}' needs a calibration: give --camera FILE (markercli calibrate makes one)")
    folder = Path(log_dir) if log_dir is not None else default_log_dir(project.root / "flights")
    return _FlyPlan(sitl, source, scale, packet_loss, mcfg, vcfg, wcfg, mk, cp, given_cam, folder)


# ---------------------------------------------------------------------------------------------------------------
# run: open the frames, the log, the link and the vehicle; fly; close them all whatever happens
# ---------------------------------------------------------------------------------------------------------------


def _camera_settings(plan: _FlyPlan, size: str | None, rate_hz: float | None, fourcc: str | None) -> None:
    """The camera's source: settings with the command line's on top (camera.yaml's source: block
    below them); the options need a real camera source."""
    if size is None and rate_hz is None and fourcc is None:
        return
    if plan.source in SIMULATED or Path(plan.source).is_file():
        raise InputError("--camera-size, --camera-rate-hz and --camera-fourcc are for a camera "
                         "(--camera-source DEVICE, URL or pipe:COMMAND), not a simulated camera or a video file")
    from markercli.calibrate import parse_size
    from markercli.config import CameraSource

    cam = plan.given_camera
    update = {"rate_hz": rate_hz, "fourcc": fourcc}
    if size is not None:
        update["width"], update["height"] = parse_size(size, "--camera-size", "WxH in pixels such as 1280x720")
    data = {**cam.capture.model_dump(), **{k: v for k, v in update.items() if v is not None}}
    try:
        capture = CameraSource(**data)
    except ValueError as exc:
        raise InputError(f"--camera-fourcc: {exc.errors()[0]['msg'].removeprefix('Value error, ')}") from None
    plan.given_camera = dataclasses.replace(cam, capture=capture)


class _Flight:
    """What one fly run holds open; :meth:`close` closes it all in a safe order (any may be None)."""

    def __init__(self):
        self.frames = self.link = self.log = self.vehicle = self.render_camera = self.mission = None
        self.router = None

    def now(self) -> float:
        """The vehicle's clock (0 before the link opens): a video file's frames are paced by it."""
        return self.link.now() if self.link is not None else 0.0

    def vehicle_time_of(self, wall_s: float) -> float:
        """Vehicle seconds at `wall_s` of time.monotonic() (a live frame's capture; the link's clock
        estimate, TIMESYNC, once it is open)."""
        if self.link is not None:
            return self.link.vehicle_time_of(wall_s)
        return wall_s - time.monotonic()

    def close(self) -> None:
        """Close each part, each whatever the others do: a failing one (a full disk under the log)
        must not leave the simulator running or the vehicle's link open. The first error is raised last."""
        first: BaseException | None = None
        for step in (self._close_frames, self._close_link, self._close_log, self._stop_vehicle,
                     self._close_router, self._close_camera):
            try:
                step()
            except Exception as exc:  # noqa: BLE001
                first = first or exc
        if first is not None:
            raise first

    def _close_frames(self) -> None:
        if self.frames is not None:
            self.frames.close()

    def _close_link(self) -> None:
        if self.link is not None:
            self.link.close()

    def _close_log(self) -> None:
        if self.log is not None:
            if self.link is None:  # the link never opened: no flight, leave no empty log behind
                self.log.discard()
            else:
                self.log.close()

    def _stop_vehicle(self) -> None:
        if self.vehicle is not None:
            self.vehicle.stop()

    def _close_router(self) -> None:
        if self.router is not None:
            self.router.close()

    def _close_camera(self) -> None:
        if self.render_camera is not None:
            self.render_camera.close()


def _camera(plan: _FlyPlan):
    """(the Camera the detector uses, how to name it): the simulator's camera model unless one is given."""
    if plan.source in SIMULATED:
        from sim.harness import camera_model

        cam_model = camera_model(plan.world)
    else:
        cam_model = plan.given_camera
    cam = plan.given_camera or cam_model
    cam.check_image_size(cam_model.width, cam_model.height, "the simulator's camera")
    return cam, (f"{plan.camera_path}" if plan.camera_path is not None else "the simulator's camera model")


def _open_vehicle(plan: _FlyPlan, flight: _Flight, cam):
    """The link to the vehicle (embedded: the harness's simulator, pointed at it), the frames when the
    vehicle brings or implies them, and the ground truth (embedded only; else None)."""
    from markercli import fly as flymod
    from markercli.mavlink_link import VehicleLink
    from sim.harness import EmbeddedVehicle

    connection = EmbeddedVehicle.connection if plan.embedded else plan.sitl
    if plan.gcs:  # the mission's link and the ground stations share the vehicle through a router
        from markercli.mavlink_router import MavlinkRouter

        flight.router = MavlinkRouter(connection, plan.gcs).start()
        connection = flight.router.client_connection
    flight.link = VehicleLink(connection, tlog_path=flight.log.tlog_part, time_scale=plan.scale,
                              link_timeout_s=plan.mission.link_timeout_s, identity=plan.identity,
                              signing_key=plan.signing_key, log=lambda s: None)
    if plan.embedded:
        flight.vehicle = EmbeddedVehicle(plan.world, plan.vehicle, speedup=plan.scale, packet_loss=plan.packet_loss)
        if flight.router is not None:
            flight.vehicle.attach(port=flight.router.vehicle_port)
        else:
            flight.vehicle.attach(flight.link)
        flight.frames = flymod.CallbackFrames(flight.vehicle.latest_frame, cam)
        return flight.vehicle.truth()
    if plan.source == "sim":
        return _truth_camera(plan, flight, cam)
    return None


def _from_estimate(plan: _FlyPlan, given: bool) -> bool:
    if given and (plan.embedded or plan.source != "sim"):
        raise InputError("--camera-from-estimate is for --connect (--sitl) with --camera-source sim")
    return given


def _truth_camera(plan: _FlyPlan, flight: _Flight, cam):
    """The 'sim' frames against a vehicle: rendered from its truth (SIMSTATE), or with
    --camera-from-estimate from its estimate; the truth for the logs when it sends one, else None.
    A vehicle that sends no truth is refused (InputError) unless --camera-from-estimate."""
    from markercli import fly as flymod
    from markercli import truth as truthmod
    from markercli.errors import LinkError
    from markercli.sim_truth import truth_markers_of

    rc, link = flight.render_camera, flight.link
    reader = truthmod.SimStateReader(link)
    try:
        link.connect(plan.mission.timeouts.connect_s)
        has_truth = reader.wait(truthmod.TRUTH_WAIT_S)
    except LinkError:
        has_truth = None  # no vehicle: the mission's own CONNECT reports it
    if has_truth is False and not plan.from_estimate:
        flight.log.discard()
        flight.log = None
        raise InputError(f"no ground truth: {plan.sitl} sent no SIMSTATE within {truthmod.TRUTH_WAIT_S:g} s "
                         "(ArduPilot SITL and markercli sim send it, a real vehicle does not); --camera-source "
                         "sim needs it to render from where the vehicle really is: give --camera-from-estimate "
                         "to render from its own estimate (which cannot show GPS error)")
    if plan.from_estimate:
        flight.frames = flymod.TelemetryRenderFrames(rc.render, cam, link, rc.home, rc.rate_hz)
    else:
        flight.frames = truthmod.TruthRenderFrames(rc.render, cam, reader, rc.home, rc.rate_hz, rc.latency_s)
    return truthmod.flight_truth(reader, truth_markers_of(plan.world)) if has_truth else None


def _fly_run(plan: _FlyPlan):
    """Fly the plan; a markercli.fly.FlyResult. Everything opened is closed, also on an error or Ctrl-C."""
    from markercli.cli.terminal import StatusLine

    term = StatusLine(err)
    flight = _Flight()
    try:
        return _fly(plan, flight, term)
    finally:
        flight.close()


def _fly(plan: _FlyPlan, flight: _Flight, term):
    from markercli import fly as flymod
    from markercli.cli.terminal import StopOnSignal
    from markercli import search_scale
    from markercli import flight_record
    from markercli.flight_log import FlightLog

    cam, cam_used = _camera(plan)
    if not plan.embedded and plan.source == "sim":
        from sim.harness import TelemetryCamera

        flight.render_camera = TelemetryCamera(plan.world, plan.vehicle)
    from markercli import search_altitude

    plan.mission, auto = search_altitude.resolve(plan.mission, plan.markers, cam, plan.vehicle)
    det = search_scale.mission_detector(plan.markers, cam, plan.vehicle, plan.mission.altitude_m)
    if plan.source not in SIMULATED:
        # opened (and its frame size checked) before anything is written or bound
        flight.frames = flymod.open_frames(plan.source, cam, flight)
    flight.log = FlightLog(plan.folder)
    for line in flight_record.unfinished_note(plan.folder):
        term.note(line)
    # said once the log folder is accepted: a refused folder is the one line the user sees
    term.note(f"camera: {cam_used}")
    if auto is not None:
        term.note(auto.why)
    term.note(search_scale.describe(det))
    truth = _open_vehicle(plan, flight, cam)

    def on_stop() -> None:
        if flight.mission is not None and flight.mission.ctl.connected:
            term.note(f"stopping: commanding '{plan.mission.on_interrupt}' (Ctrl-C again to stop waiting "
                      "for it and write the summary)")
        else:
            term.note("stopping (no vehicle connected yet)")

    def on_quit() -> None:
        term.note("second Ctrl-C: no longer waiting for the vehicle; writing the summary (Ctrl-C again "
                  "to quit at once, without it)")

    with StopOnSignal(on_stop, on_quit) as signals:
        if flight.vehicle is not None:
            flight.vehicle.start()
        term.note(f"flying {'the embedded simulator' if plan.embedded else plan.sitl} (x{plan.scale:g}), "
                  f"logs in {plan.folder}")
        checked, refused = _preflight(plan, flight.link, term)
        if refused is not None:
            return _refused(plan, flight, checked, refused)
        flight.mission = flymod.FlyMission(flight.link, flight.frames, det, plan.mission, flight.log,
                                           markers=plan.markers, truth=truth, status=term.status, note=term.note,
                                           stop=signals.stop, quit=signals.quit, survey=plan.survey,
                                           surveyed=lambda m: term.note(_surveyed_line(m)),
                                           info={"camera": cam_used, **checked,
                                                 "search_altitude": search_altitude.summary_of(auto, plan.mission)})
        result = flight.mission.run()
        term.clear()
    return result


def _preflight(plan: _FlyPlan, link, term) -> tuple[dict, str | None]:
    """Connect, check the vehicle (HEARTBEAT, AUTOPILOT_VERSION) and its parameters before anything else
    is sent: ({'vehicle': ..., 'preflight': [...]} for summary.json, the refusal line or None). Warnings
    and refusals are said in one line each."""
    from markercli import preflight
    from markercli.errors import LinkError, MissionError

    checked: dict = {"vehicle": {}, "preflight": []}
    try:
        link.connect(plan.mission.timeouts.connect_s)
        checked["vehicle"] = {"system_id": link.target_system, "component_id": link.target_component,
                              "kind": link.vehicle_kind, "fly_ids": [link.conn.mav.srcSystem, link.conn.mav.srcComponent],
                              "signing": plan.signing_key is not None, "signed_by_vehicle": link.vehicle_signs}
        findings = preflight.check_version(link.autopilot_version())
        findings += preflight.check(link.read_params(list(preflight.PARAMS)), plan.mission, plan.mission.land)
    except (LinkError, MissionError) as exc:
        return checked, str(exc)
    checked["preflight"] = [f.row() for f in findings]
    for f in findings:
        if f.level != "ok":
            term.note(f"pre-flight {'REFUSED' if f.level == 'refuse' else 'warning'}: {f.text}")
    refused = preflight.refusals(findings)
    if refused:
        return checked, f"pre-flight check refused the flight: {refused[0].text}"
    return checked, None


def _refused(plan: _FlyPlan, flight: _Flight, checked: dict, reason: str):
    """The result of a flight refused before any command that moves the vehicle: summary.json says why."""
    from markercli import fly as flymod

    summary = {"success": False, "final_state": "ABORTED", "reason": reason, "mission": plan.mission.model_dump(),
               "states": [], **checked}
    flight.log.close()
    flight.log.write_summary(summary)
    return flymod.FlyResult(False, "ABORTED", reason, summary, str(flight.log.dir))


# ---------------------------------------------------------------------------------------------------------------
# render
# ---------------------------------------------------------------------------------------------------------------


def _surveyed_line(m) -> str:
    """The line fly prints when a marker is first surveyed (markercli.survey.SurveyMarker)."""
    return (f"surveyed marker {m.marker_id}: {m.lat_deg:.7f}, {m.lon_deg:.7f} ({m.north_m:.2f} N, {m.east_m:.2f} E "
            f"of home), sigma {m.sigma_m:.2f} m after {m.sightings} sightings")


def print_survey(s: dict) -> None:
    """The survey's table: one row per marker (summary.json's survey block)."""
    sv = s.get("survey")
    if sv is None:
        return
    out.print(f"survey: {sv['markers_found']} markers (sigma: {sv['sigma']})", markup=False)
    if sv["markers"]:
        out.print(f"  {'id':>4} {'lat_deg':>13} {'lon_deg':>13} {'alt_m':>8} {'sigma_m':>7} {'sightings':>9}",
                  markup=False)
    for r in sv["markers"].values():
        alt = "-" if r["alt_m"] is None else f"{r['alt_m']:.2f}"
        out.print(f"  {r['id']:>4} {r['lat_deg']:>13.8f} {r['lon_deg']:>13.8f} {alt:>8} {r['sigma_m']:>7.3f} "
                  f"{r['sightings']:>9}", markup=False)
    if sv.get("files"):
        out.print(f"  written: {', '.join(sv['files'])}", markup=False)


def _print_result(result) -> None:
    """The verdict, where the vehicle was left, the final offset (and the true error in the simulator), the logs."""
    s = result.summary
    verdict = "SUCCESS" if result.success else "FAILED"
    out.print(f"result: {verdict}: {result.reason}", markup=False)
    left = s.get("vehicle_left") or {}
    if left:
        out.print(f"vehicle left at {left['lat']:.7f}, {left['lon']:.7f}, {left['rel_alt_m']:.1f} m above home "
                  f"({left['north_m']:.2f} N, {left['east_m']:.2f} E of home), mode {left['mode']}, "
                  f"{'armed' if left['armed'] else 'disarmed'}"
                  f"{' (' + left['note'] + ')' if left.get('note') else ''}", markup=False)
    fo = s.get("final_offset")
    survey = "survey" in s  # a survey flies to no marker: no final offset, no true error of one
    if result.success and fo and not survey:
        out.print(f"final offset from the camera: {fo['horizontal_m']:.3f} m horizontal, "
                  f"yaw to align {fo['yaw_to_align_deg']:+.1f} deg", markup=False)
    tr = s.get("truth")
    if result.success and tr and "horizontal_error_m" in tr and s.get("marker_id") is not None and not survey:
        out.print(f"true error ({tr.get('source', 'simulator')}): {tr['horizontal_error_m']:.3f} m horizontal, "
                  f"{tr['yaw_error_deg']:+.2f} deg yaw", markup=False)
    print_survey(s)
    if s.get("log_complete") is False:
        out.print(f"logs: {result.log_dir} (INCOMPLETE: {'; '.join(s.get('log_problems', []))})", markup=False)
    else:
        out.print(f"logs: {result.log_dir}", markup=False)
    if s.get("summary_error"):
        out.print(f"summary.json: not written ({s['summary_error']})", markup=False)
