"""The `markercli` command line. Thin: parse options, call a library function, print.

Library code raises :class:`markercli.errors.MarkercliError`; :func:`main` turns
it into one line per problem on stderr and the error's exit code (2 for bad
input, 1 for failures at run time).

Each subcommand has its own section below. Options that are lengths carry
their unit in the name (``--size-mm``, ``--alt-m``); angles are degrees.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console

from markercli import __version__
from markercli.config import Project, load_project
from markercli.errors import ConfigError, InputError, MarkercliError

class _WorkflowOrder(typer.core.TyperGroup):
    """--help lists the commands in the order of the workflow (and the README), not the order of
    registration, which put the `gen` and `calibrate` groups last."""

    ORDER = ("init", "gen", "calibrate", "detect", "geolocate", "sim", "fly")

    def list_commands(self, ctx) -> list[str]:
        names = super().list_commands(ctx)
        return sorted(names, key=lambda n: self.ORDER.index(n) if n in self.ORDER else len(self.ORDER))


app = typer.Typer(
    cls=_WorkflowOrder,
    name="markercli",
    help="Find a printed fiducial marker with a drone's camera and fly to it.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

#: stdout for results, stderr for progress, notes and errors
#: (piped into a file or another program, tables get 200 columns rather than rich's 80, so that
#: latitudes and paths are not cut to "-35.3632…")
out = Console(highlight=False, soft_wrap=True,
              width=None if sys.stdout.isatty() or os.environ.get("COLUMNS") else 200)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def project_of(ctx: typer.Context) -> Project:
    """The project (markercli.yaml and default file names) for this invocation."""
    root = ctx.find_root()
    if root.obj is None:
        root.obj = load_project(None)
    return root.obj


def _command_params(group, path: list[str]) -> dict[str, str] | None:
    """Option names a command accepts in `defaults` -> click parameter names:
    the long flag as in --help (``json`` for ``--json`` even when the Python
    parameter is ``json_out``) and the parameter name itself."""
    cmd = group
    for name in path:
        if name not in getattr(cmd, "commands", {}):
            return None
        cmd = cmd.commands[name]
    names: dict[str, str] = {}
    params = list(cmd.params)
    default = getattr(cmd, "default_command", None)
    if default in getattr(cmd, "commands", {}):
        # a group that runs a default subcommand (calibrate -> calibrate run) takes its options too
        params += cmd.commands[default].params
    for p in params:
        if not p.name:
            continue
        names[p.name] = p.name
        for opt in getattr(p, "opts", []):
            if opt.startswith("--"):
                names[opt[2:].replace("-", "_")] = p.name
    return names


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
            pname = params.get(key.replace("-", "_").lstrip("_"))
            if pname is None:
                problems.append(f"{src}: defaults.{cmd_path}.{key}: '{cmd_path}' has no option --{key.replace('_', '-')}")
            else:
                node[pname] = value
    if problems:
        raise ConfigError(problems)
    return dmap


#: set by main() when the arguments ask for --help
_help_requested = False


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
    try:
        project = load_project(config)
        default_map = _default_map(ctx.command, project)
    except ConfigError:
        if not _help_requested:
            raise
        project, default_map = Project(root=Path.cwd()), {}  # --help works even with a broken markercli.yaml
    ctx.obj = project
    ctx.default_map = default_map


# ---------------------------------------------------------------------------
# init
# ---------------------------------------------------------------------------


@app.command()
def init(
    folder: Annotated[Path, typer.Argument(help="Folder to write the starter files into.")] = Path("."),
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
_GEN_BOARD_PAGE_HELP = "Paper: a4 or letter. The board is placed on it (turned landscape if it must); a board " \
    "that does not fit is refused. Default: a page just big enough for the output."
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
    default_page = len(id_list) > 1 and page is None
    result = gen_markers.gen_marker(dictionary, id_list, size_mm, output, page="a4" if default_page else page,
                                    dpi=dpi, label=label)
    out.print(gen_markers.describe(result), markup=False)
    if default_page:
        err.print("note: several ids, so they are tiled on A4 pages (--page letter for US letter)")


@gen_app.command("chessboard")
def gen_chessboard_cmd(
    cols: Annotated[int, typer.Option("--cols", help="Inner corners per row (squares across minus 1), as OpenCV counts.")] = 9,
    rows: Annotated[int, typer.Option("--rows", help="Inner corners per column (squares down minus 1).")] = 6,
    square_mm: Annotated[float, typer.Option("--square-mm", help="Side of one square in mm.")] = 25.0,
    output: Annotated[Path, typer.Option("--output", "-o", help="Output file; format from the suffix: .pdf, .svg, .png.", dir_okay=False)] = Path("board.pdf"),
    page: Annotated[Optional[str], typer.Option("--page", help=_GEN_BOARD_PAGE_HELP)] = None,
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
    page: Annotated[Optional[str], typer.Option("--page", help=_GEN_BOARD_PAGE_HELP)] = None,
    dpi: Annotated[float, typer.Option("--dpi", help=_GEN_DPI_HELP)] = 300.0,
    label: Annotated[bool, typer.Option("--label/--no-label", help=_GEN_LABEL_HELP)] = True,
    legacy: Annotated[bool, typer.Option("--legacy/--no-legacy", help="The pre-OpenCV-4.6 layout (as OpenCV < 4.6 "
                                         "and calib.io print it; differs only for an even --squares-y); the YAML "
                                         "says legacy_pattern: true.")] = False,
) -> None:
    """A ChArUco board laid out exactly as cv2.aruco.CharucoBoard (markers from id 0)."""
    from markercli import gen_markers

    result = gen_markers.gen_charuco(squares_x, squares_y, square_mm, marker_mm, dictionary, output,
                                     page=page, dpi=dpi, label=label, legacy=legacy)
    out.print(gen_markers.describe(result), markup=False)


# <<gen>>


# ---------------------------------------------------------------------------
# calibrate  (issue: calibrate)
# ---------------------------------------------------------------------------
class _CalibrateGroup(typer.core.TyperGroup):
    """`calibrate INPUT...` runs `calibrate run INPUT...`; `calibrate rescale` is a subcommand.

    A group callback cannot take the variadic INPUT argument (it would swallow
    the subcommand name), so anything that is not a subcommand name or a help
    flag is routed to `run`.
    """

    default_command = "run"

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and args[0] not in ("-h", "--help"):
            args = [self.default_command, *args]
        # project defaults given as `calibrate: {every: 5}` belong to `calibrate run`
        dmap = ctx.default_map
        if dmap and any(k not in self.commands for k in dmap):
            run_defaults = {k: v for k, v in dmap.items() if k not in self.commands}
            ctx.default_map = {k: v for k, v in dmap.items() if k in self.commands}
            ctx.default_map[self.default_command] = {**run_defaults, **dmap.get(self.default_command, {})}
        return super().parse_args(ctx, args)


calibrate_app = typer.Typer(
    cls=_CalibrateGroup,
    no_args_is_help=True,
    help="Camera intrinsics from chessboard/ChArUco images or videos, and rescaling to another image size.\n\n"
    "`markercli calibrate INPUT...` is short for `markercli calibrate run INPUT...`.",
)
app.add_typer(calibrate_app, name="calibrate")


def _calibration_target(ctx: typer.Context, target_file, chessboard, charuco, square_mm, marker_mm, dictionary):
    """The target from inline flags, else --target, else the project's target file."""
    from pydantic import ValidationError

    from markercli.calibrate import parse_size
    from markercli.config import CharucoTarget, ChessboardTarget, load_target, validation_problems

    if chessboard and charuco:
        raise InputError("give either --chessboard or --charuco, not both")
    if (chessboard or charuco) and target_file is not None:
        raise InputError("give either --target FILE or an inline --chessboard/--charuco, not both")
    if chessboard or charuco:
        flag = "--chessboard" if chessboard else "--charuco"
        if square_mm is None:
            raise InputError(f"{flag} needs --square-mm (the side of one square)")
        if not 0 < square_mm < float("inf"):
            raise InputError(f"--square-mm must be a positive number of millimetres, got {square_mm:g}")
        if marker_mm is not None and not 0 < marker_mm < square_mm:
            raise InputError(f"--marker-mm must be a positive number of millimetres smaller than --square-mm "
                             f"({square_mm:g}), got {marker_mm:g}")
        try:
            if chessboard:
                if marker_mm is not None:
                    raise InputError("--marker-mm is for --charuco boards only")
                cols, rows = parse_size(chessboard, "--chessboard")
                return ChessboardTarget(kind="chessboard", cols=cols, rows=rows, square_size_m=square_mm / 1000.0)
            if marker_mm is None:
                raise InputError("--charuco needs --marker-mm (the side of one marker)")
            sx, sy = parse_size(charuco, "--charuco")
            return CharucoTarget(kind="charuco", squares_x=sx, squares_y=sy, square_size_m=square_mm / 1000.0,
                                 marker_size_m=marker_mm / 1000.0, dictionary=dictionary or "DICT_5X5_100")
        except ValidationError as exc:
            raise InputError("\n".join(validation_problems(flag, exc))) from None
    project = project_of(ctx)
    if target_file is None and project.path_for("target") is None:
        raise InputError("no calibration target: give --chessboard COLSxROWS --square-mm MM, or --charuco SXxSY "
                         "--square-mm MM --marker-mm MM [--dictionary NAME], or --target FILE (or put a "
                         f"target.yaml in {project.root})")
    return load_target(project.require("target", target_file, "target"))


@calibrate_app.command("run")
def calibrate_run(
    ctx: typer.Context,
    inputs: Annotated[list[str], typer.Argument(help="Image files, folders, globs (quote them) or video files.",
                                                show_default=False, metavar="INPUT")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Camera file to write (ROS camera_info YAML).",
                                         dir_okay=False)] = Path("camera.yaml"),
    target: Annotated[Optional[Path], typer.Option("--target", help="Target YAML (`markercli gen` writes one). "
                                                   "Default: the project's target file.", dir_okay=False)] = None,
    chessboard: Annotated[Optional[str], typer.Option("--chessboard", metavar="COLSxROWS",
                                                      help="Inline chessboard: INNER corners, e.g. 9x6 for a board of "
                                                      "10x7 squares.")] = None,
    charuco: Annotated[Optional[str], typer.Option("--charuco", metavar="SXxSY",
                                                   help="Inline ChArUco board: SQUARES, e.g. 7x5.")] = None,
    square_mm: Annotated[Optional[float], typer.Option("--square-mm", help="Side of one square in mm (inline target).")] = None,
    marker_mm: Annotated[Optional[float], typer.Option("--marker-mm", help="Side of one marker's black square in mm (inline ChArUco).")] = None,
    dictionary: Annotated[Optional[str], typer.Option("--dictionary", help="ArUco dictionary of an inline ChArUco "
                                                      "board (default DICT_5X5_100).")] = None,
    model: Annotated[str, typer.Option("--model", help="Distortion model: plumb_bob (k1 k2 p1 p2 k3) or rational "
                                       "(k1..k6, for wide lenses).")] = "plumb_bob",
    every: Annotated[int, typer.Option("--every", min=1, help="Videos: look at every N-th frame.")] = 10,
    blur_ratio: Annotated[float, typer.Option("--blur-ratio", min=0.0, help="Videos: drop frames whose sharpness "
                                              "(variance of Laplacian) is below this x the recent median.")] = 0.5,
    min_sharpness: Annotated[float, typer.Option("--min-sharpness", min=0.0, help="Drop any image or frame below "
                                                 "this absolute sharpness: variance of the Laplacian, in grey "
                                                 "levels squared (0 = off).")] = 0.0,
    duplicate_level: Annotated[float, typer.Option("--duplicate-level", min=0.0, help="Videos: drop frames that "
                                                   "differ from the last kept one by less than this mean grey "
                                                   "level (0 = off).")] = 2.0,
    sb: Annotated[bool, typer.Option("--sb", help="Chessboard: use findChessboardCornersSB (more robust to blur "
                                     "and lighting) instead of findChessboardCorners + cornerSubPix.")] = False,
    edge_blur_ratio: Annotated[float, typer.Option("--edge-blur-ratio", min=0.0, help="Chessboards: drop views "
                                                   "whose edges are wider (blurrier) than this x the median "
                                                   "(0 = off).")] = 2.0,
    outlier_ratio: Annotated[float, typer.Option("--outlier-ratio", min=0.0, help="Drop views whose RMS exceeds "
                                                 "this x the median RMS, then solve again (0 = keep all).")] = 3.0,
    min_views: Annotated[int, typer.Option("--min-views", min=3, help="Fewest usable views to accept.")] = 5,
    report: Annotated[Optional[Path], typer.Option("--report", help="Write a report PNG (coverage, per-view "
                                                   "errors, distortion field).", dir_okay=False)] = None,
    undistort_preview: Annotated[Optional[Path], typer.Option("--undistort-preview", metavar="DIR",
                                                              help="Write original|undistorted copies of a few "
                                                              "views into DIR.", file_okay=False)] = None,
    preview_count: Annotated[int, typer.Option("--preview-count", min=1, help="How many undistorted previews.")] = 4,
    camera_name: Annotated[str, typer.Option("--camera-name", help="camera_name in the output file.")] = "camera",
) -> None:
    """Calibrate a camera from views of a chessboard or ChArUco board; write camera.yaml.

    Examples:

      markercli calibrate shots/ --chessboard 9x6 --square-mm 25 -o camera.yaml --report report.png

      markercli calibrate pan.mp4 --every 15 --target board.yaml -o camera.yaml
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from markercli import calibrate as cal
    from markercli.config import save_camera

    tgt = _calibration_target(ctx, target, chessboard, charuco, square_mm, marker_mm, dictionary)
    if report is not None and report.suffix.lower() not in (".png", ".pdf", ".svg", ".jpg", ".jpeg"):
        raise InputError(f"--report {report}: use a .png, .pdf, .svg or .jpg file name")
    if model not in cal.MODELS:
        raise InputError(f"--model: expected one of {', '.join(cal.MODELS)}, got {model!r}")
    paths = cal.expand_inputs(inputs, exclude=[p for p in (output, report, undistort_preview) if p is not None])
    from markercli.fileio import check_writable

    check_writable(output)  # before the work, not after it: no camera.yaml with a failed report
    if report is not None:
        check_writable(report)
    if undistort_preview is not None:
        check_writable(undistort_preview, folder=True)
    opts = cal.CalibrateOptions(model=model, every=every, blur_ratio=blur_ratio, min_sharpness=min_sharpness,
                                duplicate_level=duplicate_level, sb=sb, outlier_ratio=outlier_ratio,
                                min_views=min_views, edge_blur_ratio=edge_blur_ratio)
    err.print(f"target: {cal.describe_target(tgt)}")
    with Progress(TextColumn("reading"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TextColumn("{task.description}"), console=err, transient=True) as progress:
        task = progress.add_task("", total=cal.count_work(paths, every))

        def tick(label: str) -> None:
            progress.update(task, advance=1, description=Path(label.split("#")[0]).name[-40:])

        run = cal.calibrate(paths, tgt, opts, on_frame=tick)
    sol = run.solution
    cam = run.calibrated_camera(camera_name)
    save_camera(cam, output, f"Camera calibration by `markercli calibrate` on {cam.calibration.date}\n"
                f"target: {cal.describe_target(tgt)}; {len(sol.views)} views, RMS {sol.rms_px:.3f} px")

    if run.rejected:
        t = Table(title=f"{len(run.rejected)} inputs not used", title_justify="left", show_edge=False)
        t.add_column("input", overflow="fold")
        t.add_column("reason", overflow="fold")
        for r in run.rejected[:40]:
            t.add_row(r.source, r.reason)
        if len(run.rejected) > 40:
            t.add_row(f"... and {len(run.rejected) - 40} more", f"all listed in {output}")
        err.print(t)
    s = Table(title=f"calibration ({sol.model}, {run.image_size[0]}x{run.image_size[1]})", title_justify="left")
    s.add_column("parameter")
    s.add_column("value", justify="right")
    s.add_column("std dev", justify="right")
    s.add_row("RMS reprojection \\[px]", f"{sol.rms_px:.4f}", "")
    for name, val, sd in zip(("fx \\[px]", "fy \\[px]", "cx \\[px]", "cy \\[px]"), (cam.fx, cam.fy, cam.cx, cam.cy),
                             sol.std_intrinsics):
        s.add_row(name, f"{val:.3f}", f"{sd:.3f}")
    dist_names = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
    for name, val, sd in zip(dist_names, cam.dist, sol.std_distortion):
        s.add_row(name, f"{val:.6f}", f"{sd:.6f}")
    s.add_row("views used / rejected", f"{len(sol.views)} / {len(run.rejected)}", "")
    out.print(s)
    if run.legacy_charuco and not getattr(tgt, "legacy_pattern", False):
        err.print("note: the ChArUco board uses the pre-OpenCV-4.6 layout (even number of rows, as made by "
                  "OpenCV < 4.6 or calib.io); detected with setLegacyPattern(True); put legacy_pattern: true "
                  "in the target file to say so")
    for w in run.coverage.warnings:
        err.print(f"[yellow]warning:[/] {w}", markup=True)
    if report is not None:
        from markercli.calib_report import write_report

        out.print(f"wrote report {write_report(run, report)}")
    if undistort_preview is not None:
        files = cal.write_undistort_previews(sol.views, cam, undistort_preview, preview_count)
        out.print(f"wrote {len(files)} undistorted previews in {undistort_preview}")
    out.print(f"wrote {output}")


@calibrate_app.command("rescale")
def calibrate_rescale(
    camera: Annotated[Path, typer.Argument(help="Camera file to rescale.", dir_okay=False)],
    size: Annotated[str, typer.Option("--size", metavar="WxH", help="New image size in pixels, e.g. 1280x720.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Camera file to write.", dir_okay=False)],
    allow_crop: Annotated[bool, typer.Option("--allow-crop", help="Allow an aspect-ratio change, assuming the new "
                                             "mode is a centred crop of the calibrated frame.")] = False,
) -> None:
    """Rescale a calibration to another image size of the same camera (fx, fy, cx, cy scale; distortion stays)."""
    from markercli.calibrate import parse_size, rescale_camera
    from markercli.config import load_camera, save_camera

    w, h = parse_size(size, "--size", "WxH in pixels such as 1280x960")
    cam = load_camera(camera)
    new = rescale_camera(cam, w, h, allow_crop=allow_crop)
    save_camera(new, output, f"Rescaled by `markercli calibrate rescale` from {camera} "
                f"({cam.width}x{cam.height} -> {w}x{h})")
    out.print(f"{cam.width}x{cam.height} -> {w}x{h}: fx {new.fx:.3f} fy {new.fy:.3f} cx {new.cx:.3f} cy {new.cy:.3f}")
    out.print(f"wrote {output}")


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

    def existing(kind: str, flag: Optional[Path]) -> Optional[Path]:
        # a missing file says where its name came from (the flag or markercli.yaml)
        return project.require(kind, flag) if project.path_for(kind, flag) is not None else None

    cam_path = project.require("camera", camera) if require_camera else existing("camera", camera)
    cam = load_camera(cam_path) if cam_path is not None else None
    mk_path = existing("markers", markers)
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
    veh_path = existing("vehicle", vehicle)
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

    from markercli.annotate import IMAGE_OUT_SUFFIXES, annotation_path, draw_detections, write_image
    from markercli.detect import MarkerDetector
    from markercli.sources import open_inputs

    cam, mk, veh = _detect_setup(ctx, camera, markers, vehicle, dictionary, size_m, require_camera=False)
    source = open_inputs(inputs, max_frames=max_frames)
    single = len(source.items) == 1
    if (annotate is not None and annotate.suffix.lower() in IMAGE_OUT_SUFFIXES and not annotate.is_dir()
            and not (single and source.items[0].kind == "image")):
        raise InputError(f"--annotate {annotate} names one image file, but the input has several images or a "
                         "video: give a folder for the annotated frames")
    det = MarkerDetector(mk, cam, veh, refine_subpix=subpix, tracking=track, pose_prior=pose_prior)
    if cam is None:
        err.print("note: no camera calibration (--camera): ids and corners only; pose needs a calibration")
    n_frames = n_dets = 0
    last_source = None
    annotated: dict = {}  # output path -> input it was written for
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
            write_image(annotation_path(annotate, frame.source, frame.index, single, frame.t_s is not None,
                                        annotated),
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
    camera: Annotated[Optional[Path], typer.Option("--camera", help="Camera calibration (camera.yaml); required "
                                                   "(default: the project's camera file).", dir_okay=False)] = None,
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
    if len(src.items) != 1 or Path(image).is_dir():
        raise InputError(f"{image}: geolocate takes one image (or a video, for its first frame), not a folder or "
                         "several files: the position and attitude belong to one view")
    frame = next(iter(src), None)
    if frame is None:
        raise InputError(f"{image}: no readable image" + (f" ({src.bad[0][0]}: {src.bad[0][1]})" if src.bad else ""))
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
            table.add_column(col, justify="right", overflow="fold")  # never cut digits in a narrow terminal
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
@app.command("sim")
def sim_command(
    ctx: typer.Context,
    world: Annotated[Optional[Path], typer.Option("--world", help="World file (home, markers, wind, sim: ...). "
                                                  "Default: the project's or ./world.yaml.", dir_okay=False)] = None,
    vehicle: Annotated[Optional[Path], typer.Option("--vehicle", help="Vehicle file (camera mount).",
                                                    dir_okay=False)] = None,
    out_: Annotated[Optional[str], typer.Option("--out", help="Send MAVLink to a ground station listening "
                                                "there, like SITL+MAVProxy (default udpout:127.0.0.1:14550).")] = None,
    listen: Annotated[Optional[str], typer.Option("--listen", help="Wait for a ground station on this "
                                                  "address instead, e.g. udpin:127.0.0.1:14560.")] = None,
    speedup: Annotated[float, typer.Option("--speedup", help="Sim time per wall time, like SITL's --speedup.")] = 1.0,
    packet_loss: Annotated[float, typer.Option("--packet-loss", help="Drop this fraction of datagrams both "
                                               "ways (seeded), to test clients.")] = 0.0,
    record: Annotated[Optional[Path], typer.Option("--record", help="Save every camera frame (PNG), "
                                                   "frames.csv and camera.yaml into this folder.",
                                                   file_okay=False)] = None,
    duration_s: Annotated[Optional[float], typer.Option("--duration-s", help="Stop after this many sim "
                                                        "seconds (default: run until Ctrl-C).")] = None,
    no_camera: Annotated[bool, typer.Option("--no-camera", help="Do not render camera frames.")] = False,
) -> None:
    """Run the embedded quadcopter simulator: a MAVLink vehicle like ArduCopter SITL."""
    from markercli.config import load_vehicle, load_world
    from sim.runner import serve

    project = project_of(ctx)
    if out_ is not None and listen is not None:
        raise InputError("give either --out or --listen, not both")
    if listen is not None and not listen.startswith("udpin:"):
        raise InputError(f"--listen {listen}: expected udpin:HOST:PORT")
    if out_ is not None and not out_.startswith("udpout:"):
        raise InputError(f"--out {out_}: expected udpout:HOST:PORT")
    if not speedup > 0:
        raise InputError(f"--speedup must be positive, got {speedup}")
    if not 0.0 <= packet_loss < 1.0:
        raise InputError(f"--packet-loss must be in [0, 1), got {packet_loss}")
    if duration_s is not None and not duration_s > 0:
        raise InputError(f"--duration-s must be positive, got {duration_s}")
    world_cfg = load_world(project.require("world", world, "world"))
    vpath = project.path_for("vehicle", vehicle)
    if vehicle is not None and not vehicle.exists():
        raise ConfigError(f"{vehicle}: vehicle file not found (from --vehicle)")
    vehicle_cfg = load_vehicle(vpath) if vpath is not None else None
    connection = listen or out_ or "udpout:127.0.0.1:14550"

    def status(es) -> None:
        t = es.truth()
        err.print(f"sim t={t.time_s:7.1f} s  x{es.achieved_speedup:4.1f}  {t.mode:9s} "
                  f"{'ARMED' if t.armed else 'disarmed'}  alt {-t.p_ned_m[2]:5.1f} m")

    import signal
    import threading

    def _terminate(signum, _frame):  # `kill`, docker stop, systemd: stop like Ctrl-C, with the summary
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, _terminate) if threading.current_thread() is threading.main_thread() \
        else None
    try:
        es = serve(world_cfg, vehicle_cfg, connection, speedup, packet_loss, not no_camera, record,
                   duration_s, status,
                   on_start=lambda: err.print(f"markercli sim: {connection} (Ctrl-C to stop)", markup=False))
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    t = es.truth()
    out.print(f"sim stopped at t={t.time_s:.1f} s; achieved speedup {es.achieved_speedup:.1f}; "
              f"{es.sim.frames_rendered} frames")


# <<sim>>


# ---------------------------------------------------------------------------
# fly  (issue: fly)
# ---------------------------------------------------------------------------
@app.command()
def fly(
    ctx: typer.Context,
    sitl: Annotated[Optional[str], typer.Option("--sitl", metavar="CONNECTION",
        help="Fly this vehicle instead of the embedded simulator: any pymavlink connection string "
             "(udp:127.0.0.1:14550, udpin:..., udpout:..., tcp:host:port, /dev/ttyUSB0).")] = None,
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

    from markercli.config import (MissionConfig, VehicleConfig, WorldConfig, load_camera, load_markers,
                                  load_mission, load_vehicle, load_world, parse_model)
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


# <<fly>>


# ---------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (also used by tests in-process)."""
    from typer._click.core import ParameterSource
    from typer._click.exceptions import ClickException, NoArgsIsHelpError
    from typer.exceptions import Abort

    global _help_requested
    args = list(argv if argv is not None else sys.argv[1:])
    _help_requested = any(a in ("-h", "--help") for a in (args[:args.index("--")] if "--" in args else args))
    command = typer.main.get_command(app)
    try:
        rv = command.main(args=args, prog_name="markercli", standalone_mode=False)
        return rv if isinstance(rv, int) else 0
    except NoArgsIsHelpError as exc:  # the help has been printed already
        return exc.exit_code
    except ClickException as exc:  # a bad option value, a missing option, an unknown command: one line
        ctx = getattr(exc, "ctx", None)
        hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        param = getattr(exc, "param", None)
        if ctx is not None and param is not None and param.name and \
                ctx.get_parameter_source(param.name) == ParameterSource.DEFAULT_MAP:
            root = ctx.find_root().obj
            src = getattr(root, "source", None) or "markercli.yaml"
            hint = f" (the value comes from 'defaults:' in {src})"
        err.print(f"error: {exc.format_message().rstrip('.')}{hint}", markup=False)
        return exc.exit_code
    except Abort:
        err.print("aborted")
        return 1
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
