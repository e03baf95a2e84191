"""IPPE for square markers, in plain floats.

cv2.solvePnPGeneric(SOLVEPNP_IPPE_SQUARE) costs ~15-30 us a call with its
argument conversions; with 10 markers in a 640x480 frame that alone is
~10 % of detectMarkers. :func:`ippe_square` is the same closed form (Collins &
Bartoli 2014, "Infinitesimal Plane-Based Pose Estimation", the method of
OpenCV's ippe.cpp) on the corners undistorted by one cv2.undistortPoints call
per frame; it runs in about half the time. tests/unit/test_detect_ippe.py
checks it against cv2.solvePnPGeneric (same solutions to 1e-9).

Marker model: the unit square, corners (-1/2, 1/2), (1/2, 1/2), (1/2, -1/2),
(-1/2, -1/2) (top-left, top-right, bottom-right, bottom-left); image points
are undistorted normalised coordinates (x / z, y / z in the camera frame).
"""

from __future__ import annotations

import math

Pose = tuple[tuple[float, ...], tuple[float, float, float], float]


def _centre_and_jacobian(c: list[float]) -> tuple[float, float, float, float, float, float]:
    """(p, q, j00, j01, j10, j11): the image of the square's centre and the
    Jacobian there of the square -> image homography w.r.t. marker (x, y)."""
    x0, y0, x1, y1, x2, y2, x3, y3 = c
    # Heckbert's square -> quad homography, (s, t) in [0,1]^2 with s = x + 1/2, t = 1/2 - y
    dx1, dx2, sx = x1 - x2, x3 - x2, x0 - x1 + x2 - x3
    dy1, dy2, sy = y1 - y2, y3 - y2, y0 - y1 + y2 - y3
    den = dx1 * dy2 - dx2 * dy1
    g = (sx * dy2 - dx2 * sy) / den
    h = (dx1 * sy - sx * dy1) / den
    a, b, cc = x1 - x0 + g * x1, x3 - x0 + h * x3, x0
    d, e, f = y1 - y0 + g * y1, y3 - y0 + h * y3, y0
    w = 0.5 * (g + h) + 1.0
    p = (0.5 * (a + b) + cc) / w
    q = (0.5 * (d + e) + f) / w
    return p, q, (a - p * g) / w, -(b - p * h) / w, (d - q * g) / w, -(e - q * h) / w


def _ray_rotation(p: float, q: float) -> tuple[float, ...]:
    """Rv (9 floats row by row): the rotation taking the camera's z axis onto the ray through (p, q)."""
    s2 = p * p + q * q
    cth = 1.0 / math.sqrt(s2 + 1.0)
    if s2 > 1e-24:
        tt = math.sqrt(s2)
        k0, k1 = p / tt, q / tt
    else:
        k0, k1 = 1.0, 0.0
    sth = math.sqrt(max(0.0, 1.0 - cth * cth))
    cm = cth - 1.0
    rv01 = k0 * k1 * cm
    return (cm * k0 * k0 + 1.0, rv01, k0 * sth,
            rv01, cm * k1 * k1 + 1.0, k1 * sth,
            -k0 * sth, -k1 * sth, cth)


def _rotation_columns(p, q, J, rv) -> tuple[float, float, float, float, float, float]:
    """(r00, r01, r10, r11, bb0, bb1): the first two rows of the first two columns of
    R~ (the rotation in the ray-aligned frame) and the magnitudes of their third row."""
    j00, j01, j10, j11 = J
    rv00, rv01, _, rv10, rv11, _, rv20, rv21, _ = rv
    # B = [[1, 0, -p], [0, 1, -q]] Rv (first two columns); A = B^-1 J = R~ / t_z
    b00, b01 = rv00 - p * rv20, rv01 - p * rv21
    b10, b11 = rv10 - q * rv20, rv11 - q * rv21
    dinv = 1.0 / (b00 * b11 - b01 * b10)
    a00 = dinv * (b11 * j00 - b01 * j10)
    a01 = dinv * (b11 * j01 - b01 * j11)
    a10 = dinv * (b00 * j10 - b10 * j00)
    a11 = dinv * (b00 * j11 - b10 * j01)
    ata00 = a00 * a00 + a01 * a01
    ata01 = a00 * a10 + a01 * a11
    ata11 = a10 * a10 + a11 * a11
    gamma = math.sqrt(0.5 * (ata00 + ata11 + math.sqrt((ata00 - ata11) ** 2 + 4.0 * ata01 * ata01)))
    r00, r01, r10, r11 = a00 / gamma, a01 / gamma, a10 / gamma, a11 / gamma
    bb0 = math.sqrt(max(0.0, 1.0 - r00 * r00 - r10 * r10))
    bb1 = math.sqrt(max(0.0, 1.0 - r01 * r01 - r11 * r11))
    if -r00 * r01 - r10 * r11 < 0.0:
        bb1 = -bb1
    return r00, r01, r10, r11, bb0, bb1


def _rotation(rv, r00, r01, r10, r11, m20, m21) -> tuple[float, ...]:
    """R = Rv @ M (9 floats row by row), M's columns (r00, r10, m20), (r01, r11, m21) and their cross product."""
    m02 = r10 * m21 - m20 * r11
    m12 = m20 * r01 - r00 * m21
    m22 = r00 * r11 - r10 * r01
    rv00, rv01, rv02, rv10, rv11, rv12, rv20, rv21, rv22 = rv
    return (rv00 * r00 + rv01 * r10 + rv02 * m20, rv00 * r01 + rv01 * r11 + rv02 * m21,
            rv00 * m02 + rv01 * m12 + rv02 * m22,
            rv10 * r00 + rv11 * r10 + rv12 * m20, rv10 * r01 + rv11 * r11 + rv12 * m21,
            rv10 * m02 + rv11 * m12 + rv12 * m22,
            rv20 * r00 + rv21 * r10 + rv22 * m20, rv20 * r01 + rv21 * r11 + rv22 * m21,
            rv20 * m02 + rv21 * m12 + rv22 * m22)


def _translation_and_error(c: list[float], R: tuple[float, ...]) -> tuple[tuple[float, float, float], float]:
    """Least-squares translation over the 4 corners for rotation R, and the RMS
    reprojection error per coordinate (normalised image units)."""
    x0, y0, x1, y1, x2, y2, x3, y3 = c
    R00, R01, _, R10, R11, _, R20, R21, _ = R
    su = x0 + x1 + x2 + x3
    sv = y0 + y1 + y2 + y3
    suv = x0 * x0 + x1 * x1 + x2 * x2 + x3 * x3 + y0 * y0 + y1 * y1 + y2 * y2 + y3 * y3
    det_z = suv - 0.25 * (su * su + sv * sv)
    r0 = r1 = r2 = 0.0
    pts = []
    for (mx, my, u, v) in ((-0.5, 0.5, x0, y0), (0.5, 0.5, x1, y1), (0.5, -0.5, x2, y2), (-0.5, -0.5, x3, y3)):
        X = R00 * mx + R01 * my
        Y = R10 * mx + R11 * my
        Z = R20 * mx + R21 * my
        ru = u * Z - X
        rvv = v * Z - Y
        r0 += ru
        r1 += rvv
        r2 -= u * ru + v * rvv
        pts.append((X, Y, Z, u, v))
    tz = (r2 + 0.25 * (su * r0 + sv * r1)) / det_z
    tx = 0.25 * (r0 + su * tz)
    ty = 0.25 * (r1 + sv * tz)
    e2 = 0.0
    for X, Y, Z, u, v in pts:
        iz = 1.0 / (Z + tz)
        du = (X + tx) * iz - u
        dv = (Y + ty) * iz - v
        e2 += du * du + dv * dv
    return (tx, ty, tz), math.sqrt(e2 / 8.0)


def ippe_square(c: list[float]) -> list[Pose]:
    """Both IPPE poses of a square of side 1 from its undistorted normalised
    image corners `c` = [u0, v0, ..., u3, v3] (OpenCV IPPE_SQUARE order:
    top-left, top-right, bottom-right, bottom-left).

    Returns two (R, t, err): R the rotation marker -> camera as 9 floats row
    by row, t (3 floats) the translation for side 1 (scale by the side), err
    the RMS reprojection error per coordinate in normalised image units (as
    OpenCV reports it, but before the focal length)."""
    p, q, j00, j01, j10, j11 = _centre_and_jacobian(c)
    rv = _ray_rotation(p, q)
    r00, r01, r10, r11, bb0, bb1 = _rotation_columns(p, q, (j00, j01, j10, j11), rv)
    out = []
    # the two solutions differ in the sign of the third row of R~'s columns
    for sgn in (1.0, -1.0):
        R = _rotation(rv, r00, r01, r10, r11, sgn * bb0, sgn * bb1)
        t, err = _translation_and_error(c, R)
        out.append((R, t, err))
    return out
