"""The planar renderer draws exactly where cv2.projectPoints projects."""

import math

import cv2
import numpy as np
import pytest

from markercli import frames as F
from markercli.config import Camera
from sim.render_fast import TexturedPlane, marker_texture, render


def _edge_crossing(profile: np.ndarray, start: int, rising: bool) -> float:
    """Sub-pixel position where a 0/255 edge crosses 127.5 (linear interpolation)."""
    p = profile.astype(float)
    idx = start + (np.where(p[start:] > 127.5)[0][0] if rising else np.where(p[start:] < 127.5)[0][0])
    a, b = p[idx - 1], p[idx]
    return idx - 1 + (127.5 - a) / (b - a)


@pytest.mark.parametrize("dist", [np.zeros(5), np.array([-0.3, 0.1, 0.001, -0.002, 0.0])])
def test_step_edge_lands_on_projected_position(dist):
    cam = Camera.from_fov(640, 480, 60)
    cam = Camera(K=cam.K, dist=dist, width=640, height=480)
    tex = np.zeros((64, 64), np.uint8)
    tex[:, 32:] = 255  # plane x > 0 is white
    # plane facing the camera (its z toward the camera), 2 m ahead, off-centre
    T_cam_plane = F.T_from_R_t(F.rot_x(math.pi), [0.0123, -0.0311, 2.0])
    img = render([TexturedPlane(tex, T_cam_plane, (1.0, 1.0))], cam, np.eye(4), background_bgr=(0, 0, 0))[:, :, 0]
    for dy in (-60.0, 0.0, 70.0):
        # the edge x = 0 of the plane at plane height y = dy/fx*2 ... project its 3D points
        y_plane = -dy * 2.0 / cam.fy
        p_cam = (T_cam_plane[:3, :3] @ np.array([0.0, y_plane, 0.0])) + T_cam_plane[:3, 3]
        uv, _ = cv2.projectPoints(p_cam.reshape(1, 1, 3), np.zeros(3), np.zeros(3), cam.K, dist)
        u, v = uv.ravel()
        row = int(round(v))
        # the rendered edge at that row; project the edge point on exactly that row
        p0 = T_cam_plane[:3, 3]
        ys = np.linspace(y_plane - 0.05, y_plane + 0.05, 201)
        pts = (T_cam_plane[:3, :3] @ np.stack([np.zeros_like(ys), ys, np.zeros_like(ys)])).T + p0
        uvs, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, dist)
        uvs = uvs.reshape(-1, 2)
        u_at_row = np.interp(row, uvs[::-1, 1] if uvs[0, 1] > uvs[-1, 1] else uvs[:, 1],
                             uvs[::-1, 0] if uvs[0, 1] > uvs[-1, 1] else uvs[:, 0])
        crossing = _edge_crossing(img[row], int(u_at_row) - 20, rising=True)
        assert crossing == pytest.approx(u_at_row, abs=0.05)


def test_marker_on_ground_detected_where_projected():
    rng = np.random.default_rng(3)
    cam = Camera.from_fov(640, 480, 60)
    cam = Camera(K=cam.K, dist=np.array([-0.25, 0.08, 0.001, -0.0005, 0.0]), width=640, height=480)
    tex, factor = marker_texture("DICT_6X6_250", 7)
    size_m = 0.4
    T_ned_marker = F.T_from_R_t(F.R_ned_marker_flat(math.radians(30)), [1.0, 0.5, 0.0])
    ground = TexturedPlane(rng.integers(60, 140, (256, 256, 3)).astype(np.uint8),
                           F.T_from_R_t(F.R_ned_marker_flat(0.0), [0, 0, 0.001]), tile_m=2.0)
    marker = TexturedPlane(tex, T_ned_marker, (size_m * factor, size_m * factor))
    R_ned_body = F.R_ned_body_from_attitude(math.radians(5), math.radians(-3), math.radians(10))
    T_ned_cam = F.T_from_R_t(R_ned_body @ F.R_body_cam_down, [0.2, 0.1, -4.0])
    img = render([marker, ground], cam, T_ned_cam)

    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250), params)
    corners, ids, _ = det.detectMarkers(img)
    assert ids is not None and ids.ravel().tolist() == [7]

    T_cam_ned = F.T_inverse(T_ned_cam)
    p_ned = (T_ned_marker[:3, :3] @ F.marker_object_points(size_m).T).T + T_ned_marker[:3, 3]
    p_cam = (T_cam_ned[:3, :3] @ p_ned.T).T + T_cam_ned[:3, 3]
    uv, _ = cv2.projectPoints(p_cam, np.zeros(3), np.zeros(3), cam.K, cam.dist)
    assert np.abs(uv.reshape(4, 2) - corners[0].reshape(4, 2)).max() < 0.5


def test_back_face_and_behind_camera_are_not_drawn():
    cam = Camera.from_fov(320, 240, 60)
    tex = np.full((8, 8), 255, np.uint8)
    facing_away = TexturedPlane(tex, F.T_from_R_t(np.eye(3), [0, 0, 2.0]), (1.0, 1.0))
    behind = TexturedPlane(tex, F.T_from_R_t(F.rot_x(math.pi), [0, 0, -2.0]), (1.0, 1.0))
    img = render([facing_away, behind], cam, np.eye(4), background_bgr=(0, 0, 0))
    assert img.max() == 0


def test_nearer_plane_hides_farther_one():
    cam = Camera.from_fov(320, 240, 60)
    white = np.full((8, 8), 255, np.uint8)
    black = np.zeros((8, 8), np.uint8)
    far = TexturedPlane(white, F.T_from_R_t(F.rot_x(math.pi), [0, 0, 3.0]), (6.0, 6.0))
    near = TexturedPlane(black, F.T_from_R_t(F.rot_x(math.pi), [0, 0, 1.0]), (0.2, 0.2))
    for order in ([far, near], [near, far]):
        img = render(order, cam, np.eye(4), background_bgr=(128, 128, 128))
        assert img[120, 160, 0] == 0 and img[10, 10, 0] == 255


def test_undistorted_fast_path_draws_the_pixels_of_the_general_path():
    """Bounded planes of a distortion-free camera go through one warpPerspective per plane;
    a camera with a negligible distortion takes the per-pixel ray path: same image."""
    from sim.config import WorldConfig
    from sim.camera import SimCamera

    world = WorldConfig(markers=[{"id": 7, "north_m": 0.5, "east_m": -0.3, "yaw_deg": 30.0, "on_box_m": 0.2}],
                        distractors=[{"north_m": -1.0, "east_m": 1.5, "size_m": [1.0, 0.6, 0.8], "yaw_deg": 10.0}])
    sharp = SimCamera(world)
    general = SimCamera(world.model_copy(update={"camera_distortion": [1e-12, 0.0, 0.0, 0.0, 0.0]}))
    rng = np.random.default_rng(2)
    drawn = 0
    for _ in range(12):
        p = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), -rng.uniform(1.0, 4.0)])
        R = F.R_ned_body_from_attitude(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-3, 3))
        a, b = sharp.render(p, R), general.render(p, R)
        drawn += len(sharp._renderer.visible(sharp.T_ned_cam(p, R))) > 1
        d = np.abs(a.astype(int) - b.astype(int)).max(axis=2)
        assert (d > 8).mean() < 1e-3, (d > 8).mean()
    assert drawn >= 6      # the poses do show the marker, its box or the distractor
