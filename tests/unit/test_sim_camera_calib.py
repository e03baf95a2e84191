"""Chessboard views rendered by the simulator calibrate back to its camera.yaml."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from markercli import frames
from markercli.config import load_camera
from sim.config import WorldConfig
from sim import textures
from sim.camera import SimCamera
from sim.render_fast import TexturedPlane

COLS, ROWS, SQUARE_M = 9, 6, 0.08
_SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)


def _board() -> tuple[TexturedPlane, np.ndarray]:
    tex, (sx, sy) = textures.chessboard(COLS, ROWS, 40)
    T_ned_board = frames.T_from_R_t(frames.R_ned_marker_flat(math.radians(25.0)), [3.0, -2.0, -0.3])
    plane = TexturedPlane(tex, T_ned_board, ((sx + 2) * SQUARE_M, (sy + 2) * SQUARE_M))
    return plane, T_ned_board


def _views(T_ned_board: np.ndarray, n: int, seed: int) -> list[np.ndarray]:
    """`n` camera poses (T_ned_cam) looking at the board from varied tilts, rolls and distances."""
    rng = np.random.default_rng(seed)
    facing = np.diag([1.0, -1.0, -1.0])          # camera facing the print, image top = board top
    poses = []
    for _ in range(n):
        tilt_x, tilt_y = rng.uniform(-0.6, 0.6, 2)
        roll = rng.uniform(-0.5, 0.5)
        dist = rng.uniform(0.9, 1.4)
        R_board_cam = frames.rot_x(tilt_x) @ frames.rot_y(tilt_y) @ facing @ frames.rot_z(roll)
        aim = np.array([*rng.uniform(-0.1, 0.1, 2), 0.0])
        t_board_cam = aim - dist * R_board_cam[:, 2]
        poses.append(T_ned_board @ frames.T_from_R_t(R_board_cam, t_board_cam))
    return poses


@pytest.mark.parametrize("renderer, distortion", [
    ("fast", [0.0, 0.0, 0.0, 0.0, 0.0]),
    ("fast", [-0.2, 0.05, 0.0, 0.0, 0.0]),
    ("tiny", [-0.2, 0.05, 0.0, 0.0, 0.0]),
])
def test_rendered_chessboards_calibrate_back_to_K(tmp_path, renderer, distortion):
    plane, T_ned_board = _board()
    world = WorldConfig(ground_texture="plain", camera_distortion=distortion)
    cam = SimCamera(world, renderer=renderer, extra_planes=[plane])
    try:
        truth = load_camera(cam.write_camera_yaml(tmp_path / "camera.yaml"))
        obj = np.array([[i * SQUARE_M, j * SQUARE_M, 0.0] for j in range(ROWS) for i in range(COLS)], np.float32)
        obj_pts, img_pts = [], []
        for T in _views(T_ned_board, 12, seed=4):
            grey = cv2.cvtColor(cam.render_camera(T), cv2.COLOR_BGR2GRAY)
            ok, c = cv2.findChessboardCorners(grey, (COLS, ROWS))
            if ok:
                c = cv2.cornerSubPix(grey, np.ascontiguousarray(c, np.float32), (5, 5), (-1, -1), _SUBPIX)
                obj_pts.append(obj)
                img_pts.append(c)
    finally:
        cam.close()
    assert len(obj_pts) >= 10
    rms, K, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, (truth.width, truth.height), None, None,
                                             flags=cv2.CALIB_FIX_K3)
    assert rms < (0.1 if renderer == "fast" else 0.5)
    assert K[0, 0] == pytest.approx(truth.fx, rel=0.005)
    assert K[1, 1] == pytest.approx(truth.fy, rel=0.005)
    assert K[0, 2] == pytest.approx(truth.cx, abs=0.01 * truth.width)
    assert K[1, 2] == pytest.approx(truth.cy, abs=0.01 * truth.height)
    assert dist.ravel()[0] == pytest.approx(distortion[0], abs=0.02)
