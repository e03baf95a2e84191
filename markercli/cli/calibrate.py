"""`markercli calibrate [run] INPUT...` and `markercli calibrate rescale`: camera intrinsics."""

from pathlib import Path
from typing import Annotated, Optional

import typer

from markercli.cli.app import app, err, out, project_of
from markercli.cli.options import ForceOpt, PlainCommand, length_mm, output_file
from markercli.errors import InputError

def _refuse_misspelt_subcommand(word: str, names: list[str]) -> None:
    """`calibrate rescal ...` is a typo of a subcommand, not an input file called 'rescal'."""
    import difflib

    if Path(word).exists() or any(c in word for c in "*?[/.\\") or word.startswith("-"):
        return
    close = difflib.get_close_matches(word, names, n=1, cutoff=0.7)
    if close:
        raise InputError(f"calibrate: no such command or input '{word}'; did you mean 'calibrate {close[0]}'?")


class _CalibrateGroup(typer.core.TyperGroup):
    """`calibrate INPUT...` runs `calibrate run INPUT...`; `calibrate rescale` is a subcommand.

    A group callback cannot take the variadic INPUT argument (it would swallow
    the subcommand name), so anything that is not a subcommand name or a help
    flag is routed to `run`.
    """

    default_command = "run"

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and args[0] not in ("-h", "--help"):
            _refuse_misspelt_subcommand(args[0], list(self.commands))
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
    help="Calibrate a camera from chessboard/ChArUco images or videos, or rescale a calibration to another "
    "image size.\n\n"
    "`markercli calibrate INPUT...` is short for `markercli calibrate run INPUT...`.",
)
app.add_typer(calibrate_app, name="calibrate")


def _calibration_target(ctx: typer.Context, target_file, chessboard, charuco, square_mm, marker_mm, dictionary,
                        square_m=None, marker_m=None):
    """The target from inline flags, else --target, else the project's target file."""
    from pydantic import ValidationError

    from markercli.config import CharucoTarget, ChessboardTarget, load_target, validation_problems

    if chessboard and charuco:
        raise InputError("give either --chessboard or --charuco, not both")
    if (chessboard or charuco) and target_file is not None:
        raise InputError("give either --target FILE or an inline --chessboard/--charuco, not both")
    square_mm = length_mm(ctx, square_mm, square_m, "square_mm", "square_m", "the square size")
    marker_mm = length_mm(ctx, marker_mm, marker_m, "marker_mm", "marker_m", "the marker size")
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
                cols, rows = _board_size(chessboard, "--chessboard", "inner corners")
                return ChessboardTarget(kind="chessboard", cols=cols, rows=rows, square_size_m=square_mm / 1000.0)
            if marker_mm is None:
                raise InputError("--charuco needs --marker-mm (the side of one marker)")
            sx, sy = _board_size(charuco, "--charuco", "squares")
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


def _board_size(text: str, flag: str, what: str) -> tuple[int, int]:
    """COLSxROWS of an inline board, both sides checked together: one line for the pair (the schema
    said it once for cols and once more for rows)."""
    from markercli.calibrate import parse_size
    from markercli.config.target import MAX_BOARD_SIDE

    a, b = parse_size(text, flag)
    if max(a, b) > MAX_BOARD_SIDE:
        raise InputError(f"{flag} {text}: at most {MAX_BOARD_SIDE} x {MAX_BOARD_SIDE} {what}")
    if min(a, b) < 2:
        raise InputError(f"{flag} {text}: at least 2 x 2 {what}")
    return a, b


@calibrate_app.command("run", cls=PlainCommand)
def calibrate_run(
    ctx: typer.Context,
    inputs: Annotated[list[str], typer.Argument(help="Image files, folders, globs (quote them) or video files.",
                                                show_default=False, metavar="INPUT")],
    output: Annotated[str, typer.Option("--output", "-o", metavar="FILE",
                                        help="Camera file to write (ROS camera_info YAML).")] = "camera.yaml",
    target: Annotated[Optional[Path], typer.Option("--target", help="Target YAML (`markercli gen` writes one). "
                                                   "Default: the project's target file.", dir_okay=False)] = None,
    chessboard: Annotated[Optional[str], typer.Option("--chessboard", metavar="COLSxROWS",
                                                      help="Inline chessboard: INNER corners, e.g. 9x6 for a board of "
                                                      "10x7 squares.")] = None,
    charuco: Annotated[Optional[str], typer.Option("--charuco", metavar="SXxSY",
                                                   help="Inline ChArUco board: SQUARES across x down, e.g. 5x7.")] = None,
    square_mm: Annotated[Optional[float], typer.Option("--square-mm", help="Side of one square, millimetres "
                                                       "(inline target; or --square-m).")] = None,
    square_m: Annotated[Optional[float], typer.Option("--square-m", help="Side of one square, metres.")] = None,
    marker_mm: Annotated[Optional[float], typer.Option("--marker-mm", help="Side of one marker's black square, "
                                                       "millimetres (inline ChArUco; or --marker-m).")] = None,
    marker_m: Annotated[Optional[float], typer.Option("--marker-m", help="Side of one marker's black square, "
                                                      "metres.")] = None,
    dictionary: Annotated[Optional[str], typer.Option("--dictionary", "-d", metavar="NAME",
                                                      help="ArUco dictionary of an inline ChArUco board (default "
                                                      "DICT_5X5_100).")] = None,
    model: Annotated[str, typer.Option("--model", metavar="NAME", help="Distortion model: plumb_bob (k1 k2 p1 p2 k3) or rational "
                                       "(k1..k6, for wide lenses).")] = "plumb_bob",
    every: Annotated[int, typer.Option("--every", min=1, metavar="N", help="Videos: look at every N-th frame.")] = 10,
    blur_ratio: Annotated[float, typer.Option("--blur-ratio", min=0.0, metavar="FACTOR", help="Videos: drop frames whose sharpness "
                                              "(variance of Laplacian) is below this x the recent median.")] = 0.5,
    min_sharpness: Annotated[float, typer.Option("--min-sharpness", min=0.0, metavar="LEVEL", help="Drop any image or frame below "
                                                 "this absolute sharpness: variance of the Laplacian, in grey "
                                                 "levels squared (0 = off).")] = 0.0,
    duplicate_level: Annotated[float, typer.Option("--duplicate-level", min=0.0, metavar="LEVEL", help="Videos: drop frames that "
                                                   "differ from the last kept one by less than this mean grey "
                                                   "level (0 = off).")] = 2.0,
    sb: Annotated[bool, typer.Option("--sb", help="Chessboard: use findChessboardCornersSB (more robust to blur "
                                     "and lighting) instead of findChessboardCorners + cornerSubPix.")] = False,
    edge_blur_ratio: Annotated[float, typer.Option("--edge-blur-ratio", min=0.0, metavar="FACTOR", help="Chessboards: drop views "
                                                   "whose edges are wider (blurrier) than this x the median "
                                                   "(0 = off).")] = 2.0,
    outlier_ratio: Annotated[float, typer.Option("--outlier-ratio", min=0.0, metavar="FACTOR", help="Drop views whose RMS exceeds "
                                                 "this x the median RMS, then solve again (0 = keep all).")] = 3.0,
    min_views: Annotated[int, typer.Option("--min-views", min=3, metavar="N", help="Fewest usable views to accept.")] = 5,
    report: Annotated[Optional[str], typer.Option("--report", metavar="FILE", help="Write a report PNG (coverage, "
                                                  "per-view errors, distortion field).")] = None,
    undistort_preview: Annotated[Optional[Path], typer.Option("--undistort-preview", metavar="DIR",
                                                              help="Write original|undistorted copies of a few "
                                                              "views into DIR.", file_okay=False)] = None,
    preview_count: Annotated[int, typer.Option("--preview-count", min=1, metavar="N", help="How many undistorted previews.")] = 4,
    camera_name: Annotated[str, typer.Option("--camera-name", metavar="NAME", help="camera_name in the output file.")] = "camera",
    force: ForceOpt = False,
) -> None:
    """Calibrate a camera from views of a chessboard or ChArUco board; write camera.yaml.

    Examples:

    \b
      markercli calibrate shots/ --chessboard 9x6 --square-mm 20 --report report.png
      markercli calibrate pan.mp4 --every 15 --target board.yaml -o camera.yaml
      markercli calibrate shots/ --charuco 5x7 --square-mm 35 --marker-mm 26
    """
    from markercli import calibrate as cal
    from markercli.config import save_camera

    output, report = output_file(output, "-o"), output_file(report, "--report")
    tgt = _calibration_target(ctx, target, chessboard, charuco, square_mm, marker_mm, dictionary, square_m, marker_m)
    if report is not None and report.suffix.lower() not in (".png", ".pdf", ".svg", ".jpg", ".jpeg"):
        raise InputError(f"--report {report}: use a .png, .pdf, .svg or .jpg file name")
    if model not in cal.MODELS:
        raise InputError(f"--model: expected one of {', '.join(cal.MODELS)}, got {model!r}")
    guard, paths = _guard_inputs(ctx, inputs, target, force)
    _check_outputs(guard, output, report, undistort_preview)
    opts = cal.CalibrateOptions(model=model, every=every, blur_ratio=blur_ratio, min_sharpness=min_sharpness,
                                duplicate_level=duplicate_level, sb=sb, outlier_ratio=outlier_ratio,
                                min_views=min_views, edge_blur_ratio=edge_blur_ratio)
    err.print(f"target: {cal.describe_target(tgt)}")
    run = _calibrate_with_progress(paths, tgt, opts, every)
    sol = run.solution
    cam = run.calibrated_camera(camera_name)
    if undistort_preview is not None:  # every output checked before the first is written
        for _, f in cal.preview_names(sol.views, undistort_preview, preview_count):
            guard.check(f, "--undistort-preview")
    with guard.writing(output, "-o") as tmp:
        save_camera(cam, tmp, f"Camera calibration by `markercli calibrate` on {cam.calibration.date}\n"
                    f"target: {cal.describe_target(tgt)}; {len(sol.views)} views, RMS {sol.rms_px:.3f} px")
    _print_rejected(run.rejected, output)
    _print_solution(run, cam)
    _print_notes(run, tgt)
    if report is not None:
        from markercli.calib_report import write_report

        with guard.writing(report, "--report") as tmp:
            write_report(run, tmp)
        out.print(f"wrote report {report}")
    if undistort_preview is not None:
        files = cal.write_undistort_previews(sol.views, cam, undistort_preview, preview_count, outputs=guard)
        out.print(f"wrote {len(files)} undistorted previews in {undistort_preview}")
    out.print(f"wrote {output}")


def _guard_inputs(ctx, inputs: list[str], target, force: bool):
    """(the output rule with every input it must not overwrite, the input files to read)."""
    from markercli import calibrate as cal
    from markercli.outputs import Outputs

    guard = Outputs("calibrate", force=force)
    # this command's own earlier outputs in an input folder (a re-run) are not inputs; anything else is
    paths = guard.drop_own(cal.expand_inputs(inputs))
    if not paths:
        raise InputError("no input images or videos given (only this command's own earlier outputs)")
    # files in folders that are not images or videos are listed as skipped, not read: not inputs
    guard.add_inputs([*inputs, *(p for p in paths if p.suffix.lower() in cal.IMAGE_SUFFIXES | cal.VIDEO_SUFFIXES),
                      target, project_of(ctx).source])
    return guard, paths


def _check_outputs(guard, output: Path, report, undistort_preview) -> None:
    """Every output checked before the work (no camera.yaml with a failed report, no photo overwritten),
    and before any folder is made."""
    from markercli.fileio import check_writable

    guard.check(output, "-o")
    if report is not None:
        guard.check(report, "--report")
    if undistort_preview is not None:
        guard.check_folder(undistort_preview, "--undistort-preview")
    check_writable(output)
    if report is not None:
        check_writable(report)
    if undistort_preview is not None:
        check_writable(undistort_preview, folder=True)


def _calibrate_with_progress(paths, tgt, opts, every: int):
    """markercli.calibrate.calibrate with a progress bar on stderr (one tick per image or video frame read)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from markercli import calibrate as cal

    with Progress(TextColumn("reading"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TextColumn("{task.description}"), console=err.console, transient=True) as progress:
        task = progress.add_task("", total=cal.count_work(paths, every))

        def tick(label: str) -> None:
            progress.update(task, advance=1, description=Path(label.split("#")[0]).name[-40:])

        return cal.calibrate(paths, tgt, opts, on_frame=tick)


def _print_rejected(rejected, output: Path) -> None:
    """The inputs not used and why (the first 40; all of them are listed in the camera file)."""
    if not rejected:
        return
    from rich.table import Table

    t = Table(title=f"{len(rejected)} input{'s' if len(rejected) != 1 else ''} not used", title_justify="left", show_edge=False)
    t.add_column("input", overflow="fold")
    t.add_column("reason", overflow="fold")
    for r in rejected[:40]:
        t.add_row(r.source, r.reason)
    if len(rejected) > 40:
        t.add_row(f"... and {len(rejected) - 40} more", f"all listed in {output}")
    err.print(t)


def _print_solution(run, cam) -> None:
    """The calibrated intrinsics and distortion with their standard deviations."""
    from rich.table import Table

    sol = run.solution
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


def _print_notes(run, tgt) -> None:
    if run.legacy_charuco and not getattr(tgt, "legacy_pattern", False):
        err.print("note: the ChArUco board uses the pre-OpenCV-4.6 layout (even number of rows, as made by "
                  "OpenCV < 4.6 or calib.io); detected with setLegacyPattern(True); put legacy_pattern: true "
                  "in the target file to say so")
    for w in run.warnings:
        err.print(f"[yellow]warning:[/] {w}", markup=True)


@calibrate_app.command("rescale", cls=PlainCommand)
def calibrate_rescale(
    camera: Annotated[Path, typer.Argument(help="Camera file to rescale.", dir_okay=False, metavar="CAMERA")],
    size: Annotated[str, typer.Option("--size", metavar="WxH", help="New image size in pixels, e.g. 1280x720.")],
    output: Annotated[Optional[str], typer.Option("--output", "-o", metavar="FILE", help="Camera file to write. "
                                                  "Default: <CAMERA stem>_<W>x<H>.yaml beside CAMERA.")] = None,
    allow_crop: Annotated[bool, typer.Option("--allow-crop", help="Allow an aspect-ratio change, assuming the new "
                                             "mode is a centred crop of the calibrated frame.")] = False,
    force: ForceOpt = False,
) -> None:
    """Rescale a calibration to another image size of the same camera (fx, fy, cx, cy scale; distortion stays)."""
    from markercli.calibrate import parse_size, rescale_camera
    from markercli.config import load_camera, save_camera

    output = output_file(output, "-o")
    w, h = parse_size(size, "--size", "WxH in pixels such as 1280x960")
    cam = load_camera(camera)
    if output is None:
        output = camera.with_name(f"{camera.stem}_{w}x{h}.yaml")
    new = rescale_camera(cam, w, h, allow_crop=allow_crop)
    from markercli.outputs import Outputs

    guard = Outputs("calibrate rescale", force=force)
    guard.add_inputs([camera])
    with guard.writing(output, "-o") as tmp:
        save_camera(new, tmp, f"Rescaled by `markercli calibrate rescale` from {camera} "
                    f"({cam.width}x{cam.height} -> {w}x{h})")
    out.print(f"{cam.width}x{cam.height} -> {w}x{h}: fx {new.fx:.3f} fy {new.fy:.3f} cx {new.cx:.3f} cy {new.cy:.3f}")
    out.print(f"wrote {output}")


