"""Procedural, seeded textures of the simulator's world.

Every texture is a uint8 BGR image (h, w, 3) made from a seeded
``numpy.random.default_rng``, so a world with the same seed looks the same
on every run and every machine. Ground textures tile seamlessly (the noise is
filtered in the Fourier domain, hence periodic), so a renderer can repeat
them every ``tile_m`` metres without visible seams.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from markercli.errors import InputError

GROUND_KINDS = ("grass", "checker", "plain")


@dataclass(frozen=True)
class GroundTexture:
    """A ground texture: `image` (h, w, 3) uint8 BGR repeated every `tile_m` metres."""

    image: np.ndarray
    tile_m: float


def periodic_noise(rng: np.random.Generator, size_px: int, beta: float, min_period_px: float = 2.0) -> np.ndarray:
    """Seamlessly tiling noise (size_px, size_px) float32 in [-1, 1].

    White noise shaped to a 1/f^beta spectrum (larger beta: smoother),
    features smaller than `min_period_px` removed. Periodic by construction.
    """
    white = rng.standard_normal((size_px, size_px))
    f = np.fft.fftfreq(size_px)
    fr = np.hypot(*np.meshgrid(f, f, indexing="ij"))
    amp = np.zeros_like(fr)
    nz = fr > 0
    amp[nz] = fr[nz] ** (-beta / 2.0) * (fr[nz] <= 1.0 / min_period_px)
    field = np.real(np.fft.ifft2(np.fft.fft2(white) * amp))
    field /= max(np.abs(field).max(), 1e-12)
    return field.astype(np.float32)


def grass(seed: int, size_px: int = 512, tile_m: float = 4.0) -> GroundTexture:
    """Mottled green grass with a few darker and drier patches (low contrast,
    so that nothing in it looks like a marker's black square)."""
    rng = np.random.default_rng([seed, 1])
    coarse = periodic_noise(rng, size_px, beta=3.0)
    fine = periodic_noise(rng, size_px, beta=1.0)
    dry = np.clip(periodic_noise(rng, size_px, beta=3.5) * 2.0 - 0.6, 0.0, 1.0)
    dark_green = np.array([38, 92, 52], np.float32)     # BGR
    light_green = np.array([60, 150, 95], np.float32)
    straw = np.array([70, 135, 150], np.float32)
    t = np.clip(0.5 + 0.35 * coarse + 0.25 * fine, 0.0, 1.0)[..., None]
    img = dark_green + t * (light_green - dark_green)
    img = img + dry[..., None] * 0.5 * (straw - img)
    return GroundTexture(np.clip(img, 0, 255).astype(np.uint8), tile_m)


def checker(seed: int, size_px: int = 512, tile_m: float = 2.0, squares: int = 4) -> GroundTexture:
    """A two-tone ground checker (squares x squares per tile), mid-grey tones:
    a strong texture for optical-flow-like tests, yet never marker-black."""
    if size_px % squares:
        raise InputError(f"checker: size_px {size_px} is not a multiple of squares {squares}")
    rng = np.random.default_rng([seed, 2])
    n = size_px // squares
    i, j = np.meshgrid(np.arange(size_px) // n, np.arange(size_px) // n, indexing="ij")
    a = np.array([150, 150, 150], np.float32)
    b = np.array([105, 110, 105], np.float32)
    img = np.where(((i + j) % 2 == 0)[..., None], a, b)
    img = img + 6.0 * periodic_noise(rng, size_px, beta=1.0)[..., None]
    return GroundTexture(np.clip(img, 0, 255).astype(np.uint8), tile_m)


def plain(seed: int, size_px: int = 64, tile_m: float = 4.0) -> GroundTexture:
    """A uniform grey-green ground (no texture at all)."""
    img = np.empty((size_px, size_px, 3), np.uint8)
    img[:] = (95, 120, 105)
    return GroundTexture(img, tile_m)


def ground_texture(kind: str, seed: int) -> GroundTexture:
    """The ground texture of a world (`kind`: grass | checker | plain)."""
    makers = {"grass": grass, "checker": checker, "plain": plain}
    if kind not in makers:
        raise InputError(f"unknown ground texture {kind!r}: expected one of {', '.join(GROUND_KINDS)}")
    return makers[kind](seed)


def box_texture(color_rgb: tuple[float, float, float] | list[float], seed: int, size_px: int = 64) -> np.ndarray:
    """A slightly mottled surface of colour `color_rgb` (each 0..1) for box faces.

    Returns (size_px, size_px, 3) uint8 BGR.
    """
    rgb = np.clip(np.asarray(color_rgb, dtype=np.float32), 0.0, 1.0)
    if rgb.shape != (3,):
        raise InputError(f"color_rgb must be 3 numbers in 0..1, got {list(color_rgb)}")
    rng = np.random.default_rng([seed, 3])
    bgr = 255.0 * rgb[::-1]
    noise = periodic_noise(rng, size_px, beta=2.0)[..., None]
    return np.clip(bgr * (1.0 + 0.08 * noise), 0, 255).astype(np.uint8)


def marker_sheet(dictionary: str, marker_id: int, size_m: float, sheet_m: float | None = None,
                 pixels_per_module: int = 16) -> tuple[np.ndarray, float]:
    """A printed marker: the ArUco image of side `size_m` on a white sheet.

    The sheet has the marker's one-module quiet zone (render_fast.marker_texture),
    or is `sheet_m` wide if that is larger (a marker on a box top it fills
    with white). Returns (texture (n, n, 3) uint8 BGR, sheet side in metres).
    """
    from sim.render_fast import marker_texture

    tex, factor = marker_texture(dictionary, marker_id, pixels_per_module=pixels_per_module)
    side_m = size_m * factor
    if sheet_m is not None and sheet_m > side_m:
        n = tex.shape[0]
        pad = int(round((n * sheet_m / side_m - n) / 2.0))
        tex = cv2.copyMakeBorder(tex, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
        side_m = side_m * tex.shape[0] / n
    if tex.ndim == 2:
        tex = cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR)
    return tex, side_m


def chessboard(cols: int, rows: int, pixels_per_square: int = 40, border_squares: float = 1.0) -> tuple[np.ndarray, tuple[int, int]]:
    """A chessboard with `cols` x `rows` INNER corners (OpenCV's count) on a white border.

    Returns (texture (h, w, 3) uint8, (squares_x, squares_y)); the texture
    spans (squares_x + 2 * border_squares) x (squares_y + 2 * border_squares) squares.
    """
    sx, sy = cols + 1, rows + 1
    b = int(round(border_squares * pixels_per_square))
    i, j = np.meshgrid(np.arange(sy * pixels_per_square) // pixels_per_square,
                       np.arange(sx * pixels_per_square) // pixels_per_square, indexing="ij")
    board = np.where((i + j) % 2 == 0, 0, 255).astype(np.uint8)
    board = cv2.copyMakeBorder(board, b, b, b, b, cv2.BORDER_CONSTANT, value=255)
    return cv2.cvtColor(board, cv2.COLOR_GRAY2BGR), (sx, sy)
