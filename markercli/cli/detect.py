"""`markercli detect`: markers in images, videos and streams; with a calibration, their pose."""

from pathlib import Path
from typing import Annotated, Optional

import typer

from markercli.cli.app import app, err, out
from markercli.cli.options import (MIN_MARKER_M, CameraOpt, DetectorOpt, DictOpt, ForceOpt, MarkersOpt, PlainCommand,
                                   PresetOpt, SizeMmOpt, SizeOpt, VehicleOpt, check_detector_opts, config_inputs,
                                   detect_setup, length_m, note_sim_camera, run_outputs)
from markercli.errors import InputError


def _n(count: int, noun: str) -> str:
    """'1 marker', '2 markers'."""
    return f"{count} {noun}{'' if count == 1 else 's'}"


def _det_row(d) -> list[str]:
    def f(x, fmt):
        return "-" if x is None else format(x, fmt)

    off = d.marker_offset_frd_m
    name = d.board if d.board else str(d.id)
    return [name, f(d.distance_m, ".3f"),
            "-" if off is None else f"{off[0]:+.3f} {off[1]:+.3f} {off[2]:+.3f}",
            f(d.bearing_deg, "+.1f"), f(d.yaw_to_align_deg, "+.1f"),
            f(d.reprojection_error_px, ".2f"), f(d.ambiguity, ".2f")]


class _NothingFound:
    """Says on stderr why a frame gave no markers (other families tried for the first 3 empty frames)."""

    CHECKS = 3

    def __init__(self, console):
        self.console, self.checked = console, 0

    def explain(self, frame, det) -> None:
        where = frame.source + (f" #{frame.index}" if frame.t_s is not None else "")
        check = self.checked < self.CHECKS
        self.checked += check
        line = det.why_nothing(frame.image, check_other_families=check)
        last = " (other families not checked for later frames)" if check and self.checked == self.CHECKS else ""
        self.console.print(f"{where}: {line}{last}", markup=False)


def _pose_notes(dets) -> None:
    """One line per detection whose pose could be the mirror one, or whose corners are not refined."""
    for d in dets:
        name = d.board or f"id {d.id}"
        if d.pose_ambiguous:
            err.print(f"  {name}: pose ambiguous (the mirror solution fits almost as well, ambiguity "
                      f"{d.ambiguity:.2f}); yaw and tilt may be wrong", markup=False)
        if d.refined is False:
            err.print(f"  {name}: corners not refined (no sub-pixel / edge refinement)", markup=False)


def _check_annotations(guard, annotate: Path, source, single: bool, annotation_path) -> None:
    """Every still image's annotated file checked before anything is written (video frames as they come)."""
    from markercli.annotate import IMAGE_OUT_SUFFIXES

    if not single or annotate.suffix.lower() not in IMAGE_OUT_SUFFIXES:
        guard.check_folder(annotate, "--annotate")
    planned: dict = {}
    for item in source.items:
        if item.kind == "image":
            guard.check(annotation_path(annotate, item.target, 0, single, False, planned), "--annotate")


@app.command(cls=PlainCommand)
def detect(
    ctx: typer.Context,
    inputs: Annotated[list[str], typer.Argument(metavar="INPUT", help="Images, folders, globs, videos, a camera index (0) or a stream URL.")],
    camera: CameraOpt = None,
    markers: MarkersOpt = None,
    vehicle: VehicleOpt = None,
    dictionary: DictOpt = None,
    size_m: SizeOpt = None,
    size_mm: SizeMmOpt = None,
    json_out: Annotated[bool, typer.Option("--json", help="JSON Lines on stdout, one object per frame.")] = False,
    annotate: Annotated[Optional[Path], typer.Option("--annotate", help="Write annotated images: a file for one image, else a folder.")] = None,
    max_frames: Annotated[Optional[int], typer.Option("--max-frames", help="Read at most this many frames per video/camera/stream.", min=1)] = None,
    track: Annotated[bool, typer.Option("--track/--no-track", help="In videos, search near the last detections first.")] = True,
    subpix: Annotated[bool, typer.Option("--subpix/--no-subpix", help="Sub-pixel corner refinement.")] = True,
    pose_prior: Annotated[str, typer.Option("--pose-prior", help="auto: lowest_error here (no attitude is known); flat: markers lie on the ground, the vehicle level (pick the IPPE solution facing up); lowest_error: the better-fitting solution.")] = "auto",
    detector: DetectorOpt = None,
    preset: PresetOpt = None,
    no_camera: Annotated[bool, typer.Option("--no-camera", help="Use no calibration, even one found as ./camera.yaml or in markercli.yaml: ids and corners only.")] = False,
    force: ForceOpt = False,
) -> None:
    """Detect markers; with a calibration, also their pose in the camera and vehicle frames."""
    from markercli.detect import MarkerDetector

    size_m = length_m(ctx, size_mm, size_m, "size_mm", "size_m", "the marker size", MIN_MARKER_M)
    check_detector_opts(detector, preset)
    cam, mk, veh = detect_setup(ctx, camera, markers, vehicle, dictionary, size_m, require_camera=False,
                                detector=detector, preset=preset, no_camera=no_camera)
    note_sim_camera(ctx, camera, cam)
    source, single, guard = _open_inputs(ctx, inputs, max_frames, annotate, force, (camera, markers, vehicle))
    det = MarkerDetector(mk, cam, veh, refine_subpix=subpix, tracking=track, pose_prior=pose_prior)
    hints = _NothingFound(err)
    if cam is None:
        err.print("note: no camera calibration (--camera): ids and corners only; pose needs a calibration",
                  markup=False)
    n_frames = n_dets = 0
    last_source = None
    annotated: dict = {}  # output path -> input it was written for
    for frame in source:
        if frame.source != last_source:
            det.reset_tracking()
            last_source = frame.source
        _check_frame_size(cam, frame, camera_given=camera is not None)
        dets = det.detect(frame.image)
        n_frames += 1
        n_dets += len(dets)
        if annotate is not None:
            _annotate(guard, annotate, frame, dets, cam, single, annotated)
        if not dets:
            hints.explain(frame, det)
        _print_frame(frame, dets, cam, json_out)
    _print_skipped(source.bad)
    if n_frames == 0:
        raise InputError("no readable images or video frames in the input")
    if not json_out:
        err.print(f"{_n(n_frames, 'frame')}, {_n(n_dets, 'detection')}", markup=False)


def _open_inputs(ctx, inputs, max_frames, annotate, force, config_flags):
    """(the opened inputs (markercli.sources), whether one file is annotated as one file, the output guard):
    every still image's annotated file checked before anything is written."""
    from markercli.annotate import IMAGE_OUT_SUFFIXES, annotation_path
    from markercli.sources import open_inputs

    source = open_inputs(inputs, max_frames=max_frames)
    # an existing folder is a folder, whatever its name (--annotate a.png onto a folder a.png)
    single = len(source.items) == 1 and not (annotate is not None and annotate.is_dir())
    if (annotate is not None and annotate.suffix.lower() in IMAGE_OUT_SUFFIXES and not annotate.is_dir()
            and not (single and source.items[0].kind == "image")):
        raise InputError(f"--annotate {annotate} names one image file, but the input has several images or a "
                         "video: give a folder for the annotated frames")
    guard = run_outputs("detect", force, inputs, [it.target for it in source.items], config_inputs(ctx, *config_flags))
    ctx.call_on_close(guard.flush)  # the record of annotated files, also after an error or Ctrl-C
    if annotate is not None:
        _check_annotations(guard, annotate, source, single, annotation_path)
    return source, single, guard


def _check_frame_size(cam, frame, camera_given: bool) -> None:
    """The frame has the calibration's image size (a calibration found, not given, may be set aside)."""
    if cam is None:
        return
    try:
        cam.check_image_size(frame.width, frame.height, what=f"{frame.source}")
    except InputError as exc:
        if camera_given:
            raise
        raise InputError(f"{exc.lines[0]}; or --no-camera for ids and corners only "
                         "(the calibration was found, not given)") from None


def _annotate(guard, annotate: Path, frame, dets, cam, single: bool, annotated: dict) -> None:
    """Write the frame with its detections drawn (a temporary file, then renamed)."""
    from markercli.annotate import annotation_path, draw_detections, write_image

    target = annotation_path(annotate, frame.source, frame.index, single, frame.t_s is not None, annotated)
    with guard.writing(target, "--annotate") as tmp:
        write_image(tmp, draw_detections(frame.image, dets, cam), shown_as=target)


def _print_frame(frame, dets, cam, json_out: bool) -> None:
    """One frame's detections on stdout: a JSON line, a table (with a calibration) or ids and corners."""
    if json_out:
        import json

        out.print(json.dumps({"source": frame.source, "frame": frame.index, "t_s": frame.t_s,
                              "width": frame.width, "height": frame.height,
                              "detections": [d.to_json() for d in dets]}), markup=False)
        return
    where = frame.source + (f" #{frame.index}" if frame.t_s is not None else "")
    if not dets:
        out.print(f"{where}: no markers", markup=False)
        return
    if cam is None:
        out.print(f"{where}: {_n(len(dets), 'marker')}", markup=False)
        for d in dets:
            corners = " ".join(f"({u:.1f},{v:.1f})" for u, v in d.corners_px)
            out.print(f"  id {d.id}: {corners}", markup=False)
        return
    from rich.table import Table

    table = Table(title=f"{where}: {_n(len(dets), 'marker')}", title_justify="left")
    for col in ("id", "dist m", "offset F R D m", "bearing", "yaw align", "err px", "ambig"):
        table.add_column(col, justify="right")
    for d in dets:
        table.add_row(*_det_row(d))
    out.print(table)
    _pose_notes(dets)


def _print_skipped(bad) -> None:
    if bad:
        err.print(f"skipped {_n(len(bad), 'unreadable file')}:", markup=False)
        for path, reason in bad:
            err.print(f"  {path}: {reason}", markup=False)
