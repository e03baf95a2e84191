"""Drawing detections on images: outlines, ids, axes and distance."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from markercli.config import Camera
from markercli.detect import Detection
from markercli.errors import InputError

_GREEN = (0, 220, 0)
_RED = (0, 0, 255)
_YELLOW = (0, 230, 255)


def draw_detections(image: np.ndarray, detections: Sequence[Detection], camera: Camera | None = None) -> np.ndarray:
    """A BGR copy of `image` ((H, W) or (H, W, 3) uint8) with each detection's
    outline (first corner marked red: the printed top-left; for AprilTag
    families the official image's), its id, and with a pose its axes (x red,
    y green, z blue; 3/4 of the marker side long) and distance in metres; "?"
    after the distance marks an ambiguous pose, "~" after the id unrefined corners."""
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    scale = max(0.4, min(out.shape[:2]) / 800.0)
    thick = max(1, int(round(2 * scale)))
    for det in detections:
        pts = np.round(det.corners_px).astype(np.int32)
        cv2.polylines(out, [pts.reshape(-1, 1, 2)], True, _GREEN, thick, cv2.LINE_AA)
        cv2.circle(out, tuple(int(x) for x in pts[0]), thick + 2, _RED, -1, cv2.LINE_AA)
        label = f"{det.board}" if det.board else f"id {det.id}"
        if det.refined is False:
            label += "~"
        if det.distance_m is not None:
            label += f"  {det.distance_m:.2f} m" + ("?" if det.pose_ambiguous else "")
        if camera is not None and det.rvec is not None:
            side = det.size_m if det.size_m else 0.2 * float(det.distance_m)
            cv2.drawFrameAxes(out, camera.K, camera.dist, det.rvec, det.tvec, 0.75 * side, thick + 1)
        org = pts.min(axis=0)
        org = (int(org[0]), max(12, int(org[1]) - 6))
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale * 1.2, (0, 0, 0), thick + 2, cv2.LINE_AA)
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale * 1.2, _YELLOW, thick, cv2.LINE_AA)
    return out


def encode_image(path: str | Path, image: np.ndarray) -> bytes:
    """The bytes of `image` in the format `path`'s suffix names (cv2.imencode); InputError naming
    `path` if OpenCV has no encoder for it."""
    p = Path(path)
    try:
        ok, buf = cv2.imencode(p.suffix.lower() or ".png", image)
    except cv2.error:
        ok = False
    if not ok:
        raise InputError(f"{p}: OpenCV cannot write this image format (use .png or .jpg)")
    return buf.tobytes()


def write_image(path: str | Path, image: np.ndarray, shown_as: str | Path | None = None) -> Path:
    """Write `image` to `path`, the format by the suffix of `shown_as` (default `path`): encoded in
    memory first, so that a full disk is reported as such (``cannot write out/a.png: No space left on
    device``), naming `shown_as` (the user's file, when `path` is the hidden temporary file an atomic
    writer renames into place), not as a format OpenCV cannot write."""
    shown = Path(shown_as if shown_as is not None else path)
    data = encode_image(shown, image)
    try:
        with open(path, "wb") as f:
            f.write(data)
    except OSError as exc:
        raise InputError(f"cannot write {shown}: {exc.strerror or exc}") from None
    return Path(path)


def annotation_path(out: str | Path, source: str, index: int, single: bool, video: bool,
                    taken: dict[Path, str] | None = None) -> Path:
    """Where the annotated image of frame `index` of `source` goes: `out` itself
    when it names an image file and the run has a single still image, else a
    file in the folder `out`: `<stem>.png` for a still, `<stem>_<index>.png`
    (6 digits) for a frame of a video, camera or stream.

    `taken` (path -> source it was given to) keeps two inputs with the same
    stem (photos/a.jpg, flight/a.png) from overwriting each other's output:
    the later one gets `<stem>_2.png`, `<stem>_3.png`, ..."""
    o = Path(out)
    if single and not video and o.suffix.lower() in _IMAGE_OUT:
        return o
    stem = Path(source).stem if Path(source).name else "input"
    if source.isdigit() or "://" in source:
        stem = "camera" + "".join(ch if ch.isalnum() else "_" for ch in source)
    path = o / (f"{stem}_{index:06d}.png" if video else f"{stem}.png")
    if taken is not None:
        n = 2
        while taken.get(path, source) != source:
            path = o / (f"{stem}_{n}_{index:06d}.png" if video else f"{stem}_{n}.png")
            n += 1
        taken[path] = source
    return path


#: suffixes that make `--annotate OUT` one image file (for a single still) rather than a folder
IMAGE_OUT_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
_IMAGE_OUT = IMAGE_OUT_SUFFIXES
