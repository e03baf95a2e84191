"""Marker detector backends behind one contract.

A backend finds markers of one dictionary in an image and returns
:class:`Found`: ids, corners in markercli's order (top-left, top-right,
bottom-right, bottom-left of the printed marker; for AprilTag families the
official image's, see docs/conventions.md) in OpenCV's pixel convention
(the centre of the top-left pixel is (0, 0)), whether each marker's corners
were refined, and the decision margin / Hamming distance where the backend
gives them.

- ``opencv``: OpenCV's ArUco detector (``cv2.aruco.ArucoDetector``); the
  default for ArUco dictionaries; reads tag16h5/25h9/36h10/36h11 too.
- ``apriltag``: the AprilTag 3 library (:mod:`markercli.apriltag_lib`); the
  default for every AprilTag family, the only one for Standard/Circle/Custom.

Presets (``default``, ``small``, ``fast``) set the parameters that matter;
explicit values in markers.yaml ``detector:`` override them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from markercli import dictionaries
from markercli.errors import InputError

BACKENDS = ("auto", "opencv", "apriltag")
PRESETS = ("default", "small", "fast")

#: OpenCV parameters per preset (names as in markers.yaml detector.opencv).
OPENCV_PRESETS: dict[str, dict] = {
    "default": dict(adaptive_thresh_win_size_min=3, adaptive_thresh_win_size_max=23, adaptive_thresh_win_size_step=10,
                    min_marker_perimeter_rate=0.03, error_correction_rate=0.6, corner_refinement="subpix"),
    # far / small markers: markers down to 1 % of the image's larger side, more bit errors
    # corrected (on the real tag36h11 photos 0.8 finds 56/56 against 54/56, with no false
    # id there nor on OpenCV's photos; more threshold windows found nothing more and cost 3x)
    "small": dict(adaptive_thresh_win_size_min=3, adaptive_thresh_win_size_max=23, adaptive_thresh_win_size_step=10,
                  min_marker_perimeter_rate=0.01, error_correction_rate=0.8, corner_refinement="subpix"),
    "fast": dict(adaptive_thresh_win_size_min=5, adaptive_thresh_win_size_max=25, adaptive_thresh_win_size_step=20,
                 min_marker_perimeter_rate=0.05, error_correction_rate=0.6, corner_refinement="subpix"),
}

#: AprilTag parameters per preset (names as in markers.yaml detector.apriltag).
#: max_hamming None: 2 where the family's decode table is small, else 1 (see _max_hamming).
APRILTAG_PRESETS: dict[str, dict] = {
    "default": dict(quad_decimate=1.0, quad_sigma=0.0, refine_edges=True, decode_sharpening=0.25, nthreads=1,
                    max_hamming=None, min_white_black_diff=5),
    "small": dict(quad_decimate=1.0, quad_sigma=0.0, refine_edges=True, decode_sharpening=0.5, nthreads=1,
                  max_hamming=None, min_white_black_diff=5),
    "fast": dict(quad_decimate=2.0, quad_sigma=0.0, refine_edges=True, decode_sharpening=0.25, nthreads=1,
                 max_hamming=1, min_white_black_diff=5),
}

_REFINE = {"none": cv2.aruco.CORNER_REFINE_NONE, "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
           "contour": cv2.aruco.CORNER_REFINE_CONTOUR, "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG}

# OpenCV draws DICT_APRILTAG_* turned 180 degrees from the official images: its corner 0
# is the official bottom-right
_OPENCV_TO_OFFICIAL = [2, 3, 0, 1]


@dataclass
class Found:
    """One frame's markers. corners: (N, 4, 2) float64 pixels, our order.
    refined: (N,) bool. margin / hamming: per marker, None where the backend
    has none. n_candidates_rejected: quads that did not decode (OpenCV's
    rejected candidates; AprilTag's quads minus its detections).
    rejected: (M, 4, 2) rejected quads where the backend gives them."""

    ids: list[int]
    corners: NDArray[np.float64]
    refined: list[bool]
    margin: list[float | None]
    hamming: list[int | None]
    n_candidates_rejected: int = 0
    rejected: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 4, 2)))

    def shifted(self, dx: float, dy: float) -> Found:
        off = np.array([dx, dy])
        return Found(self.ids, self.corners + off, self.refined, self.margin, self.hamming,
                     self.n_candidates_rejected, self.rejected + off)


def resolve_backend(backend: str, dictionary: str) -> str:
    """'opencv' or 'apriltag' for `backend` ('auto' picks by the family);
    InputError when the backend cannot read the dictionary."""
    if backend not in BACKENDS:
        raise InputError(f"detector backend '{backend}' is not one of: {', '.join(BACKENDS)}")
    april = dictionary in dictionaries.APRILTAG_FAMILIES
    if backend == "auto":
        return "apriltag" if april else "opencv"
    if backend == "apriltag" and not april:
        raise InputError(f"the apriltag detector reads AprilTag families only, not {dictionary}: use the opencv "
                         "detector (or leave detector backend at auto)")
    if backend == "opencv" and not dictionaries.has_opencv(dictionary):
        raise InputError(f"OpenCV has no {dictionary}: it needs the apriltag detector (or leave backend at auto)")
    return backend


def settings(backend: str, preset: str, overrides: dict | None) -> dict:
    """The parameters of `backend` for `preset`, with explicit `overrides` (None values ignored)."""
    if preset not in PRESETS:
        raise InputError(f"detector preset '{preset}' is not one of: {', '.join(PRESETS)}")
    base = dict((OPENCV_PRESETS if backend == "opencv" else APRILTAG_PRESETS)[preset])
    base.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return base


class OpenCVBackend:
    """OpenCV's ArUco detector. Corners OpenCV's sub-pixel step left at whole
    pixels (it skips markers whose modules are too small for its window) get
    ``cv2.cornerSubPix`` with a 2-pixel window; what is still unrefined is
    reported ``refined: false``."""

    name = "opencv"

    def __init__(self, dictionary: str, params: dict, aruco: cv2.aruco.Dictionary | None = None,
                 detector_params: cv2.aruco.DetectorParameters | None = None):
        self.dictionary = dictionary
        self.official = dictionary in dictionaries.APRILTAG_FAMILIES
        d = aruco if aruco is not None else dictionaries.get_dictionary(dictionary)
        self.aruco_dictionary = d
        p = detector_params if detector_params is not None else cv2.aruco.DetectorParameters()
        if detector_params is None:
            p.adaptiveThreshWinSizeMin = int(params["adaptive_thresh_win_size_min"])
            p.adaptiveThreshWinSizeMax = int(params["adaptive_thresh_win_size_max"])
            p.adaptiveThreshWinSizeStep = int(params["adaptive_thresh_win_size_step"])
            p.minMarkerPerimeterRate = float(params["min_marker_perimeter_rate"])
            p.errorCorrectionRate = float(params["error_correction_rate"])
            method = params["corner_refinement"]
            if method not in _REFINE:
                raise InputError(f"corner_refinement '{method}' is not one of: {', '.join(_REFINE)}")
            p.cornerRefinementMethod = _REFINE[method]
        self.refinement = {v: k for k, v in _REFINE.items()}[int(p.cornerRefinementMethod)]
        self.params = p
        self.detector = cv2.aruco.ArucoDetector(d, p)
        self._modules = int(d.markerSize) + 2
        self._crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)

    def detect(self, image: NDArray[np.uint8]) -> Found:
        corners, ids, rejected = self.detector.detectMarkers(image)
        rej = (np.concatenate(rejected).reshape(-1, 4, 2).astype(np.float64) if rejected
               else np.zeros((0, 4, 2)))
        if ids is None or not len(ids):
            return Found([], np.zeros((0, 4, 2)), [], [], [], len(rej), rej)
        c = np.concatenate(corners).reshape(-1, 4, 2)
        refined = [self.refinement != "none"] * len(c)
        if self.refinement == "subpix":
            c, refined = self._finish_subpix(image, c)
        c = c.astype(np.float64)
        if self.official:
            c = c[:, _OPENCV_TO_OFFICIAL]
        n = len(c)
        return Found(ids.ravel().tolist(), c, refined, [None] * n, [None] * n, len(rej), rej)

    def _finish_subpix(self, image, c: NDArray[np.float32]) -> tuple[NDArray[np.float32], list[bool]]:
        whole = np.all(c == np.round(c), axis=2)  # (N, 4): corners OpenCV did not move
        if not whole.any():
            return c, [True] * len(c)
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        pts = c[whole].reshape(-1, 1, 2).copy()
        try:
            moved = cv2.cornerSubPix(gray, pts, (2, 2), (-1, -1), self._crit).reshape(-1, 2)
        except cv2.error:
            moved = pts.reshape(-1, 2)
        ok = np.any(moved != np.round(moved), axis=1) & (np.abs(moved - pts.reshape(-1, 2)).max(axis=1) <= 2.0)
        out = c.copy()
        idx = np.argwhere(whole)
        for (m, k), p, good in zip(idx, moved, ok):
            if good:
                out[m, k] = p
        still = np.zeros_like(whole)
        still[whole] = ~ok
        return out, (~still.any(axis=1)).tolist()


def _max_hamming(family: str) -> int:
    """Bits corrected by default: (h - 5) // 3, at most 2 (upstream's recommendation)
    and 1 where the quick-decode table would be large (ncodes x (1 + nbits +
    nbits(nbits-1)/2) entries: tagStandard52h13, tagCircle49h12, tagCustom48h12 would
    need more than a gigabyte with 2). On the Duckietown tag36h11 photos this reads no
    tag as another family; with 2 for every family, tag16h5 read real tag36h11 tags
    as 16h5 ids (margins up to 93) and tag25h9 one."""
    from markercli import apriltag_lib

    info = apriltag_lib.family_info(family)
    bits = max(0, min(2, (info.h - 5) // 3))
    if info.ncodes * (1 + info.nbits + info.nbits * (info.nbits - 1) // 2) >= 5_000_000:
        bits = min(bits, 1)
    return bits


class AprilTagBackend:
    """The AprilTag 3 library. Corners: the library's (refined along the
    edges when refine_edges), reordered to the official image's top-left,
    top-right, bottom-right, bottom-left, and moved by -0.5 px: AprilTag puts
    pixel centres at half-integers, OpenCV at integers."""

    name = "apriltag"

    def __init__(self, dictionary: str, params: dict):
        from markercli import apriltag_lib

        self.dictionary = dictionary
        mh = params.get("max_hamming")
        self.params = params
        self.detector = apriltag_lib.Detector(
            dictionary, nthreads=int(params["nthreads"]), quad_decimate=float(params["quad_decimate"]),
            quad_sigma=float(params["quad_sigma"]), refine_edges=bool(params["refine_edges"]),
            decode_sharpening=float(params["decode_sharpening"]),
            max_hamming=_max_hamming(dictionary) if mh is None else int(mh),
            min_white_black_diff=int(params["min_white_black_diff"]))
        self._refined = bool(params["refine_edges"])

    def detect(self, image: NDArray[np.uint8]) -> Found:
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        raw = self.detector.detect(gray)
        n_rej = max(0, self.detector.nquads - len(raw))
        if not raw:
            return Found([], np.zeros((0, 4, 2)), [], [], [], n_rej)
        # library order: official bottom-left, bottom-right, top-right, top-left
        c = np.stack([r.p[::-1] for r in raw]) - 0.5
        return Found([r.id for r in raw], c, [self._refined] * len(raw), [r.decision_margin for r in raw],
                     [r.hamming for r in raw], n_rej)


def make_backend(dictionary: str, backend: str = "auto", preset: str = "default", overrides: dict | None = None,
                 *, aruco: cv2.aruco.Dictionary | None = None,
                 detector_params: cv2.aruco.DetectorParameters | None = None):
    """The backend for `dictionary` (canonical name or dictionary file)."""
    which = resolve_backend(backend, dictionary)
    params = settings(which, preset, overrides)
    if which == "apriltag":
        return AprilTagBackend(dictionary, params)
    return OpenCVBackend(dictionary, params, aruco=aruco, detector_params=detector_params)


# ---------------------------------------------------------------------------
# Why nothing was found: which other family decodes what is in the image.
# ---------------------------------------------------------------------------

#: families tried when nothing of the wanted one is found: each ArUco size's largest
#: dictionary (a smaller one's ids are its first ids) and every AprilTag family
HINT_FAMILIES: tuple[str, ...] = (
    "DICT_4X4_1000", "DICT_5X5_1000", "DICT_6X6_1000", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
    "DICT_ARUCO_MIP_36h12", *dictionaries.APRILTAG_FAMILIES,
)


@lru_cache(maxsize=None)
def _hint_backend(family: str):
    if family in dictionaries.APRILTAG_FAMILIES:
        # no error correction: a hint must be an exact code, not a lucky decode of texture
        return AprilTagBackend(family, dict(APRILTAG_PRESETS["fast"], max_hamming=0))
    return OpenCVBackend(family, dict(OPENCV_PRESETS["default"], corner_refinement="none", error_correction_rate=0.0))


def other_families(image: NDArray[np.uint8], wanted: str) -> list[tuple[str, list[int]]]:
    """Families other than `wanted` that decode markers in `image`: [(name,
    sorted ids)], most markers first. Costs a detection per family (~0.1-0.3 s
    for a 640x480 image); meant for explaining an empty result."""
    out = []
    for fam in HINT_FAMILIES:
        if fam == wanted:
            continue
        ids = _hint_backend(fam).detect(image).ids
        if ids:
            out.append((fam, sorted(set(ids))))
    # an AprilTag family OpenCV also has is listed once, under AprilTag's name
    out.sort(key=lambda x: (-len(x[1]), HINT_FAMILIES.index(x[0])))
    return out
