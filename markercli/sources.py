"""The input pipeline of `detect` and `calibrate`: image files, folders, globs,
video files, and (detect) cameras or streams that OpenCV's VideoCapture opens.

One suffix table (:data:`IMAGE_SUFFIXES`, :data:`VIDEO_SUFFIXES`, :func:`kind_of`),
one expansion of the names given (:func:`expand_inputs`: files, folders,
globs, each problem on its own line) and one :class:`Frame` type are shared by
both commands; :func:`markercli.calibrate.read_frames` samples and filters
video frames for a calibration, :class:`FrameSource` reads every frame.

:func:`open_inputs` checks the inputs up front (a missing file named on the
command line, or a glob that matches nothing, is an InputError) and gives a
:class:`FrameSource` that yields :class:`Frame` objects in order. Files found
in a folder or through a glob that cannot be read are skipped and listed in
``FrameSource.bad`` (the run goes on); a file named explicitly that cannot be
read is an InputError.

:func:`read_image` is the one image reader of detect, calibrate and geolocate:
it checks the size in the file's header (:func:`header_size`: read by the
file's signature as OpenCV's decoders read it, else by Pillow) before OpenCV
decodes anything or the file is read whole, so a "decompression bomb" (a
small file whose header claims 100000 x 100000 pixels), a file whose size
cannot be read from its header, or a 4 GB file behind a small header is one
clear line, not an OpenCV assertion or a machine out of memory.
"""

from __future__ import annotations

import contextlib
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

#: what OpenCV's imread decodes (imgcodecs) ...
IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pbm",
                            ".jp2", ".exr", ".hdr", ".pfm", ".sr", ".ras", ".pnm", ".pxm"})
#: ... and what its VideoCapture (FFmpeg) reads frame by frame; an animated .gif is a video
VIDEO_SUFFIXES = frozenset({".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv", ".flv",
                            ".ogv", ".3gp", ".ts", ".mjpeg", ".mjpg", ".gif"})


def quiet_opencv() -> None:
    """OpenCV's own log lines off (``libpng error: ...``, ``[ WARN:0@0.1] global loadsave.cpp ...``):
    markercli reports every failed read or write in one line of its own. Setting OPENCV_LOG_LEVEL
    brings them back."""
    if "OPENCV_LOG_LEVEL" not in os.environ:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)


quiet_opencv()  # on import: every command that reads images or videos imports this module


@contextlib.contextmanager
def _native_stderr_silenced() -> Iterator[None]:
    """File descriptor 2 pointed at /dev/null for the block: libpng and libtiff print their own errors
    (``libpng error: PNG input buffer is incomplete``) there, past OpenCV's log level; the caller says
    what failed in one line."""
    try:
        saved = os.dup(2)
    except OSError:  # no stderr at all
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            try:
                yield
            finally:
                os.dup2(saved, 2)
    finally:
        os.close(saved)


@dataclass
class Frame:
    """One image from a file, device or stream (detect, geolocate, calibrate).

    image: (H, W, 3) BGR or (H, W) grey uint8. source: the file, device or URL
    it came from (calibrate: a label, "pan.mp4#frame120"). index: frame number
    within that source (0 for a still image). t_s: time stamp in seconds
    within a video (None for stills). path: the file to read it again from
    (None for devices and streams). video: it is a frame of a video.

    Not the flight runner's :class:`markercli.fly.Frame` (a live camera image
    stamped in vehicle time) nor the simulator's ``sim.runner.SimFrame``
    (a rendered image with the vehicle's true pose)."""

    image: np.ndarray
    source: str
    index: int = 0
    t_s: float | None = None
    path: Path | None = None
    video: bool = False

    @property
    def gray(self) -> np.ndarray:
        """(H, W) uint8 grey image."""
        if self.image.ndim == 2:
            return self.image
        code = cv2.COLOR_BGRA2GRAY if self.image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        return cv2.cvtColor(self.image, code)

    @property
    def frame(self) -> int | None:
        """Frame index within a video, None for a still image."""
        return self.index if self.video else None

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


#: bytes an image file may hold per pixel its header claims (4 channels of 32-bit floats), plus room for
#: metadata (camera JPEGs carry previews and depth maps of a few MB): a file larger than that is not the
#: image its header says, and is refused before it is read into memory
MAX_BYTES_PER_PIXEL = 16
METADATA_SLACK_BYTES = 64 * 2**20


def _too_big(path: str, w: int, h: int) -> UnreadableImage:
    if w * h > MAX_IMAGE_PIXELS:
        return UnreadableImage(path, f"header claims {w * h / 1e6:.0f} MP ({w}x{h} pixels), more than the "
                               f"{MAX_IMAGE_PIXELS / 1e6:.0f} MP that are safe to decode (a decompression bomb "
                               "or a damaged file)")
    return UnreadableImage(path, f"header claims {w}x{h} pixels, more than is safe to decode "
                           f"({MAX_IMAGE_PIXELS / 1e6:.0f} MP, {MAX_IMAGE_SIDE} px a side): a decompression "
                           "bomb or a damaged file")


def _pillow_size(path: str) -> tuple[int, int] | None:
    """(width, height) from Pillow's header parsers (TIFF, JPEG 2000, PAM ...), None if it cannot tell."""
    from PIL import Image

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # DecompressionBombWarning, "Truncated File Read": refused below
        try:
            with Image.open(path) as im:
                return im.size
        except Image.DecompressionBombError as exc:
            raise UnreadableImage(path, f"header claims {_pixels_over(str(exc))}, more than the "
                                  f"{MAX_IMAGE_PIXELS / 1e6:.0f} MP that are safe to decode (a decompression "
                                  "bomb or a damaged file)") from None
        except Exception:  # noqa: BLE001 - not a format Pillow knows, or damaged
            return None


def header_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) that the image file's header claims, read without decoding anything: by the
    file's signature as OpenCV's decoders read it (:mod:`markercli.image_header`: PNG, JPEG, BMP, WebP,
    GIF, Radiance HDR, PFM, PNM, Sun raster), else by Pillow (TIFF, JPEG 2000, ...).

    UnreadableImage (one line) if the file is not a regular file, if no size can be read from its header
    (the file is refused undecoded: what cannot be sized is not decoded), if the header claims more than
    MAX_IMAGE_PIXELS or a side over MAX_IMAGE_SIDE, or if the file is far larger than such an image can
    be (a 2 GB file with a small image's header is refused, not read)."""
    import stat

    from markercli.image_header import read_size

    name = str(path)
    try:
        st = os.stat(path)
    except OSError as exc:
        raise UnreadableImage(name, link_problem(path) or f"cannot read ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise UnreadableImage(name, "is a folder")
    if not stat.S_ISREG(st.st_mode):
        raise UnreadableImage(name, "not a regular file (a pipe or a device)")
    try:
        with open(path, "rb") as f:
            size = read_size(f)
    except OSError as exc:
        raise UnreadableImage(name, f"cannot read ({exc.strerror})") from None
    if size is None:
        size = _pillow_size(name)
    if size is None:
        raise UnreadableImage(name, "not a readable image (no image size in its header: empty, damaged, or "
                              "a format whose size markercli cannot read before decoding)")
    w, h = size
    if w <= 0 or h <= 0:
        raise UnreadableImage(name, f"not a readable image (its header claims {w}x{h} pixels)")
    if w * h > MAX_IMAGE_PIXELS or max(w, h) > MAX_IMAGE_SIDE:
        raise _too_big(name, w, h)
    if st.st_size > MAX_BYTES_PER_PIXEL * w * h + METADATA_SLACK_BYTES:
        raise UnreadableImage(name, f"the file is {st.st_size / 2**20:.0f} MiB, far more than the {w}x{h} "
                              "image its header claims can hold: damaged or not an image (not read)")
    return w, h


def read_image(path: str | os.PathLike, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """Decode the image file `path` with OpenCV `flags`: (H, W, 3) BGR or (H, W) grey, 8 bits
    (16-bit images are scaled down). The header size is checked first (:func:`header_size`).
    UnreadableImage (an InputError) with a one-line reason if it cannot be read."""
    name = str(path)
    problem = link_problem(path)
    if problem is not None:
        raise UnreadableImage(name, problem)
    header_size(path)  # before a byte is decoded or the whole file read
    try:
        data = np.fromfile(name, dtype=np.uint8)
    except OSError as exc:
        raise UnreadableImage(name, f"cannot read ({exc.strerror})") from None
    try:
        with _native_stderr_silenced():
            image = cv2.imdecode(data, flags) if data.size else None
    except cv2.error:
        image = None
    if image is None:
        raise UnreadableImage(name, "not a readable image (empty, corrupt or unsupported format)")
    if image.dtype != np.uint8:  # 16-bit PNG/TIFF: scale to 8 bits for detection
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(1.0, float(image.max())))
    return image


@dataclass(frozen=True)
class Input:
    """One input to read. kind: "image" | "video" | "unknown" (by :func:`kind_of`) | "device" | "stream".
    target: path, device index or URL. origin: "named" (given as such), "folder" or "glob"."""

    kind: str
    target: str
    origin: str = "named"

    @property
    def explicit(self) -> bool:
        return self.origin == "named"


@dataclass
class FrameSource:
    """Iterable of :class:`Frame`. ``bad`` lists (source, reason) of skipped files."""

    items: list[Input]
    max_frames: int | None = None
    bad: list[tuple[str, str]] = field(default_factory=list)

    def __iter__(self) -> Iterator[Frame]:
        for item in self.items:
            if item.kind == "unknown" and item.origin == "folder":
                continue  # a folder of photos also holds notes, configs and detect's own outputs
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

    def _fail(self, item: Input, reason: str) -> None:
        if item.explicit:
            raise InputError(f"{item.target}: {reason}")
        self.bad.append((item.target, reason))

    def _image(self, item: Input, quiet: bool = False) -> Frame | None:
        try:
            image = read_image(item.target, cv2.IMREAD_COLOR)
        except UnreadableImage as exc:
            if not quiet or "not a readable image" not in exc.reason:
                self._fail(item, exc.reason)
            return None
        return Frame(image, item.target, 0, None, Path(item.target))

    def _video(self, item: Input) -> Iterator[Frame]:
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
            too_big = capture_size_problem(cap)
            if too_big is not None:
                self._fail(item, too_big)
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
                yield Frame(image, str(item.target), index, t_s,
                            None if item.kind in ("device", "stream") else Path(item.target), True)
                index += 1
            if index == 0:
                self._fail(item, "no frames could be read")
        finally:
            cap.release()


def capture_size_problem(cap: cv2.VideoCapture) -> str | None:
    """Why the frames of an opened capture are too large to decode (the stream's own width and height,
    as for a still image's header), or None."""
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
    if w * h > MAX_IMAGE_PIXELS or max(w, h) > MAX_IMAGE_SIDE:
        return (f"its frames are {w}x{h} pixels, more than is safe to decode ({MAX_IMAGE_PIXELS / 1e6:.0f} MP, "
                f"{MAX_IMAGE_SIDE} px a side)")
    return None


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


def kind_of(path: str | os.PathLike) -> str:
    """"image", "video" or "unknown", from the file name's suffix (the one suffix table)."""
    suffix = Path(path).suffix.lower()
    if suffix in IMAGE_SUFFIXES:
        return "image"
    if suffix in VIDEO_SUFFIXES:
        return "video"
    return "unknown"


def _has_magic(s: str) -> bool:
    return any(ch in s for ch in "*?[")


def _expand_one(text: str) -> tuple[list[Input], str | None]:
    """The inputs one name stands for, or a one-line problem."""
    p = Path(text).expanduser()
    target = str(p) if text.startswith("~") else text
    if p.is_dir():
        # dangling or looping symbolic links are kept, so that they are listed as skipped
        found = [f for f in sorted(p.iterdir()) if (f.is_file() or link_problem(f)) and not f.name.startswith(".")]
        if not found:
            return [], f"{text}: folder holds no images or videos (no files in it)"
        return [Input(kind_of(f), str(f), "folder") for f in found], None
    if p.is_file():
        if kind_of(p) == "image":
            try:
                header_size(p)  # a named image that claims too many pixels: refused before any work
            except UnreadableImage as exc:
                if "not a readable image" not in exc.reason:  # (an unreadable one is refused when read)
                    return [], str(exc)
        return [Input(kind_of(p), target, "named")], None
    if p.exists():
        return [], f"{text}: not a regular file"
    if os.path.lexists(p):
        return [], f"{text}: {link_problem(p) or 'cannot read'}"
    if _has_magic(text):
        found = [f for f in sorted(_glob.glob(str(p), recursive=True)) if Path(f).is_file() or link_problem(f)]
        if not found:
            return [], f"{text}: pattern matches no files"
        return [Input(kind_of(f), f, "glob") for f in found], None
    return [], f"{text}: no such file or folder"


def expand_inputs(inputs: list[str | os.PathLike], exclude: list[str | os.PathLike] = (), *,
                  unique: bool = False) -> list[Input]:
    """The files that image/video paths, folders (their files, not recursive, hidden ones
    left out, sorted by name) and glob patterns stand for, in the order given.

    InputError with one line per name that stands for nothing (missing, empty folder,
    pattern without matches, broken link, not a regular file, a named image whose header
    claims too many pixels). `exclude`: files and folders never to read (a command's own
    outputs). unique: drop repeats of a file (same real path) - a calibration must not
    count a view twice, while detect reports each input it was given."""
    items: list[Input] = []
    problems: list[str] = []
    for raw in inputs:
        found, problem = _expand_one(str(raw))
        items.extend(found)
        if problem:
            problems.append(problem)
    if problems:
        raise InputError("\n".join(problems))
    skip = [Path(os.path.realpath(Path(e).expanduser())) for e in exclude]
    seen: set[Path] = set()
    kept = []
    for item in items:
        key = Path(os.path.realpath(item.target))  # (Path.resolve raises on a symlink loop)
        if any(key == e or e in key.parents for e in skip) or (unique and key in seen):
            continue
        seen.add(key)
        kept.append(item)
    return kept


def open_inputs(inputs: list[str], max_frames: int | None = None) -> FrameSource:
    """A FrameSource over `inputs`: paths of images or videos, folders (their
    images and videos, sorted by name; other files are ignored), glob
    patterns (see :func:`expand_inputs`), a camera index ("0") or a stream URL ("rtsp://...").
    `max_frames` caps the frames read from each video/camera/stream."""
    if not inputs:
        raise InputError("no input: give image files, folders, globs, videos, a camera index or a stream URL")
    items: list[Input] = []
    for raw in inputs:
        s = str(raw)
        if s.isdigit() and not Path(s).exists():
            items.append(Input("device", s))
        elif "://" in s:
            items.append(Input("stream", s))
        else:
            found = expand_inputs([s])
            if Path(s).is_dir() and all(i.kind == "unknown" for i in found):
                raise InputError(f"{s}: folder holds no images or videos")
            items.extend(found)
    return FrameSource(items, max_frames=max_frames)
