"""Live camera frames for ``fly``, each stamped with its capture time in vehicle seconds.

- :class:`DeviceFrames`: a camera or a stream through OpenCV's VideoCapture (size, rate,
  FOURCC asked of the device; with the V4L2 backend the frame's own buffer timestamp);
- :class:`PipeFrames`: raw frames on the standard output of a command (``pipe:COMMAND``): a
  GStreamer (``gst-launch-1.0 -q ... ! fdsink``) or libcamera (``libcamera-vid --codec yuv420
  -o -``) pipeline, which the pinned OpenCV (no GStreamer) cannot open itself;
- :class:`FileFrames`: a video file played at its own frame rate in vehicle time, each frame's
  capture time its timestamp in the file.

Live sources read in a thread that keeps only the newest frame (a queue of old frames
would be latency) and stamps it with the companion's ``time.monotonic()`` at capture (the
V4L2 buffer time where OpenCV gives it, else the moment the read returned) minus the
camera's ``latency_s``; :meth:`read` turns that into vehicle seconds through the link's
clock (:mod:`markercli.vehicle_clock`). A source that stops (read fails, the pipeline exits)
is reopened by the thread with back-off (:data:`BACKOFF_S`); what happened is in
:attr:`LiveFrames.events` for the flight log. Whether the mission holds meanwhile is the
mission controller's decision (its camera watchdog), not the source's.
"""

from __future__ import annotations

import shlex
import subprocess
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from markercli.config import Camera, CameraSource
from markercli.errors import InputError

#: wall seconds between reopening attempts of a stopped live source (then the last, repeated)
BACKOFF_S = (0.25, 0.5, 1.0, 2.0, 4.0)
#: a V4L2 buffer timestamp further than this (s) from the read time is not CLOCK_MONOTONIC: not used
V4L2_STAMP_MAX_S = 1.0
#: wall seconds a pipeline may take to deliver its first frame when opened
PIPE_FIRST_FRAME_S = 10.0
#: bytes per pixel of the raw layouts a pipe can deliver
PIXEL_BYTES = {"bgr24": 3.0, "gray": 1.0, "i420": 1.5}
#: a FILE.mp4 whose name is a number is still a file; these prefixes are streams
STREAM_PREFIXES = ("rtsp://", "rtsps://", "rtmp://", "http://", "https://", "udp://", "tcp://", "srt://")


@dataclass
class Frame:
    """A camera image: (H, W[, 3]) uint8, and its capture time (vehicle s).

    Kept apart from :class:`markercli.sources.Frame` on purpose: the runner needs a
    live frame stamped in the vehicle's clock (time_s, to pair it with telemetry),
    not a file name, an index within a file and a time within a video."""

    image: np.ndarray
    time_s: float


class FrameSource(Protocol):
    """What the runner reads frames from. A source that renders a world may also have
    ``on_home(vehicle_home) -> dict``: called once with the vehicle's HOME_POSITION
    (lat, lon, alt_amsl) to place its world there; the dict goes into summary.json."""

    camera: Camera

    def read(self) -> Frame | None:
        """The newest frame not handed out before, or None."""

    def close(self) -> None: ...


class VehicleTime(Protocol):
    """The vehicle's clock as a frame source needs it (a VehicleLink has both)."""

    def now(self) -> float:
        """Vehicle seconds now."""

    def vehicle_time_of(self, wall_s: float) -> float:
        """Vehicle seconds at `wall_s` of ``time.monotonic()``."""


def open_frames(source: str, camera: Camera, clock: VehicleTime, settings: CameraSource | None = None):
    """The frame source `source` names: ``pipe:COMMAND``, a video file, else a device or stream.
    InputError (one line) when it cannot be opened or its frames do not fit `camera`."""
    settings = settings or camera.capture
    if source.startswith("pipe:"):
        return PipeFrames(source[len("pipe:"):].strip(), camera, clock, settings)
    p = Path(source)
    if not source.isdigit() and not source.startswith(STREAM_PREFIXES) and not source.startswith("/dev/"):
        if not p.exists():
            raise InputError(f"camera source '{source}': OpenCV cannot open it (no such file, device index or stream URL)")
        return FileFrames(p, camera, clock)
    return DeviceFrames(source, camera, clock, settings)


class LiveFrames:
    """A live source read in a thread: the newest frame, reopened with back-off when it stops.

    Subclasses give :meth:`_open` (-> a handle, InputError if it cannot), :meth:`_grab`
    (handle -> (image, capture wall s) or None when the source stopped) and :meth:`_release`.
    events: dicts for the flight log ({"camera": "stopped" | "reopened" | "reopen_failed", ...}).
    """

    what = "camera source"
    #: what the capture time is taken from (summary.json's camera_timing)
    stamp = "read time"

    def __init__(self, name: str, camera: Camera, clock: VehicleTime):
        self.name = name
        self.camera = camera
        self.clock = clock
        self.latency_s = float(camera.latency_s)
        self.events: deque = deque(maxlen=100)
        self.reopens = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._reopen = threading.Event()
        self._handle = self._open()
        first = self._first_frame()
        if first is None:
            self._release(self._handle)
            raise InputError(f"{self.what} '{name}': no frame could be read")
        h, w = first[0].shape[:2]
        camera.check_image_size(w, h, f"{self.what} '{name}'")
        self._newest: tuple[np.ndarray, float] | None = first
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"frames {name}")
        self._thread.start()

    def _first_frame(self) -> tuple[np.ndarray, float] | None:
        return self._grab(self._handle)

    def _open(self) -> Any: ...

    def _grab(self, handle) -> tuple[np.ndarray, float] | None: ...

    def _release(self, handle) -> None: ...

    def _run(self) -> None:
        handle, attempt = self._handle, 0
        while not self._stop.is_set():
            if self._reopen.is_set() and handle is not None:
                self._reopen.clear()
                self._release(handle)
                handle = None
                self.events.append({"camera": "closed", "why": "asked to reopen (frames too old)"})
            if handle is None:
                if self._stop.wait(BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)]):
                    break
                attempt += 1
                self._reopen.clear()  # whatever stopped it, this is the reopening asked for
                try:
                    handle = self._open()
                except InputError as exc:
                    self.events.append({"camera": "reopen_failed", "attempt": attempt, "why": str(exc)})
                    continue
                self.reopens += 1
                self._handle = handle
                self.events.append({"camera": "reopened", "attempt": attempt})
            try:
                got, why = self._grab(handle), "no frame could be read"
            except (OSError, ValueError, cv2.error) as exc:  # a device or pipe torn down mid-read
                got, why = None, f"{type(exc).__name__}: {exc}"
            if got is None:
                self._release(handle)
                handle = None
                self.events.append({"camera": "stopped", "why": f"{why}: reopening"})
                continue
            attempt = 0
            with self._lock:
                self._newest = got
        if handle is not None:
            self._release(handle)

    def reopen(self) -> None:
        """Close and reopen the source (the watchdog found its frames too old): done by the
        reader thread once its current read returns."""
        self._reopen.set()

    def read(self) -> Frame | None:
        """The newest frame not handed out before (capture time in vehicle s), or None."""
        with self._lock:
            got, self._newest = self._newest, None
        if got is None:
            return None
        image, wall_s = got
        return Frame(image, self.clock.vehicle_time_of(wall_s - self.latency_s))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


class DeviceFrames(LiveFrames):
    """A video device (index or /dev/videoN) or a stream URL through cv2.VideoCapture, with
    the size, rate and FOURCC of `settings` asked for and one frame of driver buffering."""

    def __init__(self, source: str, camera: Camera, clock: VehicleTime, settings: CameraSource):
        self.settings = settings  # stamp: "V4L2 buffer time" once the backend gives a usable one
        super().__init__(source, camera, clock)

    def _open(self):
        from markercli.sources import open_capture  # OpenCV without its multi-line log noise

        s = self.settings
        cap = open_capture(int(self.name) if self.name.isdigit() else self.name)
        if not cap.isOpened():
            raise InputError(f"camera source '{self.name}': OpenCV cannot open it")
        if s.fourcc:  # before the size: V4L2 picks the sizes the format offers
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*s.fourcc))
        if s.width and s.height:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, s.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, s.height)
        if s.rate_hz:
            cap.set(cv2.CAP_PROP_FPS, s.rate_hz)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        got = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if s.width and s.height and got != (s.width, s.height) and got != (0, 0):
            cap.release()
            raise InputError(f"camera source '{self.name}': asked for {s.width}x{s.height}, "
                             f"the device gives {got[0]}x{got[1]}")
        return cap

    def _grab(self, cap) -> tuple[np.ndarray, float] | None:
        ok, img = cap.read()
        wall = time.monotonic()
        if not ok or img is None:
            return None
        if cap.getBackendName() == "V4L2":
            # OpenCV's V4L2 backend gives the driver's buffer time (CLOCK_MONOTONIC, ms)
            t = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            if 0.0 <= wall - t < V4L2_STAMP_MAX_S:
                self.stamp = "V4L2 buffer time"
                return img, t
        return img, wall

    def _release(self, cap) -> None:
        cap.release()


class PipeFrames(LiveFrames):
    """Raw frames (settings.pixel_format, width x height: the settings', else the
    calibration's) read from the standard output of `command`, which is restarted when it
    exits. Stamped when the whole frame has been read."""

    what = "camera pipeline"

    def __init__(self, command: str, camera: Camera, clock: VehicleTime, settings: CameraSource):
        self.argv = shlex.split(command)
        if not self.argv:
            raise InputError("camera source 'pipe:': give the command after 'pipe:'")
        self.width = settings.width or camera.width
        self.height = settings.height or camera.height
        self.pixel_format = settings.pixel_format
        self.frame_bytes = int(self.width * self.height * PIXEL_BYTES[self.pixel_format])
        super().__init__(command, camera, clock)

    def _open(self) -> subprocess.Popen:
        try:
            return subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.DEVNULL, bufsize=0)
        except OSError as exc:
            raise InputError(f"camera pipeline '{self.name}': cannot start it ({exc.strerror or exc})") from None

    def _grab(self, proc: subprocess.Popen) -> tuple[np.ndarray, float] | None:
        buf = bytearray(self.frame_bytes)
        view, got = memoryview(buf), 0
        while got < self.frame_bytes:
            k = proc.stdout.readinto(view[got:])
            if not k:
                return None
            got += k
        wall = time.monotonic()
        raw = np.frombuffer(buf, np.uint8)
        if self.pixel_format == "bgr24":
            return raw.reshape(self.height, self.width, 3), wall
        if self.pixel_format == "gray":
            return raw.reshape(self.height, self.width), wall
        return cv2.cvtColor(raw.reshape(self.height * 3 // 2, self.width), cv2.COLOR_YUV2BGR_I420), wall

    def _first_frame(self) -> tuple[np.ndarray, float] | None:
        """The first frame, waited for at most PIPE_FIRST_FRAME_S (a command that neither writes
        nor exits is stopped: InputError, not a start that hangs)."""
        got: list = []
        t = threading.Thread(target=lambda: got.append(self._grab(self._handle)), daemon=True)
        t.start()
        t.join(PIPE_FIRST_FRAME_S)
        if t.is_alive():
            self._release(self._handle)
            t.join(2.0)
            raise InputError(f"camera pipeline '{self.name}': no frame within {PIPE_FIRST_FRAME_S:g} s")
        return got[0] if got else None

    def reopen(self) -> None:
        """As LiveFrames.reopen; the running command is stopped too, so a hung read returns."""
        super().reopen()
        self._terminate()

    def _terminate(self) -> None:
        proc = self._handle
        if proc is not None and proc.poll() is None:
            proc.terminate()

    def close(self) -> None:
        self._stop.set()
        self._terminate()  # a hung command would keep the reader thread in its read
        super().close()

    def _release(self, proc: subprocess.Popen) -> None:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=1.0)
        proc.stdout.close()


class FileFrames:
    """A video file played at its own rate in vehicle time: its first frame is handed out at
    the first :meth:`read`, frame k when the file's timestamp of k has passed since then, each
    stamped (vehicle s) at that start plus its timestamp. A reader that falls behind gets
    the newest due frame (older ones are skipped, as a live camera drops them). After the
    last frame: None (the camera watchdog then sees the frames age).

    capture_times_s: a recorded flight's capture times (vehicle s, one per frame) instead:
    frame k is due once the clock reaches them and is stamped with them (a replay)."""

    def __init__(self, path: Path, camera: Camera, clock: VehicleTime, capture_times_s=None):
        from markercli.sources import open_capture

        self.name = str(path)
        self.camera = camera
        self.clock = clock
        self.times = None if capture_times_s is None else [float(t) for t in capture_times_s]
        self.stamp = "the file's timestamps" if self.times is None else "recorded capture times"
        self._k = 0
        self.cap = open_capture(str(path))
        if not self.cap.isOpened():
            raise InputError(f"camera source '{path}': OpenCV cannot open it as a video")
        self.rate_hz = float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self._pending = self._next()
        if self._pending is None:
            raise InputError(f"camera source '{path}': no frame could be read")
        h, w = self._pending[0].shape[:2]
        camera.check_image_size(w, h, f"camera source '{path}'")
        self._t0: float | None = None
        self.ended = False

    def _next(self) -> tuple[np.ndarray, float] | None:
        ok, img = self.cap.read()
        if not ok or img is None or (self.times is not None and self._k >= len(self.times)):
            return None
        self._k += 1
        if self.times is not None:
            return img, self.times[self._k - 1]
        return img, self.cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0  # after read: this frame's timestamp

    def read(self) -> Frame | None:
        now = self.clock.now()
        if self._t0 is None and self._pending is not None:
            self._t0 = 0.0 if self.times is not None else now - self._pending[1]
        due = None
        while self._pending is not None and self._t0 + self._pending[1] <= now:
            due = self._pending
            self._pending = self._next()
        self.ended = self._pending is None
        return None if due is None else Frame(due[0], self._t0 + due[1])

    def close(self) -> None:
        self.cap.release()
