"""Synthetic ground truth for calibration: a chessboard seen by a known distorted camera.

:func:`synthetic_views` renders a chessboard (``sim.render_fast``: exact
projective rendering through OpenCV's lens model) from random seeded poses
that keep the whole board in the image, with a little blur and noise, and
returns the images with the true camera. :func:`corrupt_warp` and
:func:`other_camera_view` make views a calibration should reject.

Board frame = OpenCV's chessboard object frame (origin at the first inner
corner, x along the columns, y along the rows, z into the board). The
renderer's plane frame has y toward the texture's top and z out of the
printed side: the board frame is the plane frame turned by pi about x, and
shifted to the first inner corner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from markercli.config import Camera
from markercli.frames import R_from_rvec, T_from_R_t, T_inverse, rot_x
from sim.render_fast import TexturedPlane, render

#: the ground-truth camera of the tests (640x480, moderate barrel distortion)
TRUE_K = np.array([[520.0, 0.0, 322.4], [0.0, 523.0, 237.1], [0.0, 0.0, 1.0]])
TRUE_DIST = np.array([-0.28, 0.09, 0.0008, -0.0005, 0.0])


def true_camera(width: int = 640, height: int = 480) -> Camera:
    return Camera(K=TRUE_K.copy(), dist=TRUE_DIST.copy(), width=width, height=height, name="synthetic")


@dataclass
class Board:
    """A printed chessboard: cols x rows INNER corners, square side square_m."""

    cols: int = 9
    rows: int = 6
    square_m: float = 0.025
    px_per_square: int = 48
    margin_squares: float = 0.5

    def texture(self) -> np.ndarray:
        """(H, W) uint8: (cols+1) x (rows+1) squares, top-left square black, white margin."""
        s, m = self.px_per_square, round(self.margin_squares * self.px_per_square)
        nx, ny = self.cols + 1, self.rows + 1
        tex = np.full((ny * s + 2 * m, nx * s + 2 * m), 255, np.uint8)
        for j in range(ny):
            for i in range(nx):
                if (i + j) % 2 == 0:
                    tex[m + j * s:m + (j + 1) * s, m + i * s:m + (i + 1) * s] = 0
        return tex

    @property
    def size_m(self) -> tuple[float, float]:
        k = self.square_m / self.px_per_square
        h, w = self.texture_shape
        return w * k, h * k

    @property
    def texture_shape(self) -> tuple[int, int]:
        s, m = self.px_per_square, round(self.margin_squares * self.px_per_square)
        return (self.rows + 1) * s + 2 * m, (self.cols + 1) * s + 2 * m

    def object_points(self) -> np.ndarray:
        """(cols*rows, 3) inner corners in OpenCV's order, board frame, metres."""
        g = np.zeros((self.rows * self.cols, 3))
        g[:, :2] = np.mgrid[0:self.cols, 0:self.rows].T.reshape(-1, 2) * self.square_m
        return g

    def T_plane_board(self) -> np.ndarray:
        """(4, 4) board frame -> renderer plane frame."""
        w, h = self.size_m
        m = self.margin_squares * self.square_m
        # first inner corner: one square + margin in from the top-left texture corner
        origin = np.array([-w / 2 + m + self.square_m, h / 2 - m - self.square_m, 0.0])
        return T_from_R_t(rot_x(math.pi), origin)


@dataclass
class SyntheticView:
    image: np.ndarray            # (H, W) uint8 grayscale
    T_cam_board: np.ndarray      # (4, 4) board -> camera, metres
    image_points: np.ndarray     # (N, 2) true projected corners, pixels


def _random_pose(rng: np.random.Generator, cam: Camera, board: Board, max_tilt_deg: float) -> np.ndarray | None:
    """A board pose (T_cam_board) with every corner (and the margin) inside the image, or None."""
    obj = board.object_points()
    centre = obj.mean(0)
    depth = rng.uniform(0.28, 0.55)
    axis = rng.normal(size=3)
    axis[2] *= 0.3  # mostly tilt, a little in-plane rotation
    axis /= np.linalg.norm(axis)
    tilt = math.radians(rng.uniform(5.0, max_tilt_deg))
    R = R_from_rvec(axis * tilt)  # board z (into the board) ~ camera z: it faces the camera
    R = R @ R_from_rvec(np.array([0.0, 0.0, rng.uniform(-0.4, 0.4)]))
    u = rng.uniform(0.25, 0.75) * cam.width
    v = rng.uniform(0.25, 0.75) * cam.height
    ray = np.linalg.solve(cam.K, np.array([u, v, 1.0]))
    t = ray * depth - R @ centre
    T = T_from_R_t(R, t)
    # check the board (with its margin) lands inside the image with a safety border
    w, h = board.size_m
    corners_plane = np.array([[-w / 2, -h / 2, 0], [w / 2, -h / 2, 0], [w / 2, h / 2, 0], [-w / 2, h / 2, 0]])
    T_board_plane = T_inverse(board.T_plane_board())
    pts = np.vstack([obj, (corners_plane @ T_board_plane[:3, :3].T) + T_board_plane[:3, 3]])
    p_cam = pts @ R.T + t
    if np.any(p_cam[:, 2] < 0.1):
        return None
    uv, _ = cv2.projectPoints(pts, cv2.Rodrigues(R)[0], t, cam.K, cam.dist)
    uv = uv.reshape(-1, 2)
    border = 6
    if uv[:, 0].min() < border or uv[:, 1].min() < border or uv[:, 0].max() > cam.width - 1 - border \
            or uv[:, 1].max() > cam.height - 1 - border:
        return None
    return T


def render_view(cam: Camera, board: Board, T_cam_board: np.ndarray, rng: np.random.Generator,
                blur_sigma: float = 0.6, noise_sigma: float = 2.0, texture: np.ndarray | None = None) -> SyntheticView:
    """Render the board at `T_cam_board`; world frame = plane frame."""
    tex = board.texture() if texture is None else texture
    plane = TexturedPlane(tex, np.eye(4), board.size_m)
    T_cam_plane = T_cam_board @ T_inverse(board.T_plane_board())
    img = render([plane], cam, T_inverse(T_cam_plane), background_bgr=(110, 110, 110))
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    if blur_sigma > 0:
        gray = cv2.GaussianBlur(gray, (0, 0), blur_sigma)
    gray += rng.normal(0.0, noise_sigma, gray.shape).astype(np.float32)
    gray = np.clip(gray, 0, 255).astype(np.uint8)
    R, t = T_cam_board[:3, :3], T_cam_board[:3, 3]
    uv, _ = cv2.projectPoints(board.object_points(), cv2.Rodrigues(R)[0], t, cam.K, cam.dist)
    return SyntheticView(gray, T_cam_board, uv.reshape(-1, 2))


def synthetic_views(n: int, seed: int, cam: Camera | None = None, board: Board | None = None,
                    max_tilt_deg: float = 40.0) -> list[SyntheticView]:
    """`n` rendered views of `board` by `cam` (default :func:`true_camera`) from seeded random poses."""
    cam = cam or true_camera()
    board = board or Board()
    rng = np.random.default_rng(seed)
    views = []
    while len(views) < n:
        T = _random_pose(rng, cam, board, max_tilt_deg)
        if T is not None:
            views.append(render_view(cam, board, T, rng))
    return views


def corrupt_warp(view: SyntheticView, seed: int, amplitude_px: float = 4.0) -> np.ndarray:
    """The view's image bent by a smooth random displacement field (corners move by ~amplitude)."""
    rng = np.random.default_rng(seed)
    h, w = view.image.shape
    coarse = rng.normal(0.0, amplitude_px, (2, 4, 5)).astype(np.float32)
    dx = cv2.resize(coarse[0], (w, h), interpolation=cv2.INTER_CUBIC)
    dy = cv2.resize(coarse[1], (w, h), interpolation=cv2.INTER_CUBIC)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(view.image, xs + dx, ys + dy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def other_camera_view(seed: int, board: Board | None = None) -> SyntheticView:
    """A view taken by a different camera (other lens): a 'wrong image' mixed into the set."""
    K = np.array([[430.0, 0.0, 300.0], [0.0, 430.0, 260.0], [0.0, 0.0, 1.0]])
    cam = Camera(K=K, dist=np.array([0.25, -0.1, 0.0, 0.0, 0.0]), width=640, height=480)
    return synthetic_views(1, seed, cam, board, max_tilt_deg=45.0)[0]


def plane_views(texture: np.ndarray, size_m: tuple[float, float], n: int, seed: int, cam: Camera | None = None,
                depth_m: tuple[float, float] = (0.25, 0.5), max_tilt_deg: float = 40.0,
                noise_sigma: float = 2.0) -> list[np.ndarray]:
    """`n` grayscale renders of any printed picture (e.g. a `markercli gen` PNG page).

    The plane's centre lands anywhere in the central 70 % of the image at a
    seeded random depth and tilt, so parts of a large board may leave the
    frame (partial views: what ChArUco allows).
    """
    cam = cam or true_camera()
    rng = np.random.default_rng(seed)
    plane_base = rot_x(math.pi)  # plane z (out of the print) toward the camera, texture top up
    out = []
    for _ in range(n):
        axis = rng.normal(size=3)
        axis[2] *= 0.3
        axis /= np.linalg.norm(axis)
        R = R_from_rvec(axis * math.radians(rng.uniform(5.0, max_tilt_deg))) @ plane_base
        u, v = rng.uniform(0.15, 0.85) * cam.width, rng.uniform(0.15, 0.85) * cam.height
        t = np.linalg.solve(cam.K, np.array([u, v, 1.0])) * rng.uniform(*depth_m)
        plane = TexturedPlane(texture, np.eye(4), size_m)
        img = render([plane], cam, T_inverse(T_from_R_t(R, t)), background_bgr=(110, 110, 110))
        gray = cv2.GaussianBlur(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32), (0, 0), 0.6)
        gray += rng.normal(0.0, noise_sigma, gray.shape).astype(np.float32)
        out.append(np.clip(gray, 0, 255).astype(np.uint8))
    return out
