"""Frame sources for `detect`: image files, folders, globs, video files, and
cameras or streams that OpenCV's VideoCapture opens.

:func:`open_inputs` checks the inputs up front (a missing file named on the
command line, or a glob that matches nothing, is an InputError) and gives a
:class:`FrameSource` that yields :class:`Frame` objects in order. Files found
in a folder or through a glob that cannot be read are skipped and listed in
``FrameSource.bad`` (the run goes on); a file named explicitly that cannot be
read is an InputError.

:func:`read_image` is the one image reader of detect, calibrate and geolocate:
it checks the size in the file's header (Pillow reads headers without
decoding) before OpenCV decodes anything, so a "decompression bomb" (a small
file whose header claims 100000 x 100000 pixels) is one clear line, not an
OpenCV assertion or a machine out of memory.
"""

from __future__ import annotations

import errno
import glob as _glob
import os
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from markercli.errors import InputError

#: Most pixels an image may claim: Pillow's own DecompressionBombError threshold (2 x
#: PIL.Image.MAX_IMAGE_PIXELS, 179 MP), well under OpenCV's CV_IO_MAX_IMAGE_PIXELS (2**30)
MAX_IMAGE_PIXELS = 2 * 89_478_485
#: OpenCV's CV_IO_MAX_IMAGE_WIDTH / HEIGHT (imgcodecs/src/loadsave.cpp): a wider header is an assertion
MAX_IMAGE_SIDE = 1 << 20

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


class UnreadableImage(InputError):
    """An image file that cannot be decoded; ``reason`` says why (without the path)."""

    def __init__(self, path: str, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = path, reason


def link_problem(path: str | os.PathLike) -> str | None:
    """Why `path` (a name that exists as a directory entry) has nothing behind it, or None."""
    try:
        os.stat(path)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "symbolic link loop"
        if os.path.islink(path):
            return f"broken symbolic link to {os.readlink(path)} (target missing)"
        return f"cannot read ({exc.strerror})"
    return None


def _pixels_over(text: str) -> str:
    m = re.search(r"\((\d+) pixels\)", text)
    return f"{int(m.group(1)) / 1e6:.0f} MP" if m else "too many pixels"


def header_size(path: str | os.PathLike) -> tuple[int, int] | None:
    """(width, height) from the image file's header without decoding it (PNG, JPEG, TIFF, BMP, WebP and
    the other formats Pillow identifies), or None if Pillow does not know the format.
    UnreadableImage if the header claims more than MAX_IMAGE_PIXELS or a side over MAX_IMAGE_SIDE."""
    from PIL import Image

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        try:
            with Image.open(path) as im:
                w, h = im.size
        except Image.DecompressionBombError as exc:
            raise UnreadableImage(str(path), f"header claims {_pixels_over(str(exc))}, more than the "
                                  f"{MAX_IMAGE_PIXELS / 1e6:.0f} MP that are safe to decode (a decompression "
                                  "bomb or a damaged file)") from None
        except Exception:  # noqa: BLE001 - not a format Pillow knows (or damaged): OpenCV decides
            return None
    if w * h > MAX_IMAGE_PIXELS or max(w, h) > MAX_IMAGE_SIDE:
        raise UnreadableImage(str(path), f"header claims {w}x{h} pixels, more than is safe to decode "
                              f"({MAX_IMAGE_PIXELS / 1e6:.0f} MP, {MAX_IMAGE_SIDE} px a side): a decompression "
                              "bomb or a damaged file")
    return w, h


def read_image(path: str | os.PathLike, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """Decode the image file `path` with OpenCV `flags`: (H, W, 3) BGR or (H, W) grey, 8 bits
    (16-bit images are scaled down). The header size is checked first (:func:`header_size`).
    UnreadableImage (an InputError) with a one-line reason if it cannot be read."""
    name = str(path)
    problem = link_problem(path)
    if problem is not None:
        raise UnreadableImage(name, problem)
    if os.path.isdir(path):
        raise UnreadableImage(name, "is a folder")
    header_size(path)
    try:
        data = np.fromfile(name, dtype=np.uint8)
    except OSError as exc:
        raise UnreadableImage(name, f"cannot read ({exc.strerror})") from None
    try:
        image = cv2.imdecode(data, flags) if data.size else None
    except cv2.error:
        image = None
    if image is None:
        raise UnreadableImage(name, "not a readable image (empty, corrupt or unsupported format)")
    if image.dtype != np.uint8:  # 16-bit PNG/TIFF: scale to 8 bits for detection
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(1.0, float(image.max())))
    return image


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
        try:
            image = read_image(item.target, cv2.IMREAD_COLOR)
        except UnreadableImage as exc:
            if not quiet or "not a readable image" not in exc.reason:
                self._fail(item, exc.reason)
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
                if t_s is not None:  # to the microsecond: 2.8, not 2.8000000000000003 (ms / 1000 in binary)
                    t_s = round(t_s, 6)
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
            # dangling or looping symbolic links are kept, so that they are listed as skipped
            found = [p for p in sorted(Path(s).iterdir())
                     if (p.is_file() or link_problem(p)) and not p.name.startswith(".") and _kind_of(p) != "unknown"]
            if not found:
                raise InputError(f"{s}: folder holds no images or videos")
            items.extend(_Item(_kind_of(p), str(p), False) for p in found)
        elif Path(s).is_file():
            items.append(_Item(_kind_of(Path(s)), s, True))
        elif _has_magic(s):
            found = [Path(p) for p in sorted(_glob.glob(s, recursive=True)) if Path(p).is_file() or link_problem(p)]
            if not found:
                raise InputError(f"{s}: no files match this pattern")
            items.extend(_Item(_kind_of(p) if _kind_of(p) != "unknown" else "image", str(p), False) for p in found)
        elif Path(s).exists():
            raise InputError(f"{s}: not a regular file")
        elif os.path.lexists(s):
            raise InputError(f"{s}: {link_problem(s) or 'cannot read'}")
        else:
            raise InputError(f"{s}: no such file or folder")
    return FrameSource(items, max_frames=max_frames)
