"""How small a flat marker can look in the search: the detector's guaranteed side.

``fly`` searches at a known altitude with a known camera for markers of known
size. The smallest image the marker can make anywhere in the view is what the
detector must still find (markers.yaml ``detector.min_marker_side_px``, used
by :mod:`markercli.pyramid`); this module computes it.

Model: the ground is level, the marker lies flat on it (marker frame z up,
any heading), the camera is the vehicle's (``R_body_cam``, lens distortion
included) at ``altitude_m`` above the ground, the body tilted by up to
``max_tilt_deg`` in roll and pitch. For every tilt and every point of a grid
over the image the marker is placed where that pixel's ray meets the
ground, turned by 0 and 45 degrees, projected with ``cv2.projectPoints``,
and its :func:`markercli.pyramid.width_px` measured; the least over all is the answer.
Markers cut by the image border are not counted (no detector finds them).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from markercli import frames
from markercli.detect import MarkerDetector
from markercli.pyramid import width_px


def _ground_point_ned(K, dist, R_ned_cam, p_ned_cam, uv) -> NDArray[np.float64] | None:
    """Where the ray of pixel `uv` meets the ground (down = 0); None above the horizon."""
    xy = cv2.undistortPoints(np.array([[uv]], dtype=np.float64), K, dist).reshape(2)
    ray_ned = R_ned_cam @ np.array([xy[0], xy[1], 1.0])
    if ray_ned[2] <= 1e-6:
        return None
    return p_ned_cam + ray_ned * (-p_ned_cam[2] / ray_ned[2])


def min_marker_side_px(camera, R_body_cam: NDArray[np.float64], size_m: float, altitude_m: float,
                       max_tilt_deg: float = 20.0, grid: int = 9) -> float:
    """The least :func:`width_px` (pixels) of a flat `size_m` marker seen
    whole from `altitude_m` (metres above it) with the body tilted up to
    `max_tilt_deg` (degrees, roll and pitch each), over a `grid` x `grid`
    lattice of image points. camera: :class:`markercli.config.Camera`;
    R_body_cam: (3, 3), camera vectors into the FRD body frame."""
    K, dist = np.asarray(camera.K, float), np.asarray(camera.dist, float)
    w, h = camera.width, camera.height
    corners_marker_m = frames.marker_object_points(size_m)  # (4, 3), marker frame
    best = math.inf
    tilts = (-max_tilt_deg, 0.0, max_tilt_deg)
    for roll_deg in tilts:
        for pitch_deg in tilts:
            R_ned_body = frames.R_ned_body_from_attitude(math.radians(roll_deg), math.radians(pitch_deg), 0.0)
            R_ned_cam = R_ned_body @ R_body_cam
            p_ned_cam = np.array([0.0, 0.0, -float(altitude_m)])  # the camera, above the NED origin
            R_cam_ned = R_ned_cam.T
            for u in np.linspace(0, w - 1, grid):
                for v in np.linspace(0, h - 1, grid):
                    p = _ground_point_ned(K, dist, R_ned_cam, p_ned_cam, (u, v))
                    if p is None:
                        continue
                    for yaw_deg in (0.0, 45.0):
                        pts_ned = corners_marker_m @ frames.R_ned_marker_flat(math.radians(yaw_deg)).T + p
                        pts_cam = (pts_ned - p_ned_cam) @ R_cam_ned.T
                        if np.any(pts_cam[:, 2] <= 0):
                            continue
                        uv, _ = cv2.projectPoints(pts_cam, np.zeros(3), np.zeros(3), K, dist)
                        uv = uv.reshape(4, 2)
                        if np.any(uv < 0) or np.any(uv[:, 0] > w - 1) or np.any(uv[:, 1] > h - 1):
                            continue
                        best = min(best, width_px(uv))
    return best


#: the search's tilt bound: ArduCopter's WPNAV_ACCEL default, 250 cm/s/s
#: (libraries/AC_WPNav/AC_WPNav.h WPNAV_ACCELERATION), tilts the body by
#: atan(2.5 / 9.81) = 14.3 deg; a degree more for wind
SEARCH_TILT_DEG = 15.0
#: the search altitude is held to well within this (baro and EKF drift)
ALTITUDE_MARGIN_M = 1.0


def mission_side_px(markers, camera, R_body_cam: NDArray[np.float64], altitude_m: float) -> float | None:
    """The guaranteed marker side (pixels) of a search at `altitude_m`
    (metres above home) for the smallest marker the mission flies to
    (markers.target_ids', else every size in markers.yaml), tilts up to
    :data:`SEARCH_TILT_DEG` and :data:`ALTITUDE_MARGIN_M` higher. None: no
    marker size is known, or markers.yaml sets ``detector.min_marker_side_px``
    itself (that one is used)."""
    if markers.detector.min_marker_side_px is not None:
        return None
    sizes = [markers.size_of(i) for i in markers.target_ids] if markers.target_ids else \
        [markers.size_m, *markers.sizes_m.values()]
    sizes = [s for s in sizes if s]
    if not sizes:
        return None
    return min_marker_side_px(camera, R_body_cam, min(sizes), altitude_m + ALTITUDE_MARGIN_M, SEARCH_TILT_DEG)


def mission_detector(markers, camera, vehicle, altitude_m: float):
    """fly's :class:`markercli.detect.MarkerDetector`: `markers` with the
    guaranteed side of a search at `altitude_m` (:func:`mission_side_px`)
    unless markers.yaml sets its own. camera: Camera; vehicle: VehicleConfig."""
    side = mission_side_px(markers, camera, vehicle.R_body_cam_matrix(), altitude_m)
    return MarkerDetector(markers, camera, vehicle, min_marker_side_px=side)


def describe(detector) -> str:
    """One line on the search scale of `detector` (for fly's notes)."""
    side = detector.min_marker_side_px
    if side is None:
        return "search: full resolution (no marker size to derive the smallest side from)"
    if detector.search_scale == 1.0:
        return f"search: full resolution (markers down to {side:.0f} px across must be found)"
    return f"search: markers down to {side:.0f} px across, candidates at 1/{round(1 / detector.search_scale)} scale"
