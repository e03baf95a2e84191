"""Camera calibration from chessboard or ChArUco views (``markercli calibrate``).

The pipeline, each step a function you can call on its own:

1. :func:`expand_inputs`: image files, folders, globs and video files -> paths.
2. :func:`read_frames`: decode images and sample video frames (every N-th,
   then a sharpness and a near-duplicate filter), yielding grayscale frames
   or :class:`Rejection` records (unreadable, too blurred, near-duplicate).
3. :class:`Detector`: find the target's corners with sub-pixel accuracy,
   returning a :class:`View` (object points in the board frame, metres, and
   image points in pixels) or a reason string.
4. :func:`solve`: ``cv2.calibrateCameraExtended``; views whose reprojection
   RMS is far above the median are dropped and the solve repeated.
5. :func:`calibrate`: all of the above, with the bad-input checks (too few
   usable views, mixed image sizes, pattern never found).

Conventions: pixel coordinates are OpenCV's (origin at the centre of the
top-left pixel, x right, y down); board frame = OpenCV's object frame of the
pattern (origin at the first inner corner, x along the columns, y along the
rows, z into the board); lengths in metres. Distortion vectors are OpenCV's
(k1 k2 p1 p2 k3 [k4 k5 k6]).
"""

from __future__ import annotations

import datetime as _dt
import math
import re
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from markercli import sources
from markercli.config import (CalibrationInfo, Camera, CharucoTarget, ChessboardTarget, RejectedView, Target,
                              charuco_board)
from markercli.errors import InputError, MarkercliError
from markercli.sources import IMAGE_SUFFIXES, VIDEO_SUFFIXES, Frame, UnreadableImage, open_capture
from markercli.sources import read_image as _read_image

__all__ = ["IMAGE_SUFFIXES", "VIDEO_SUFFIXES", "Frame"]  # the shared input pipeline's names, re-exported

MODELS = {"plumb_bob": 0, "rational": cv2.CALIB_RATIONAL_MODEL}
ROS_MODEL_NAMES = {"plumb_bob": "plumb_bob", "rational": "rational_polynomial"}
MIN_VIEWS = 5


# ---------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Rejection:
    """An input (image, video frame or view) that was not used, and why."""

    source: str
    reason: str
    detail: str = ""  # the whole reason where ``reason`` is the short form of a listing


@dataclass
class View:
    """One usable view of the target.

    object_points: (N, 3) float32, board frame, metres.
    image_points: (N, 2) float32, pixels.
    source: label of the image ("left01.jpg", "pan.mp4#frame120").
    path, frame: where to read the image again (frame index for videos).
    """

    source: str
    object_points: np.ndarray
    image_points: np.ndarray
    path: Path | None = None
    frame: int | None = None
    edge_px: float | None = None  # chessboards: mean edge (10-90 %) width, pixels; lower = sharper


# ---------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------


def parse_size(text: str, what: str = "size", form: str = "COLSxROWS such as 9x6") -> tuple[int, int]:
    """'9x6' -> (9, 6). InputError naming `what` (and the expected `form`) for anything else."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX×*,]\s*(\d+)\s*", text or "")
    if not m:
        raise InputError(f"{what}: expected {form}, got {text!r}")
    a, b = int(m.group(1)), int(m.group(2))
    if a <= 0 or b <= 0:
        raise InputError(f"{what}: both numbers must be positive, got {text!r}")
    return a, b


def is_video(path: Path) -> bool:
    return path.suffix.lower() in VIDEO_SUFFIXES


def expand_inputs(inputs: Iterable[str | Path], exclude: Iterable[str | Path] = ()) -> list[Path]:
    """Image/video paths from files, folders (their files, not recursive) and globs:
    :func:`markercli.sources.expand_inputs`, the rules detect uses, with repeats dropped.

    Order: as given; a folder's or glob's files sorted by name. A path that does not
    exist and matches nothing is an InputError (one line per name). Files in folders
    are all returned (except hidden ones): :func:`read_frames` lists non-images as
    skipped rather than silently ignoring them. `exclude`: files and folders never to
    read (this run's own outputs, on a re-run in the same folder).
    """
    found = sources.expand_inputs(list(inputs), list(exclude), unique=True)
    if not found:
        raise InputError("no input images or videos given")
    return [Path(item.target) for item in found]


def sharpness(gray: np.ndarray) -> float:
    """Variance of the Laplacian of a grayscale image (higher = sharper).

    Computed on a copy at most 640 px wide, so the number does not depend on
    the camera's resolution much.
    """
    g = gray
    if g.shape[1] > 640:
        s = 640.0 / g.shape[1]
        g = cv2.resize(g, (640, max(1, round(g.shape[0] * s))), interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(g, cv2.CV_64F).var())


def _thumbnail(gray: np.ndarray) -> np.ndarray:
    return cv2.resize(gray, (80, 60), interpolation=cv2.INTER_AREA).astype(np.float32)


def read_image(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray | None:
    """Decode an image file; None if it is not a readable image (no OpenCV warnings).
    :func:`markercli.sources.read_image` says why."""
    try:
        return _read_image(path, flags)
    except UnreadableImage:
        return None


def read_video_frame(path: Path, frame: int) -> np.ndarray | None:
    """Frame `frame` (0-based) of a video as BGR, or None."""
    cap = open_capture(str(path))
    try:
        if not cap.isOpened():
            return None
        cap.set(cv2.CAP_PROP_POS_FRAMES, frame)
        ok, img = cap.read()
        return img if ok else None
    finally:
        cap.release()


def count_work(paths: list[Path], every: int) -> int:
    """How many frames :func:`read_frames` will look at (for a progress bar)."""
    n = 0
    for p in paths:
        if is_video(p):
            cap = open_capture(str(p))
            total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
            cap.release()
            n += max(1, math.ceil(total / max(1, every)))
        else:
            n += 1
    return n


def _blur_reason(s: float, min_sharpness: float, blur_ratio: float, recent: deque[float]) -> str | None:
    """Why a sampled video frame of sharpness `s` is too blurred, or None (`recent`: the last sharpness values)."""
    med = float(np.median(recent))
    if min_sharpness > 0 and s < min_sharpness:
        return f"too blurred (sharpness {s:.0f} < --min-sharpness {min_sharpness:g})"
    if len(recent) >= 3 and s < blur_ratio * med:
        return f"too blurred (sharpness {s:.0f} < {blur_ratio:g} x recent median {med:.0f})"
    return None


def _still(path: Path, min_sharpness: float, on_frame) -> Frame | Rejection | None:
    """A still image's grey Frame or Rejection; None for a file with no image suffix that is not an
    image (the caller tries it as a video)."""
    name = str(path)
    try:
        img, reason = _read_image(path, cv2.IMREAD_UNCHANGED), ""
    except UnreadableImage as exc:
        img, reason = None, exc.reason
    if img is None and sources.kind_of(path) == "unknown" and "not a readable image" in reason:
        return None
    if on_frame:
        on_frame(name)
    if img is None:
        return Rejection(name, f"skipped: {'unreadable image' if 'not a readable image' in reason else reason}", reason)
    gray = Frame(img, name).gray
    if min_sharpness > 0 and (s := sharpness(gray)) < min_sharpness:
        return Rejection(name, f"too blurred (sharpness {s:.0f} < --min-sharpness {min_sharpness:g})")
    return Frame(gray, name, 0, None, path)


def _video_frames(path: Path, every: int, blur_ratio: float, min_sharpness: float, duplicate_level: float,
                  on_frame, unknown: bool) -> Iterator[Frame | Rejection]:
    """Every `every`-th frame of a video, grey, or a Rejection (blurred, near-duplicate; unreadable video)."""
    name = str(path)
    cap = open_capture(name)
    if not cap.isOpened():
        if on_frame:
            on_frame(name)
        yield Rejection(name, "skipped: not an image or video file" if unknown else "skipped: unreadable video")
        return
    if (too_big := sources.capture_size_problem(cap)) is not None:
        cap.release()
        if on_frame:
            on_frame(name)
        yield Rejection(name, f"skipped: {too_big}")
        return
    recent: deque[float] = deque(maxlen=25)
    last_thumb: np.ndarray | None = None
    index, got_any = -1, False
    try:
        while True:
            index += 1
            if index % every:
                if not cap.grab():
                    break
                continue
            ok, img = cap.read()
            if not ok:
                break
            got_any, label = True, f"{name}#frame{index}"
            if on_frame:
                on_frame(label)
            gray = Frame(img, label).gray
            s = sharpness(gray)
            recent.append(s)
            if (why := _blur_reason(s, min_sharpness, blur_ratio, recent)) is not None:
                yield Rejection(label, why)
                continue
            thumb = _thumbnail(gray)
            if last_thumb is not None and duplicate_level > 0:
                diff = float(np.mean(np.abs(thumb - last_thumb)))
                if diff < duplicate_level:
                    yield Rejection(label, f"near-duplicate of the previous kept frame (mean change {diff:.1f} grey levels)")
                    continue
            last_thumb = thumb
            yield Frame(gray, label, index, None, path, video=True)
    finally:
        cap.release()
    if not got_any:
        yield Rejection(name, "skipped: video has no readable frames")


def read_frames(
    paths: list[Path],
    every: int = 10,
    blur_ratio: float = 0.5,
    min_sharpness: float = 0.0,
    duplicate_level: float = 2.0,
    on_frame: Callable[[str], None] | None = None,
) -> Iterator[Frame | Rejection]:
    """Decode inputs into grayscale frames (:class:`markercli.sources.Frame`, image (H, W)
    uint8), or rejections with a reason.

    Still images are all returned (rejected only when unreadable, or below the
    absolute `min_sharpness` if that is > 0); a file without an image or video
    suffix is tried as an image, then as a video. Video frames are sampled every
    `every` frames, then dropped when
    - too blurred: sharpness below `blur_ratio` x the median of the last 25
      sampled frames (motion blur comes and goes during a pan), or below
      `min_sharpness`;
    - near-duplicate: the mean absolute difference of 80x60 thumbnails to the
      last kept frame is below `duplicate_level` grey levels (a camera that
      stopped moving).
    `on_frame(label)` is called once per examined frame (progress).
    """
    if every < 1:
        raise InputError(f"--every must be >= 1, got {every}")
    for path in paths:
        if not is_video(path):
            still = _still(path, min_sharpness, on_frame)
            if still is not None:
                yield still
                continue
        yield from _video_frames(path, every, blur_ratio, min_sharpness, duplicate_level, on_frame,
                                 unknown=not is_video(path))


# ---------------------------------------------------------------------------
# Detection
# ---------------------------------------------------------------------------


def describe_target(target: Target) -> str:
    if isinstance(target, ChessboardTarget):
        return f"chessboard {target.cols}x{target.rows} inner corners, square {target.square_size_m * 1000:g} mm"
    return (f"ChArUco {target.squares_x}x{target.squares_y} squares, square {target.square_size_m * 1000:g} mm, "
            f"marker {target.marker_size_m * 1000:g} mm, {target.dictionary}"
            f"{', legacy pattern' if target.legacy_pattern else ''}")


def chessboard_object_points(cols: int, rows: int, square_m: float) -> np.ndarray:
    """(cols*rows, 3) float32 inner-corner positions in OpenCV's order (row by row)."""
    grid = np.zeros((rows * cols, 3), np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return grid


def _subpix_half_window(corners: np.ndarray, cols: int, rows: int) -> int:
    """cornerSubPix half window: 11 px (OpenCV's sample), smaller when squares look small.

    A window larger than about half a square pulls corners toward neighbouring edges.
    """
    g = corners.reshape(rows, cols, 2)
    d = min(np.linalg.norm(np.diff(g, axis=1), axis=2).min() if cols > 1 else np.inf,
            np.linalg.norm(np.diff(g, axis=0), axis=2).min() if rows > 1 else np.inf)
    return int(np.clip(math.floor(0.45 * d), 2, 11))


class Detector:
    """Find a target in grayscale images.

    Chessboard: ``cv2.findChessboardCorners`` then ``cv2.cornerSubPix`` (or
    ``findChessboardCornersSB`` with `sb=True`, sub-pixel by itself).
    ChArUco: ``cv2.aruco.CharucoDetector.detectBoard``; partial views are fine,
    with at least `min_charuco_corners` corners that are not all on one line.
    """

    def __init__(self, target: Target, sb: bool = False, min_charuco_corners: int = 6):
        self.target = target
        self.sb = sb
        self.min_charuco_corners = min_charuco_corners
        if isinstance(target, ChessboardTarget):
            self.pattern = (target.cols, target.rows)
            self.object_points = chessboard_object_points(target.cols, target.rows, target.square_size_m)
        else:
            self.board = charuco_board(target, target.dictionary)
            self.charuco = cv2.aruco.CharucoDetector(self.board)
        self.markers_seen = 0  # ChArUco: views with markers but too few corners (for the hint)
        # ChArUco: the pre-OpenCV-4.6 layout, as the target says or found by trying it
        self.legacy = isinstance(target, CharucoTarget) and target.legacy_pattern

    def detect(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray] | str:
        """(object_points (N,3) float32, image_points (N,2) float32), or why not."""
        if isinstance(self.target, ChessboardTarget):
            return self._chessboard(gray)
        return self._charuco(gray)

    def edge_width(self, gray: np.ndarray, image_points: np.ndarray) -> float | None:
        """Chessboards: mean width in pixels of the board's black-white edges
        (``cv2.estimateChessboardSharpness``; about 2-3 px when sharp). None for ChArUco."""
        if not isinstance(self.target, ChessboardTarget):
            return None
        try:
            val, _ = cv2.estimateChessboardSharpness(gray, self.pattern, image_points.reshape(-1, 1, 2))
        except cv2.error:
            return None
        return float(val[0]) if val[0] > 0 else None

    def _chessboard(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray] | str:
        cols, rows = self.pattern
        # big frames: find the board on a reduced copy, refine at full resolution
        scale = min(1.0, 1600.0 / max(gray.shape))
        small = gray if scale == 1.0 else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        if self.sb:
            ok, corners = cv2.findChessboardCornersSB(small, self.pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
            if not ok:
                return "pattern not found"
            corners = (corners.reshape(-1, 2) + 0.5) / scale - 0.5  # pixel centres are at integers
            if scale != 1.0:
                corners = self._refine(gray, corners, cols, rows)
            return self.object_points, corners.astype(np.float32)
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
        ok, corners = cv2.findChessboardCorners(small, self.pattern, flags=flags)
        if not ok:
            return "pattern not found"
        corners = (corners.reshape(-1, 2) + 0.5) / scale - 0.5
        return self.object_points, self._refine(gray, corners, cols, rows)

    @staticmethod
    def _refine(gray: np.ndarray, corners: np.ndarray, cols: int, rows: int) -> np.ndarray:
        w = _subpix_half_window(corners, cols, rows)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.001)
        c = cv2.cornerSubPix(gray, corners.reshape(-1, 1, 2).astype(np.float32), (w, w), (-1, -1), crit)
        return c.reshape(-1, 2).astype(np.float32)

    def _charuco(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray] | str:
        cc, ci, _mc, mi = self.charuco.detectBoard(gray)
        n_markers = 0 if mi is None else len(mi)
        n = 0 if ci is None else len(ci)
        if n_markers == 0:
            return "pattern not found (no markers of the dictionary)"
        if n == 0 and n_markers >= 4 and not self.legacy and self.target.squares_y % 2 == 0:
            # Boards with an even number of rows made by OpenCV < 4.6 (or calib.io) put the
            # markers in the other squares: OpenCV then finds markers but no corners, silently.
            legacy = charuco_board(self.target.model_copy(update={"legacy_pattern": True}), self.target.dictionary)
            legacy_detector = cv2.aruco.CharucoDetector(legacy)
            cc2, ci2, _mc2, _mi2 = legacy_detector.detectBoard(gray)
            if ci2 is not None and len(ci2) > 0:
                self.board, self.charuco, self.legacy = legacy, legacy_detector, True
                cc, ci, n = cc2, ci2, len(ci2)
        if n < self.min_charuco_corners:
            self.markers_seen += 1
            return f"too few ChArUco corners ({n} < {self.min_charuco_corners}; {n_markers} marker{'' if n_markers == 1 else 's'} seen)"
        obj, img = self.board.matchImagePoints(cc, ci)
        obj = obj.reshape(-1, 3).astype(np.float32)
        img = img.reshape(-1, 2).astype(np.float32)
        xy = obj[:, :2] - obj[:, :2].mean(0)
        sv = np.linalg.svd(xy, compute_uv=False)
        if sv[-1] < 1e-3 * self.target.square_size_m * math.sqrt(len(obj)):
            return f"ChArUco corners all on one line ({n} corners): not usable"
        return obj, img


# ---------------------------------------------------------------------------
# Solve
# ---------------------------------------------------------------------------


@dataclass
class Solution:
    """The result of :func:`solve`.

    camera: the calibrated Camera (K (3,3), dist (5,) or (8,), image size).
    rms_px: overall reprojection RMS of the used views, pixels.
    views: the used views; per_view_rms_px: (len(views),) RMS of each.
    outliers: (view, its RMS) dropped as outliers, in the order they were dropped.
    std_intrinsics: (fx, fy, cx, cy) standard deviations, pixels.
    std_distortion: standard deviations of `camera.dist`, same order.
    rvecs, tvecs: board pose per used view (board -> camera; tvec in metres).
    rounds: how many solves were run.
    """

    camera: Camera
    rms_px: float
    views: list[View]
    per_view_rms_px: np.ndarray
    outliers: list[tuple[View, float, str]]
    std_intrinsics: np.ndarray
    std_distortion: np.ndarray
    rvecs: list[np.ndarray]
    tvecs: list[np.ndarray]
    model: str = "plumb_bob"
    rounds: int = 1


def _calibrate_once(views: list[View], size: tuple[int, int], flags: int):
    obj = [v.object_points.reshape(-1, 1, 3).astype(np.float32) for v in views]
    img = [v.image_points.reshape(-1, 1, 2).astype(np.float32) for v in views]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    try:
        return cv2.calibrateCameraExtended(obj, img, size, None, None, flags=flags, criteria=crit)
    except cv2.error as exc:
        msg = (exc.err or str(exc)).strip().splitlines()[-1]
        raise MarkercliError(f"OpenCV could not calibrate from these {len(views)} view{'' if len(views) == 1 else 's'}: {msg}") from None


def view_rms(view: View, K: np.ndarray, dist: np.ndarray) -> float | None:
    """Reprojection RMS (px) of one view under intrinsics (K, dist), its pose fitted by solvePnP."""
    obj = view.object_points.reshape(-1, 1, 3).astype(np.float64)
    img = view.image_points.reshape(-1, 1, 2).astype(np.float64)
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    except cv2.error:
        return None
    if not ok:
        return None
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    return float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=2))))


def solve(
    views: list[View],
    image_size: tuple[int, int],
    model: str = "plumb_bob",
    outlier_ratio: float = 3.0,
    outlier_floor_px: float = 0.3,
    min_views: int = MIN_VIEWS,
    max_rounds: int = 10,
) -> Solution:
    """Calibrate from `views` of an image of `image_size` = (width, height).

    Outlier rejection: after each solve, views whose RMS is above
    ``max(outlier_ratio x median, outlier_floor_px)`` are dropped (the worst
    first, never going below `min_views`) and the solve is repeated, until no
    view is above. The floor keeps near-perfect synthetic sets (median
    0.05 px) from losing good views to noise.
    """
    if model not in MODELS:
        raise InputError(f"--model: expected one of {', '.join(MODELS)}, got {model!r}")
    if len(views) < min_views:
        raise InputError(f"only {len(views)} usable view{'' if len(views) == 1 else 's'}, need at least {min_views}")
    flags = MODELS[model]
    current = list(views)
    outliers: list[tuple[View, float, str]] = []
    rounds = 0
    while True:
        rounds += 1
        rms, K, dist, rvecs, tvecs, std_in, _std_ex, per_view = _calibrate_once(current, image_size, flags)
        per_view = np.asarray(per_view, dtype=float).ravel()
        med = float(np.median(per_view))
        limit = max(outlier_ratio * med, outlier_floor_px)
        bad = [i for i in np.argsort(-per_view) if per_view[i] > limit]
        room = len(current) - min_views
        if not bad or room <= 0 or rounds >= max_rounds or outlier_ratio <= 0:
            break
        # drop the worst views (at most half of the set per round: a very bad view
        # can inflate the others' errors; the re-solve sorts that out)
        drop = bad[: max(1, min(room, len(bad), len(current) // 2))]
        for i in drop:
            outliers.append((current[i], float(per_view[i]), ""))
        keep = set(range(len(current))) - set(int(i) for i in drop)
        current = [v for i, v in enumerate(current) if i in keep]
    dist = np.asarray(dist, dtype=float).ravel()
    n_dist = 8 if model == "rational" else 5
    dist = dist[:n_dist]
    std_in = np.asarray(std_in, dtype=float).ravel()
    # state each outlier's error under the FINAL calibration (its pose re-fitted),
    # against the final median: the numbers a user can compare with the report
    med = float(np.median(per_view))
    final_outliers = []
    for v, e_round, _ in outliers:
        e = view_rms(v, K, dist)
        e = e_round if e is None else e
        final_outliers.append((v, e, f"outlier: reprojection RMS {e:.2f} px, over {outlier_ratio:g} x the "
                                     f"median {med:.2f} px of the used views"))
    outliers = final_outliers
    camera = Camera(K=np.asarray(K, dtype=float), dist=dist, width=int(image_size[0]), height=int(image_size[1]),
                    distortion_model=ROS_MODEL_NAMES[model])
    return Solution(camera=camera, rms_px=float(rms), views=current, per_view_rms_px=per_view,
                    outliers=outliers, std_intrinsics=std_in[:4], std_distortion=std_in[4:4 + n_dist],
                    rvecs=[np.asarray(r).ravel() for r in rvecs], tvecs=[np.asarray(t).ravel() for t in tvecs],
                    model=model, rounds=rounds)


# ---------------------------------------------------------------------------
# Coverage and distortion field (numbers for the report and the warnings)
# ---------------------------------------------------------------------------


@dataclass
class Coverage:
    """How well the used corners cover the image.

    area_fraction: fraction of the image inside the union of the views' convex hulls.
    cells: (rows, cols) corner counts on a grid over the image.
    cell_fraction: fraction of grid cells with at least one corner.
    edge_gap: distance from each image edge to the nearest corner, as a
      fraction of the image width (left/right) or height (top/bottom).
    warnings: human-readable notes when coverage is poor.
    """

    area_fraction: float
    cells: np.ndarray
    cell_fraction: float
    edge_gap: dict[str, float]
    warnings: list[str] = field(default_factory=list)


def coverage(image_points: list[np.ndarray], image_size: tuple[int, int], grid: tuple[int, int] = (8, 6),
             min_area: float = 0.5, max_edge_gap: float = 0.12) -> Coverage:
    """Coverage of (N_i, 2) pixel corner sets over an image of (width, height)."""
    w, h = image_size
    s = min(1.0, 400.0 / max(w, h))
    mask = np.zeros((max(1, round(h * s)), max(1, round(w * s))), np.uint8)
    for pts in image_points:
        if len(pts) >= 3:
            hull = cv2.convexHull((np.asarray(pts, np.float32) * s).reshape(-1, 1, 2)).astype(np.int32)
            cv2.fillConvexPoly(mask, hull, 1)
    area = float(mask.mean())
    gx, gy = grid
    cells = np.zeros((gy, gx), int)
    allp = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in image_points]) if image_points else np.zeros((0, 2))
    if len(allp):
        ix = np.clip((allp[:, 0] / w * gx).astype(int), 0, gx - 1)
        iy = np.clip((allp[:, 1] / h * gy).astype(int), 0, gy - 1)
        np.add.at(cells, (iy, ix), 1)
        gaps = {"left": allp[:, 0].min() / w, "right": (w - 1 - allp[:, 0].max()) / w,
                "top": allp[:, 1].min() / h, "bottom": (h - 1 - allp[:, 1].max()) / h}
    else:
        gaps = {k: 1.0 for k in ("left", "right", "top", "bottom")}
    gaps = {k: float(max(0.0, v)) for k, v in gaps.items()}
    warnings = []
    if area < min_area:
        warnings.append(f"the board covered only {area:.0%} of the image area: distortion near the edges is "
                        "extrapolated; add views with the board near the edges and corners")
    far = [k for k, v in gaps.items() if v > max_edge_gap]
    if far:
        warnings.append("corners never came near the " + ", ".join(f"{k} ({gaps[k]:.0%} away)" for k in far)
                        + " edge" + ("s" if len(far) > 1 else "") + " of the image")
    cell_fraction = float((cells > 0).mean())
    return Coverage(area, cells, cell_fraction, gaps, warnings)


#: largest std dev of fx or fy, as a fraction of them, that passes without a warning
MAX_FOCAL_STD_FRACTION = 0.01


def precision_warnings(solution: Solution) -> list[str]:
    """A warning when the focal lengths are poorly pinned (std dev over 1 % of fx or fy): too few
    views, or views too alike (all face-on, all at one distance)."""
    fx, fy = solution.camera.fx, solution.camera.fy
    worst = max(solution.std_intrinsics[0] / fx, solution.std_intrinsics[1] / fy)
    if not worst > MAX_FOCAL_STD_FRACTION:
        return []
    return [f"fx/fy are uncertain: std dev {worst:.1%} of the focal length (should be under "
            f"{MAX_FOCAL_STD_FRACTION:.0%}) from {len(solution.views)} view{'s' if len(solution.views) != 1 else ''}; "
            "add views with the board tilted 30-45 degrees toward each side and at several distances"]


def distortion_field(camera: Camera, step_px: int = 40) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Lens distortion on a pixel grid: where an ideal pinhole pixel is moved to.

    Returns (u, v, du, dv), each (M, N): (u, v) the distorted pixel grid and
    (du, dv) = distorted - undistorted position, pixels.
    """
    us = np.arange(step_px / 2, camera.width, step_px)
    vs = np.arange(step_px / 2, camera.height, step_px)
    u, v = np.meshgrid(us, vs)
    pts = np.stack([u.ravel(), v.ravel()], 1).reshape(-1, 1, 2).astype(np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)
    und = cv2.undistortPoints(pts, camera.K, camera.dist, P=camera.K, criteria=crit).reshape(-1, 2)
    du = (pts.reshape(-1, 2)[:, 0] - und[:, 0]).reshape(u.shape)
    dv = (pts.reshape(-1, 2)[:, 1] - und[:, 1]).reshape(u.shape)
    return u, v, du, dv


# ---------------------------------------------------------------------------
# The whole run
# ---------------------------------------------------------------------------


@dataclass
class CalibrateOptions:
    """Options of :func:`calibrate` (the CLI flags)."""

    model: str = "plumb_bob"
    every: int = 10
    blur_ratio: float = 0.5
    min_sharpness: float = 0.0
    duplicate_level: float = 2.0
    sb: bool = False
    outlier_ratio: float = 3.0
    min_views: int = MIN_VIEWS
    edge_blur_ratio: float = 2.0


@dataclass
class CalibrationRun:
    """Everything :func:`calibrate` learnt: the solution and every input's fate."""

    solution: Solution
    target: Target
    image_size: tuple[int, int]
    rejected: list[Rejection]
    inputs_seen: int
    coverage: Coverage
    legacy_charuco: bool = False

    @property
    def camera(self) -> Camera:
        return self.solution.camera

    def info(self) -> CalibrationInfo:
        """The CalibrationInfo record saved in camera.yaml."""
        sol = self.solution
        return CalibrationInfo(
            rms_px=round(sol.rms_px, 5),
            date=_dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
            # a layout found by trying it is recorded as if the target had said it
            target={**self.target.model_dump(), **({"legacy_pattern": True} if self.legacy_charuco else {})},
            model=ROS_MODEL_NAMES[sol.model],
            views_used=[v.source for v in sol.views],
            views_rejected=[RejectedView(source=r.source, reason=r.reason) for r in self.rejected],
            per_view_rms_px=[round(float(e), 5) for e in sol.per_view_rms_px],
            std_fx_fy_cx_cy_px=[float(f"{x:.6g}") for x in sol.std_intrinsics],
            std_distortion=[float(f"{x:.6g}") for x in sol.std_distortion],
        )

    @property
    def warnings(self) -> list[str]:
        """Coverage warnings, then precision warnings (see :func:`precision_warnings`)."""
        return [*self.coverage.warnings, *precision_warnings(self.solution)]

    def calibrated_camera(self, name: str = "camera") -> Camera:
        c = self.solution.camera
        return Camera(K=c.K, dist=c.dist, width=c.width, height=c.height, name=name,
                      distortion_model=c.distortion_model, calibration=self.info())


def reject_blurred_views(views: list[View], ratio: float = 2.0, min_count: int = 5) -> tuple[list[View], list[Rejection]]:
    """Drop chessboard views whose edges are more than `ratio` x the median edge width.

    Blur smears the corners the detector found (they are still found, but
    less precisely). Relative to the set, so it does not depend on the
    camera's resolution; needs `min_count` measured views; `ratio` 0 = off.
    """
    widths = [v.edge_px for v in views if v.edge_px is not None]
    if ratio <= 0 or len(widths) < min_count:
        return views, []
    med = float(np.median(widths))
    keep, out = [], []
    for v in views:
        if v.edge_px is not None and v.edge_px > ratio * med:
            out.append(Rejection(v.source, f"too blurred (edge width {v.edge_px:.1f} px > {ratio:g} x median "
                                           f"{med:.1f} px)"))
        else:
            keep.append(v)
    return keep, out


def _reason_summary(rejected: list[Rejection]) -> str:
    counts: dict[str, int] = {}
    for r in rejected:
        key = r.reason.split(" (")[0].split(":")[0] if not r.reason.startswith("skipped") else r.reason
        counts[key] = counts.get(key, 0) + 1
    return ", ".join(f"{n} {k}" for k, n in sorted(counts.items(), key=lambda kv: -kv[1]))


def _chessboard_hint(target: ChessboardTarget, frames: list[Frame]) -> str:
    """When a chessboard is never found, try the usual miscounts on a few frames."""
    c, r = target.cols, target.rows
    candidates = [(c - 1, r - 1), (r, c), (c + 1, r + 1), (r - 1, c - 1)]
    for cols, rows in candidates:
        if cols < 2 or rows < 2:
            continue
        for f in frames[:3]:
            ok, _ = cv2.findChessboardCorners(f.gray, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                              | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK)
            if ok:
                return f"; a {cols}x{rows} chessboard IS visible in {f.source}: did you mean --chessboard {cols}x{rows}?"
    return ""


def _in_images(n: int) -> str:
    """'in the image' / 'in any of the 3 images' (no "1 images")."""
    return "in the image" if n == 1 else f"in any of the {n} images"


def never_found_message(target: Target, n_frames: int, detector: Detector, frames_sample: list[Frame]) -> str:
    if isinstance(target, ChessboardTarget):
        return (f"the {target.cols}x{target.rows} chessboard was not found {_in_images(n_frames)}: check "
                f"cols x rows, which count INNER corners (squares minus one: a board of "
                f"{target.cols + 1}x{target.rows + 1} squares has {target.cols}x{target.rows} inner corners)"
                + _chessboard_hint(target, frames_sample))
    if detector.markers_seen:
        return (f"the ChArUco board was not found {_in_images(n_frames)}: markers of {target.dictionary} "
                f"are visible but give too few ChArUco corners; check squares_x x squares_y (SQUARES, not inner "
                f"corners) and the square/marker sizes")
    return (f"the ChArUco board was not found {_in_images(n_frames)}: no markers of {target.dictionary} "
            f"were detected; check --dictionary and that the board is in view")


def calibrate(
    paths: list[Path],
    target: Target,
    options: CalibrateOptions | None = None,
    on_frame: Callable[[str], None] | None = None,
) -> CalibrationRun:
    """Read, detect, solve. Raises InputError for the bad-input cases:

    - no readable image at all; mixed image sizes (names the odd files);
    - the pattern never found (suggests checking cols x rows);
    - fewer than `options.min_views` usable views (says why the others failed).
    """
    opt = options or CalibrateOptions()
    if opt.model not in MODELS:
        raise InputError(f"--model: expected one of {', '.join(MODELS)}, got {opt.model!r}")
    detector = Detector(target, sb=opt.sb)
    rejected: list[Rejection] = []
    views: list[View] = []
    sizes: dict[tuple[int, int], list[str]] = {}
    n_frames = 0
    sample: list[Frame] = []
    for item in read_frames(paths, opt.every, opt.blur_ratio, opt.min_sharpness, opt.duplicate_level, on_frame):
        if isinstance(item, Rejection):
            rejected.append(item)
            continue
        n_frames += 1
        h, w = item.gray.shape[:2]
        sizes.setdefault((w, h), []).append(item.source)
        if len(sample) < 3:
            sample.append(item)
        found = detector.detect(item.gray)
        if isinstance(found, str):
            rejected.append(Rejection(item.source, found))
            continue
        obj, img = found
        views.append(View(item.source, obj, img, item.path, item.frame, detector.edge_width(item.gray, img)))
    if n_frames == 0 and len(rejected) == 1 and rejected[0].reason.startswith("skipped"):
        only = rejected[0]
        raise InputError(f"{only.source}: {only.detail or only.reason.removeprefix('skipped: ')}")
    if n_frames == 0:
        unreadable = all(r.reason.startswith("skipped") for r in rejected)
        head = "no readable images in the inputs" if unreadable else \
            ("no usable image in the inputs: the only one was rejected" if len(rejected) == 1 else
             f"no usable images in the inputs: all {len(rejected)} were rejected")
        lines = [head] + [f"  {r.source}: {r.reason}" for r in rejected[:10]]
        raise InputError("\n".join(lines))
    if len(sizes) > 1:
        main_size = max(sizes, key=lambda k: len(sizes[k]))
        odd = [(s, f) for s, files in sizes.items() if s != main_size for f in files]
        shown = ", ".join(f"{f} ({s[0]}x{s[1]})" for s, f in odd[:8]) + (f" and {len(odd) - 8} more" if len(odd) > 8 else "")
        raise InputError(f"images of different sizes: most are {main_size[0]}x{main_size[1]} but {shown}; "
                         "calibrate one camera mode at a time (or resize consistently)")
    image_size = next(iter(sizes))
    if not views:
        raise InputError(never_found_message(target, n_frames, detector, sample))
    views, blurred = reject_blurred_views(views, opt.edge_blur_ratio)
    rejected += blurred
    if len(views) < opt.min_views:
        why = (f"; the other {len(rejected)}: {_reason_summary(rejected)}" if rejected
               else ": add views (" + ("the one image was used" if n_frames == 1 else f"all {n_frames} images were used") + ")")
        lines = [f"only {len(views)} usable view{'' if len(views) == 1 else 's'} of the {describe_target(target)} (need at least {opt.min_views})"
                 + why]
        lines += [f"  {r.source}: {r.reason}" for r in rejected[:20]]
        if len(rejected) > 20:
            lines.append(f"  ... and {len(rejected) - 20} more")
        raise InputError("\n".join(lines))
    sol = solve(views, image_size, opt.model, opt.outlier_ratio, min_views=opt.min_views)
    rejected += [Rejection(v.source, why) for v, _e, why in sol.outliers]
    cov = coverage([v.image_points for v in sol.views], image_size)
    return CalibrationRun(sol, target, image_size, rejected, n_frames, cov, legacy_charuco=detector.legacy)


# ---------------------------------------------------------------------------
# Outputs besides camera.yaml
# ---------------------------------------------------------------------------


def load_view_image(view: View) -> np.ndarray | None:
    """The BGR image of a view again (from its file or video frame)."""
    if view.path is None:
        return None
    if view.frame is not None:
        return read_video_frame(view.path, view.frame)
    img = read_image(view.path, cv2.IMREAD_COLOR)
    return img


def _safe_stem(source: str) -> str:
    name = Path(source.split("#")[0]).stem
    frame = source.split("#")[1] if "#" in source else ""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{name}_{frame}" if frame else name)


def preview_names(views: list[View], folder: str | Path, count: int = 4) -> list[tuple[View, Path]]:
    """The views :func:`write_undistort_previews` shows (up to `count`, spread over the set) and their files."""
    if not views or count <= 0:
        return []
    idx = sorted(set(np.linspace(0, len(views) - 1, min(count, len(views))).round().astype(int)))
    return [(views[i], Path(folder) / f"{_safe_stem(views[i].source)}_undistorted.png") for i in idx]


def write_undistort_previews(views: list[View], camera: Camera, folder: str | Path, count: int = 4,
                             outputs=None) -> list[Path]:
    """Side-by-side original | undistorted PNGs of up to `count` views (spread over the set).

    The undistorted half uses the same K (same scale, straight lines straight);
    files are ``<stem>_undistorted.png`` in `folder`, each written atomically.
    `outputs` (:class:`markercli.outputs.Outputs`): the run's output rule; every
    file is checked against it before the first is written.
    """
    from markercli.outputs import Outputs

    outputs = outputs if outputs is not None else Outputs("calibrate")
    folder = Path(folder)
    outputs.check_folder(folder, "--undistort-preview")
    planned = preview_names(views, folder, count)
    for _, out in planned:
        outputs.check(out, "--undistort-preview")
    written = []
    for v, out in planned:
        img = load_view_image(v)
        if img is None:
            continue
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        und = cv2.undistort(img, camera.K, camera.dist)
        both = np.hstack([img, und])
        for text, x in (("original", 10), ("undistorted", img.shape[1] + 10)):
            cv2.putText(both, text, (x, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (0, 0, 0), 4, cv2.LINE_AA)
            cv2.putText(both, text, (x, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (0, 255, 255), 2, cv2.LINE_AA)
        from markercli.annotate import write_image  # encoded first: a full disk is named as such

        with outputs.writing(out, "--undistort-preview") as tmp:
            write_image(tmp, both, shown_as=out)
        written.append(out)
    return written


# ---------------------------------------------------------------------------
# Resolution change
# ---------------------------------------------------------------------------


def rescale_camera(camera: Camera, width: int, height: int, allow_crop: bool = False,
                   aspect_tolerance: float = 0.005) -> Camera:
    """The calibration of the same lens at another image size (thesis 3.2.1).

    Same aspect ratio: pixels scale by sx = width / W, sy = height / H:
    fx' = sx fx, fy' = sy fy and, because OpenCV pixel coordinates have their
    origin at the CENTRE of the top-left pixel, cx' = sx (cx + 0.5) - 0.5 and
    cy' = sy (cy + 0.5) - 0.5 (a plain cx * sx is off by (sx - 1) / 2 px).
    Distortion coefficients act on normalised coordinates, so they stay.

    A different aspect ratio means the camera crops its sensor in that mode;
    how it crops cannot be known from sizes alone, so it is refused unless
    `allow_crop`: then a centred crop of the calibrated frame is assumed (the
    usual 4:3 sensor -> 16:9 video case), scaled uniformly to fit. Check it:
    recalibrating in the new mode is the safe way.

    The camera's latency_s and ``source:`` are kept; a ``source:`` that asks the device for a
    width and height asks for the new size.
    """
    if width <= 0 or height <= 0:
        raise InputError(f"--size must be positive, got {width}x{height}")
    W, H = camera.width, camera.height
    K = camera.K.astype(float).copy()
    if abs((width / height) / (W / H) - 1.0) <= aspect_tolerance:
        sx, sy = width / W, height / H
        x0 = y0 = 0.0
    elif not allow_crop:
        raise InputError(
            f"{W}x{H} -> {width}x{height} changes the aspect ratio ({W / H:.4f} -> {width / height:.4f}); the camera "
            "then crops its sensor in a way sizes alone do not tell: recalibrate in that mode, or pass --allow-crop "
            "to assume a centred crop")
    else:
        s = max(width / W, height / H)  # the new frame is a centred crop of the scaled old frame
        sx = sy = s
        x0 = (W * s - width) / 2.0
        y0 = (H * s - height) / 2.0
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = sx * (K[0, 2] + 0.5) - 0.5 - x0
    K[1, 2] = sy * (K[1, 2] + 0.5) - 0.5 - y0
    info = camera.calibration
    if info is not None:
        info = info.model_copy(update={"rescaled_from": info.rescaled_from or [W, H]})
    capture = camera.capture
    if capture.width is not None or capture.height is not None:  # the mode asked of the device: the new size
        capture = capture.model_copy(update={"width": int(width), "height": int(height)})
    return Camera(K=K, dist=camera.dist.copy(), width=int(width), height=int(height), name=camera.name,
                  distortion_model=camera.distortion_model, calibration=info, source=camera.source,
                  latency_s=camera.latency_s, capture=capture)
