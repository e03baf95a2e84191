"""`markercli geolocate`: the latitude and longitude of each marker in one image taken from a known pose."""

from pathlib import Path
from typing import Annotated, Optional

import typer

from markercli.cli.app import app, err, out
from markercli.cli.options import (MIN_MARKER_M, DetectorOpt, DictOpt, ForceOpt, MarkersOpt, PlainCommand, PresetOpt,
                                   SizeMmOpt, SizeOpt, VehicleOpt, check_detector_opts, config_inputs, detect_setup,
                                   length_m, note_sim_camera, output_file, run_outputs)
from markercli.errors import InputError


@app.command(cls=PlainCommand)
def geolocate(
    ctx: typer.Context,
    image: Annotated[str, typer.Argument(help="The image (or the first frame of a video); with --tlog a folder of "
                                         "images.", metavar="IMAGE")],
    lat: Annotated[Optional[float], typer.Option("--lat-deg", "--lat", metavar="DEG", help="Vehicle latitude, degrees "
                                                 "(WGS84; --lat also works). Required without --tlog.")] = None,
    lon: Annotated[Optional[float], typer.Option("--lon-deg", "--lon", metavar="DEG", help="Vehicle longitude, degrees "
                                                 "(WGS84; --lon also works). Required without --tlog.")] = None,
    alt_m: Annotated[Optional[float], typer.Option("--alt-m", help="Vehicle altitude, metres (AMSL or relative: the "
                                                   "marker's alt uses the same datum). Required without --tlog.")] = None,
    heading_deg: Annotated[Optional[float], typer.Option("--heading-deg", help="Vehicle heading (yaw), degrees clockwise "
                                                         "from true north. Required without --tlog.")] = None,
    pitch_deg: Annotated[float, typer.Option("--pitch-deg", help="Vehicle pitch, degrees, nose up positive.")] = 0.0,
    roll_deg: Annotated[float, typer.Option("--roll-deg", help="Vehicle roll, degrees, right wing down positive.")] = 0.0,
    camera: Annotated[Optional[Path], typer.Option("--camera", help="Camera calibration (camera.yaml); required "
                                                   "(default: the project's camera file).", dir_okay=False)] = None,
    markers: MarkersOpt = None,
    vehicle: VehicleOpt = None,
    dictionary: DictOpt = None,
    size_m: SizeOpt = None,
    size_mm: SizeMmOpt = None,
    json_out: Annotated[bool, typer.Option("--json", help="One JSON object on stdout.")] = False,
    geojson_out: Annotated[Optional[str], typer.Option("--geojson", metavar="FILE", help="Write the markers (and the vehicle) as GeoJSON.")] = None,
    tlog: Annotated[Optional[Path], typer.Option("--tlog", metavar="FILE", dir_okay=False,
        help="A survey offline: IMAGE is a folder of frames, each geolocated from the vehicle's pose in this "
             "flight log (.tlog) at its capture time, the sightings of each id fused (as fly --survey).")] = None,
    times: Annotated[Optional[Path], typer.Option("--times", metavar="FILE", dir_okay=False,
        help="With --tlog: a CSV with columns file and time_s (each frame's capture time, vehicle seconds since "
             "boot; markercli sim --record's frames.csv). Default: frames.csv in the folder.")] = None,
    csv_out: Annotated[Optional[str], typer.Option("--csv", metavar="FILE",
        help="With --tlog: write the survey as CSV (id, lat_deg, lon_deg, alt_m, sigma_m, sightings).")] = None,
    detector: DetectorOpt = None,
    preset: PresetOpt = None,
    force: ForceOpt = False,
) -> None:
    """Locate each marker of an image on the map (latitude, longitude) from the vehicle's position and attitude."""
    import json

    geojson_out = output_file(geojson_out, "--geojson")
    if tlog is not None:
        _survey_offline(ctx, image, tlog, times, geojson_out, output_file(csv_out, "--csv"), force,
                        dict(camera=camera, markers=markers, vehicle=vehicle, dictionary=dictionary, size_m=size_m,
                             size_mm=size_mm, detector=detector, preset=preset))
        return
    if times is not None or csv_out is not None:
        raise InputError("--times and --csv are for a survey of an image folder with --tlog")
    _require_pose(ctx, lat=lat, lon=lon, alt_m=alt_m, heading_deg=heading_deg)
    _check_pose(lat, lon, alt_m, heading_deg, pitch_deg, roll_deg)
    size_m = length_m(ctx, size_mm, size_m, "size_mm", "size_m", "the marker size", MIN_MARKER_M)
    check_detector_opts(detector, preset)
    cam, mk, veh = detect_setup(ctx, camera, markers, vehicle, dictionary, size_m, require_camera=True,
                                detector=detector, preset=preset)
    note_sim_camera(ctx, camera, cam)
    frame, guard = _read_image(ctx, image, geojson_out, force, (camera, markers, vehicle))
    cam.check_image_size(frame.width, frame.height, what=frame.source)
    vehicle_info = {"lat": lat, "lon": lon, "alt_m": alt_m, "heading_deg": heading_deg,
                    "pitch_deg": pitch_deg, "roll_deg": roll_deg}
    fixes = _locate(frame, mk, cam, veh, vehicle_info)
    if geojson_out is not None:
        from markercli.geolocate import geojson

        guard.write_text(geojson_out, json.dumps(geojson(fixes, vehicle_info), indent=1) + "\n", "--geojson")
    if json_out:
        out.print(json.dumps({"source": frame.source, "vehicle": vehicle_info,
                              "markers": [{**p, **f.to_json()} for p, f in fixes]}), markup=False)
    else:
        _print_table(frame.source, fixes)
    if geojson_out is not None:
        err.print(f"wrote {geojson_out}")


def _require_pose(ctx, **given) -> None:
    """Without --tlog the pose options are required: click's own "Missing option" error for the first absent."""
    import sys

    missing = sys.modules[typer.BadParameter.__module__].MissingParameter  # click as Typer bundles it
    for name, v in given.items():
        if v is None:
            raise missing(ctx=ctx, param=next(p for p in ctx.command.params if p.name == name))


def _read_times(path: Path, folder: Path) -> list[tuple[Path, float]]:
    """(image, capture time in vehicle s) of each row of the times CSV (columns file, time_s; files relative
    to `folder`); InputError for a missing file, a missing column or a bad time."""
    import csv
    import math

    if not path.is_file():
        raise InputError(f"{path}: no such file: --times names the CSV of capture times (file, time_s), "
                         "e.g. markercli sim --record's frames.csv")
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    if not rows or not {"file", "time_s"} <= set(rows[0]):
        raise InputError(f"{path}: needs the columns file and time_s (the frame's capture time, vehicle seconds)")
    out = []
    for k, r in enumerate(rows, start=2):
        try:
            t = float(r["time_s"])
        except (TypeError, ValueError):
            t = math.nan
        if not math.isfinite(t):
            raise InputError(f"{path}: line {k}: time_s {r['time_s']!r} is not a number")
        out.append((folder / r["file"], t))
    return out


def _survey_offline(ctx, folder_s: str, tlog: Path, times: Optional[Path], geojson_out, csv_out, force: bool,
                    opts: dict) -> None:
    """geolocate FOLDER --tlog: every frame listed in the times CSV geolocated from the tlog's pose at its
    capture time, the sightings fused (markercli.survey), a table, --geojson and --csv."""
    import json

    import cv2

    from markercli import geodesy, survey
    from markercli.cli.fly import print_survey
    from markercli.detect import MarkerDetector
    from markercli.geolocate import geolocate_offset
    from markercli.tlog_poses import TlogPoses

    folder = Path(folder_s)
    if not folder.is_dir():
        raise InputError(f"{folder}: with --tlog, IMAGE is a folder of frames")
    times = times if times is not None else folder / "frames.csv"
    size_m = length_m(ctx, opts["size_mm"], opts["size_m"], "size_mm", "size_m", "the marker size", MIN_MARKER_M)
    check_detector_opts(opts["detector"], opts["preset"])
    cam, mk, veh = detect_setup(ctx, opts["camera"], opts["markers"], opts["vehicle"], opts["dictionary"], size_m,
                                require_camera=True, detector=opts["detector"], preset=opts["preset"])
    note_sim_camera(ctx, opts["camera"], cam)
    guard = run_outputs("geolocate", force, [folder, tlog, times],
                        config_inputs(ctx, opts["camera"], opts["markers"], opts["vehicle"]))
    for path, flag in ((geojson_out, "--geojson"), (csv_out, "--csv")):
        if path is not None:
            guard.check(path, flag)  # before the work
    poses = TlogPoses.read(tlog)
    frames = _read_times(times, folder)
    sv, det, no_pose = survey.Survey(poses.home), MarkerDetector(mk, cam, veh), 0
    for path, t in frames:
        img = cv2.imread(str(path))
        if img is None:
            raise InputError(f"{path}: not a readable image (listed in {times})")
        cam.check_image_size(img.shape[1], img.shape[0], what=str(path))
        tel = poses.at(t)
        if tel is None:
            no_pose += 1
            continue
        for d in det.detect(img, attitude_rad=(tel.roll_rad, tel.pitch_rad)):
            if not d.has_pose:
                continue
            fix = geolocate_offset(d.marker_offset_frd_m, tel.lat_deg, tel.lon_deg, tel.roll_rad, tel.pitch_rad,
                                   tel.yaw_rad, alt_m=tel.alt_amsl_m)
            n, e, down = geodesy.ned_from_geodetic(fix.lat_deg, fix.lon_deg, fix.alt_m, *poses.home)
            sv.add(survey.SurveySighting(t, int(d.id), float(n), float(e), float(down), float(d.distance_m),
                                         poses.gps_h_acc_m))
    if no_pose:
        err.print(f"warning: {no_pose} of {len(frames)} frames have no pose in {tlog} (their time is outside its "
                  f"telemetry, {poses.span_s[0]:.1f} to {poses.span_s[1]:.1f} s): skipped", markup=False)
    markers = sv.markers()
    print_survey({"survey": sv.summary(markers)})
    if geojson_out is not None:
        guard.write_text(geojson_out, json.dumps(survey.geojson(markers), indent=1) + "\n", "--geojson")
        err.print(f"wrote {geojson_out}")
    if csv_out is not None:
        guard.write_text(csv_out, survey.csv_text(markers), "--csv")
        err.print(f"wrote {csv_out}")


#: highest (and lowest) vehicle altitude geolocate takes, metres: 100 km, far above any drone; 1e308 made
#: every position inf
MAX_ALT_M = 100_000.0


def _check_pose(lat, lon, alt_m, heading_deg, pitch_deg, roll_deg) -> None:
    """The vehicle's position and attitude are numbers in range (degrees, metres)."""
    import math

    from markercli.geodesy import check_lat_lon

    check_lat_lon(lat, lon)
    for name, v in (("--alt-m", alt_m), ("--heading-deg", heading_deg), ("--pitch-deg", pitch_deg), ("--roll-deg", roll_deg)):
        if not math.isfinite(v):
            raise InputError(f"{name} must be a finite number, got {v}")
    if not -MAX_ALT_M <= alt_m <= MAX_ALT_M:
        raise InputError(f"--alt-m {alt_m:g} is out of range: expected -{MAX_ALT_M:g} to {MAX_ALT_M:g} metres")
    if not -360.0 <= heading_deg <= 360.0:
        raise InputError(f"--heading-deg {heading_deg:g} is out of range: expected -360 to 360 degrees")
    if not -90.0 <= pitch_deg <= 90.0:
        raise InputError(f"--pitch-deg {pitch_deg} is out of range: expected -90 to 90 degrees")
    if not -180.0 <= roll_deg <= 180.0:
        raise InputError(f"--roll-deg {roll_deg} is out of range: expected -180 to 180 degrees")


def _read_image(ctx, image: str, geojson_out, force: bool, config_flags):
    """(the one frame, the output guard): one image (or a video's first frame); --geojson checked before the work."""
    from markercli.sources import open_inputs

    src = open_inputs([image], max_frames=1)
    if len(src.items) != 1 or Path(image).is_dir():
        raise InputError(f"{image}: geolocate takes one image (or a video, for its first frame), not a folder or "
                         "several files: the position and attitude belong to one view")
    guard = run_outputs("geolocate", force, [image], [it.target for it in src.items], config_inputs(ctx, *config_flags))
    if geojson_out is not None:
        guard.check(geojson_out, "--geojson")  # before the work
    frame = next(iter(src), None)
    if frame is None:
        raise InputError(f"{image}: no readable image" + (f" ({src.bad[0][0]}: {src.bad[0][1]})" if src.bad else ""))
    return frame, guard


def _locate(frame, mk, cam, veh, vehicle_info: dict) -> list:
    """[(GeoJSON properties, markercli.geolocate fix)] of each sized marker in the frame."""
    import math

    from markercli.detect import MarkerDetector
    from markercli.errors import MarkercliError
    from markercli.geolocate import geolocate_offset

    roll, pitch = math.radians(vehicle_info["roll_deg"]), math.radians(vehicle_info["pitch_deg"])
    yaw = math.radians(vehicle_info["heading_deg"])
    dets = MarkerDetector(mk, cam, veh).detect(frame.image, attitude_rad=(roll, pitch))
    if not dets:
        raise MarkercliError(f"{frame.source}: no markers found")
    unsized = sorted(d.id for d in dets if not d.has_pose)
    dets = [d for d in dets if d.has_pose]
    if not dets:
        raise InputError(f"marker(s) {', '.join(map(str, unsized))} found but their size is unknown: geolocate "
                         "needs it (size_m in markers.yaml, or --size-m)")
    fixes = []
    for d in dets:
        fix = geolocate_offset(d.marker_offset_frd_m, vehicle_info["lat"], vehicle_info["lon"], roll, pitch, yaw,
                               alt_m=vehicle_info["alt_m"])
        props = {"id": d.id, "dictionary": d.dictionary, "distance_m": round(float(d.distance_m), 4)}
        if d.board:
            props["board"] = d.board
        fixes.append((props, fix))
    return fixes


def _print_table(source: str, fixes: list) -> None:
    from rich.table import Table

    table = Table(title=f"{source}: {len(fixes)} marker{'' if len(fixes) == 1 else 's'}", title_justify="left")
    for col in ("id", "lat", "lon", "alt m", "north m", "east m", "ground m", "bearing"):
        table.add_column(col, justify="right", overflow="fold")  # never cut digits in a narrow terminal
    for p, f in fixes:
        table.add_row(p.get("board") or str(p["id"]), f"{f.lat_deg:.8f}", f"{f.lon_deg:.8f}", f"{f.alt_m:.2f}",
                      f"{f.north_m:+.3f}", f"{f.east_m:+.3f}", f"{f.ground_distance_m:.3f}", f"{f.bearing_deg:.1f}")
    out.print(table)
