"""YAML configuration files: one validated schema per file kind, and discovery.

File kinds (each has a commented example in ``examples/``):

- camera   (``camera.yaml``):  intrinsics in the ROS camera_info layout; OpenCV
  FileStorage YAML/XML calibrations are read too. See :func:`load_camera`.
- markers  (``markers.yaml``): dictionary, sizes, wanted ids, boards.
- target   (``target.yaml``):  a calibration pattern (chessboard or ChArUco).
- vehicle  (``vehicle.yaml``): the camera mount on the vehicle.
- world    (``world.yaml``):   the simulator's world (home, markers, wind, ...).
- mission  (``mission.yaml``): the fly mission's parameters.
- project  (``markercli.yaml``): names the files above and per-command defaults.

Every loader raises :class:`~markercli.errors.ConfigError` with one line per
problem, naming the file, the field and what was expected. Unknown keys are
errors (they are usually typos). Lengths are metres (``*_m``), angles degrees
(``*_deg``) in files; loaders hand out radians only where a field says so.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import cv2
import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from markercli import dictionaries, frames
from markercli.errors import ConfigError, InputError
from markercli.fileio import atomic_write_text

PositiveFloat = Annotated[float, Field(gt=0)]


class Strict(BaseModel):
    """Base for every schema: unknown keys are errors, values are checked on assignment,
    and no number is infinite or NaN (YAML's .inf / .nan)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


M = TypeVar("M", bound=BaseModel)


# ---------------------------------------------------------------------------
# Reading YAML and turning validation errors into one line per problem.
# ---------------------------------------------------------------------------


def read_yaml(path: str | Path, kind: str) -> Any:
    """Parse a YAML file; one clear error for a missing, unreadable or broken file."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: {kind} file not found")
    if p.is_dir():
        raise ConfigError(f"{p}: is a folder, expected a {kind} YAML file")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a {kind} YAML file (binary data, not UTF-8 text)") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read {kind} file ({exc.strerror or exc})") from exc
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{p}: not valid YAML{where}: {problem}") from exc


def _loc(loc: tuple) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif isinstance(item, str) and ("function-after" in item or "function-before" in item):
            continue
        else:
            parts.append(("." if parts else "") + str(item))
    return "".join(parts) or "(top level)"


def validation_problems(source: str, exc: ValidationError) -> list[str]:
    """One line per pydantic error: ``source: field: message``."""
    lines = []
    for err in exc.errors():
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling)"
        elif err["type"] == "missing":
            msg = "required field is missing"
        elif msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        lines.append(f"{source}: {_loc(err['loc'])}: {msg}")
    return lines


def parse_model(model: type[M], data: Any, source: str) -> M:
    """Validate `data` against `model`; ConfigError with one line per problem."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of keys to values, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(validation_problems(source, exc)) from None


def load_model(model: type[M], path: str | Path, kind: str) -> M:
    """Read and validate a YAML file of the given kind."""
    return parse_model(model, read_yaml(path, kind), str(path))


def dump_yaml(data: dict, header: str = "") -> str:
    """YAML text for `data`, keys in the given order, optional comment header."""
    body = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, allow_unicode=True)
    if header:
        body = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines()) + body
    return body


# ---------------------------------------------------------------------------
# camera: ROS camera_info layout (and OpenCV FileStorage on read).
# ---------------------------------------------------------------------------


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
    )


def _load_opencv_camera(path: Path) -> Camera:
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
        return Camera(K=np.asarray(K, dtype=float), dist=dist, width=width, height=height,
                      name=path.stem, distortion_model=_model_from_ncoeffs(dist.size), source=str(path))
    finally:
        fs.release()


def load_camera(path: str | Path) -> Camera:
    """Load a camera calibration: ROS camera_info YAML, or OpenCV FileStorage YAML/XML."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: camera file not found")
    head = p.read_bytes()[:64].lstrip()
    if p.suffix.lower() == ".xml" or head.startswith(b"%YAML") or head.startswith(b"<?xml"):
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
    )


def save_camera(cam: Camera, path: str | Path, header: str = "") -> Path:
    """Write a camera in the ROS camera_info layout, atomically."""
    data = camera_file_of(cam).model_dump(exclude_none=True)
    for key in ("camera_matrix", "distortion_coefficients", "rectification_matrix", "projection_matrix"):
        if key in data:
            data[key] = {"rows": data[key]["rows"], "cols": data[key]["cols"], "data": data[key]["data"]}
    return atomic_write_text(path, dump_yaml(data, header or f"Camera calibration written by markercli on {_dt.date.today()}"))


# ---------------------------------------------------------------------------
# markers
# ---------------------------------------------------------------------------


def _dictionary_name(v: str) -> str:
    try:
        return dictionaries.canonical_name(v)
    except InputError as exc:
        raise ValueError(str(exc)) from None


class GridBoardSpec(Strict):
    """An ArUco grid board (cv2.aruco.GridBoard): markers_x x markers_y markers."""

    kind: Literal["grid"]
    name: str = "grid"
    markers_x: int = Field(gt=0)
    markers_y: int = Field(gt=0)
    marker_size_m: PositiveFloat
    separation_m: float = Field(ge=0)
    first_id: int = Field(0, ge=0)


class CharucoBoardSpec(Strict):
    """A ChArUco board (cv2.aruco.CharucoBoard) used as one pooled marker."""

    kind: Literal["charuco"]
    name: str = "charuco"
    squares_x: int = Field(gt=1)
    squares_y: int = Field(gt=1)
    square_size_m: PositiveFloat
    marker_size_m: PositiveFloat
    first_id: int = Field(0, ge=0)
    #: True: the pre-OpenCV-4.6 layout of boards with an even number of rows (OpenCV < 4.6,
    #: calib.io prints; ``CharucoBoard.setLegacyPattern(True)``). No effect for an odd number.
    legacy_pattern: bool = False

    @model_validator(mode="after")
    def _fits(self) -> CharucoBoardSpec:
        if self.marker_size_m >= self.square_size_m:
            raise ValueError("marker_size_m must be smaller than square_size_m")
        return self


class OpenCVDetectorParams(Strict):
    """OpenCV ArUco detector parameters (cv2.aruco.DetectorParameters); unset = the preset's."""

    adaptive_thresh_win_size_min: int | None = Field(None, ge=3)
    adaptive_thresh_win_size_max: int | None = Field(None, ge=3)
    adaptive_thresh_win_size_step: int | None = Field(None, ge=1)
    min_marker_perimeter_rate: float | None = Field(None, gt=0, le=4)
    error_correction_rate: float | None = Field(None, ge=0, le=1)
    corner_refinement: Literal["subpix", "contour", "apriltag", "none"] | None = None


class AprilTagDetectorParams(Strict):
    """AprilTag 3 library parameters (apriltag_detector_t); unset = the preset's."""

    quad_decimate: float | None = Field(None, ge=1)
    quad_sigma: float | None = Field(None, ge=0)
    refine_edges: bool | None = None
    decode_sharpening: float | None = Field(None, ge=0)
    nthreads: int | None = Field(None, ge=1, le=64)
    max_hamming: int | None = Field(None, ge=0, le=2)


class DetectorConfig(Strict):
    """markers.yaml ``detector:``: backend (auto: AprilTag library for AprilTag
    families, OpenCV for the rest), preset, and per-backend parameters."""

    backend: Literal["auto", "opencv", "apriltag"] = "auto"
    preset: Literal["default", "small", "fast"] = "default"
    opencv: OpenCVDetectorParams = OpenCVDetectorParams()
    apriltag: AprilTagDetectorParams = AprilTagDetectorParams()


class MarkersConfig(Strict):
    """Which markers to look for and how big they are.

    `dictionary`: an OpenCV dictionary name (DICT_6X6_250, ...), an AprilTag
    family (tag36h11, tagStandard41h12, ...; DICT_APRILTAG_36h11 = tag36h11)
    or the path of an OpenCV dictionary file. `size_m`: side of every marker
    not listed in `sizes_m` (per-id sizes): the black square for ArUco and
    classic AprilTag tags, AprilTag's tag_size (the detected square) for
    Standard/Circle/Custom tags; None = unknown (ids and corners, no metric
    pose). `target_ids`: the id(s) a mission flies to; empty means any id.
    `on_ground`: markers lie flat (on the ground or level tops); with the
    vehicle's attitude known the pose facing up is taken. `detector`: backend,
    preset and parameters.
    """

    dictionary: str = "DICT_6X6_250"
    size_m: PositiveFloat | None = None
    sizes_m: dict[int, PositiveFloat] = {}
    target_ids: list[int] = []
    on_ground: bool = True
    detector: DetectorConfig = DetectorConfig()
    boards: list[Annotated[GridBoardSpec | CharucoBoardSpec, Field(discriminator="kind")]] = []

    _check_dictionary = field_validator("dictionary")(lambda cls, v: _dictionary_name(v))

    @model_validator(mode="after")
    def _ids(self) -> MarkersConfig:
        if self.dictionary in dictionaries.DICTIONARY_NAMES:
            n = dictionaries.dictionary_size(self.dictionary)
            bad = sorted({i for i in [*self.sizes_m, *self.target_ids] if not 0 <= i < n})
            if bad:
                raise ValueError(f"ids {bad} are not in {self.dictionary} (valid ids 0 to {n - 1})")
        return self

    def size_of(self, marker_id: int) -> float | None:
        """Side length in metres of marker `marker_id`; None when no size is known."""
        return self.sizes_m.get(marker_id, self.size_m)

    @property
    def has_size(self) -> bool:
        """True when every marker has a size (size_m set)."""
        return self.size_m is not None

    def is_wanted(self, marker_id: int) -> bool:
        return not self.target_ids or marker_id in self.target_ids


def load_markers(path: str | Path) -> MarkersConfig:
    """Load a markers file. An empty or comments-only file is a MarkersConfig
    with no size (ids and corners only), not an error."""
    cfg = load_model(MarkersConfig, path, "markers")
    p = Path(cfg.dictionary)
    if cfg.dictionary not in dictionaries.DICTIONARY_NAMES and not p.is_absolute():
        # a custom dictionary file is relative to the markers file
        object.__setattr__(cfg, "dictionary", str(Path(path).parent / p))
    return cfg


# ---------------------------------------------------------------------------
# target: calibration pattern
# ---------------------------------------------------------------------------


class ChessboardTarget(Strict):
    """A chessboard; cols x rows count INNER corners, as OpenCV does."""

    kind: Literal["chessboard"]
    cols: int = Field(ge=2)
    rows: int = Field(ge=2)
    square_size_m: PositiveFloat


class CharucoTarget(Strict):
    """A ChArUco board: squares_x x squares_y squares, markers in the white squares."""

    kind: Literal["charuco"]
    squares_x: int = Field(ge=2)
    squares_y: int = Field(ge=2)
    square_size_m: PositiveFloat
    marker_size_m: PositiveFloat
    dictionary: str = "DICT_5X5_100"
    #: True: the pre-OpenCV-4.6 layout of boards with an even number of rows (OpenCV < 4.6,
    #: calib.io prints; ``CharucoBoard.setLegacyPattern(True)``). False: OpenCV >= 4.6's layout,
    #: and calibrate still tries the legacy one when markers show but no corners do.
    legacy_pattern: bool = False

    _check_dictionary = field_validator("dictionary")(lambda cls, v: _dictionary_name(v))

    @model_validator(mode="after")
    def _fits(self) -> CharucoTarget:
        if self.marker_size_m >= self.square_size_m:
            raise ValueError("marker_size_m must be smaller than square_size_m")
        if self.dictionary in dictionaries.DICTIONARY_NAMES:
            need = (self.squares_x * self.squares_y) // 2
            have = dictionaries.dictionary_size(self.dictionary)
            if need > have:
                raise ValueError(f"the board needs {need} markers but {self.dictionary} has {have}")
        return self


class TargetFile(Strict):
    target: Annotated[ChessboardTarget | CharucoTarget, Field(discriminator="kind")]


Target = ChessboardTarget | CharucoTarget


def load_target(path: str | Path) -> Target:
    data = read_yaml(path, "target")
    if isinstance(data, dict) and "target" not in data and "kind" in data:
        # the pattern's keys at the top level: the usual slip, say how to fix it
        raise ConfigError(f"{path}: the pattern's keys ({', '.join(map(str, data))}) must sit under 'target:' "
                          "(see examples/target.yaml)")
    return parse_model(TargetFile, data, str(path)).target


# ---------------------------------------------------------------------------
# vehicle: camera mount
# ---------------------------------------------------------------------------


class MountAngles(Strict):
    """Camera mount as gimbal angles relative to the FRD body, degrees.

    pitch_deg = 0 looks forward, -90 straight down (image top toward the
    nose); yaw_deg turns the camera right; roll_deg about its optical axis.
    """

    pitch_deg: float = Field(-90.0, ge=-180, le=180)
    yaw_deg: float = Field(0.0, ge=-180, le=180)
    roll_deg: float = Field(0.0, ge=-180, le=180)


class VehicleConfig(Strict):
    """The vehicle as the camera sees it.

    Give the mount either as `mount` angles or as the matrix `R_body_cam`
    (3 rows of 3; maps camera vectors into the FRD body). Default: the
    thesis's down-looking camera with the image top toward the nose.
    `camera_offset_frd_m`: camera position in the body frame (usually small).
    """

    name: str = "quadcopter"
    mount: MountAngles | None = None
    R_body_cam: list[list[float]] | None = None
    camera_offset_frd_m: list[float] = [0.0, 0.0, 0.0]

    @model_validator(mode="after")
    def _mount(self) -> VehicleConfig:
        if self.mount is not None and self.R_body_cam is not None:
            raise ValueError("give either mount or R_body_cam, not both")
        if self.R_body_cam is not None:
            R = np.asarray(self.R_body_cam, dtype=float)
            if R.shape != (3, 3) or not frames.is_rotation(R, atol=1e-4):
                raise ValueError("R_body_cam must be a 3 x 3 rotation matrix (orthonormal, det +1)")
        if len(self.camera_offset_frd_m) != 3:
            raise ValueError("camera_offset_frd_m must be [forward, right, down] in metres")
        return self

    def R_body_cam_matrix(self) -> np.ndarray:
        """(3, 3) rotation camera -> FRD body."""
        if self.R_body_cam is not None:
            return frames.nearest_rotation(self.R_body_cam)
        m = self.mount or MountAngles()
        return frames.R_body_cam_from_mount(math.radians(m.pitch_deg), math.radians(m.yaw_deg), math.radians(m.roll_deg))


def load_vehicle(path: str | Path) -> VehicleConfig:
    return load_model(VehicleConfig, path, "vehicle")


# ---------------------------------------------------------------------------
# world: the simulator's world (issue: sim). Schema owned by sim/.
# ---------------------------------------------------------------------------


class HomeSpec(Strict):
    lat_deg: float = Field(-35.363261, ge=-90, le=90)
    lon_deg: float = Field(149.165230, ge=-180, le=180)
    alt_m: float = Field(584.0, ge=-500, le=9000)
    heading_deg: float = Field(0.0, ge=-360, le=360)


class WorldMarker(Strict):
    """A marker placed in the world. yaw_deg: direction of its +X axis,
    clockwise from north. on_box_m: side of a box it sits on (0 = on the ground)."""

    id: int = Field(ge=0)
    dictionary: str = "DICT_6X6_250"
    size_m: PositiveFloat = 0.2
    north_m: float
    east_m: float
    yaw_deg: float = 0.0
    on_box_m: float = Field(0.0, ge=0)

    _check_dictionary = field_validator("dictionary")(lambda cls, v: _dictionary_name(v))

    @model_validator(mode="after")
    def _id_in_dictionary(self) -> WorldMarker:
        if self.dictionary in dictionaries.DICTIONARY_NAMES:
            n = dictionaries.dictionary_size(self.dictionary)
            if not self.id < n:
                raise ValueError(f"id {self.id} is not in {self.dictionary} (valid ids 0 to {n - 1})")
        return self


class Distractor(Strict):
    """A box in the world that is not a marker: a size and a place."""

    north_m: float
    east_m: float
    size_m: list[PositiveFloat] = Field([1.0, 1.0, 1.0], min_length=3, max_length=3)
    yaw_deg: float = 0.0
    color_rgb: list[Annotated[float, Field(ge=0, le=1)]] = Field([0.6, 0.6, 0.6], min_length=3, max_length=3)


class WindSpec(Strict):
    """Mean wind (ArduPilot SITL's SIM_WIND_SPD / SIM_WIND_DIR) plus gusts (sim/wind.py).

    speed_mps blowing FROM from_deg (clockwise from north); gust_mps: standard deviation of
    the horizontal gust (Dryden-like, correlated over L / airspeed); gust_tau_s: a fixed
    correlation time instead (None: Dryden).
    """

    speed_mps: float = Field(0.0, ge=0, le=30)
    from_deg: float = 0.0
    gust_mps: float = Field(0.0, ge=0, le=30)
    gust_tau_s: float | None = Field(None, gt=0, le=600)


class GpsSpec(Strict):
    """The simulated GNSS receiver (sim/sensors.py): a drifting bias plus jitter, fixes at
    rate_hz that are lag_s old. Defaults: a perfect receiver; examples/world.yaml has a
    u-blox M8/M9-like one.

    drift_m: standard deviation of the bias per horizontal axis (first-order Gauss-Markov,
    correlation time drift_tau_s); noise_m: white noise of one fix per axis; rate_hz
    (SIM_GPS1_HZ); lag_s (SIM_GPS1_LAG_MS); h_acc_m: the accuracy the receiver reports.
    """

    drift_m: float = Field(0.0, ge=0, le=20)
    drift_tau_s: float = Field(60.0, gt=0, le=3600)
    noise_m: float = Field(0.0, ge=0, le=10)
    rate_hz: float = Field(5.0, ge=1, le=50)
    lag_s: float = Field(0.1, ge=0, le=1)
    h_acc_m: float = Field(0.3, gt=0, le=100)


class QuadSpec(Strict):
    """The simulated quadcopter's airframe (X configuration, FRD body).

    Defaults are a 1.5 kg, 0.46 m (motor to motor) quad like ArduPilot's SITL
    Iris: thrust/weight about 2.2, so it can climb, tilt 30 deg and hold.
    """

    mass_kg: PositiveFloat = 1.5
    inertia_kgm2: list[PositiveFloat] = Field([0.021, 0.021, 0.037], min_length=3, max_length=3)
    arm_length_m: PositiveFloat = 0.23
    max_thrust_per_motor_n: PositiveFloat = 8.0
    motor_time_constant_s: float = Field(0.03, gt=0, le=0.5)
    yaw_torque_per_thrust_m: PositiveFloat = 0.016
    drag_n_per_mps: float = Field(0.25, ge=0)
    size_m: list[PositiveFloat] = Field([0.35, 0.35, 0.1], min_length=3, max_length=3)

    @model_validator(mode="after")
    def _can_hover(self) -> QuadSpec:
        if 4 * self.max_thrust_per_motor_n < 1.2 * self.mass_kg * 9.80665:
            raise ValueError("4 x max_thrust_per_motor_n must be at least 1.2 x the weight (mass_kg x 9.81) to fly")
        return self


class SimSpec(Strict):
    """How the embedded simulator behaves (ArduCopter-like timing and parameters).

    boot_s: sim seconds before the vehicle accepts mode changes and arming
    (GPS 3D fix, home set). ekf_ready_s: when the EKF starts using GPS; a
    take-off before it FAILs like ArduCopter's. WPNAV-like speeds in m/s,
    acceleration m/s^2, radius m. rtl_alt_m: RTL climbs to this height above
    home first (RTL_ALT). fs_gcs_enable: 0 off, 1 RTL (FS_GCS_ENABLE) after
    fs_gcs_timeout_s without a ground-station HEARTBEAT.
    """

    boot_s: float = Field(20.0, ge=0, le=600)
    ekf_ready_s: float = Field(40.0, ge=0, le=600)
    physics_hz: float = Field(240.0, ge=100, le=1000)
    sysid: int = Field(1, ge=1, le=255)
    wpnav_speed_mps: float = Field(5.0, gt=0, le=20)
    wpnav_speed_up_mps: float = Field(2.5, gt=0, le=10)
    wpnav_speed_dn_mps: float = Field(1.5, gt=0, le=10)
    wpnav_accel_mps2: float = Field(2.5, gt=0, le=10)
    wpnav_radius_m: float = Field(2.0, gt=0, le=100)
    angle_max_deg: float = Field(30.0, ge=10, le=80)
    yaw_rate_deg_s: float = Field(60.0, gt=0, le=360)
    land_speed_mps: float = Field(0.5, gt=0, le=5)
    land_alt_low_m: float = Field(10.0, ge=0, le=100)
    rtl_alt_m: float = Field(15.0, ge=0, le=300)
    rtl_loiter_s: float = Field(5.0, ge=0, le=300)
    disarm_delay_s: float = Field(10.0, ge=0, le=127)
    fs_gcs_enable: Literal[0, 1] = 0
    fs_gcs_timeout_s: float = Field(5.0, gt=0, le=120)
    wp_yaw_behavior: Literal[0, 1, 2, 3] = 2
    precland_enabled: bool = True
    quad: QuadSpec = QuadSpec()

    @model_validator(mode="after")
    def _order(self) -> SimSpec:
        if self.ekf_ready_s < self.boot_s:
            raise ValueError("ekf_ready_s must not be earlier than boot_s")
        return self


class WorldConfig(Strict):
    home: HomeSpec = HomeSpec()
    markers: list[WorldMarker] = []
    distractors: list[Distractor] = []
    wind: WindSpec = WindSpec()
    gps: GpsSpec = GpsSpec()
    #: older world files: a bias of this standard deviation (30 s correlation), no jitter, no lag;
    #: only when `gps` is not given
    gps_noise_m: float | None = Field(None, ge=0, le=20)
    seed: int = Field(0, ge=0)
    ground_texture: Literal["grass", "checker", "plain"] = "grass"
    renderer: Literal["fast", "tiny"] = "fast"
    camera_hfov_deg: float = Field(60.0, gt=1, lt=179)
    camera_width: int = Field(640, gt=0, le=8192)   # rendered every frame: 8K is plenty
    camera_height: int = Field(480, gt=0, le=8192)
    camera_rate_hz: float = Field(10.0, gt=0, le=120)
    #: frames are delivered this long after they were taken (their time_s is the capture time)
    camera_latency_s: float = Field(0.0, ge=0, le=2)
    camera_distortion: list[float] = [0.0, 0.0, 0.0, 0.0, 0.0]
    sim: SimSpec = SimSpec()

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    @model_validator(mode="after")
    def _legacy_gps_noise(self) -> WorldConfig:
        if self.gps_noise_m is not None and "gps" not in self.model_fields_set and self.gps_noise_m > 0:
            object.__setattr__(self, "gps", GpsSpec(drift_m=self.gps_noise_m, drift_tau_s=30.0, lag_s=0.0))
        return self

    @field_validator("camera_distortion")
    @classmethod
    def _distortion(cls, v: list[float]) -> list[float]:
        if len(v) not in (4, 5, 8):
            raise ValueError(f"expected 4, 5 or 8 OpenCV coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {len(v)}")
        if not all(math.isfinite(x) for x in v):
            raise ValueError("coefficients must be finite numbers")
        return v


def load_world(path: str | Path) -> WorldConfig:
    return load_model(WorldConfig, path, "world")


# ---------------------------------------------------------------------------
# mission: the fly mission (issue: fly). Schema owned by markercli/fly.py's author.
# ---------------------------------------------------------------------------


class SearchArea(Strict):
    """A rectangle for the lawnmower search, metres north/east of home."""

    north_min_m: float = -10.0
    north_max_m: float = 10.0
    east_min_m: float = -10.0
    east_max_m: float = 10.0

    @model_validator(mode="after")
    def _order(self) -> SearchArea:
        if self.north_max_m <= self.north_min_m or self.east_max_m <= self.east_min_m:
            raise ValueError("north_max_m/east_max_m must be larger than north_min_m/east_min_m")
        return self


class StateTimeouts(Strict):
    """Longest time (vehicle seconds) each state of `markercli fly` may take."""

    connect_s: PositiveFloat = 60.0
    takeoff_s: PositiveFloat = 60.0
    search_s: PositiveFloat = 300.0
    approach_gps_s: PositiveFloat = 60.0
    approach_visual_s: PositiveFloat = 90.0
    align_s: PositiveFloat = 30.0
    descend_s: PositiveFloat = 60.0
    land_s: PositiveFloat = 90.0
    reacquire_s: PositiveFloat = 30.0
    rtl_s: PositiveFloat = 120.0


SafeAction = Literal["hold", "rtl", "land", "loiter"]


class MissionConfig(Strict):
    """mission.yaml: the search-and-approach mission of `markercli fly` (thesis ch. 5 defaults).

    Lengths metres, angles degrees, times vehicle seconds.
    """

    altitude_m: PositiveFloat = 4.0
    pattern: Literal["square", "lawnmower"] = "square"
    square_side_m: PositiveFloat = 8.0
    area: SearchArea = SearchArea()
    footprint_overlap: float = Field(0.3, ge=0, lt=0.95)
    speed_mps: PositiveFloat = 2.0
    confirm_frames: int = Field(3, ge=1, le=100)
    gate_m: PositiveFloat = 1.0
    tolerance_m: PositiveFloat = 0.10
    yaw_tolerance_deg: PositiveFloat = 3.0
    final_altitude_m: PositiveFloat = 2.0
    max_step_m: PositiveFloat = 3.0
    settle_s: float = Field(1.5, ge=0)
    land: bool = False
    link_timeout_s: PositiveFloat = 3.0
    #: safe actions (hold: BRAKE then GUIDED position hold; rtl; land; loiter: needs a pilot's throttle)
    failsafe: SafeAction = "hold"
    on_interrupt: SafeAction = "hold"
    on_abort: SafeAction = "hold"
    max_distance_m: PositiveFloat = 100.0
    min_altitude_m: float = Field(1.0, ge=0)
    max_altitude_m: PositiveFloat = 120.0
    lost_frames: int = Field(10, ge=1)
    timeouts: StateTimeouts = StateTimeouts()

    @model_validator(mode="after")
    def _heights(self) -> MissionConfig:
        if self.final_altitude_m > self.altitude_m:
            raise ValueError("final_altitude_m must not be above altitude_m")
        if self.min_altitude_m > self.final_altitude_m and not self.land:
            raise ValueError("min_altitude_m must not be above final_altitude_m")
        if self.min_altitude_m > self.altitude_m:
            raise ValueError("min_altitude_m must not be above altitude_m")
        if self.altitude_m > self.max_altitude_m:
            raise ValueError(f"altitude_m {self.altitude_m:g} is above max_altitude_m {self.max_altitude_m:g}")
        reach = self.search_reach_m()
        if reach > self.max_distance_m:
            raise ValueError(f"the {self.pattern} search reaches {reach:.1f} m from home, beyond "
                             f"max_distance_m {self.max_distance_m:g}: the fence cannot hold it")
        return self

    def search_reach_m(self) -> float:
        """Farthest distance from home (m) the search pattern can take the vehicle: the
        square's corners, or the lawnmower area's farthest corner."""
        if self.pattern == "square":
            return self.square_side_m / 2.0 * math.sqrt(2.0)
        a = self.area
        return max(math.hypot(n, e) for n in (a.north_min_m, a.north_max_m) for e in (a.east_min_m, a.east_max_m))


def load_mission(path: str | Path) -> MissionConfig:
    return load_model(MissionConfig, path, "mission")


# ---------------------------------------------------------------------------
# project file (markercli.yaml) and discovery.
# ---------------------------------------------------------------------------

#: file kinds a project can name, and their default file names in the current folder
FILE_KINDS: dict[str, str] = {
    "camera": "camera.yaml",
    "markers": "markers.yaml",
    "target": "target.yaml",
    "vehicle": "vehicle.yaml",
    "mission": "mission.yaml",
    "world": "world.yaml",
}


class ProjectConfig(Strict):
    """markercli.yaml: which files to use, and per-command option defaults.

    `defaults` maps a command path ("calibrate", "detect", "gen marker", ...)
    to option values by option name (as in --help, with - or _), e.g.
    ``defaults: {calibrate: {output: camera.yaml, every: 10}}``.
    """

    camera: str | None = None
    markers: str | None = None
    target: str | None = None
    vehicle: str | None = None
    mission: str | None = None
    world: str | None = None
    defaults: dict[str, dict[str, Any]] = {}


@dataclass
class Project:
    """A loaded project: where its files are. `root` is the folder paths are relative to."""

    root: Path
    config: ProjectConfig = field(default_factory=ProjectConfig)
    source: Path | None = None

    def path_for(self, kind: str, flag: str | Path | None = None) -> Path | None:
        """The file of `kind` to use: the flag, else the project's entry, else
        ./<kind>.yaml if it exists, else None."""
        if flag is not None:
            return Path(flag)
        named = getattr(self.config, kind)
        if named is not None:
            p = Path(named)
            return p if p.is_absolute() else self.root / p
        default = self.root / FILE_KINDS[kind]
        return default if default.exists() else None

    def require(self, kind: str, flag: str | Path | None = None, flag_name: str | None = None) -> Path:
        """Like :meth:`path_for`, but a missing file is an error naming how to supply it."""
        p = self.path_for(kind, flag)
        if p is None:
            raise ConfigError(
                f"no {kind} file: give --{flag_name or kind} FILE, set '{kind}:' in markercli.yaml, "
                f"or put a {FILE_KINDS[kind]} in {self.root}"
            )
        if not p.exists():
            how = f"--{flag_name or kind}" if flag is not None else (
                f"'{kind}:' in {self.source}" if getattr(self.config, kind) else "the default name")
            raise ConfigError(f"{p}: {kind} file not found (from {how})")
        return p


def load_project(config: str | Path | None = None, cwd: str | Path | None = None) -> Project:
    """The project: `config` if given, else ./markercli.yaml if present, else defaults."""
    root = Path(cwd) if cwd is not None else Path.cwd()
    if config is not None:
        p = Path(config)
        if not p.exists():
            raise ConfigError(f"{p}: project file not found (from --config)")
        return Project(root=p.parent.resolve(), config=load_model(ProjectConfig, p, "project"), source=p)
    p = root / "markercli.yaml"
    if p.exists():
        return Project(root=root, config=load_model(ProjectConfig, p, "project"), source=p)
    return Project(root=root)
