"""The float IPPE of detect.py gives OpenCV's SOLVEPNP_IPPE_SQUARE solutions."""

import math

import cv2
import numpy as np
import pytest

from markercli import frames
from markercli.config import Camera, MarkersConfig, VehicleConfig
from markercli.detect import MarkerDetector, _angle_deg, ippe_square

K = np.array([[600.0, 0.0, 330.0], [0.0, 605.0, 236.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.2, 0.08, 0.001, -0.0007, -0.01])
CAM = Camera(K=K, dist=DIST, width=640, height=480)


def _random_view(rng, size_m):
    R = frames.R_from_euler_zyx(*rng.uniform(-1.0, 1.0, 3)) @ np.diag([1.0, -1.0, -1.0])
    t = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.6, 0.6), rng.uniform(1.5, 9.0)])
    obj = frames.marker_object_points(size_m)
    uv, _ = cv2.projectPoints(obj, frames.rvec_from_R(R), t, K, DIST)
    return uv.reshape(4, 2) + rng.normal(0.0, 0.4, (4, 2))


def test_both_solutions_match_opencv():
    rng = np.random.default_rng(11)
    obj = frames.marker_object_points(1.0)
    for _ in range(300):
        uv = _random_view(rng, 1.0 * rng.uniform(0.1, 0.5) / 0.3)
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, uv, K, DIST, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        und = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, DIST).reshape(8).tolist()
        ours = ippe_square(und)
        ref = [(frames.R_from_rvec(r), t.ravel()) for r, t in zip(rvecs, tvecs)]
        for R9, t3, _ in ours:
            R = np.array(R9).reshape(3, 3)
            assert frames.is_rotation(R, atol=1e-9)
            j = int(np.argmin([np.abs(R - Rr).max() for Rr, _ in ref]))
            assert np.abs(R - ref[j][0]).max() < 1e-8
            assert np.abs(np.array(t3) - ref[j][1]).max() < 1e-8 * max(1.0, np.abs(ref[j][1]).max())


@pytest.mark.parametrize("prior", ["flat", "lowest_error"])
def test_fast_backend_equals_opencv_backend(prior):
    rng = np.random.default_rng(5)
    veh = VehicleConfig(mount={"pitch_deg": -70.0, "yaw_deg": 20.0}, camera_offset_frd_m=[0.05, -0.02, 0.1])
    fast = MarkerDetector(MarkersConfig(size_m=0.3), CAM, veh, pose_prior=prior)
    ref = MarkerDetector(MarkersConfig(size_m=0.3), CAM, veh, pose_prior=prior, pose_backend="opencv")
    for _ in range(200):
        uv = _random_view(rng, 0.3)
        att = (rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)) if rng.uniform() < 0.7 else None
        a, b = fast.pose_from_corners(uv, 3, att), ref.pose_from_corners(uv, 3, att)
        # both polish the IPPE solution with Levenberg-Marquardt, "ippe" on the undistorted
        # plane, "opencv" on the distorted image: the same minimum up to the lens's weighting
        assert _angle_deg(a.R_cam_marker, b.R_cam_marker) < 1.0
        assert np.abs(a.tvec - b.tvec).max() < 3e-3 * max(1.0, np.abs(b.tvec).max())
        assert np.abs(a.marker_offset_frd_m - b.marker_offset_frd_m).max() < 3e-3 * max(1.0, b.distance_m)
        assert a.yaw_to_align_deg == pytest.approx(b.yaw_to_align_deg, abs=1.0)
        assert a.bearing_deg == pytest.approx(b.bearing_deg, abs=0.3)
        assert a.distance_m == pytest.approx(b.distance_m, rel=3e-3)
        # errors: undistorted plane vs image; the same up to the local lens scale
        assert a.reprojection_error_px == pytest.approx(b.reprojection_error_px, rel=0.35, abs=0.02)
        assert a.ambiguity == pytest.approx(b.ambiguity, abs=0.1)
        assert math.isfinite(a.ambiguity) and 0.0 <= a.ambiguity <= 1.0
