"""`markercli fly`: the search-and-approach mission, against the embedded simulator or a vehicle."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from markercli.cli.app import app, err, out, project_of
from markercli.errors import ConfigError, InputError

@app.command()
def fly(
    ctx: typer.Context,
    sitl: Annotated[Optional[str], typer.Option("--sitl", metavar="CONNECTION",
        help="Fly this vehicle instead of the embedded simulator: udpin:HOST:PORT (udp: the same), "
             "udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyUSB0[,BAUD] or serial:DEVICE[:BAUD] (57600 by default).")] = None,
    mission: Annotated[Optional[Path], typer.Option("--mission", help="mission.yaml (default: ./mission.yaml or the thesis defaults).", dir_okay=False)] = None,
    world: Annotated[Optional[Path], typer.Option("--world", help="Simulator world (default: ./world.yaml or the shipped thesis scenario).", dir_okay=False)] = None,
    camera: Annotated[Optional[Path], typer.Option("--camera", help="Camera calibration; default in the simulator: its own camera model.", dir_okay=False)] = None,
    markers: Annotated[Optional[Path], typer.Option("--markers", help="markers.yaml (default: ./markers.yaml, or the world's markers in the simulator).", dir_okay=False)] = None,
    vehicle: Annotated[Optional[Path], typer.Option("--vehicle", help="vehicle.yaml: the camera mount (default: the thesis's down-looking camera).", dir_okay=False)] = None,
    camera_source: Annotated[Optional[str], typer.Option("--camera-source", metavar="SOURCE",
        help="'sim': render the world from the vehicle's telemetry; a video device index; a video file; "
             "a stream URL. Default: the embedded simulator's camera (without --sitl), else 'sim'.")] = None,
    log_dir: Annotated[Optional[Path], typer.Option("--log-dir", help="Output folder (default: ./flights/<timestamp>).", file_okay=False)] = None,
    speedup: Annotated[Optional[float], typer.Option("--speedup", min=0.05, max=200,
        help="The embedded simulator runs N x real time (default 4); with --sitl: the SITL's speedup (default 1).")] = None,
    land: Annotated[bool, typer.Option("--land", help="Land on the marker (LANDING_TARGET) instead of hovering at final_altitude_m.")] = False,
    packet_loss: Annotated[float, typer.Option("--packet-loss", min=0.0, max=0.9,
        help="Embedded simulator only: drop this fraction of MAVLink packets each way (testing).")] = 0.0,
) -> None:
    """Search for the marker, confirm it, fly to it and align with it (thesis ch. 5).

    Without --sitl the embedded simulator is started and flown over MAVLink on
    127.0.0.1 exactly like an external vehicle. Outputs (telemetry, .tlog,
    detections, plan.waypoints, summary.json, flight.png) go to --log-dir.
    """
    project = project_of(ctx)
    result = _fly_run(project, sitl, mission, world, camera, markers, vehicle, camera_source, log_dir,
                      speedup, land, packet_loss)
    s = result.summary
    verdict = "SUCCESS" if result.success else "FAILED"
    out.print(f"result: {verdict}: {result.reason}", markup=False)
    left = s.get("vehicle_left") or {}
    if left:
        out.print(f"vehicle left at {left['lat']:.7f}, {left['lon']:.7f}, {left['rel_alt_m']:.1f} m above home "
                  f"({left['north_m']:.2f} N, {left['east_m']:.2f} E of home), mode {left['mode']}, "
                  f"{'armed' if left['armed'] else 'disarmed'}", markup=False)
    fo = s.get("final_offset")
    if result.success and fo:
        out.print(f"final offset from the camera: {fo['horizontal_m']:.3f} m horizontal, "
                  f"yaw to align {fo['yaw_to_align_deg']:+.1f} deg", markup=False)
    tr = s.get("truth")
    if result.success and tr and "horizontal_error_m" in tr and s.get("marker_id") is not None:
        out.print(f"true error (simulator): {tr['horizontal_error_m']:.3f} m horizontal, "
                  f"{tr['yaw_error_deg']:+.2f} deg yaw", markup=False)
    out.print(f"logs: {result.log_dir}", markup=False)
    if not result.success:
        raise typer.Exit(1)


def _fly_run(project, sitl, mission_p, world_p, camera_p, markers_p, vehicle_p, camera_source, log_dir,
             speedup, land, packet_loss):
    import signal
    import threading

    from markercli import fly as flymod
    from markercli.sim_truth import SimTruth, markers_from_world

    from markercli.config import (MissionConfig, VehicleConfig, load_camera, load_markers, load_mission, load_vehicle,
                                  parse_model)
    from sim.config import WorldConfig, load_world
    from markercli.detect import MarkerDetector
    from markercli.flight_log import FlightLog, default_log_dir
    from markercli.mavlink_link import VehicleLink
    from markercli.project_init import example_text

    import yaml

    mp = project.path_for("mission", mission_p)
    mcfg = load_mission(mp) if mp is not None else MissionConfig()
    vp = project.path_for("vehicle", vehicle_p)
    vcfg = load_vehicle(vp) if vp is not None else VehicleConfig()
    wp = project.path_for("world", world_p)
    if wp is not None:
        wcfg = load_world(wp)
    else:
        wcfg = parse_model(WorldConfig, yaml.safe_load(example_text("world.yaml")), "shipped examples/world.yaml")
    embedded = sitl is None
    if embedded and camera_source not in (None, "embedded"):
        raise InputError("--camera-source needs --sitl: the embedded simulator brings its own camera")
    source = "embedded" if embedded else (camera_source or "sim")
    if packet_loss and not embedded:
        raise InputError("--packet-loss is for the embedded simulator only")
    scale = speedup if speedup is not None else (4.0 if embedded else 1.0)
    kp = project.path_for("markers", markers_p)
    if kp is not None:
        mk = load_markers(kp)
    elif source in ("embedded", "sim"):
        mk = markers_from_world(wcfg)
    else:
        raise ConfigError("no markers file: give --markers FILE (dictionary, size_m, target_ids) or put a markers.yaml here")
    # (a simulator world's markers all have sizes; a world with none flies the search and returns)
    unsized = [i for i in mk.target_ids if mk.size_of(i) is None] if mk.target_ids else ([] if mk.has_size else ["any"])
    if kp is not None and unsized:
        raise ConfigError(f"{kp}: no size_m: fly cannot fly to a marker of unknown size (give size_m in metres)")
    if kp is not None and source in ("embedded", "sim"):
        for wm in wcfg.markers:
            if mk.is_wanted(wm.id) and abs(mk.size_of(wm.id) - wm.size_m) > 1e-6:
                err.print(f"warning: {kp} says marker {wm.id} is {mk.size_of(wm.id):g} m but the world's is "
                          f"{wm.size_m:g} m: distances to it will be off by x{wm.size_m / mk.size_of(wm.id):.2f}",
                          markup=False)
    if land:
        mcfg = mcfg.model_copy(update={"land": True})
    # a simulated camera is the simulator's own unless --camera names another: a ./camera.yaml
    # found in the folder is usually the user's real camera, wrong for the simulator's images
    cp = camera_p if source in ("embedded", "sim") else project.path_for("camera", camera_p)
    given_cam = load_camera(cp) if cp is not None else None
    if source not in ("embedded", "sim") and given_cam is None:
        raise ConfigError(f"camera source '{source}' needs a calibration: give --camera FILE (markercli calibrate makes one)")
    folder = Path(log_dir) if log_dir is not None else default_log_dir(project.root / "flights")
    sim = simcam = None
    frames_src = None
    stop = threading.Event()
    tty = err.is_terminal

    def status(line: str) -> None:
        if tty:
            sys.stderr.write("\r" + line[:110].ljust(110))
            sys.stderr.flush()

    def note(line: str) -> None:
        if tty:
            sys.stderr.write("\r" + " " * 110 + "\r")
        err.print(line, markup=False)

    log = None
    link = None
    old_handlers = {}
    try:
        if source in ("embedded", "sim"):
            from sim.camera import sim_camera_model

            cam_model = sim_camera_model(wcfg)
        else:
            cam_model = given_cam
        cam = given_cam or cam_model
        cam.check_image_size(cam_model.width, cam_model.height, "the simulator's camera")
        cam_used = f"{cp}" if cp is not None else "the simulator's camera model"
        note(f"camera: {cam_used}")
        if not embedded and source == "sim":
            from sim.camera import SimCamera

            simcam = SimCamera(wcfg, vcfg)
        det = MarkerDetector(mk, cam, vcfg)
        if source not in ("embedded", "sim"):
            # opened (and its frame size checked) before anything is written or bound
            frames_src = flymod.VideoFrames(source, cam, lambda: link.now() if link is not None else 0.0)
        log = FlightLog(folder)
        # embedded: listen on a port the OS picks (no race for a "free" port), then point the sim at it
        link = VehicleLink("udpin:127.0.0.1:0" if embedded else sitl, tlog_path=log.tlog_part, time_scale=scale,
                           link_timeout_s=mcfg.link_timeout_s, log=lambda s: None)
        if embedded:
            from sim.runner import EmbeddedSim

            port = link.conn.port.getsockname()[1]
            sim = EmbeddedSim(wcfg, vcfg, connection=f"udpout:127.0.0.1:{port}", speedup=scale,
                              packet_loss=packet_loss, camera=True)
        truth = None
        if embedded:
            frames_src = flymod.CallbackFrames(sim.latest_frame, cam)
            truth = SimTruth.of_world(sim.truth, wcfg)
        elif source == "sim":
            frames_src = flymod.TelemetryRenderFrames(simcam.render, cam, link,
                                                      (wcfg.home.lat_deg, wcfg.home.lon_deg, wcfg.home.alt_m),
                                                      wcfg.camera_rate_hz)
        holder = {}

        def on_signal(signum, _frame):
            if stop.is_set():  # a second Ctrl-C: stop waiting for the safe action
                raise KeyboardInterrupt
            stop.set()
            m = holder.get("mission")
            if m is not None and m.ctl.connected:
                note(f"stopping: commanding '{mcfg.on_interrupt}' (Ctrl-C again to quit at once)")
            else:
                note("stopping (no vehicle connected yet)")

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old_handlers[sig] = signal.signal(sig, on_signal)
        if sim is not None:
            sim.start()
        note(f"flying {'the embedded simulator' if embedded else sitl} (x{scale:g}), logs in {folder}")
        mission = flymod.FlyMission(link, frames_src, det, mcfg, log, markers=mk, truth=truth,
                                    status=status, note=note, stop=stop, info={"camera": cam_used})
        holder["mission"] = mission
        result = mission.run()
        if tty:
            sys.stderr.write("\r" + " " * 110 + "\r")
        return result
    finally:
        for sig, h in old_handlers.items():
            signal.signal(sig, h)
        if frames_src is not None:
            frames_src.close()
        if link is not None:
            link.close()
        if log is not None:
            if link is None:  # the link never opened: no flight, leave no empty log behind
                log.discard()
            else:
                log.close()
        if sim is not None:
            sim.stop()
        if simcam is not None:
            simcam.close()
