"""The `markercli` command line. Thin: parse options, call a library function, print.

Library code raises :class:`markercli.errors.MarkercliError`; :func:`main` turns
it into one line per problem on stderr and the error's exit code (2 for bad
input, 1 for failures at run time).

Each subcommand has its own section below. Options that are lengths carry
their unit in the name (``--size-mm``, ``--alt-m``); angles are degrees.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console

from markercli import __version__
from markercli.config import Project, load_project
from markercli.errors import ConfigError, InputError, MarkercliError

app = typer.Typer(
    name="markercli",
    help="Find a printed fiducial marker with a drone's camera and fly to it.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

#: stdout for results, stderr for progress, notes and errors
out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def project_of(ctx: typer.Context) -> Project:
    """The project (markercli.yaml and default file names) for this invocation."""
    root = ctx.find_root()
    if root.obj is None:
        root.obj = load_project(None)
    return root.obj


def _command_params(group, path: list[str]) -> set[str] | None:
    cmd = group
    for name in path:
        if name not in getattr(cmd, "commands", {}):
            return None
        cmd = cmd.commands[name]
    return {p.name for p in cmd.params if p.name}


def _default_map(group, project: Project) -> dict:
    """Project `defaults` as click's default_map, checking every name."""
    problems, dmap = [], {}
    src = project.source or "markercli.yaml"
    for cmd_path, values in project.config.defaults.items():
        path = cmd_path.split()
        params = _command_params(group, path)
        if params is None:
            problems.append(f"{src}: defaults.{cmd_path}: no such command")
            continue
        node = dmap
        for name in path:
            node = node.setdefault(name, {})
        for key, value in (values or {}).items():
            pname = key.replace("-", "_").lstrip("_")
            if pname not in params:
                problems.append(f"{src}: defaults.{cmd_path}.{key}: '{cmd_path}' has no option --{key.replace('_', '-')}")
            else:
                node[pname] = value
    if problems:
        raise ConfigError(problems)
    return dmap


def _version(value: bool) -> None:
    if value:
        out.print(f"markercli {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    ctx: typer.Context,
    config: Annotated[
        Optional[Path],
        typer.Option("--config", help="Project file naming the camera/markers/target/vehicle/mission/world files "
                     "and per-command defaults. Default: ./markercli.yaml if present.", dir_okay=False),
    ] = None,
    version: Annotated[
        bool, typer.Option("--version", help="Print the version and exit.", callback=_version, is_eager=True)
    ] = False,
) -> None:
    """Find a printed fiducial marker with a drone's camera and fly to it.

    Config files are looked up as flag > markercli.yaml entry > ./camera.yaml,
    ./markers.yaml, ./target.yaml, ./vehicle.yaml, ./mission.yaml, ./world.yaml.
    """
    project = load_project(config)
    ctx.obj = project
    ctx.default_map = _default_map(ctx.command, project)


# ---------------------------------------------------------------------------
# init
# ---------------------------------------------------------------------------


@app.command()
def init(
    folder: Annotated[Path, typer.Argument(help="Folder to write the starter files into.", file_okay=False)] = Path("."),
    force: Annotated[bool, typer.Option("--force", help="Overwrite files that already exist.")] = False,
) -> None:
    """Write a commented starter markercli.yaml and example config files."""
    from markercli.project_init import write_starter_files

    written, skipped = write_starter_files(folder, force=force)
    for p in written:
        out.print(f"wrote {p}")
    for p in skipped:
        err.print(f"kept existing {p} (use --force to overwrite)")


# ---------------------------------------------------------------------------
# gen  (issue: foundation)
# ---------------------------------------------------------------------------
gen_app = typer.Typer(
    help="Printable markers, chessboards and ChArUco boards at exact size (.pdf, .svg or .png), "
    "each with a markers/target YAML beside it (same name, .yaml).",
    no_args_is_help=True,
)
app.add_typer(gen_app, name="gen")

_GEN_PAGE_HELP = "Paper: a4 or letter. Markers are tiled with cut marks; sizes that do not fit are refused. " \
    "Default: a page just big enough for the output."
_GEN_DPI_HELP = "Resolution of .png output in dots per inch (stored in the file)."
_GEN_LABEL_HELP = "Print a label (what it is, its size) outside the white border."


@gen_app.command("marker")
def gen_marker_cmd(
    size_mm: Annotated[float, typer.Option("--size-mm", help="Side of the black square in mm (OpenCV's marker length).")],
    dictionary: Annotated[str, typer.Option("--dictionary", "-d", help="OpenCV dictionary (DICT_4X4_50 ... DICT_APRILTAG_36h11) or a dictionary .yml file.")] = "DICT_6X6_250",
    marker_id: Annotated[Optional[int], typer.Option("--id", help="Id of the one marker to make.")] = None,
    ids: Annotated[Optional[str], typer.Option("--ids", help="Several ids: a list and ranges, e.g. 0-11,15 (needs --page; default a4).")] = None,
    output: Annotated[Path, typer.Option("--output", "-o", help="Output file; format from the suffix: .pdf, .svg, .png.", dir_okay=False)] = Path("marker.pdf"),
    page: Annotated[Optional[str], typer.Option("--page", help=_GEN_PAGE_HELP)] = None,
    dpi: Annotated[float, typer.Option("--dpi", help=_GEN_DPI_HELP)] = 300.0,
    label: Annotated[bool, typer.Option("--label/--no-label", help=_GEN_LABEL_HELP)] = True,
) -> None:
    """An ArUco/AprilTag marker, or a sheet of them, with a white quiet zone of one module."""
    from markercli import gen_markers

    if marker_id is not None and ids is not None:
        raise InputError("give --id or --ids, not both")
    if marker_id is None and ids is None:
        raise InputError("which marker? give --id N, or --ids 0-11 for a sheet")
    id_list = [marker_id] if marker_id is not None else gen_markers.parse_ids(ids)
    if len(id_list) > 1 and page is None:
        page = "a4"
        err.print("several ids: tiling them on A4 pages (--page letter for US letter)")
    result = gen_markers.gen_marker(dictionary, id_list, size_mm, output, page=page, dpi=dpi, label=label)
    out.print(gen_markers.describe(result), markup=False)


@gen_app.command("chessboard")
def gen_chessboard_cmd(
    cols: Annotated[int, typer.Option("--cols", help="Inner corners per row (squares across minus 1), as OpenCV counts.")] = 9,
    rows: Annotated[int, typer.Option("--rows", help="Inner corners per column (squares down minus 1).")] = 6,
    square_mm: Annotated[float, typer.Option("--square-mm", help="Side of one square in mm.")] = 25.0,
    output: Annotated[Path, typer.Option("--output", "-o", help="Output file; format from the suffix: .pdf, .svg, .png.", dir_okay=False)] = Path("board.pdf"),
    page: Annotated[Optional[str], typer.Option("--page", help=_GEN_PAGE_HELP)] = None,
    dpi: Annotated[float, typer.Option("--dpi", help=_GEN_DPI_HELP)] = 300.0,
    label: Annotated[bool, typer.Option("--label/--no-label", help=_GEN_LABEL_HELP)] = True,
) -> None:
    """A chessboard calibration target (cols x rows INNER corners) with a one-square white border."""
    from markercli import gen_markers

    result = gen_markers.gen_chessboard(cols, rows, square_mm, output, page=page, dpi=dpi, label=label)
    out.print(gen_markers.describe(result), markup=False)


@gen_app.command("charuco")
def gen_charuco_cmd(
    squares_x: Annotated[int, typer.Option("--squares-x", help="Squares across (not corners).")] = 7,
    squares_y: Annotated[int, typer.Option("--squares-y", help="Squares down (not corners).")] = 5,
    square_mm: Annotated[float, typer.Option("--square-mm", help="Side of one square in mm.")] = 40.0,
    marker_mm: Annotated[float, typer.Option("--marker-mm", help="Side of the markers' black square in mm (less than --square-mm).")] = 30.0,
    dictionary: Annotated[str, typer.Option("--dictionary", "-d", help="OpenCV dictionary of the markers.")] = "DICT_5X5_100",
    output: Annotated[Path, typer.Option("--output", "-o", help="Output file; format from the suffix: .pdf, .svg, .png.", dir_okay=False)] = Path("charuco.pdf"),
    page: Annotated[Optional[str], typer.Option("--page", help=_GEN_PAGE_HELP)] = None,
    dpi: Annotated[float, typer.Option("--dpi", help=_GEN_DPI_HELP)] = 300.0,
    label: Annotated[bool, typer.Option("--label/--no-label", help=_GEN_LABEL_HELP)] = True,
) -> None:
    """A ChArUco board laid out exactly as cv2.aruco.CharucoBoard (markers from id 0)."""
    from markercli import gen_markers

    result = gen_markers.gen_charuco(squares_x, squares_y, square_mm, marker_mm, dictionary, output,
                                     page=page, dpi=dpi, label=label)
    out.print(gen_markers.describe(result), markup=False)


# <<gen>>


# ---------------------------------------------------------------------------
# calibrate  (issue: calibrate)
# ---------------------------------------------------------------------------
# <<calibrate>>


# ---------------------------------------------------------------------------
# detect, geolocate  (issue: detect/geolocate)
# ---------------------------------------------------------------------------
def _detect_setup(ctx: typer.Context, camera: Optional[Path], markers: Optional[Path], vehicle: Optional[Path],
                  dictionary: Optional[str], size_m: Optional[float], require_camera: bool):
    """Load camera / markers / vehicle through project discovery for detect and geolocate."""
    from markercli import dictionaries
    from markercli.config import MarkersConfig, load_camera, load_markers, load_vehicle

    project = project_of(ctx)
    cam_path = project.require("camera", camera) if require_camera else project.path_for("camera", camera)
    cam = load_camera(cam_path) if cam_path is not None else None
    mk_path = project.path_for("markers", markers)
    if mk_path is not None:
        mk = load_markers(mk_path)
    else:
        mk = MarkersConfig()
        if dictionary is None or size_m is None:
            err.print(f"note: no markers.yaml: using {dictionary or mk.dictionary}"
                      f"{'' if cam is None else f', marker size {size_m or mk.size_m} m'} (give --markers FILE)")
    if dictionary is not None:
        dictionaries.get_dictionary(dictionary)  # unknown name or file -> one clear line
        mk = mk.model_copy(update={"dictionary": dictionaries.canonical_name(dictionary)})
    if size_m is not None:
        if not size_m > 0:
            raise InputError(f"--size-m must be positive, got {size_m}")
        mk = mk.model_copy(update={"size_m": size_m, "sizes_m": {}})
    veh_path = project.path_for("vehicle", vehicle)
    veh = load_vehicle(veh_path) if veh_path is not None else None
    return cam, mk, veh


_CameraOpt = Annotated[Optional[Path], typer.Option("--camera", help="Camera calibration (camera.yaml). Without it: ids and corners only.", dir_okay=False)]
_MarkersOpt = Annotated[Optional[Path], typer.Option("--markers", help="markers.yaml: dictionary, sizes, boards.", dir_okay=False)]
_VehicleOpt = Annotated[Optional[Path], typer.Option("--vehicle", help="vehicle.yaml: camera mount (default: down-looking, image top to the nose).", dir_okay=False)]
_DictOpt = Annotated[Optional[str], typer.Option("--dictionary", help="Override the markers.yaml dictionary (name or .yml file).")]
_SizeOpt = Annotated[Optional[float], typer.Option("--size-m", help="Override every marker's side length, metres.")]


def _det_row(d) -> list[str]:
    def f(x, fmt):
        return "-" if x is None else format(x, fmt)

    off = d.marker_offset_frd_m
    name = d.board if d.board else str(d.id)
    return [name, f(d.distance_m, ".3f"),
            "-" if off is None else f"{off[0]:+.3f} {off[1]:+.3f} {off[2]:+.3f}",
            f(d.bearing_deg, "+.1f"), f(d.yaw_to_align_deg, "+.1f"),
            f(d.reprojection_error_px, ".2f"), f(d.ambiguity, ".2f")]


@app.command()
def detect(
    ctx: typer.Context,
    inputs: Annotated[list[str], typer.Argument(help="Images, folders, globs, videos, a camera index (0) or a stream URL.")],
    camera: _CameraOpt = None,
    markers: _MarkersOpt = None,
    vehicle: _VehicleOpt = None,
    dictionary: _DictOpt = None,
    size_m: _SizeOpt = None,
    json_out: Annotated[bool, typer.Option("--json", help="JSON Lines on stdout, one object per frame.")] = False,
    annotate: Annotated[Optional[Path], typer.Option("--annotate", help="Write annotated images: a file for one image, else a folder.")] = None,
    max_frames: Annotated[Optional[int], typer.Option("--max-frames", help="Read at most this many frames per video/camera/stream.", min=1)] = None,
    track: Annotated[bool, typer.Option("--track/--no-track", help="In videos, search near the last detections first.")] = True,
    subpix: Annotated[bool, typer.Option("--subpix/--no-subpix", help="Sub-pixel corner refinement.")] = True,
    pose_prior: Annotated[str, typer.Option("--pose-prior", help="flat: markers lie on the ground (pick the IPPE solution facing up); lowest_error: the better-fitting solution.")] = "flat",
) -> None:
    """Detect markers; with a calibration, their pose in the camera and vehicle frames."""
    import json as _json

    from rich.table import Table

    from markercli.annotate import annotation_path, draw_detections, write_image
    from markercli.detect import MarkerDetector
    from markercli.sources import open_inputs

    cam, mk, veh = _detect_setup(ctx, camera, markers, vehicle, dictionary, size_m, require_camera=False)
    source = open_inputs(inputs, max_frames=max_frames)
    det = MarkerDetector(mk, cam, veh, refine_subpix=subpix, tracking=track, pose_prior=pose_prior)
    if cam is None:
        err.print("note: no camera calibration (--camera): ids and corners only; pose needs a calibration")
    single = len(source.items) == 1
    n_frames = n_dets = 0
    last_source = None
    for frame in source:
        if frame.source != last_source:
            det.reset_tracking()
            last_source = frame.source
        if cam is not None:
            cam.check_image_size(frame.width, frame.height, what=f"{frame.source}")
        dets = det.detect(frame.image)
        n_frames += 1
        n_dets += len(dets)
        if annotate is not None:
            write_image(annotation_path(annotate, frame.source, frame.index, single, frame.t_s is not None),
                        draw_detections(frame.image, dets, cam))
        if json_out:
            out.print(_json.dumps({"source": frame.source, "frame": frame.index, "t_s": frame.t_s,
                                   "width": frame.width, "height": frame.height,
                                   "detections": [d.to_json() for d in dets]}), markup=False)
            continue
        where = frame.source + (f" #{frame.index}" if frame.t_s is not None else "")
        if not dets:
            out.print(f"{where}: no markers", markup=False)
            continue
        if cam is None:
            out.print(f"{where}: {len(dets)} marker(s)", markup=False)
            for d in dets:
                corners = " ".join(f"({u:.1f},{v:.1f})" for u, v in d.corners_px)
                out.print(f"  id {d.id}: {corners}", markup=False)
            continue
        table = Table(title=f"{where}: {len(dets)} marker(s)", title_justify="left")
        for col in ("id", "dist m", "offset F R D m", "bearing", "yaw align", "err px", "ambig"):
            table.add_column(col, justify="right")
        for d in dets:
            table.add_row(*_det_row(d))
        out.print(table)
    if source.bad:
        err.print(f"skipped {len(source.bad)} unreadable file(s):", markup=False)
        for path, reason in source.bad:
            err.print(f"  {path}: {reason}", markup=False)
    if n_frames == 0:
        raise InputError("no readable images or video frames in the input")
    if not json_out:
        err.print(f"{n_frames} frame(s), {n_dets} detection(s)")


@app.command()
def geolocate(
    ctx: typer.Context,
    image: Annotated[str, typer.Argument(help="The image (or the first frame of a video).")],
    lat: Annotated[float, typer.Option("--lat", help="Vehicle latitude, degrees (WGS84).")],
    lon: Annotated[float, typer.Option("--lon", help="Vehicle longitude, degrees (WGS84).")],
    alt_m: Annotated[float, typer.Option("--alt-m", help="Vehicle altitude, metres (AMSL or relative: the marker's alt uses the same datum).")],
    heading_deg: Annotated[float, typer.Option("--heading-deg", help="Vehicle heading (yaw), degrees clockwise from true north.")],
    pitch_deg: Annotated[float, typer.Option("--pitch-deg", help="Vehicle pitch, degrees, nose up positive.")] = 0.0,
    roll_deg: Annotated[float, typer.Option("--roll-deg", help="Vehicle roll, degrees, right wing down positive.")] = 0.0,
    camera: _CameraOpt = None,
    markers: _MarkersOpt = None,
    vehicle: _VehicleOpt = None,
    dictionary: _DictOpt = None,
    size_m: _SizeOpt = None,
    json_out: Annotated[bool, typer.Option("--json", help="One JSON object on stdout.")] = False,
    geojson_out: Annotated[Optional[Path], typer.Option("--geojson", help="Write the markers (and the vehicle) as GeoJSON.", dir_okay=False)] = None,
) -> None:
    """Latitude and longitude of each marker in an image taken from a known position and attitude."""
    import json as _json
    import math

    from rich.table import Table

    from markercli.detect import MarkerDetector
    from markercli.errors import MarkercliError
    from markercli.fileio import atomic_write_text
    from markercli.geodesy import check_lat_lon
    from markercli.geolocate import geojson, geolocate_offset
    from markercli.sources import open_inputs

    check_lat_lon(lat, lon)
    for name, v in (("--alt-m", alt_m), ("--heading-deg", heading_deg), ("--pitch-deg", pitch_deg), ("--roll-deg", roll_deg)):
        if not math.isfinite(v):
            raise InputError(f"{name} must be a finite number, got {v}")
    if not -90.0 <= pitch_deg <= 90.0:
        raise InputError(f"--pitch-deg {pitch_deg} is out of range: expected -90 to 90 degrees")
    if not -180.0 <= roll_deg <= 180.0:
        raise InputError(f"--roll-deg {roll_deg} is out of range: expected -180 to 180 degrees")
    cam, mk, veh = _detect_setup(ctx, camera, markers, vehicle, dictionary, size_m, require_camera=True)
    src = open_inputs([image], max_frames=1)
    frame = next(iter(src))
    cam.check_image_size(frame.width, frame.height, what=frame.source)
    roll, pitch, yaw = math.radians(roll_deg), math.radians(pitch_deg), math.radians(heading_deg)
    dets = MarkerDetector(mk, cam, veh).detect(frame.image, attitude_rad=(roll, pitch))
    if not dets:
        raise MarkercliError(f"{frame.source}: no markers found")
    fixes = []
    for d in dets:
        fix = geolocate_offset(d.marker_offset_frd_m, lat, lon, roll, pitch, yaw, alt_m=alt_m)
        props = {"id": d.id, "dictionary": d.dictionary, "distance_m": round(float(d.distance_m), 4)}
        if d.board:
            props["board"] = d.board
        fixes.append((props, fix))
    vehicle_info = {"lat": lat, "lon": lon, "alt_m": alt_m, "heading_deg": heading_deg,
                    "pitch_deg": pitch_deg, "roll_deg": roll_deg}
    if geojson_out is not None:
        atomic_write_text(geojson_out, _json.dumps(geojson(fixes, vehicle_info), indent=1) + "\n")
    if json_out:
        out.print(_json.dumps({"source": frame.source, "vehicle": vehicle_info,
                               "markers": [{**p, **f.to_json()} for p, f in fixes]}), markup=False)
    else:
        table = Table(title=f"{frame.source}: {len(fixes)} marker(s)", title_justify="left")
        for col in ("id", "lat", "lon", "alt m", "north m", "east m", "ground m", "bearing"):
            table.add_column(col, justify="right")
        for p, f in fixes:
            table.add_row(p.get("board") or str(p["id"]), f"{f.lat_deg:.8f}", f"{f.lon_deg:.8f}", f"{f.alt_m:.2f}",
                          f"{f.north_m:+.3f}", f"{f.east_m:+.3f}", f"{f.ground_distance_m:.3f}", f"{f.bearing_deg:.1f}")
        out.print(table)
    if geojson_out is not None:
        err.print(f"wrote {geojson_out}")


# <<detect>>


# ---------------------------------------------------------------------------
# sim  (issue: sim)
# ---------------------------------------------------------------------------
# <<sim>>


# ---------------------------------------------------------------------------
# fly  (issue: fly)
# ---------------------------------------------------------------------------
# <<fly>>


# ---------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (also used by tests in-process)."""
    command = typer.main.get_command(app)
    try:
        command.main(args=argv if argv is not None else sys.argv[1:], prog_name="markercli", standalone_mode=True)
    except MarkercliError as exc:
        for line in exc.lines:
            err.print(f"error: {line}", markup=False)
        return exc.exit_code
    except SystemExit as exc:  # click's standalone mode ends every run with sys.exit
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except KeyboardInterrupt:
        err.print("interrupted")
        return 130
    except OSError as exc:
        where = f": {exc.filename}" if exc.filename else ""
        err.print(f"error: {exc.strerror or exc}{where}", markup=False)
        return 1
    return 0


def run() -> None:  # pragma: no cover - console script wrapper
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    run()
