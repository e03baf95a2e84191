"""Exact projective rendering of textured planes seen by a distorted OpenCV camera.

The "fast" renderer of the simulator, and the ground-truth image generator of
the tests and benchmarks. Every output pixel (u, v) is traced back through the
camera's lens model (cv2.undistortPoints, iterated to convergence) to a ray,
the ray is intersected with each plane, and the plane's texture is sampled
there (cv2.remap). So a world point that ``cv2.projectPoints`` maps to (u, v)
is drawn at (u, v), distortion included, and a pose estimated from the image
has the rendered pose as its exact answer.

Plane frame = marker frame: x right along the texture's columns, y toward the
texture's top row, z out of the visible side; the texture is centred on the
plane origin. Textures are prefiltered (an image pyramid) to the on-screen
scale, so small far markers are not aliased.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from markercli import dictionaries
from markercli.config import Camera
from markercli.frames import T_inverse

_RAY_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)


@dataclass
class TexturedPlane:
    """A flat textured rectangle (or an infinite tiled plane) in the world.

    texture: (h, w) or (h, w, 3) uint8 BGR image printed on the plane.
    T_world_plane: (4, 4) pose of the plane frame in the world frame.
    size_m: (width_m, height_m) physical size of the texture.
    tile_m: if set, the plane is infinite and the texture repeats every
        tile_m metres along x and y (size_m is then ignored).
    shade: brightness factor (flat lighting of box sides, for example).
    """

    texture: np.ndarray
    T_world_plane: np.ndarray
    size_m: tuple[float, float] = (1.0, 1.0)
    tile_m: float | None = None
    shade: float = 1.0
    _pyramid: list[np.ndarray] = field(default_factory=list, repr=False)
    _tiled: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        tex = np.asarray(self.texture)
        if tex.dtype != np.uint8:
            raise ValueError("texture must be uint8")
        if tex.ndim == 2:
            tex = cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR)
        if self.shade != 1.0:
            tex = np.clip(tex.astype(np.float32) * self.shade, 0, 255).astype(np.uint8)
        self.texture = np.ascontiguousarray(tex)
        self.T_world_plane = np.asarray(self.T_world_plane, dtype=float)
        if self.tile_m is not None:
            self.size_m = (float(self.tile_m), float(self.tile_m))

    def level(self, texels_per_pixel: float) -> np.ndarray:
        """The pyramid level whose resolution is closest to the screen's (<= 1.5 texels/pixel)."""
        if not self._pyramid:
            self._pyramid.append(self.texture)
        lvl = 0 if texels_per_pixel <= 1.5 else int(math.floor(math.log2(texels_per_pixel / 1.5)) + 1)
        while len(self._pyramid) <= lvl and min(self._pyramid[-1].shape[:2]) > 8:
            prev = self._pyramid[-1]
            size = (max(1, prev.shape[1] // 2), max(1, prev.shape[0] // 2))
            self._pyramid.append(cv2.resize(prev, size, interpolation=cv2.INTER_AREA))
        return self._pyramid[min(lvl, len(self._pyramid) - 1)]


def _untiled(plane: TexturedPlane, tex: np.ndarray, u_lo: float, u_hi: float, v_lo: float, v_hi: float):
    """A tiled plane's texture repeated to cover texel coordinates [u_lo, u_hi] x [v_lo, v_hi]
    of `tex` (one pyramid level) without wrapping: (texture, u offset, v offset), or None
    if that would exceed 4096 px. OpenCV's BORDER_WRAP takes a slow generic path
    (about 4x slower than BORDER_REPLICATE for a 640 x 480 warp); sampling a
    pre-tiled copy at the shifted coordinates gives the same pixels."""
    th, tw = tex.shape[:2]
    ox, oy = math.floor(u_lo / tw) * tw, math.floor(v_lo / th) * th
    nx, ny = math.ceil((u_hi - ox + 2.0) / tw), math.ceil((v_hi - oy + 2.0) / th)
    if not (0 < nx * tw <= 4096 and 0 < ny * th <= 4096):
        return None
    big = plane._tiled.get(tex.shape)
    if big is None or big.shape[0] < ny * th or big.shape[1] < nx * tw:
        reps = (max(ny, 0 if big is None else big.shape[0] // th), max(nx, 0 if big is None else big.shape[1] // tw), 1)
        big = plane._tiled[tex.shape] = np.ascontiguousarray(np.tile(tex, reps))
    return big, ox, oy


def pixel_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Normalised undistorted ray coordinates (x, y) with z = 1 of every pixel.

    Returns two (H, W) float32 arrays; cached per camera.
    """
    key = (camera.K.tobytes(), np.asarray(camera.dist, dtype=float).tobytes(), camera.width, camera.height)
    if key not in _RAY_CACHE:
        u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
        pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        dist = np.asarray(camera.dist, dtype=np.float64)
        if np.any(dist != 0):
            und = cv2.undistortPoints(pts, camera.K, dist, criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)
        else:
            Kinv = np.linalg.inv(camera.K)
            und = (pts.reshape(-1, 2) - camera.K[:2, 2]) @ np.diag([Kinv[0, 0], Kinv[1, 1]])
        x = und[:, 0].reshape(camera.height, camera.width).astype(np.float32)
        y = und[:, 1].reshape(camera.height, camera.width).astype(np.float32)
        if len(_RAY_CACHE) > 16:
            _RAY_CACHE.clear()
        _RAY_CACHE[key] = (x, y)
    return _RAY_CACHE[key]


def _screen_box(plane: TexturedPlane, T_cam_plane: np.ndarray, camera: Camera) -> tuple[int, int, int, int] | None:
    """Pixel box (x0, y0, x1, y1) that contains the plane's image; None if not visible."""
    if plane.tile_m is not None:
        return 0, 0, camera.width, camera.height
    w2, h2 = plane.size_m[0] / 2.0, plane.size_m[1] / 2.0
    t = np.linspace(-1.0, 1.0, 9)
    edge = np.concatenate([
        np.stack([t * w2, np.full_like(t, h2)], 1), np.stack([t * w2, np.full_like(t, -h2)], 1),
        np.stack([np.full_like(t, w2), t * h2], 1), np.stack([np.full_like(t, -w2), t * h2], 1),
    ])
    p_cam = edge @ T_cam_plane[:3, :2].T + T_cam_plane[:3, 3]
    if np.all(p_cam[:, 2] <= 0):
        return None
    if np.any(p_cam[:, 2] <= 1e-3):
        return 0, 0, camera.width, camera.height
    uv, _ = cv2.projectPoints(p_cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.K, np.asarray(camera.dist, float))
    uv = uv.reshape(-1, 2)
    # far outside the image the lens model is not monotonic: fall back to the full frame
    if np.any(np.abs(uv) > 4 * max(camera.width, camera.height)):
        return 0, 0, camera.width, camera.height
    x0, y0 = np.floor(uv.min(0)) - 3
    x1, y1 = np.ceil(uv.max(0)) + 4
    x0, y0 = int(max(0, x0)), int(max(0, y0))
    x1, y1 = int(min(camera.width, x1)), int(min(camera.height, y1))
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, y0, x1, y1


class _Canvas:
    """The image being drawn, its lazily filled background and its lazily allocated inverse
    depth buffer (1 / z along the optical axis of the nearest bounded plane; 0 = nothing)."""

    def __init__(self, camera: Camera, background_bgr) -> None:
        self.H, self.W = camera.height, camera.width
        self.image = np.empty((self.H, self.W, 3), np.uint8)
        self.background = np.asarray(background_bgr, dtype=np.uint8)
        self.painted = False
        self._zinv: np.ndarray | None = None
        self.first_full = True        # nothing drawn yet: a plane filling the frame needs no test

    def paint_background(self) -> None:
        if not self.painted:
            self.image[:] = self.background
            self.painted = True

    @property
    def zinv(self) -> np.ndarray:
        if self._zinv is None:        # a frame of ground alone never needs it
            self._zinv = np.zeros((self.H, self.W), np.float32)
        return self._zinv


def _plane_setup(plane: TexturedPlane, T_cam_plane: np.ndarray, camera: Camera):
    """(H_plane_ray (3, 3) ray -> plane point, texture level, A (3, 3) plane metres -> texels),
    or None if the plane's homography is singular."""
    R, o = T_cam_plane[:3, :3], T_cam_plane[:3, 3]
    # rays r = (x, y, 1) ~ H_pc [X, Y, 1] for plane points (X, Y, 0)
    try:
        H_plane_ray = np.linalg.inv(np.column_stack([R[:, 0], R[:, 1], o]))
    except np.linalg.LinAlgError:
        return None
    # depth of the plane where the principal ray meets it (for the texture scale)
    if plane.tile_m is not None:
        qc = H_plane_ray @ np.array([0.0, 0.0, 1.0])
        depth_c = 1.0 / qc[2] if qc[2] > 0 else abs(o[2])
    else:
        depth_c = max(float(o[2]), 1e-3)
    tex = plane.level(plane.texture.shape[1] / plane.size_m[0] * depth_c / camera.fx)
    th, tw = tex.shape[:2]
    A = np.array([
        [tw / plane.size_m[0], 0.0, 0.5 * tw - 0.5],
        [0.0, -th / plane.size_m[1], 0.5 * th - 0.5],
        [0.0, 0.0, 1.0],
    ])
    return H_plane_ray, tex, A


def render(planes: list[TexturedPlane], camera: Camera, T_world_cam: NDArray, background_bgr=(90, 90, 90)) -> np.ndarray:
    """Render `planes` seen by `camera` posed at `T_world_cam` (4, 4; camera -> world).

    Returns a (H, W, 3) uint8 BGR image. Nearer planes hide farther ones
    (per-pixel depth test). Only the side a plane's +z faces is visible.
    """
    canvas = _Canvas(camera, background_bgr)
    T_cam_world = T_inverse(T_world_cam)
    undistorted = not np.any(np.asarray(camera.dist) != 0)
    Kinv = np.linalg.inv(camera.K) if undistorted else None
    # infinite (tiled) planes first: they are the ground, behind everything else
    for plane in sorted(planes, key=lambda pl: pl.tile_m is None):
        T_cam_plane = T_cam_world @ plane.T_world_plane
        R, o = T_cam_plane[:3, :3], T_cam_plane[:3, 3]
        if float(R[:, 2] @ o) >= 0.0:  # camera behind the plane (or in it): back face
            continue
        box = _screen_box(plane, T_cam_plane, camera)
        setup = _plane_setup(plane, T_cam_plane, camera) if box is not None else None
        if setup is None:
            continue
        H_plane_ray, tex, A = setup
        if canvas.first_full and plane.tile_m is not None and undistorted and \
                _warp_ground(canvas, plane, tex, A @ H_plane_ray @ Kinv):
            continue
        canvas.paint_background()
        if undistorted and plane.tile_m is None and _in_front(plane, T_cam_plane):
            _warp_bounded(canvas.image, canvas.zinv, tex, A @ H_plane_ray @ Kinv, box)
        else:
            _remap_plane(canvas, plane, tex, (A @ H_plane_ray).astype(np.float32), box, camera)
        canvas.first_full = False
    canvas.paint_background()
    return canvas.image


def _warp_ground(canvas: _Canvas, plane: TexturedPlane, tex: np.ndarray, Ht_pix: np.ndarray) -> bool:
    """Distortion-free ground filling the frame: one homography from pixels to texels. Nothing
    lies below the ground, so it needs no depth test. False if an image corner misses it."""
    W, H = canvas.W, canvas.H
    q = Ht_pix @ np.array([[0, W - 1, 0, W - 1], [0, 0, H - 1, H - 1], [1, 1, 1, 1]])
    if not np.all(q[2] > 1e-12):
        return False
    # all image corners see the ground: the frame's texels lie in their hull
    u, v = q[0] / q[2], q[1] / q[2]
    tiled = _untiled(plane, tex, u.min(), u.max(), v.min(), v.max())
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    if tiled is None:
        cv2.warpPerspective(tex, Ht_pix, (W, H), dst=canvas.image, flags=flags, borderMode=cv2.BORDER_WRAP)
    else:
        big, ox, oy = tiled
        shift = np.array([[1.0, 0.0, -ox], [0.0, 1.0, -oy], [0.0, 0.0, 1.0]])
        cv2.warpPerspective(big, shift @ Ht_pix, (W, H), dst=canvas.image, flags=flags,
                            borderMode=cv2.BORDER_REPLICATE)
    canvas.first_full = False
    canvas.painted = True
    return True


def _remap_plane(canvas: _Canvas, plane: TexturedPlane, tex: np.ndarray, Ht: np.ndarray,
                 box: tuple[int, int, int, int], camera: Camera) -> None:
    """The general path: every pixel's ray (lens model) through Ht (3, 3; ray -> texel), cv2.remap."""
    x0, y0, x1, y1 = box
    rx, ry = pixel_rays(camera)
    x, y = rx[y0:y1, x0:x1], ry[y0:y1, x0:x1]
    w = Ht[2, 0] * x + Ht[2, 1] * y + Ht[2, 2]    # A keeps the third row: inverse depth along the ray
    front = w > 1e-9
    inv_w = np.zeros_like(w)
    np.reciprocal(w, out=inv_w, where=front)
    mx = (Ht[0, 0] * x + Ht[0, 1] * y + Ht[0, 2]) * inv_w
    my = (Ht[1, 0] * x + Ht[1, 1] * y + Ht[1, 2]) * inv_w
    th, tw = tex.shape[:2]
    if plane.tile_m is not None:
        mask = front
        tiled = None
        if front.any():
            fx_, fy_ = (mx, my) if front.all() else (mx[front], my[front])
            tiled = _untiled(plane, tex, float(fx_.min()), float(fx_.max()), float(fy_.min()), float(fy_.max()))
        if tiled is None:
            sampled = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        else:
            big, ox, oy = tiled
            sampled = cv2.remap(big, mx - ox, my - oy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    else:
        mask = front & (mx >= -0.5) & (mx <= tw - 0.5) & (my >= -0.5) & (my <= th - 0.5)
        sampled = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    w_front = np.where(front, w, 0.0).astype(np.float32)   # inverse depth, 0 behind the camera
    if canvas.first_full and (x0, y0, x1, y1) == (0, 0, canvas.W, canvas.H) and front.all():
        # the first plane that fills the frame: nothing to test against
        canvas.image[:] = sampled
        if plane.tile_m is None:
            canvas.zinv[:] = w_front
        return
    zb = canvas.zinv[y0:y1, x0:x1]
    mask &= w_front > zb
    np.copyto(canvas.image[y0:y1, x0:x1], sampled, where=mask[:, :, None])
    np.copyto(zb, w_front, where=mask)


def _in_front(plane: TexturedPlane, T_cam_plane: np.ndarray, near_m: float = 1e-3) -> bool:
    """True if every corner of a bounded plane is in front of the camera (z > near_m):
    then no pixel's ray meets it behind the camera."""
    w2, h2 = plane.size_m[0] / 2.0, plane.size_m[1] / 2.0
    R, o = T_cam_plane[:3, :3], T_cam_plane[:3, 3]
    for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        if o[2] + sx * w2 * R[2, 0] + sy * h2 * R[2, 1] <= near_m:
            return False
    return True


def _warp_bounded(image: np.ndarray, zinv: np.ndarray, tex: np.ndarray, Ht_pix: np.ndarray,
                  box: tuple[int, int, int, int]) -> None:
    """Draw a bounded plane wholly in front of an undistorted camera: pixel -> texel is the
    homography Ht_pix (3, 3), so OpenCV's warpPerspective samples it (the same bilinear
    texels as the remap path); the texture's extent is a nearest-texel warp of ones
    (inside iff the texel coordinate is within [-0.5, size - 0.5)); the inverse depth is
    the homography's third row, affine in the pixel coordinates."""
    x0, y0, x1, y1 = box
    bw, bh = x1 - x0, y1 - y0
    Hb = Ht_pix @ np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
    flags = cv2.WARP_INVERSE_MAP
    sampled = cv2.warpPerspective(tex, Hb, (bw, bh), flags=cv2.INTER_LINEAR | flags, borderMode=cv2.BORDER_REPLICATE)
    ones = _ones_like(tex)
    inside = cv2.warpPerspective(ones, Hb, (bw, bh), flags=cv2.INTER_NEAREST | flags,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    # the ray (x, y, 1) meets the plane at depth 1 / w; A's third row is (0, 0, 1): w = Hb[2] @ (u, v, 1)
    w = (Hb[2, 0] * np.arange(bw, dtype=np.float32))[None, :] + \
        (Hb[2, 1] * np.arange(bh, dtype=np.float32) + Hb[2, 2])[:, None]
    zb = zinv[y0:y1, x0:x1]
    mask = (inside > 0) & (w > zb)
    np.copyto(image[y0:y1, x0:x1], sampled, where=mask[:, :, None])
    np.copyto(zb, w.astype(np.float32, copy=False), where=mask)


_ONES: dict[tuple, np.ndarray] = {}


def _ones_like(tex: np.ndarray) -> np.ndarray:
    key = tex.shape[:2]
    ones = _ONES.get(key)
    if ones is None:
        if len(_ONES) > 64:
            _ONES.clear()
        ones = _ONES[key] = np.ones(key, np.uint8)
    return ones


def marker_texture(dictionary_name: str, marker_id: int, pixels_per_module: int = 16,
                   quiet_modules: int = 1) -> tuple[np.ndarray, float]:
    """A marker image with a white quiet zone, and its size factor.

    Returns (texture (n, n) uint8, size_factor) where size_factor is the
    texture's side divided by the marker's (black square's) side, so a marker
    of side s is drawn as a plane of side s * size_factor.
    """
    # the printed modules as gen draws them (AprilTag families: the official images)
    bits, _ = dictionaries.marker_modules(dictionary_name, marker_id)
    img = np.where(bits, 0, 255).astype(np.uint8)
    img = cv2.resize(img, None, fx=pixels_per_module, fy=pixels_per_module, interpolation=cv2.INTER_NEAREST)
    q = quiet_modules * pixels_per_module
    img = cv2.copyMakeBorder(img, q, q, q, q, cv2.BORDER_CONSTANT, value=255)
    return img, (bits.shape[0] + 2 * quiet_modules) / dictionaries.size_modules(dictionary_name)
