"""Search a frame at a reduced scale, confirm every candidate at full resolution.

During a search almost every frame holds no marker, and a full-resolution
search costs the same whether it finds one or not. With the smallest marker
side the search must find, ``min_side_px`` (markers.yaml
``detector.min_marker_side_px``; ``fly`` derives it from the marker size, the
search altitude and the camera, :mod:`markercli.search_scale`), a frame is

1. halved (``cv2.resize`` INTER_AREA, whose integer factors take OpenCV's
   fast path) when a ``min_side_px`` marker stays at least
   :data:`SMALL_SIDE_PX` pixels long, i.e. from 20 px (:data:`MAX_LEVEL`);
2. searched there for dark quadrilaterals with a light surround: OpenCV's
   ArUco candidate stage (contours of the adaptive threshold), decoded or not
   (a marker of 10 px has too few pixels per module to decode, and need not);
3. searched again at full resolution by the real backend, only in a box
   around each candidate (:func:`candidate_boxes`), so ids, corners and their
   refinement are the full search's own.

Why not OpenCV's ArUco3 (``useAruco3Detection``): in OpenCV 5.1 its scale is
c / (c + s), c = ``minSideLengthCanonicalImg``, s = the wanted side, L x
``minMarkerLengthRatioOriginalImg`` (``ArucoDetectorImpl::detectMarkers``,
equation 2 of Romero-Ramirez et al. 2018), and its contour filter at that
scale is a perimeter of 4 c (``_findMarkerContours``): a marker of the wanted
side becomes c s / (c + s) < c, below the filter, whatever the two are. Set
for half scale it found 7 of 30 rendered 1080p markers of 20-80 px
(bench/search_frames.py). Why not AprilTag's ``quad_decimate``: on the
Duckietown photos, decimation 2 found 44 of the 50 tags whose shortest edge
is 20 px or more (1.5: 47), measured while choosing this design.

AprilTag's Standard, Circle and Custom families have no outer black square
for the candidate stage to find: they are always searched at full resolution.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from markercli import dictionaries
from markercli.backends import Found

#: side, in pixels of the reduced image, of the smallest marker the candidate
#: stage must see: at 10 px every marker of 20 px or more on the rendered
#: 1080p flights and the real photos was a candidate at scale 1/2 (bench/search_frames.py)
SMALL_SIDE_PX = 10.0
#: at most 1/2: at 1/4 and 1/8 (markers of 40 and 80 px at 10 px) the candidate stage
#: missed 2 of the 21 and 1 of the 10 Duckietown tags that wide (oblique, soft); at 1/2 it
#: misses none of 20 px or more (bench/search_frames.py)
MAX_LEVEL = 1
#: the candidate stage's contour filter: perimeters down to this share of a
#: SMALL_SIDE_PX square's; its adaptive threshold: windows 3 and 7 px of the reduced
#: frame, constant 5 (OpenCV's defaults, 0.9 / 3, 13, 23 / 7, missed 5 of the 46 Duckietown
#: tags at least 20 px across, oblique and soft; these miss none, nor any rendered one;
#: bench/search_frames.py). Two windows, not three: contours of grass at window 5 cost
#: as much as the rest of the stage, and found nothing more
SMALL_PERIMETER_SHARE = 0.7
SMALL_WINDOWS_PX = (3, 7, 4)
SMALL_THRESHOLD_CONSTANT = 5.0
#: the candidate boxes cover more than this share of the frame, or there are more
#: candidates than MAX_CANDIDATES (a textured scene: the real photos have at most 40):
#: a full search is as cheap as the boxes, and finds the same
MAX_BOX_SHARE = 0.5
MAX_CANDIDATES = 100


def level_for(min_side_px: float | None) -> int:
    """k of the 1/2^k scale that keeps a `min_side_px` marker >= SMALL_SIDE_PX
    pixels (0: full resolution)."""
    if min_side_px is None or min_side_px < 2 * SMALL_SIDE_PX:
        return 0
    return min(MAX_LEVEL, int(math.floor(math.log2(min_side_px / SMALL_SIDE_PX))))


def supports(dictionary: str) -> bool:
    """True where the detectable square is the marker's outer black border
    (every ArUco dictionary; tag16h5, tag25h9, tag36h10, tag36h11)."""
    return dictionary not in dictionaries.APRILTAG_FAMILIES or dictionary in dictionaries.OPENCV_APRILTAG


def candidate_boxes(quads_px: NDArray[np.float64], shape: tuple[int, ...], margin_px: float
                    ) -> list[tuple[int, int, int, int]]:
    """Boxes (x0, y0, x1, y1), pixels of the full image, end exclusive, around
    `quads_px` ((N, 4, 2), full-image pixels): each quad's bounding box grown
    by max(0.6 of its larger side, `margin_px`) and clipped to the image;
    overlapping boxes are merged into their union (a marker's inner and
    outer contours, neighbouring markers), so no pixel is searched twice."""
    h, w = shape[:2]
    boxes = []
    for q in quads_px:
        (x0, y0), (x1, y1) = q.min(axis=0), q.max(axis=0)
        m = max(0.6 * max(x1 - x0, y1 - y0), margin_px)
        boxes.append([max(0, int(x0 - m)), max(0, int(y0 - m)), min(w, int(x1 + m) + 1), min(h, int(y1 + m) + 1)])
    # passes of "join the first box it overlaps, else keep it": each pass is n x (boxes kept),
    # and a union that now overlaps another is joined on the next pass
    changed = True
    while changed:
        changed, kept = False, []
        for b in boxes:
            for k in kept:
                if b[0] < k[2] and k[0] < b[2] and b[1] < k[3] and k[1] < b[3]:
                    k[:] = [min(b[0], k[0]), min(b[1], k[1]), max(b[2], k[2]), max(b[3], k[3])]
                    changed = True
                    break
            else:
                kept.append(b)
        boxes = kept
    return [tuple(b) for b in boxes]


class PyramidSearch:
    """A backend's full-frame search through a 1/2^level candidate stage.

    backend: the full-resolution backend (:mod:`markercli.backends`), used
    as it is inside the candidate boxes. level: k >= 1 of the 1/2^k scale
    (:func:`level_for`). margin_px: the least border around a candidate
    box: more than the backend's largest adaptive-threshold window, so the
    threshold inside the box is the full frame's. ``stats`` counts frames,
    boxes searched and frames that fell back to a full search."""

    def __init__(self, backend, level: int, margin_px: float = 28.0):
        self.backend = backend
        self.name = backend.name
        self.level = int(level)
        self.scale = 1.0 / (1 << self.level)
        self.margin_px = float(margin_px)
        p = cv2.aruco.DetectorParameters()
        p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
        p.minDistanceToBorder = 0  # a group of nested contours is dropped when its outermost nears the border
        p.adaptiveThreshWinSizeMin, p.adaptiveThreshWinSizeMax, p.adaptiveThreshWinSizeStep = SMALL_WINDOWS_PX
        p.adaptiveThreshConstant = SMALL_THRESHOLD_CONSTANT
        self._params = p
        # the candidate stage does not decode: any dictionary's contours are the same
        self._finder = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), p)
        self._finder_for: tuple[int, int] | None = None
        self.stats = {"frames": 0, "boxes": 0, "full_searches": 0}

    def _candidates(self, gray: NDArray[np.uint8]) -> NDArray[np.float64]:
        """Quadrilaterals (N, 4, 2) in full-image pixels from the reduced frame."""
        small = cv2.resize(gray, None, fx=self.scale, fy=self.scale, interpolation=cv2.INTER_AREA)
        if self._finder_for != small.shape:
            # the contour filter in pixels of the reduced frame
            self._params.minMarkerPerimeterRate = 4 * SMALL_SIDE_PX * SMALL_PERIMETER_SHARE / max(small.shape)
            self._finder = cv2.aruco.ArucoDetector(self._finder.getDictionary(), self._params)
            self._finder_for = small.shape
        corners, _, rejected = self._finder.detectMarkers(small)
        quads = list(corners) + list(rejected)
        if not quads:
            return np.zeros((0, 4, 2))
        # pixel centres: (x + 0.5) / scale - 0.5 maps a reduced pixel onto the full image
        return (np.concatenate(quads).reshape(-1, 4, 2).astype(np.float64) + 0.5) / self.scale - 0.5

    def detect(self, image: NDArray[np.uint8]):
        """The backend's :class:`~markercli.backends.Found` for `image`, from
        the candidate boxes (or a full search where they cover most of it)."""
        self.stats["frames"] += 1
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        quads = self._candidates(gray)
        boxes = candidate_boxes(quads, gray.shape, self.margin_px) if len(quads) <= MAX_CANDIDATES else None
        area = None if boxes is None else sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in boxes)
        if area is None or area > MAX_BOX_SHARE * gray.shape[0] * gray.shape[1]:
            self.stats["full_searches"] += 1
            return self.backend.detect(gray)
        self.stats["boxes"] += len(boxes)
        parts = [self.backend.detect(gray[y0:y1, x0:x1]).shifted(x0, y0) for x0, y0, x1, y1 in boxes]
        ids = [i for f in parts for i in f.ids]
        if not parts:
            return Found([], np.zeros((0, 4, 2)), [], [], [])
        return Found(ids, np.concatenate([f.corners.reshape(-1, 4, 2) for f in parts]),
                     [r for f in parts for r in f.refined], [m for f in parts for m in f.margin],
                     [h for f in parts for h in f.hamming], sum(f.n_candidates_rejected for f in parts),
                     np.concatenate([f.rejected.reshape(-1, 4, 2) for f in parts]))


def search_for(backend, dictionary: str, min_side_px: float | None):
    """`backend` behind a :class:`PyramidSearch` when `min_side_px` allows a
    reduced scale and the family has an outer black square; else `backend`."""
    level = level_for(min_side_px)
    if level == 0 or not supports(dictionary):
        return backend
    win = getattr(getattr(backend, "params", None), "adaptiveThreshWinSizeMax", 23)
    return PyramidSearch(backend, level, margin_px=max(28.0, float(win) + 5.0))


def width_px(corners_px: NDArray[np.float64]) -> float:
    """The quadrilateral's narrowest extent, pixels: for each edge, the
    farthest corner from that edge's line; the least of the four. A face-on
    square's is its side; a foreshortened one's, its short height. It is the
    measure of ``min_side_px``: the side a search must find, the side
    :mod:`markercli.search_scale` guarantees."""
    c = np.asarray(corners_px, dtype=float).reshape(4, 2)
    best = math.inf
    for i in range(4):
        d = c[(i + 1) % 4] - c[i]
        n = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-12)
        best = min(best, float(np.abs((c - c[i]) @ n).max()))
    return best


def agreement(full, reduced, min_side_px: float, match_px: float = 3.0) -> list[float | None]:
    """How a reduced search's :class:`~markercli.backends.Found` agrees with the full
    search's on one frame: for each marker of `full` at least `min_side_px` across
    (:func:`width_px`), the largest corner difference (pixels)
    of the same id in `reduced` within `match_px`, or None where `reduced` missed it."""
    out: list[float | None] = []
    for marker_id, corners in zip(full.ids, full.corners):
        if width_px(corners) < min_side_px:
            continue
        diffs = [float(np.abs(c - corners).max()) for i, c in zip(reduced.ids, reduced.corners) if i == marker_id]
        out.append(min((d for d in diffs if d < match_px), default=None))
    return out
