"""camera.yaml: intrinsics in the ROS camera_info layout (written and read), and OpenCV
FileStorage YAML/XML calibrations (read). See :func:`load_camera`."""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import Field, field_validator, model_validator

from markercli.config.base import Strict, dump_yaml, load_model, read_config_bytes
from markercli.errors import ConfigError, InputError
from markercli.fileio import atomic_write_text



class RosMatrix(Strict):
    rows: int = Field(gt=0)
    cols: int = Field(gt=0)
    data: list[float]

    @model_validator(mode="after")
    def _size(self) -> RosMatrix:
        if len(self.data) != self.rows * self.cols:
            raise ValueError(f"data has {len(self.data)} numbers, rows x cols = {self.rows * self.cols}")
        return self

    def array(self) -> np.ndarray:
        return np.asarray(self.data, dtype=float).reshape(self.rows, self.cols)

    @classmethod
    def of(cls, a: np.ndarray) -> RosMatrix:
        a = np.atleast_2d(np.asarray(a, dtype=float))
        return cls(rows=a.shape[0], cols=a.shape[1], data=[float(x) for x in a.ravel()])


#: the distortion vector lengths OpenCV's projectPoints / undistortPoints / solvePnP take:
#: k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [tx ty]]]]
OPENCV_DISTORTION_LENGTHS = (4, 5, 8, 12, 14)


def distortion_problem(n: int, model: str = "plumb_bob") -> str | None:
    """Why `n` distortion coefficients cannot be used with `model`, or None if they can."""
    if model == "equidistant":
        return None if n == 4 else f"has {n} numbers: the equidistant (fisheye) model takes 4 (k1 k2 k3 k4)"
    if n not in OPENCV_DISTORTION_LENGTHS:
        return (f"has {n} numbers: OpenCV takes 4, 5, 8, 12 or 14 (plumb_bob: k1 k2 p1 p2 k3; "
                "rational_polynomial: k1 k2 p1 p2 k3 k4 k5 k6)")
    return None


class RejectedView(Strict):
    source: str
    reason: str


class CalibrationInfo(Strict):
    """What `markercli calibrate` records about how a camera.yaml was made."""

    rms_px: float = Field(ge=0)
    date: str
    target: dict[str, Any]
    model: str = "plumb_bob"
    views_used: list[str] = []
    views_rejected: list[RejectedView] = []
    per_view_rms_px: list[float] = []
    std_fx_fy_cx_cy_px: list[float] = []
    std_distortion: list[float] = []
    rescaled_from: list[int] | None = None


class CameraSource(Strict):
    """camera.yaml ``source:``: how ``fly`` opens the camera and how long it may go without a frame.

    device: what ``--camera-source`` would say (a device index, /dev/video0, a video file, a
    stream URL, or ``pipe:COMMAND`` whose standard output is raw frames). width, height
    (pixels), rate_hz (frames per second), fourcc (e.g. MJPG): asked of the device (a device
    that cannot give them is refused in one line); for a pipe, width and height are the raw
    frames' size (default: the calibration's) and pixel_format their layout.
    max_frame_age_s: newest frame older than this (vehicle s) while the mission flies on the
    camera -> the vehicle holds. reopen_timeout_s: how long it then waits for frames again
    (the source is reopened meanwhile) before the mission aborts.
    """

    device: str | None = None
    width: int | None = Field(None, gt=0)
    height: int | None = Field(None, gt=0)
    rate_hz: float | None = Field(None, gt=0, le=1000)
    fourcc: str | None = None
    pixel_format: Literal["bgr24", "gray", "i420"] = "bgr24"
    max_frame_age_s: float = Field(1.0, gt=0, le=60)
    reopen_timeout_s: float = Field(10.0, gt=0, le=600)

    @field_validator("fourcc")
    @classmethod
    def _fourcc(cls, v: str | None) -> str | None:
        if v is not None and (len(v) != 4 or not v.isascii()):
            raise ValueError(f"a FOURCC is 4 ASCII characters (MJPG, YUYV), got '{v}'")
        return v


class CameraFile(Strict):
    """The ROS camera_info YAML layout, plus an optional `calibration` record."""

    image_width: int = Field(gt=0)
    image_height: int = Field(gt=0)
    camera_name: str = "camera"
    camera_matrix: RosMatrix
    distortion_model: Literal["plumb_bob", "rational_polynomial", "equidistant"] = "plumb_bob"
    distortion_coefficients: RosMatrix
    rectification_matrix: RosMatrix | None = None
    projection_matrix: RosMatrix | None = None
    calibration: CalibrationInfo | None = None
    #: seconds from the exposure to the time markercli stamps the frame with (README: measuring it)
    latency_s: float | None = Field(None, ge=0, le=2)
    source: CameraSource | None = None

    @model_validator(mode="after")
    def _distortion(self) -> CameraFile:
        d = self.distortion_coefficients
        if min(d.rows, d.cols) != 1:
            raise ValueError(f"distortion_coefficients: must be one row (or one column), got {d.rows} x {d.cols}")
        problem = distortion_problem(len(d.data), self.distortion_model)
        if problem:
            raise ValueError(f"distortion_coefficients: {problem}")
        return self

    @field_validator("camera_matrix")
    @classmethod
    def _k(cls, m: RosMatrix) -> RosMatrix:
        if (m.rows, m.cols) != (3, 3):
            raise ValueError("must be 3 x 3")
        K = m.array()
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise ValueError("fx and fy (data[0], data[4]) must be positive")
        if not np.allclose(K[2], [0, 0, 1]) or abs(K[1, 0]) > 0 or abs(K[0, 1]) > 1e-9 * K[0, 0] + 1e-6:
            raise ValueError("expected [fx, 0, cx, 0, fy, cy, 0, 0, 1]")
        return m


@dataclass(frozen=True)
class Camera:
    """Pinhole camera with lens distortion, as OpenCV uses it.

    K: (3, 3) intrinsics in pixels, pixel origin at the centre of the top-left
    pixel (OpenCV). dist: (N,) OpenCV distortion coefficients
    (k1 k2 p1 p2 k3 [k4 k5 k6]). width, height: image size in pixels.
    """

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    name: str = "camera"
    distortion_model: str = "plumb_bob"
    calibration: CalibrationInfo | None = None
    source: str = ""
    #: seconds from the exposure to the frame's stamp (camera.yaml latency_s)
    latency_s: float = 0.0
    #: camera.yaml's ``source:`` (how fly opens and watches the camera)
    capture: CameraSource = field(default_factory=CameraSource)

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float, name: str = "camera") -> Camera:
        """An ideal (distortion-free) camera with square pixels and the given horizontal FOV."""
        if not 0 < hfov_deg < 180:
            raise InputError(f"horizontal field of view must be in (0, 180) degrees, got {hfov_deg}")
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
        return cls(K=K, dist=np.zeros(5), width=width, height=height, name=name)

    def check_image_size(self, width: int, height: int, what: str = "the image") -> None:
        """InputError if an image of (width, height) does not match this calibration."""
        if (width, height) != (self.width, self.height):
            same_aspect = abs(width * self.height - height * self.width) <= max(width, height) // 100
            fix = (f"`markercli calibrate rescale CAMERA --size {width}x{height}`" if same_aspect
                   else f"calibrate at {width}x{height} (the aspect ratio differs: rescaling would guess a crop)")
            raise InputError(
                f"{what} is {width}x{height} but the camera calibration {self.source or ''} is for "
                f"{self.width}x{self.height}: use a matching calibration, or {fix}".replace("  ", " ")
            )


def _model_from_ncoeffs(n: int) -> str:
    return "rational_polynomial" if n >= 8 else "plumb_bob"


def camera_from_file(cf: CameraFile, source: str = "") -> Camera:
    return Camera(
        K=cf.camera_matrix.array(),
        dist=cf.distortion_coefficients.array().ravel(),
        width=cf.image_width,
        height=cf.image_height,
        name=cf.camera_name,
        distortion_model=cf.distortion_model,
        calibration=cf.calibration,
        source=source,
        latency_s=cf.latency_s or 0.0,
        capture=cf.source or CameraSource(),
    )


def _load_opencv_camera(path: Path) -> Camera:
    """A camera from an OpenCV FileStorage YAML/XML file (checked by load_camera: a regular, small file)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise ConfigError(f"{path}: not a readable OpenCV FileStorage file")
        problems = []
        K = fs.getNode("camera_matrix").mat()
        dist = fs.getNode("distortion_coefficients").mat()
        if dist is None:
            dist = fs.getNode("dist_coeffs").mat()
        w = fs.getNode("image_width")
        h = fs.getNode("image_height")
        if K is None or K.shape != (3, 3):
            problems.append(f"{path}: camera_matrix: expected a 3 x 3 !!opencv-matrix")
        if dist is None:
            problems.append(f"{path}: distortion_coefficients: expected an !!opencv-matrix")
        if w.empty() or h.empty():
            problems.append(f"{path}: image_width/image_height: required to know the calibrated image size")
        if problems:
            raise ConfigError(problems)
        width, height = int(w.real()), int(h.real())
        dist = np.asarray(dist, dtype=float).ravel()
        if width <= 0 or height <= 0 or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ConfigError(f"{path}: image size and focal lengths must be positive")
        if not (np.isfinite(K).all() and np.isfinite(dist).all()):
            raise ConfigError(f"{path}: camera_matrix and distortion_coefficients must be finite numbers")
        problem = distortion_problem(dist.size)
        if problem:
            raise ConfigError(f"{path}: distortion_coefficients: {problem}")
        return Camera(K=np.asarray(K, dtype=float), dist=dist, width=width, height=height,
                      name=path.stem, distortion_model=_model_from_ncoeffs(dist.size), source=str(path))
    finally:
        fs.release()


def _check_unique_top_keys(path: Path, data: bytes) -> None:
    """ConfigError if an OpenCV FileStorage YAML file gives a top-level key twice (OpenCV reads one of
    them silently, as PyYAML would: markercli's YAML loader refuses it, and so does this)."""
    import re

    seen: dict[str, int] = {}
    for number, line in enumerate(data.decode("utf-8", "replace").splitlines(), start=1):
        m = re.match(r"([A-Za-z_][\w-]*)\s*:", line)  # a key at column 0: top level
        if m is None:
            continue
        key = m.group(1)
        if key in seen:
            raise ConfigError(f"{path}: key '{key}' given twice (lines {seen[key]} and {number})")
        seen[key] = number


def load_camera(path: str | Path) -> Camera:
    """Load a camera calibration: ROS camera_info YAML, or OpenCV FileStorage YAML/XML."""
    p = Path(path)
    data = read_config_bytes(p, "camera")  # a regular file of at most MAX_CONFIG_BYTES
    head = data[:64].lstrip()
    if p.suffix.lower() == ".xml" or head.startswith(b"%YAML") or head.startswith(b"<?xml"):
        if head.startswith(b"%YAML"):
            _check_unique_top_keys(p, data)
        return _load_opencv_camera(p)
    return camera_from_file(load_model(CameraFile, p, "camera"), str(p))


def camera_file_of(cam: Camera) -> CameraFile:
    """The ROS camera_info layout of a Camera (P = K with zero translation, R = I)."""
    P = np.hstack([cam.K, np.zeros((3, 1))])
    return CameraFile(
        image_width=cam.width,
        image_height=cam.height,
        camera_name=cam.name,
        camera_matrix=RosMatrix.of(cam.K),
        distortion_model=cam.distortion_model if cam.distortion_model in ("plumb_bob", "rational_polynomial", "equidistant") else _model_from_ncoeffs(cam.dist.size),
        distortion_coefficients=RosMatrix.of(cam.dist.reshape(1, -1)),
        rectification_matrix=RosMatrix.of(np.eye(3)),
        projection_matrix=RosMatrix.of(P),
        calibration=cam.calibration,
        latency_s=cam.latency_s or None,
        source=cam.capture if cam.capture != CameraSource() else None,
    )


def save_camera(cam: Camera, path: str | Path, header: str = "") -> Path:
    """Write a camera in the ROS camera_info layout, atomically."""
    data = camera_file_of(cam).model_dump(exclude_none=True)
    for key in ("camera_matrix", "distortion_coefficients", "rectification_matrix", "projection_matrix"):
        if key in data:
            data[key] = {"rows": data[key]["rows"], "cols": data[key]["cols"], "data": data[key]["data"]}
    return atomic_write_text(path, dump_yaml(data, header or f"Camera calibration written by markercli on {_dt.date.today()}"))
