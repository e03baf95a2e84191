"""Marker detection and pose: ids and corners from OpenCV's ArUco detector,
the pose of each marker in the camera frame, and what a drone needs from it
(the marker's offset in the body frame, its bearing, the heading change that
aligns the body with the marker).

Modules: :class:`MarkerDetector` (here) runs the backend and tracking and
hands corners to :class:`markercli.pose.PoseSolver` (IPPE solutions and the
choice between them, :mod:`markercli.ippe` the float closed form) and
:mod:`markercli.boards` (board pooling); :class:`Detection` and its JSON live
in :mod:`markercli.detection`.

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
error; with no attitude and flat markers, ``yaw_to_align_deg`` (which
assumes a level vehicle) is then read from the solution the flat prior picks
for a level vehicle, the same assumption, not from the lower-error one. ``"flat"`` forces the flat prior (the body's up axis without an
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

import cv2
import numpy as np
from numpy.typing import NDArray

from markercli import backends, dictionaries, frames, pyramid
from markercli import boards as boards_mod
from markercli.config import Camera, MarkersConfig, VehicleConfig
from markercli.detection import Detection
from markercli.ippe import ippe_square
from markercli.pose import AMBIGUOUS_RATIO, POSE_PRIORS, PoseSolver
from markercli.pose import angle_deg as _angle_deg

__all__ = ["AMBIGUOUS_RATIO", "POSE_PRIORS", "Detection", "MarkerDetector", "_angle_deg", "ippe_square"]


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
    to use as they are (OpenCV backend). min_marker_side_px: the smallest
    marker side (pixels) a full-frame search must find; it allows a reduced
    candidate search (:mod:`markercli.pyramid`); None: markers.detector's.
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
        min_marker_side_px: float | None = None,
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
        side = markers.detector.min_marker_side_px if min_marker_side_px is None else min_marker_side_px
        self.min_marker_side_px = side
        self.search = pyramid.search_for(self.backend, self.dictionary_name, side)
        #: the scale full-frame searches look for candidates at (1.0: full resolution)
        self.search_scale = getattr(self.search, "scale", 1.0)
        # OpenCV's dictionary and parameters (boards, benches); None with the AprilTag backend
        self.dictionary = getattr(self.backend, "aruco_dictionary", None)
        self.params = getattr(self.backend, "params", None)
        self.boards = self._make_boards(markers)
        self._board_of_id = {i: b for b in self.boards for i in b.ids}

        self.R_body_cam = self.vehicle.R_body_cam_matrix()
        self.p_body_cam_m = np.asarray(self.vehicle.camera_offset_frd_m, dtype=float)
        self.R_flu_cam = frames.R_flu_frd @ self.R_body_cam
        self.solver = None if camera is None else PoseSolver(
            camera, self.R_body_cam, self.p_body_cam_m, pose_prior=pose_prior, pose_backend=pose_backend,
            flat_reject_ratio=flat_reject_ratio, flat_reject_px=flat_reject_px, on_ground=markers.on_ground)
        self._last_box: tuple[int, int, int, int] | None = None
        self._last_count = 0
        self._since_full = 0
        self.last_found: backends.Found | None = None
        self.stats = {"frames": 0, "roi_hits": 0, "full_searches": 0}

    def _make_boards(self, markers: MarkersConfig) -> list[boards_mod.Board]:
        if not markers.boards:
            return []
        if self.dictionary is None:
            from markercli.errors import InputError

            raise InputError(f"boards need the opencv detector; {self.dictionary_name} with boards: set "
                             "detector backend opencv")
        n_dict = int(self.dictionary.bytesList.shape[0])
        return [boards_mod.board_of(spec, self.dictionary, n_dict) for spec in markers.boards]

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
        found = self.search.detect(image)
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
        ctx = self.solver.frame_context(attitude_rad)
        pooled: dict[int, list[int]] = {}
        singles = []
        for k, marker_id in enumerate(ids_list):
            board = self._board_of_id.get(marker_id)
            if board is None:
                singles.append(k)
            else:
                pooled.setdefault(id(board), []).append(k)
        sized = [k for k in singles if self.markers.size_of(ids_list[k]) is not None]
        dets = [self._detection(found, k) for k in singles if self.markers.size_of(ids_list[k]) is None]
        if sized:
            posed = [self._detection(found, k) for k in sized]
            self.solver.solve_markers(posed, found.corners[sized], ctx)
            dets.extend(posed)
        if pooled:
            dets.extend(boards_mod.pooled_detections(self.boards, pooled, found, image, self.solver, ctx,
                                                     self.dictionary_name, getattr(self.backend, "official", False)))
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
        self.solver.solve_markers([det], c.reshape(1, 4, 2), self.solver.frame_context(attitude_rad))
        return det
