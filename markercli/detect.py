"""Marker detection and pose: ids and corners from OpenCV's ArUco detector,
the pose of each marker in the camera frame, and what a drone needs from it
(the marker's offset in the body frame, its bearing, the heading change that
aligns the body with the marker).

Frames (see markercli.frames): camera = OpenCV (x right, y down, z forward),
body = FRD, marker = x right, y toward the printed top, z out of the print.
Lengths are metres, angles radians inside, degrees in :class:`Detection`'s
``*_deg`` fields and its JSON.

Detection. A backend (:mod:`markercli.backends`: OpenCV's ArUco detector or
the AprilTag 3 library, picked from the family unless the markers file's
``detector.backend`` or the caller says otherwise) gives ids and corners in
our order; both feed the same pose code.

Pose. ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)`` returns the two
planar solutions; near face-on, and at a few metres, the wrong one (the
marker mirrored about the line of sight) can have the lower reprojection
error. The default ``pose_prior="auto"`` uses the flat prior only where it
holds: the vehicle's (roll, pitch) is given and the markers lie flat
(markers.yaml ``on_ground``, the default); it then takes the solution whose
marker +Z is closest to the world's up. Otherwise (no attitude, or markers
on walls and stands) it takes the solution with the lower reprojection
error. ``"flat"`` forces the flat prior (the body's up axis without an
attitude). ``ambiguity`` is the ratio of the lower to the higher
reprojection error of the two, in [0, 1]; ``pose_ambiguous`` is set when it
is at least :data:`AMBIGUOUS_RATIO` and the prior could not decide (near 1
the image alone cannot tell the two apart).

Boards (markers.yaml ``boards``): the markers of a grid board or a ChArUco
board give one pooled pose (one :class:`Detection` with ``board`` set). The
board frame is re-centred like a marker's: origin at the board centre, x to
the right, y toward the printed top, z out of the print.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from markercli import backends, dictionaries, frames
from markercli.config import Camera, CharucoBoardSpec, GridBoardSpec, MarkersConfig, VehicleConfig, charuco_board

_UP_NED = np.array([0.0, 0.0, -1.0])

#: lower / higher reprojection error of the two IPPE solutions from which a pose
#: chosen by the lower error alone is reported as ambiguous
AMBIGUOUS_RATIO = 0.5

POSE_PRIORS = ("auto", "flat", "lowest_error")


@dataclass
class Detection:
    """One detected marker (or one board), and its pose when a camera is known.

    id: marker id (for a board: its ``first_id``). dictionary: canonical
    dictionary name (or the custom dictionary file). corners_px: (4, 2) image
    corners, pixel centres at integers (OpenCV), in the order top-left,
    top-right, bottom-right, bottom-left of the printed marker (for AprilTag
    families of the official image, whichever backend); for a board, its
    outline projected with the pose.
    size_m: marker side (None for a board).

    With a camera: rvec, tvec (3,): OpenCV pose, marker -> camera, metres.
    reprojection_error_px: RMS of the chosen solution. distance_m: |tvec|.
    marker_offset_frd_m (3,): marker centre in the body FRD frame
    [forward, right, down], through the camera mount and its offset.
    bearing_deg: atan2(right, forward) of that offset (clockwise, 0 ahead).
    yaw_to_align_deg: heading change in (-180, 180], clockwise positive,
    after which the body forward axis points along the marker's +X.
    euler_zyx_deg: {yaw, pitch, roll} of the thesis's FLU body relative to
    the marker (thesis eqs. 4.3.1-4.3.5). quaternion_wxyz (4,): the same
    rotation R_marker_flu. ambiguity: lower / higher reprojection error of
    the two IPPE solutions. pose_ambiguous: the chosen pose could be the
    mirror one (see the module docstring). R_body_marker (3, 3): marker axes
    in the body.

    From the detector: refined (the corner refinement ran and held: OpenCV's
    sub-pixel step, or AprilTag's edge refinement; False: OpenCV's whole-pixel
    corners, or AprilTag's line-fit corners with refine_edges off),
    decision_margin and hamming (AprilTag backend; None from OpenCV), backend.
    """

    id: int
    dictionary: str
    corners_px: NDArray[np.float64]
    size_m: float | None = None
    board: str | None = None
    marker_ids: list[int] | None = None
    tvec: NDArray[np.float64] | None = None
    reprojection_error_px: float | None = None
    distance_m: float | None = None
    marker_offset_frd_m: NDArray[np.float64] | None = None
    bearing_deg: float | None = None
    yaw_to_align_deg: float | None = None
    ambiguity: float | None = None
    pose_ambiguous: bool | None = None
    refined: bool | None = None
    decision_margin: float | None = None
    hamming: int | None = None
    backend: str | None = None
    R_cam_marker: NDArray[np.float64] | None = field(default=None, repr=False)
    _R_body_cam: NDArray[np.float64] | None = field(default=None, repr=False, compare=False)
    _R_flu_cam: NDArray[np.float64] | None = field(default=None, repr=False, compare=False)
    _rvec: NDArray[np.float64] | None = field(default=None, repr=False, compare=False)
    _euler: dict[str, float] | None = field(default=None, repr=False, compare=False)
    _quat: NDArray[np.float64] | None = field(default=None, repr=False, compare=False)

    @property
    def has_pose(self) -> bool:
        return self.tvec is not None

    # Rotations in other forms are derived on first use: a flight loop reads
    # the offset and yaw_to_align_deg, and never pays for these.
    @property
    def rvec(self) -> NDArray[np.float64] | None:
        """OpenCV Rodrigues vector (3,) of R_cam_marker (marker -> camera)."""
        if self._rvec is None and self.R_cam_marker is not None:
            self._rvec = frames.rvec_from_R(self.R_cam_marker)
        return self._rvec

    @property
    def R_body_marker(self) -> NDArray[np.float64] | None:
        """(3, 3) marker axes in the FRD body frame."""
        return None if self.R_cam_marker is None else self._R_body_cam @ self.R_cam_marker

    @property
    def R_marker_flu(self) -> NDArray[np.float64] | None:
        """(3, 3) thesis eq. 4.3.1: the FLU body relative to the marker."""
        if self.R_cam_marker is None:
            return None
        return frames.R_marker_flu_thesis(self.R_cam_marker, self._R_flu_cam)

    @property
    def euler_zyx_deg(self) -> dict[str, float] | None:
        if self._euler is None and self.R_cam_marker is not None:
            yaw, pitch, roll = frames.euler_zyx_from_R(self.R_marker_flu)
            self._euler = {"yaw": math.degrees(yaw), "pitch": math.degrees(pitch), "roll": math.degrees(roll)}
        return self._euler

    @property
    def quaternion_wxyz(self) -> NDArray[np.float64] | None:
        if self._quat is None and self.R_cam_marker is not None:
            self._quat = frames.quat_wxyz_from_R(self.R_marker_flu)
        return self._quat

    def to_json(self) -> dict[str, Any]:
        """The CLI's JSON object for this detection (field names are a contract;
        pose fields are null without a camera calibration)."""

        def vec(a, nd=6):
            return None if a is None else [round(x, nd) for x in np.asarray(a, dtype=float).ravel().tolist()]

        def num(x, nd=4):
            return None if x is None else round(float(x), nd)

        d: dict[str, Any] = {
            "id": int(self.id),
            "dictionary": self.dictionary,
            "corners_px": [[round(u, 3), round(v, 3)] for u, v in self.corners_px.tolist()],
            "size_m": self.size_m,
            "refined": self.refined,
            "decision_margin": num(self.decision_margin, 2),
            "hamming": self.hamming,
            "backend": self.backend,
        }
        if self.board is not None:
            d["board"] = self.board
            d["marker_ids"] = [int(i) for i in (self.marker_ids or [])]
        d.update(
            rvec=vec(self.rvec),
            tvec=vec(self.tvec),
            reprojection_error_px=num(self.reprojection_error_px),
            distance_m=num(self.distance_m, 5),
            marker_offset_frd_m=vec(self.marker_offset_frd_m, 5),
            bearing_deg=num(self.bearing_deg, 3),
            yaw_to_align_deg=num(self.yaw_to_align_deg, 3),
            euler_zyx_deg=None if self.euler_zyx_deg is None
            else {k: round(float(v), 3) for k, v in self.euler_zyx_deg.items()},
            quaternion_wxyz=vec(self.quaternion_wxyz),
            ambiguity=num(self.ambiguity),
            pose_ambiguous=self.pose_ambiguous,
        )
        return d


@dataclass
class _Board:
    spec: GridBoardSpec | CharucoBoardSpec
    board: Any  # cv2.aruco.GridBoard | cv2.aruco.CharucoBoard
    ids: frozenset[int]
    centre: NDArray[np.float64]  # (2,) board centre in OpenCV's board frame (x right, y down)
    outline: NDArray[np.float64]  # (4, 3) board outline in our (re-centred) board frame
    charuco: Any = None  # cv2.aruco.CharucoDetector


def _board_of(spec: GridBoardSpec | CharucoBoardSpec, dictionary: cv2.aruco.Dictionary, n_dict: int) -> _Board:
    from markercli.errors import ConfigError

    if isinstance(spec, GridBoardSpec):
        n = spec.markers_x * spec.markers_y
        ids = np.arange(spec.first_id, spec.first_id + n, dtype=np.int32)
        board = cv2.aruco.GridBoard((spec.markers_x, spec.markers_y), spec.marker_size_m, spec.separation_m,
                                    dictionary, ids)
        w = spec.markers_x * spec.marker_size_m + (spec.markers_x - 1) * spec.separation_m
        h = spec.markers_y * spec.marker_size_m + (spec.markers_y - 1) * spec.separation_m
        charuco = None
    else:
        board = charuco_board(spec, dictionary, first_id=spec.first_id)
        ids = np.asarray(board.getIds()).ravel()
        w, h = spec.squares_x * spec.square_size_m, spec.squares_y * spec.square_size_m
        charuco = cv2.aruco.CharucoDetector(board)
    if ids[-1] >= n_dict:
        raise ConfigError(f"board '{spec.name}' needs marker ids {ids[0]} to {ids[-1]} but the dictionary "
                          f"has ids 0 to {n_dict - 1}")
    outline = np.array([[-w / 2, h / 2, 0.0], [w / 2, h / 2, 0.0], [w / 2, -h / 2, 0.0], [-w / 2, -h / 2, 0.0]])
    return _Board(spec, board, frozenset(int(i) for i in ids), np.array([w / 2, h / 2]), outline, charuco)


class MarkerDetector:
    """Detects markers in images and estimates their pose.

    markers: what to look for (dictionary, per-id sizes, boards, ``detector:``
    backend / preset / parameters). camera: the calibration (None: ids and
    corners only). vehicle: the camera mount (None: the thesis's
    down-looking camera, image top toward the nose). backend, preset:
    override markers.detector ("auto" | "opencv" | "apriltag"; "default" |
    "small" | "fast"). refine_subpix=False: no corner refinement (OpenCV's
    sub-pixel step, AprilTag's refine_edges; detections say refined: false). tracking: for video, search a region around the last
    detections first and fall back to the full frame (a full-frame search
    at least every `full_every` frames finds markers that enter the view).
    aruco3: OpenCV's ArUco3 candidate search on a downscaled image
    (useAruco3Detection); markers shorter than `aruco3_min_ratio` of the
    image's larger side are then missed. params: OpenCV DetectorParameters
    to use as they are (OpenCV backend).
    pose_prior: "auto", "flat" or "lowest_error" (see the module docstring).
    With the flat prior, the flat solution is still dropped when its
    reprojection error exceeds both `flat_reject_ratio` times the other's
    and `flat_reject_px`: the corners then rule it out. pose_backend: "ippe"
    (the IPPE closed form below, on corners undistorted once per frame;
    fast) or "opencv" (cv2.solvePnPGeneric per marker; the reference, same
    result). Reprojection errors of the "ippe" backend are measured on the
    undistorted image plane (times sqrt(fx * fy)); OpenCV's on the image.
    """

    def __init__(
        self,
        markers: MarkersConfig,
        camera: Camera | None = None,
        vehicle: VehicleConfig | None = None,
        refine_subpix: bool = True,
        tracking: bool = False,
        *,
        backend: str | None = None,
        preset: str | None = None,
        aruco3: bool = False,
        aruco3_min_ratio: float = 0.03,
        pose_prior: str = "auto",
        full_every: int = 15,
        pose_backend: str = "ippe",
        flat_reject_ratio: float = 4.0,
        flat_reject_px: float = 0.5,
        params: cv2.aruco.DetectorParameters | None = None,
    ):
        from markercli.errors import InputError

        if pose_prior not in POSE_PRIORS:
            raise InputError(f"pose prior '{pose_prior}' is not one of: {', '.join(POSE_PRIORS)}")
        self.markers = markers
        self.camera = camera
        self.vehicle = vehicle or VehicleConfig()
        self.tracking = tracking
        self.full_every = max(1, int(full_every))
        self.pose_prior = pose_prior
        if pose_backend not in ("ippe", "opencv"):
            raise InputError(f"pose backend '{pose_backend}' is not one of: ippe, opencv")
        self.pose_backend = pose_backend
        self.flat_reject_ratio = float(flat_reject_ratio)
        self.flat_reject_px = float(flat_reject_px)
        self.dictionary_name = dictionaries.canonical_name(markers.dictionary)
        self.backend = self._make_backend(markers, backend, preset, refine_subpix, aruco3, aruco3_min_ratio, params)
        self.backend_name = self.backend.name
        # OpenCV's dictionary and parameters (boards, benches); None with the AprilTag backend
        self.dictionary = getattr(self.backend, "aruco_dictionary", None)
        self.params = getattr(self.backend, "params", None)
        if markers.boards:
            if self.dictionary is None:
                raise InputError(f"boards need the opencv detector; {self.dictionary_name} with boards: set "
                                 "detector backend opencv")
            n_dict = int(self.dictionary.bytesList.shape[0])
            self.boards = [_board_of(spec, self.dictionary, n_dict) for spec in markers.boards]
        else:
            self.boards = []
        self._board_of_id = {i: b for b in self.boards for i in b.ids}

        R_body_cam = self.vehicle.R_body_cam_matrix()
        self.R_body_cam = R_body_cam
        self.cam_offset_frd_m = np.asarray(self.vehicle.camera_offset_frd_m, dtype=float)
        self.R_flu_cam = frames.R_flu_frd @ R_body_cam
        # the camera's view of "up" for a level vehicle; attitude-dependent otherwise
        up_level = R_body_cam.T @ _UP_NED
        flat_level = pose_prior == "flat"
        self._ctx_level = (up_level, R_body_cam.copy(), up_level.tolist(), R_body_cam[:2].ravel().tolist(), flat_level)
        self._Rb = R_body_cam.ravel().tolist()
        self._ob = self.cam_offset_frd_m.tolist()
        if camera is not None:
            self._K = np.ascontiguousarray(camera.K, dtype=np.float64)
            self._dist = np.ascontiguousarray(camera.dist, dtype=np.float64).reshape(-1, 1)
            self._f_px = math.sqrt(camera.fx * camera.fy)
        self._unit_square = frames.marker_object_points(1.0)
        self._last_box: tuple[int, int, int, int] | None = None
        self._last_count = 0
        self._since_full = 0
        self.last_found: backends.Found | None = None
        self.stats = {"frames": 0, "roi_hits": 0, "full_searches": 0}

    @staticmethod
    def _make_backend(markers, backend, preset, refine_subpix, aruco3, aruco3_min_ratio, params):
        cfg = markers.detector
        name = dictionaries.canonical_name(markers.dictionary)
        which = backend or cfg.backend
        if markers.boards and which == "auto":
            which = "opencv"  # boards are OpenCV's layouts
        which = backends.resolve_backend(which, name)
        overrides = (cfg.opencv if which == "opencv" else cfg.apriltag).model_dump()
        if not refine_subpix and params is None:  # --no-subpix: OpenCV's refinement or AprilTag's edge refinement off
            overrides["corner_refinement" if which == "opencv" else "refine_edges"] = "none" if which == "opencv" else False
        aruco = dictionaries.get_dictionary(markers.dictionary) if which == "opencv" else None
        be = backends.make_backend(name, which, preset or cfg.preset, overrides, aruco=aruco, detector_params=params)
        if aruco3 and which == "opencv":
            # ArUco3 (Romero-Ramirez et al. 2018): find candidates on an image scaled so
            # that the smallest marker wanted (aruco3_min_ratio of the image's larger
            # side) is minSideLengthCanonicalImg pixels long
            be.params.useAruco3Detection = True
            be.params.minMarkerLengthRatioOriginalImg = float(aruco3_min_ratio)
            be.detector = cv2.aruco.ArucoDetector(be.aruco_dictionary, be.params)
        return be

    # ------------------------------------------------------------------ detection

    def reset_tracking(self) -> None:
        """Forget the last detections (call between unrelated videos)."""
        self._last_box = None
        self._last_count = 0

    def find(self, image: NDArray[np.uint8]) -> backends.Found:
        """The backend's markers in `image` (grey or BGR), with tracking when enabled."""
        self.stats["frames"] += 1
        if self.tracking and self._last_box is not None and self._since_full < self.full_every:
            x0, y0, x1, y1 = self._last_box
            found = self.backend.detect(image[y0:y1, x0:x1])
            if len(found.ids) and len(found.ids) >= self._last_count:
                found = found.shifted(x0, y0)
                self._since_full += 1
                self.stats["roi_hits"] += 1
                self._remember(found.corners, image.shape)
                self.last_found = found
                return found
        found = self.backend.detect(image)
        self.stats["full_searches"] += 1
        self._since_full = 0
        if self.tracking:
            self._remember(found.corners, image.shape)
        self.last_found = found
        return found

    def detect_corners(self, image: NDArray[np.uint8]) -> tuple[tuple, NDArray[np.int32] | None]:
        """Corners and ids in OpenCV's container shapes (corners: tuple of (1, 4, 2)
        float32 in our order, ids: (N, 1) int32 or None)."""
        f = self.find(image)
        if not f.ids:
            return (), None
        return (tuple(c.reshape(1, 4, 2).astype(np.float32) for c in f.corners),
                np.array(f.ids, dtype=np.int32).reshape(-1, 1))

    def why_nothing(self, image: NDArray[np.uint8], check_other_families: bool = True) -> str:
        """Why the last frame gave no markers, in one line: the candidates the
        backend rejected and, when asked, which other families decode markers
        in `image` (``0 markers of DICT_6X6_250; 19 candidate(s) rejected; 2
        decode as tag36h11 (ids 85, 144)``). Costs a detection per family."""
        n_rej = self.last_found.n_candidates_rejected if self.last_found is not None else 0
        line = f"0 markers of {self.dictionary_name}; {n_rej} candidate(s) rejected"
        if not check_other_families:
            return line
        others = backends.other_families(image, self.dictionary_name)
        if others:
            return line + "; " + "; ".join(
                f"{len(ids)} decode as {fam} (id{'s' if len(ids) > 1 else ''} {', '.join(map(str, ids[:8]))}"
                f"{', ...' if len(ids) > 8 else ''})" for fam, ids in others[:3])
        return line + ("; no other family decodes them" if n_rej else "")

    def _remember(self, corners, shape) -> None:
        if not len(corners):
            self._last_box, self._last_count = None, 0
            return
        pts = np.asarray(corners).reshape(-1, 2)
        (x0, y0), (x1, y1) = pts.min(axis=0), pts.max(axis=0)
        margin = max(0.6 * max(x1 - x0, y1 - y0), 24.0)
        h, w = shape[:2]
        self._last_box = (max(0, int(x0 - margin)), max(0, int(y0 - margin)),
                          min(w, int(x1 + margin) + 1), min(h, int(y1 + margin) + 1))
        self._last_count = len(corners)

    def _detection(self, found: backends.Found, k: int) -> Detection:
        mid = found.ids[k]
        return Detection(mid, self.dictionary_name, found.corners[k], size_m=self.markers.size_of(mid),
                         refined=found.refined[k], decision_margin=found.margin[k], hamming=found.hamming[k],
                         backend=self.backend_name)

    def detect(self, image: NDArray[np.uint8], attitude_rad: tuple[float, float] | None = None) -> list[Detection]:
        """Markers (and boards) in `image` ((H, W) grey or (H, W, 3) BGR uint8).

        attitude_rad: the vehicle's (roll, pitch) in radians when known; it
        picks the flat-marker pose solution (markers on the ground) and levels
        yaw_to_align_deg. With a camera, the image size must match the
        calibration. Markers without a size (markers.yaml has no size_m) get
        ids and corners and no pose.
        """
        if self.camera is not None:
            h, w = image.shape[:2]
            if (w, h) != (self.camera.width, self.camera.height):
                self.camera.check_image_size(w, h)
        found = self.find(image)
        if not found.ids:
            return []
        ids_list = found.ids
        if self.camera is None:
            return [self._detection(found, k) for k in range(len(ids_list))]
        ctx = self._frame_context(attitude_rad)
        dets: list[Detection] = []
        pooled: dict[int, list[int]] = {}
        singles = []
        for k, marker_id in enumerate(ids_list):
            board = self._board_of_id.get(marker_id)
            if board is None:
                singles.append(k)
            else:
                pooled.setdefault(id(board), []).append(k)
        sized = [k for k in singles if self.markers.size_of(ids_list[k]) is not None]
        dets.extend(self._detection(found, k) for k in singles if self.markers.size_of(ids_list[k]) is None)
        if sized:
            pts = found.corners[sized]
            if self.pose_backend == "opencv":
                for j, k in enumerate(sized):
                    det = self._detection(found, k)
                    self._marker_pose(det, pts[j], ctx)
                    dets.append(det)
            else:
                und = cv2.undistortPoints(pts.reshape(-1, 1, 2), self._K, self._dist).reshape(-1, 8).tolist()
                for j, k in enumerate(sized):
                    det = self._detection(found, k)
                    self._fast_pose(det, und[j], ctx)
                    dets.append(det)
        if pooled:
            # boards are OpenCV's layouts: OpenCV's corner order
            order = [2, 3, 0, 1] if getattr(self.backend, "official", False) else [0, 1, 2, 3]
            for board in self.boards:
                ks = pooled.get(id(board))
                if ks:
                    corners = [found.corners[k][order].reshape(1, 4, 2).astype(np.float32) for k in ks]
                    det = self._board_pose(board, image, corners,
                                           np.array([ids_list[k] for k in ks], dtype=np.int32).reshape(-1, 1), ctx)
                    if det is not None:
                        dets.append(det)
        return dets

    # ------------------------------------------------------------------ pose

    def pose_from_corners(self, corners_px, marker_id: int,
                          attitude_rad: tuple[float, float] | None = None) -> Detection:
        """The Detection (with pose) of a single marker from its (4, 2) image
        corners in OpenCV order; needs a camera."""
        if self.camera is None:
            from markercli.errors import InputError

            raise InputError("pose needs a camera calibration")
        c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
        det = Detection(int(marker_id), self.dictionary_name, c, size_m=self.markers.size_of(int(marker_id)))
        if det.size_m is None:
            return det
        ctx = self._frame_context(attitude_rad)
        if self.pose_backend == "opencv":
            self._marker_pose(det, c, ctx)
        else:
            und = cv2.undistortPoints(c.reshape(-1, 1, 2), self._K, self._dist).reshape(8).tolist()
            self._fast_pose(det, und, ctx)
        return det

    def _frame_context(self, attitude_rad) -> tuple:
        """Per-frame constants: "up" in the camera frame (3,), R_level_cam (3, 3)
        (camera -> heading-aligned level frame) for yaw_to_align, both as
        plain floats for the fast path, and whether the flat prior applies."""
        if attitude_rad is None:
            return self._ctx_level
        roll, pitch = attitude_rad
        R_level_cam = frames.R_level_body_from_attitude(roll, pitch) @ self.R_body_cam
        # the level frame's z is down, so "up" in the camera is -(third row of R_level_cam)
        up = -R_level_cam[2]
        flat = self.pose_prior == "flat" or (self.pose_prior == "auto" and self.markers.on_ground)
        return up, R_level_cam, up.tolist(), R_level_cam[:2].ravel().tolist(), flat

    def _fast_pose(self, det: Detection, c8: list[float], ctx) -> None:
        """Pose from undistorted normalised corners `c8` (8 floats) with the
        float IPPE; same choice rule as :meth:`_choose`."""
        (Ra, ta, ea), (Rb, tb, eb) = ippe_square(c8)
        u0, u1, u2 = ctx[2]
        za = Ra[2] * u0 + Ra[5] * u1 + Ra[8] * u2
        zb = Rb[2] * u0 + Rb[5] * u1 + Rb[8] * u2
        hi = ea if ea > eb else eb
        ambiguity = (eb if ea > eb else ea) / hi if hi > 0 else 1.0
        flat = ctx[4]
        if not flat:
            first = ea <= eb
        else:
            first = za >= zb
            e_i, e_j = (ea, eb) if first else (eb, ea)
            if e_i > self.flat_reject_ratio * e_j and e_i * self._f_px > self.flat_reject_px:
                first = not first
        R, t, e = (Ra, ta, ea) if first else (Rb, tb, eb)
        ambiguous = False
        if not flat:
            # IPPE is a closed form, not the least-squares pose: with no prior to pick the
            # solution, polish it (real upright tags, bench/real_photos.py: turn error near
            # face-on halved). The flat prior keeps the closed form (bench/pose_accuracy.py,
            # and the flight loop's time)
            R, t, e = self._polish(c8, R, t)
        if not flat and ambiguity >= AMBIGUOUS_RATIO:
            # near face-on both IPPE solutions often polish to the same pose: then it is not ambiguous
            R2, t2, e2 = self._polish(c8, *((Rb, tb) if first else (Ra, ta)))
            if _angle_deg(R, R2) > 2.0 and min(e, e2) >= AMBIGUOUS_RATIO * max(e, e2):
                ambiguous = True
                if e2 < e:
                    R, t, e = R2, t2, e2
        size = det.size_m
        tx, ty, tz = t[0] * size, t[1] * size, t[2] * size
        b = self._Rb
        o = self._ob
        f0 = b[0] * tx + b[1] * ty + b[2] * tz + o[0]
        f1 = b[3] * tx + b[4] * ty + b[5] * tz + o[1]
        f2 = b[6] * tx + b[7] * ty + b[8] * tz + o[2]
        L = ctx[3]
        # marker +X in the level frame; its heading is frames.heading_rad_of(x_level)
        xl0 = L[0] * R[0] + L[1] * R[3] + L[2] * R[6]
        xl1 = L[3] * R[0] + L[4] * R[3] + L[5] * R[6]
        det.tvec = np.array((tx, ty, tz))
        det.reprojection_error_px = e * self._f_px
        det.distance_m = math.sqrt(tx * tx + ty * ty + tz * tz)
        det.marker_offset_frd_m = np.array((f0, f1, f2))
        det.bearing_deg = math.degrees(math.atan2(f1, f0))
        det.yaw_to_align_deg = frames.wrap_180(math.degrees(math.atan2(xl1, xl0)))
        det.ambiguity = ambiguity
        det.pose_ambiguous = ambiguous
        det.R_cam_marker = np.array(R).reshape(3, 3)
        det._R_body_cam = self.R_body_cam
        det._R_flu_cam = self.R_flu_cam

    _EYE = np.eye(3)
    _NO_DIST = np.zeros(5)

    def _polish(self, c8: list[float], R, t) -> tuple[tuple[float, ...], tuple[float, float, float], float]:
        """Levenberg-Marquardt (cv2.solvePnPRefineLM) from an IPPE solution of the unit
        square on normalised corners: (R 9 floats, t 3 floats, RMS error per coordinate)."""
        img = np.array(c8, dtype=np.float64).reshape(4, 2)
        rvec = cv2.Rodrigues(np.array(R, dtype=np.float64).reshape(3, 3))[0]
        rvec, tvec = cv2.solvePnPRefineLM(self._unit_square, img, self._EYE, self._NO_DIST, rvec,
                                          np.array(t, dtype=np.float64).reshape(3, 1))
        Rm = cv2.Rodrigues(rvec)[0]
        p = self._unit_square @ Rm.T + tvec.ravel()
        e = math.sqrt(float(np.mean((p[:, :2] / p[:, 2:3] - img) ** 2)))
        return tuple(Rm.ravel().tolist()), tuple(tvec.ravel().tolist()), e

    def _choose(self, rvecs, errs, ctx):
        """Index of the chosen IPPE solution, its R_cam_marker, and the ambiguity (lower/higher error)."""
        R0 = cv2.Rodrigues(rvecs[0])[0]
        if len(rvecs) == 1:
            return 0, R0, 0.0
        e0, e1 = float(errs[0, 0]), float(errs[1, 0])
        hi = max(e0, e1)
        ambiguity = min(e0, e1) / hi if hi > 0 else 1.0
        R1 = cv2.Rodrigues(rvecs[1])[0]
        if not ctx[4]:
            i = 0 if e0 <= e1 else 1
        else:
            up = ctx[0]
            i = 0 if R0[:, 2] @ up >= R1[:, 2] @ up else 1
            e_i, e_j = (e0, e1) if i == 0 else (e1, e0)
            # the image itself rules the flat solution out (a marker that is not lying
            # flat, or a tilted hand-held camera): its error is far above the other's
            if e_i > self.flat_reject_ratio * e_j and e_i > self.flat_reject_px:
                i = 1 - i
        return i, (R0 if i == 0 else R1), ambiguity

    def _marker_pose(self, det: Detection, c: NDArray[np.float64], ctx) -> None:
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(self._unit_square * det.size_m, c, self._K, self._dist,
                                                    flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not n:
            return
        i, R_cam_marker, ambiguity = self._choose(rvecs, errs, ctx)
        obj = self._unit_square * det.size_m

        def polish(k):
            r, t = cv2.solvePnPRefineLM(obj, c, self._K, self._dist, rvecs[k].copy(), tvecs[k].copy())
            proj, _ = cv2.projectPoints(obj, r, t, self._K, self._dist)
            return r.ravel(), t.ravel(), float(np.sqrt(np.mean((proj.reshape(-1, 2) - c) ** 2)))

        rvec, tvec, err = polish(i) if not ctx[4] else (rvecs[i].ravel(), tvecs[i].ravel(), float(errs[i, 0]))
        ambiguous = False
        if not ctx[4] and len(rvecs) > 1 and ambiguity >= AMBIGUOUS_RATIO:
            r2, t2, e2 = polish(1 - i)
            if (_angle_deg(cv2.Rodrigues(rvec)[0], cv2.Rodrigues(r2)[0]) > 2.0
                    and min(err, e2) >= AMBIGUOUS_RATIO * max(err, e2)):
                ambiguous = True
                if e2 < err:
                    rvec, tvec, err = r2, t2, e2
        self._fill_pose(det, rvec, tvec, cv2.Rodrigues(rvec)[0], err, ambiguity, ctx)
        det.pose_ambiguous = ambiguous

    def _fill_pose(self, det: Detection, rvec, tvec, R_cam_marker, err: float, ambiguity: float, ctx) -> None:
        offset = self.R_body_cam @ tvec + self.cam_offset_frd_m
        det._rvec = rvec
        det.tvec = tvec
        det.reprojection_error_px = err
        det.distance_m = math.sqrt(float(tvec @ tvec))
        det.marker_offset_frd_m = offset
        det.bearing_deg = math.degrees(math.atan2(offset[1], offset[0]))
        # = frames.yaw_to_align_rad(R_body_marker, roll, pitch), with R_level_cam computed once per frame
        x_level = ctx[1] @ R_cam_marker[:, 0]
        det.yaw_to_align_deg = frames.wrap_180(math.degrees(frames.heading_rad_of(x_level)))
        det.ambiguity = ambiguity
        det.pose_ambiguous = False
        det.R_cam_marker = R_cam_marker
        det._R_body_cam = self.R_body_cam
        det._R_flu_cam = self.R_flu_cam

    def _board_pose(self, board: _Board, image, corners, ids, ctx) -> Detection | None:
        if board.charuco is not None:
            ch_corners, ch_ids, _, _ = board.charuco.detectBoard(image, markerCorners=corners, markerIds=ids)
            if ch_ids is not None and len(ch_ids) >= 4:
                obj, img = board.board.matchImagePoints(ch_corners, ch_ids)
            else:
                obj, img = _grid_points(board, corners, ids)
        else:
            obj, img = board.board.matchImagePoints(corners, ids)
        if obj is None or len(obj) < 4:
            return None
        obj = obj.reshape(-1, 3).astype(np.float64)
        # OpenCV's board frame: origin top-left, y down, z into the print -> ours
        obj = np.column_stack([obj[:, 0] - board.centre[0], board.centre[1] - obj[:, 1], -obj[:, 2]])
        img = img.reshape(-1, 2).astype(np.float64)
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, img, self._K, self._dist, flags=cv2.SOLVEPNP_IPPE)
        if not n:
            return None
        i, _, ambiguity = self._choose(rvecs, errs, ctx)
        # many points: polish the chosen solution with Levenberg-Marquardt
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, self._K, self._dist, rvecs[i].copy(), tvecs[i].copy())
        rvec, tvec = rvec.ravel(), tvec.ravel()
        proj, _ = cv2.projectPoints(obj, rvec, tvec, self._K, self._dist)
        err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
        outline, _ = cv2.projectPoints(board.outline, rvec, tvec, self._K, self._dist)
        det = Detection(board.spec.first_id, self.dictionary_name, outline.reshape(4, 2), size_m=None,
                        board=board.spec.name, marker_ids=sorted(int(x) for x in ids.ravel()))
        self._fill_pose(det, rvec, tvec, cv2.Rodrigues(rvec)[0], err, ambiguity, ctx)
        return det


def _angle_deg(Ra, Rb) -> float:
    """Angle of the rotation between two rotation matrices (9 floats or (3, 3)), degrees."""
    A = np.asarray(Ra, dtype=float).reshape(3, 3)
    B = np.asarray(Rb, dtype=float).reshape(3, 3)
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(A.T @ B)) - 1.0) / 2.0))))


def _grid_points(board: _Board, corners, ids):
    """Object/image points of a ChArUco board's markers (when too few chessboard corners were seen)."""
    obj_all = board.board.getObjPoints()
    board_ids = list(board.board.getIds().ravel())
    obj, img = [], []
    for c, i in zip(corners, ids.ravel()):
        obj.append(np.asarray(obj_all[board_ids.index(int(i))]).reshape(4, 3))
        img.append(c.reshape(4, 2))
    return np.concatenate(obj), np.concatenate(img)


# ---------------------------------------------------------------------------
# IPPE for square markers, in plain floats.
#
# cv2.solvePnPGeneric(SOLVEPNP_IPPE_SQUARE) costs ~15-30 us a call with its
# argument conversions; with 10 markers in a 640x480 frame that alone is
# ~10 % of detectMarkers. This is the same closed form (Collins & Bartoli
# 2014, "Infinitesimal Plane-Based Pose Estimation", the method of OpenCV's
# ippe.cpp) on the corners undistorted by one cv2.undistortPoints call per
# frame; it runs in about half the time. tests/unit/test_detect_ippe.py checks
# it against cv2.solvePnPGeneric (same solutions to 1e-9).
# ---------------------------------------------------------------------------


def ippe_square(c: list[float]) -> list[tuple[tuple[float, ...], tuple[float, float, float], float]]:
    """Both IPPE poses of a square of side 1 from its undistorted normalised
    image corners `c` = [u0, v0, ..., u3, v3] (OpenCV IPPE_SQUARE order:
    top-left, top-right, bottom-right, bottom-left).

    Returns two (R, t, err): R the rotation marker -> camera as 9 floats row
    by row, t (3 floats) the translation for side 1 (scale by the side), err
    the RMS reprojection error per coordinate in normalised image units (as
    OpenCV reports it, but before the focal length)."""
    x0, y0, x1, y1, x2, y2, x3, y3 = c
    # Heckbert's square -> quad homography, (s, t) in [0,1]^2 with s = x + 1/2, t = 1/2 - y
    dx1, dx2, sx = x1 - x2, x3 - x2, x0 - x1 + x2 - x3
    dy1, dy2, sy = y1 - y2, y3 - y2, y0 - y1 + y2 - y3
    den = dx1 * dy2 - dx2 * dy1
    g = (sx * dy2 - dx2 * sy) / den
    h = (dx1 * sy - sx * dy1) / den
    a, b, cc = x1 - x0 + g * x1, x3 - x0 + h * x3, x0
    d, e, f = y1 - y0 + g * y1, y3 - y0 + h * y3, y0
    # the image of the centre (p, q) and the Jacobian J there, w.r.t. marker (x, y)
    w = 0.5 * (g + h) + 1.0
    p = (0.5 * (a + b) + cc) / w
    q = (0.5 * (d + e) + f) / w
    j00 = (a - p * g) / w
    j01 = -(b - p * h) / w
    j10 = (d - q * g) / w
    j11 = -(e - q * h) / w
    s2 = p * p + q * q
    s = math.sqrt(s2 + 1.0)
    cth = 1.0 / s
    if s2 > 1e-24:
        tt = math.sqrt(s2)
        k0, k1 = p / tt, q / tt
    else:
        k0, k1 = 1.0, 0.0
    sth = math.sqrt(max(0.0, 1.0 - cth * cth))
    cm = cth - 1.0
    # Rv: the rotation taking the camera's z axis onto the ray through the centre
    rv00, rv01, rv02 = cm * k0 * k0 + 1.0, k0 * k1 * cm, k0 * sth
    rv10, rv11, rv12 = rv01, cm * k1 * k1 + 1.0, k1 * sth
    rv20, rv21, rv22 = -k0 * sth, -k1 * sth, cth
    # B = [[1, 0, -p], [0, 1, -q]] Rv (first two columns); A = B^-1 J = R~ / t_z
    b00, b01 = rv00 - p * rv20, rv01 - p * rv21
    b10, b11 = rv10 - q * rv20, rv11 - q * rv21
    dinv = 1.0 / (b00 * b11 - b01 * b10)
    a00 = dinv * (b11 * j00 - b01 * j10)
    a01 = dinv * (b11 * j01 - b01 * j11)
    a10 = dinv * (b00 * j10 - b10 * j00)
    a11 = dinv * (b00 * j11 - b10 * j01)
    ata00 = a00 * a00 + a01 * a01
    ata01 = a00 * a10 + a01 * a11
    ata11 = a10 * a10 + a11 * a11
    gamma = math.sqrt(0.5 * (ata00 + ata11 + math.sqrt((ata00 - ata11) ** 2 + 4.0 * ata01 * ata01)))
    r00, r01, r10, r11 = a00 / gamma, a01 / gamma, a10 / gamma, a11 / gamma
    bb0 = math.sqrt(max(0.0, 1.0 - r00 * r00 - r10 * r10))
    bb1 = math.sqrt(max(0.0, 1.0 - r01 * r01 - r11 * r11))
    if -r00 * r01 - r10 * r11 < 0.0:
        bb1 = -bb1
    # the two solutions differ in the sign of the third row of R~'s columns
    su = x0 + x1 + x2 + x3
    sv = y0 + y1 + y2 + y3
    suv = x0 * x0 + x1 * x1 + x2 * x2 + x3 * x3 + y0 * y0 + y1 * y1 + y2 * y2 + y3 * y3
    det_z = suv - 0.25 * (su * su + sv * sv)
    out = []
    for sgn in (1.0, -1.0):
        m20, m21 = sgn * bb0, sgn * bb1
        # third column = c1 x c2
        m02 = r10 * m21 - m20 * r11
        m12 = m20 * r01 - r00 * m21
        m22 = r00 * r11 - r10 * r01
        # R = Rv @ M
        R00 = rv00 * r00 + rv01 * r10 + rv02 * m20
        R01 = rv00 * r01 + rv01 * r11 + rv02 * m21
        R02 = rv00 * m02 + rv01 * m12 + rv02 * m22
        R10 = rv10 * r00 + rv11 * r10 + rv12 * m20
        R11 = rv10 * r01 + rv11 * r11 + rv12 * m21
        R12 = rv10 * m02 + rv11 * m12 + rv12 * m22
        R20 = rv20 * r00 + rv21 * r10 + rv22 * m20
        R21 = rv20 * r01 + rv21 * r11 + rv22 * m21
        R22 = rv20 * m02 + rv21 * m12 + rv22 * m22
        # translation by least squares over the 4 corners (model (+-1/2, +-1/2))
        r0 = r1 = r2 = 0.0
        pts = []
        for (mx, my, u, v) in ((-0.5, 0.5, x0, y0), (0.5, 0.5, x1, y1), (0.5, -0.5, x2, y2), (-0.5, -0.5, x3, y3)):
            X = R00 * mx + R01 * my
            Y = R10 * mx + R11 * my
            Z = R20 * mx + R21 * my
            ru = u * Z - X
            rvv = v * Z - Y
            r0 += ru
            r1 += rvv
            r2 -= u * ru + v * rvv
            pts.append((X, Y, Z, u, v))
        tz = (r2 + 0.25 * (su * r0 + sv * r1)) / det_z
        tx = 0.25 * (r0 + su * tz)
        ty = 0.25 * (r1 + sv * tz)
        e2 = 0.0
        for X, Y, Z, u, v in pts:
            iz = 1.0 / (Z + tz)
            du = (X + tx) * iz - u
            dv = (Y + ty) * iz - v
            e2 += du * du + dv * dv
        out.append(((R00, R01, R02, R10, R11, R12, R20, R21, R22), (tx, ty, tz), math.sqrt(e2 / 8.0)))
    return out
