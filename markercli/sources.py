"""Frame sources for `detect`: image files, folders, globs, video files, and
cameras or streams that OpenCV's VideoCapture opens.

:func:`open_inputs` checks the inputs up front (a missing file named on the
command line, or a glob that matches nothing, is an InputError) and gives a
:class:`FrameSource` that yields :class:`Frame` objects in order. Files found
in a folder or through a glob that cannot be read are skipped and listed in
``FrameSource.bad`` (the run goes on); a file named explicitly that cannot be
read is an InputError.
"""

from __future__ import annotations

import glob as _glob
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from markercli.errors import InputError

IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pbm",
                            ".jp2", ".exr", ".hdr", ".pfm", ".sr", ".ras", ".pnm", ".pxm"})
VIDEO_SUFFIXES = frozenset({".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv", ".flv",
                            ".ogv", ".3gp", ".ts", ".mjpeg", ".mjpg", ".gif"})


@dataclass
class Frame:
    """One image. image: (H, W, 3) BGR or (H, W) grey uint8. source: the file,
    device or URL it came from. index: frame number within that source (0 for
    a still image). t_s: time stamp in seconds within a video (None for stills)."""

    image: np.ndarray
    source: str
    index: int = 0
    t_s: float | None = None

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])


@dataclass
class _Item:
    kind: str  # "image" | "video" | "device" | "stream" | "unknown"
    target: str
    explicit: bool


@dataclass
class FrameSource:
    """Iterable of :class:`Frame`. ``bad`` lists (source, reason) of skipped files."""

    items: list[_Item]
    max_frames: int | None = None
    bad: list[tuple[str, str]] = field(default_factory=list)

    def __iter__(self) -> Iterator[Frame]:
        for item in self.items:
            if item.kind == "image":
                frame = self._image(item)
                if frame is not None:
                    yield frame
            elif item.kind == "unknown":
                frame = self._image(item, quiet=True)
                if frame is not None:
                    yield frame
                else:
                    yield from self._video(item)
            else:
                yield from self._video(item)

    def _fail(self, item: _Item, reason: str) -> None:
        if item.explicit:
            raise InputError(f"{item.target}: {reason}")
        self.bad.append((item.target, reason))

    def _image(self, item: _Item, quiet: bool = False) -> Frame | None:
        path = Path(item.target)
        try:
            data = np.fromfile(str(path), dtype=np.uint8)
        except OSError as exc:
            self._fail(item, f"cannot read ({exc.strerror})")
            return None
        image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if image is None:
            if not quiet:
                self._fail(item, "not a readable image (empty, corrupt or unsupported format)")
            return None
        return Frame(image, item.target, 0, None)

    def _video(self, item: _Item) -> Iterator[Frame]:
        target: int | str = int(item.target) if item.kind == "device" else item.target
        cap = open_capture(target)
        try:
            if not cap.isOpened():
                reason = {"device": "OpenCV cannot open this camera device",
                          "stream": "OpenCV cannot open this stream",
                          "video": "OpenCV cannot open this video (corrupt or unsupported format)",
                          }.get(item.kind, "not an image or video that OpenCV can read")
                self._fail(item, reason)
                return
            fps = cap.get(cv2.CAP_PROP_FPS) or 0.0
            index = 0
            while self.max_frames is None or index < self.max_frames:
                ok, image = cap.read()
                if not ok or image is None:
                    break
                t_ms = cap.get(cv2.CAP_PROP_POS_MSEC)
                t_s = t_ms / 1000.0 if t_ms and t_ms > 0 else (index / fps if fps > 0 else None)
                yield Frame(image, str(item.target), index, t_s)
                index += 1
            if index == 0:
                self._fail(item, "no frames could be read")
        finally:
            cap.release()


def open_capture(target: int | str) -> cv2.VideoCapture:
    """``cv2.VideoCapture(target)`` without OpenCV's and FFmpeg's own log lines
    (multi-line warnings, C++ exception texts): the caller reports a failure in
    one line. Setting OPENCV_LOG_LEVEL or OPENCV_FFMPEG_LOGLEVEL brings them back."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET; read when FFmpeg is first used
    if "OPENCV_LOG_LEVEL" in os.environ:
        return cv2.VideoCapture(target)
    previous = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        return cv2.VideoCapture(target)
    finally:
        cv2.utils.logging.setLogLevel(previous)


def _kind_of(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in IMAGE_SUFFIXES:
        return "image"
    if suffix in VIDEO_SUFFIXES:
        return "video"
    return "unknown"


def _has_magic(s: str) -> bool:
    return any(ch in s for ch in "*?[")


def open_inputs(inputs: list[str], max_frames: int | None = None) -> FrameSource:
    """A FrameSource over `inputs`: paths of images or videos, folders (their
    images and videos, sorted by name; other files are ignored), glob
    patterns, a camera index ("0") or a stream URL ("rtsp://...").
    `max_frames` caps the frames read from each video/camera/stream."""
    if not inputs:
        raise InputError("no input: give image files, folders, globs, videos, a camera index or a stream URL")
    items: list[_Item] = []
    for raw in inputs:
        s = str(raw)
        if s.isdigit() and not Path(s).exists():
            items.append(_Item("device", s, True))
        elif "://" in s:
            items.append(_Item("stream", s, True))
        elif Path(s).is_dir():
            found = [p for p in sorted(Path(s).iterdir())
                     if p.is_file() and not p.name.startswith(".") and _kind_of(p) != "unknown"]
            if not found:
                raise InputError(f"{s}: folder holds no images or videos")
            items.extend(_Item(_kind_of(p), str(p), False) for p in found)
        elif Path(s).is_file():
            items.append(_Item(_kind_of(Path(s)), s, True))
        elif _has_magic(s):
            found = [Path(p) for p in sorted(_glob.glob(s, recursive=True)) if Path(p).is_file()]
            if not found:
                raise InputError(f"{s}: no files match this pattern")
            items.extend(_Item(_kind_of(p) if _kind_of(p) != "unknown" else "image", str(p), False) for p in found)
        elif Path(s).exists():
            raise InputError(f"{s}: not a regular file")
        else:
            raise InputError(f"{s}: no such file or folder")
    return FrameSource(items, max_frames=max_frames)
