"""Every rotation and frame conversion of markercli, in one place.

Naming (see docs/conventions.md): ``R_dst_src`` is a 3x3 rotation matrix that
maps vectors expressed in frame ``src`` into frame ``dst``, so adjacent names
cancel: ``R_ned_cam = R_ned_body @ R_body_cam``. ``T_dst_src`` is the 4x4
homogeneous transform with the same rule, ``p_dst = T_dst_src @ [p_src, 1]``.
Functions that convert are named ``dst_from_src``.

Frames
- cam:    OpenCV camera. x right, y down, z forward (optical axis).
- body:   FRD (MAVLink). x forward (nose), y right, z down.
- flu:    the thesis's body frame. x forward, y left, z up.
- ned:    local North-East-Down world frame at home.
- enu:    local East-North-Up, used only at the PyBullet boundary.
- marker: x right, y toward the printed top, z out of the print (OpenCV's
          ArUco object points).

Angles are radians everywhere in this module. Euler angles are z-y-x
(yaw, then pitch, then roll, intrinsic), exactly thesis eqs. 4.3.3 to 4.3.5:
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``. For ``R_ned_body`` these are the
usual aircraft yaw/heading (clockwise from north seen from above, because
NED z points down), pitch (nose up positive) and roll (right wing down
positive), as in MAVLink's ATTITUDE message.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

Mat3 = NDArray[np.float64]
Vec3 = NDArray[np.float64]

# ---------------------------------------------------------------------------
# Elementary rotations (active, right-hand rule), thesis section 3.3.2.
# ---------------------------------------------------------------------------


def rot_x(angle_rad: float) -> Mat3:
    """Rotation about x by `angle_rad` (right-hand rule). Shape (3, 3)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> Mat3:
    """Rotation about y by `angle_rad` (right-hand rule). Shape (3, 3)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> Mat3:
    """Rotation about z by `angle_rad` (right-hand rule). Shape (3, 3)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def is_rotation(R: ArrayLike, atol: float = 1e-6) -> bool:
    """True if `R` (3, 3) is orthonormal with determinant +1."""
    R = np.asarray(R, dtype=float)
    return (
        R.shape == (3, 3)
        and np.allclose(R.T @ R, np.eye(3), atol=atol)
        and abs(np.linalg.det(R) - 1.0) < atol
    )


def nearest_rotation(M: ArrayLike) -> Mat3:
    """The rotation matrix closest to `M` (3, 3) in the Frobenius norm (SVD)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


# ---------------------------------------------------------------------------
# Euler z-y-x (yaw, pitch, roll), thesis eqs. 4.3.3 - 4.3.5.
# ---------------------------------------------------------------------------


def R_from_euler_zyx(yaw_rad: float, pitch_rad: float, roll_rad: float) -> Mat3:
    """``Rz(yaw) @ Ry(pitch) @ Rx(roll)``: the thesis's rotation sequence."""
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)


def euler_zyx_from_R(R: ArrayLike) -> tuple[float, float, float]:
    """(yaw, pitch, roll) in radians from a rotation matrix, thesis eqs. 4.3.3-4.3.5.

    yaw = atan2(m10, m00), pitch = atan2(-m20, sqrt(m00^2 + m10^2)),
    roll = atan2(m21, m22). yaw and roll are in (-pi, pi], pitch in
    [-pi/2, pi/2]. At pitch = +/-90 degrees (gimbal lock) yaw and roll are not
    separable: the formulas above then give yaw = atan2(0, 0) = 0 noise-free,
    so we put the whole rotation about the vertical into roll
    (roll = atan2(-m12, m11) with yaw = 0), which still rebuilds R exactly.
    """
    m = np.asarray(R, dtype=float)
    cos_pitch = math.hypot(m[0, 0], m[1, 0])
    pitch = math.atan2(-m[2, 0], cos_pitch)
    if cos_pitch < 1e-9:
        return 0.0, pitch, wrap_pi(math.atan2(-m[1, 2], m[1, 1]))
    # wrap_pi: atan2 gives -pi for a -0.0 numerator; the documented range is (-pi, pi]
    return wrap_pi(math.atan2(m[1, 0], m[0, 0])), pitch, wrap_pi(math.atan2(m[2, 1], m[2, 2]))


# ---------------------------------------------------------------------------
# Rodrigues vectors and quaternions.
# ---------------------------------------------------------------------------


def R_from_rvec(rvec: ArrayLike) -> Mat3:
    """Rotation matrix from an OpenCV Rodrigues vector (3,) (axis * angle, rad)."""
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    return R


def quat_wxyz_from_R(R: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternion [w, x, y, z] with w >= 0 from a rotation matrix (3, 3).

    Shepperd's method in plain floats (tested against SciPy's Rotation): about
    20x faster than SciPy per call, which matters on the per-detection path.
    A matrix that is only nearly orthonormal gives the quaternion of a nearby
    rotation (the result is normalised).
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, dtype=float).tolist()
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return np.array([w / n, x / n, y / n, z / n])


def rvec_from_R(R: ArrayLike) -> Vec3:
    """OpenCV Rodrigues vector (3,) (axis * angle, rad, angle in [0, pi]) from a
    rotation matrix, through :func:`quat_wxyz_from_R`: angle = 2 atan2(|xyz|, w)
    along xyz. Not cv2.Rodrigues: OpenCV returns a zero vector for rotations
    below about 1e-5 rad."""
    w, x, y, z = quat_wxyz_from_R(R).tolist()
    s = math.sqrt(x * x + y * y + z * z)
    if s == 0.0:
        return np.zeros(3)
    k = 2.0 * math.atan2(s, w) / s
    return np.array([k * x, k * y, k * z])


def R_from_quat_wxyz(q_wxyz: ArrayLike) -> Mat3:
    """Rotation matrix from a quaternion [w, x, y, z] (normalised here)."""
    q = np.asarray(q_wxyz, dtype=float)
    w, x, y, z = (q / np.linalg.norm(q)).tolist()
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_xyzw_from_wxyz(q_wxyz: ArrayLike) -> NDArray[np.float64]:
    """Reorder [w, x, y, z] to [x, y, z, w] (PyBullet, ROS, SciPy order)."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float)
    return np.array([x, y, z, w])


def quat_wxyz_from_xyzw(q_xyzw: ArrayLike) -> NDArray[np.float64]:
    """Reorder [x, y, z, w] (PyBullet, ROS, SciPy order) to [w, x, y, z]."""
    x, y, z, w = np.asarray(q_xyzw, dtype=float)
    return np.array([w, x, y, z])


# ---------------------------------------------------------------------------
# Homogeneous transforms.
# ---------------------------------------------------------------------------


def T_from_R_t(R: ArrayLike, t: ArrayLike) -> NDArray[np.float64]:
    """4x4 transform from a rotation (3, 3) and a translation (3,)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=float)
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def T_inverse(T: ArrayLike) -> NDArray[np.float64]:
    """Inverse of a rigid 4x4 transform: ``T_src_dst`` from ``T_dst_src``."""
    T = np.asarray(T, dtype=float)
    R = T[:3, :3]
    return T_from_R_t(R.T, -R.T @ T[:3, 3])


def T_cam_marker_from_rvec_tvec(rvec: ArrayLike, tvec: ArrayLike) -> NDArray[np.float64]:
    """OpenCV's pose (marker -> camera) as ``T_cam_marker``."""
    return T_from_R_t(R_from_rvec(rvec), np.asarray(tvec, dtype=float).reshape(3))


# ---------------------------------------------------------------------------
# Body frames: FRD (ours, MAVLink) and FLU (the thesis's).
# ---------------------------------------------------------------------------

#: Maps FLU vectors into FRD: flips y and z. It is its own inverse.
R_frd_flu: Mat3 = np.diag([1.0, -1.0, -1.0])
R_flu_frd: Mat3 = R_frd_flu.copy()


def frd_from_flu(v_flu: ArrayLike) -> NDArray[np.float64]:
    """Vector(s) (..., 3) from the thesis's FLU body frame into FRD."""
    return np.asarray(v_flu, dtype=float) @ R_frd_flu.T


def flu_from_frd(v_frd: ArrayLike) -> NDArray[np.float64]:
    """Vector(s) (..., 3) from FRD into the thesis's FLU body frame."""
    return np.asarray(v_frd, dtype=float) @ R_flu_frd.T


# ---------------------------------------------------------------------------
# World frames: NED (ours) and ENU (PyBullet).
# ---------------------------------------------------------------------------

#: Maps NED vectors into ENU: swaps x and y, flips z. It is its own inverse.
R_enu_ned: Mat3 = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
R_ned_enu: Mat3 = R_enu_ned.copy()


def enu_from_ned(v_ned: ArrayLike) -> NDArray[np.float64]:
    """Vector(s) (..., 3) from NED into ENU."""
    return np.asarray(v_ned, dtype=float) @ R_enu_ned.T


def ned_from_enu(v_enu: ArrayLike) -> NDArray[np.float64]:
    """Vector(s) (..., 3) from ENU into NED."""
    return np.asarray(v_enu, dtype=float) @ R_ned_enu.T


def R_enu_flu_from_R_ned_frd(R_ned_frd: ArrayLike) -> Mat3:
    """Attitude at the PyBullet boundary: PyBullet bodies are FLU in an ENU world."""
    return R_enu_ned @ np.asarray(R_ned_frd, dtype=float) @ R_frd_flu


def R_ned_frd_from_R_enu_flu(R_enu_flu: ArrayLike) -> Mat3:
    """Inverse of :func:`R_enu_flu_from_R_ned_frd`."""
    # = R_ned_enu @ R @ R_flu_frd: rows 0 and 1 swapped, signs (every physics step: no matmul)
    return np.asarray(R_enu_flu, dtype=float)[_SWAP_XY] * _SIGNS_NED_FRD


#: R_ned_enu @ R @ R_flu_frd is a row permutation and these signs
_SWAP_XY = [1, 0, 2]
_SIGNS_NED_FRD = np.outer([1.0, 1.0, -1.0], [1.0, -1.0, -1.0])


def R_ned_frd_rows_from_enu_flu_rowmajor(m9) -> tuple[tuple[float, float, float], ...]:
    """:func:`R_ned_frd_from_R_enu_flu` of a row-major 9-sequence (PyBullet's
    getMatrixFromQuaternion), as three row tuples of floats (no numpy: every physics step)."""
    return ((m9[3], -m9[4], -m9[5]), (m9[0], -m9[1], -m9[2]), (-m9[6], m9[7], m9[8]))


def enu_list_from_ned(v_ned: ArrayLike) -> list[float]:
    """One vector (3,) from NED into ENU as a Python list (what PyBullet's calls take)."""
    return [float(v_ned[1]), float(v_ned[0]), -float(v_ned[2])]


def ned_from_enu_tuple(v_enu) -> NDArray[np.float64]:
    """One vector (a 3-tuple, as PyBullet returns) from ENU into NED."""
    return np.array((v_enu[1], v_enu[0], -v_enu[2]))


#: Maps OpenGL camera vectors (x right, y up, z backward: the camera looks
#: along -z) into the OpenCV camera frame (x right, y down, z forward).
#: It is its own inverse.
R_cam_glcam: Mat3 = np.diag([1.0, -1.0, -1.0])


def T_enu_glcam_from_T_ned_cam(T_ned_cam: ArrayLike) -> NDArray[np.float64]:
    """Camera pose at the PyBullet/OpenGL boundary.

    `T_ned_cam` (4, 4): OpenCV camera -> local NED. Returns (4, 4) OpenGL
    camera -> ENU; its inverse is PyBullet's view matrix (column-major).
    """
    T = np.asarray(T_ned_cam, dtype=float)
    return T_from_R_t(R_enu_ned @ T[:3, :3] @ R_cam_glcam, R_enu_ned @ T[:3, 3])


# ---------------------------------------------------------------------------
# Vehicle attitude.
# ---------------------------------------------------------------------------


def R_ned_body_from_attitude(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Mat3:
    """Body (FRD) attitude in NED from MAVLink ATTITUDE roll, pitch, yaw (rad)."""
    return R_from_euler_zyx(yaw_rad, pitch_rad, roll_rad)


def attitude_from_R_ned_body(R_ned_body: ArrayLike) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians of an FRD body in NED."""
    yaw, pitch, roll = euler_zyx_from_R(R_ned_body)
    return roll, pitch, yaw


def level_from_ned(v_ned: ArrayLike, yaw_rad: float) -> NDArray[np.float64]:
    """Vector(s) (..., 3) from NED into the heading-aligned level frame
    (x forward-horizontal, y right-horizontal, z down) of a vehicle whose
    heading is `yaw_rad` (clockwise from north)."""
    return np.asarray(v_ned, dtype=float) @ rot_z(yaw_rad)


def ned_from_level(v_level: ArrayLike, yaw_rad: float) -> NDArray[np.float64]:
    """Inverse of :func:`level_from_ned`: heading-aligned level frame -> NED (ArduPilot's
    rotate_body_frame_to_NE for MAV_FRAME_BODY_NED / BODY_OFFSET_NED targets)."""
    return np.asarray(v_level, dtype=float) @ rot_z(yaw_rad).T


def R_level_body_from_attitude(roll_rad: float, pitch_rad: float) -> Mat3:
    """Maps body (FRD) vectors into the heading-aligned level frame.

    The level frame is NED rotated by the vehicle's yaw: x forward along the
    heading but horizontal, y right and horizontal, z down (vertical). It is
    the frame of MAVLink's MAV_FRAME_BODY_OFFSET_NED positions in ArduPilot.
    """
    return rot_y(pitch_rad) @ rot_x(roll_rad)


def level_from_body(p_body_m, roll_rad: float, pitch_rad: float) -> tuple[float, float, float]:
    """A body FRD vector (metres) in the level frame (forward, right, down along the current
    heading, levelled): rotated by roll and pitch only, ``R_level_body @ p_body_m``."""
    v = R_level_body_from_attitude(roll_rad, pitch_rad) @ np.asarray(p_body_m, dtype=float).reshape(3)
    return float(v[0]), float(v[1]), float(v[2])


# ---------------------------------------------------------------------------
# Camera mounts: R_body_cam (camera -> FRD body).
# ---------------------------------------------------------------------------

#: Forward-looking camera, image top up: cam z = body x, cam x = body y, cam y = body z.
R_body_cam_forward: Mat3 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def R_body_cam_from_mount(pitch_rad: float, yaw_rad: float = 0.0, roll_rad: float = 0.0) -> Mat3:
    """Camera mount as gimbal angles (rad) relative to the body, FRD, z-y-x.

    Zero angles give a forward-looking camera with the image top up. Pitch is
    nose-up positive like the vehicle's, so a down-looking camera is
    pitch = -pi/2; its image top then points toward the nose (the thesis's
    mount, eq. 4.3.2). Yaw turns the camera to the right, roll about its axis.
    """
    return R_from_euler_zyx(yaw_rad, pitch_rad, roll_rad) @ R_body_cam_forward


#: The thesis's down-looking camera, image top toward the nose, in FRD.
#: cam x -> body right, cam y -> body aft, cam z -> body down.
R_body_cam_down: Mat3 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

#: Thesis eq. 4.3.2 (its "R_quadcopter^camera"), the same mount in the FLU body frame.
R_flu_cam_thesis: Mat3 = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


# ---------------------------------------------------------------------------
# Marker frames.
# ---------------------------------------------------------------------------

#: A marker lying flat, +X toward north: marker z = up, so its y points west.
_R_ned_marker_north = np.diag([1.0, -1.0, -1.0])


def R_ned_marker_flat(yaw_rad: float) -> Mat3:
    """A marker lying flat on the ground (z up) whose +X points `yaw_rad`
    clockwise from north, as a rotation marker -> NED."""
    return rot_z(yaw_rad) @ _R_ned_marker_north


def marker_object_points(size_m: float) -> NDArray[np.float64]:
    """The 4 corners (4, 3) of a square marker of side `size_m` in the marker
    frame, in OpenCV's order (top-left, top-right, bottom-right, bottom-left
    as printed), matching cv2.SOLVEPNP_IPPE_SQUARE."""
    h = size_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def R_marker_flu_thesis(R_cam_marker: ArrayLike, R_flu_cam: ArrayLike = R_flu_cam_thesis) -> Mat3:
    """Thesis eq. 4.3.1: the orientation of the (FLU) body relative to the marker.

    The thesis writes ``R_quadcopter^marker = R_camera^marker R_quadcopter^camera``;
    in our names that is ``R_marker_flu = R_marker_cam @ R_cam_flu``, where
    ``R_marker_cam = R_cam_marker.T`` comes from OpenCV's rvec and
    ``R_cam_flu = R_flu_cam.T`` (eq. 4.3.2 is symmetric, so the thesis could
    use it either way). Euler z-y-x of the result are the thesis's
    yaw/pitch/roll of the drone relative to the marker.
    """
    return np.asarray(R_cam_marker, dtype=float).T @ np.asarray(R_flu_cam, dtype=float).T


# ---------------------------------------------------------------------------
# Angles.
# ---------------------------------------------------------------------------


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def wrap_180(angle_deg: float) -> float:
    """Wrap an angle to (-180, 180] degrees."""
    a = math.fmod(angle_deg + 180.0, 360.0)
    if a <= 0.0:
        a += 360.0
    return a - 180.0


def wrap_360(angle_deg: float) -> float:
    """Wrap an angle to [0, 360) degrees (headings)."""
    a = math.fmod(angle_deg, 360.0)
    if a < 0.0:
        a += 360.0
    return 0.0 if a >= 360.0 else a  # -1e-20 + 360 rounds to 360


def heading_rad_of(v_ned: ArrayLike) -> float:
    """Direction of the horizontal part of a NED vector, clockwise from north, (-pi, pi]."""
    v = np.asarray(v_ned, dtype=float)
    return math.atan2(v[1], v[0])


def yaw_to_align_rad(R_body_marker: ArrayLike, roll_rad: float = 0.0, pitch_rad: float = 0.0) -> float:
    """Heading change (rad, clockwise positive, (-pi, pi]) after which the
    body's forward axis points along the marker's +X axis, both projected on
    the horizontal plane. `roll_rad`, `pitch_rad` are the vehicle's attitude
    (0 for a level vehicle)."""
    x_level = R_level_body_from_attitude(roll_rad, pitch_rad) @ np.asarray(R_body_marker, dtype=float)[:, 0]
    return wrap_pi(math.atan2(x_level[1], x_level[0]))


# ---------------------------------------------------------------------------
# Plain-float forms for the per-marker hot path (markercli.pose): numpy's call
# overhead on 3-vectors costs more than the arithmetic. Same results as the
# matrix forms above.
# ---------------------------------------------------------------------------


def body_from_cam_flat(R_body_cam_flat: list[float], p_body_cam_m: list[float],
                       p_cam_point_m: tuple[float, float, float]) -> tuple[float, float, float]:
    """``R_body_cam @ p_cam_point_m + p_body_cam_m`` with R_body_cam as 9 floats row by row
    (``R_body_cam_flat``) and p_body_cam_m the camera's position in the body: a camera-frame
    point (metres) in the FRD body frame."""
    b, o = R_body_cam_flat, p_body_cam_m
    tx, ty, tz = p_cam_point_m
    return (b[0] * tx + b[1] * ty + b[2] * tz + o[0],
            b[3] * tx + b[4] * ty + b[5] * tz + o[1],
            b[6] * tx + b[7] * ty + b[8] * tz + o[2])


def level_heading_rad_of_x(R_level_cam_xy_flat: list[float], R_cam_marker_flat: tuple[float, ...]) -> float:
    """Heading (rad, clockwise, (-pi, pi]) in the heading-aligned level frame of the
    marker's +X axis: :func:`heading_rad_of` of ``R_level_cam @ R_cam_marker[:, 0]``,
    with the x and y rows of R_level_cam (``R_level_cam_xy_flat``, 6 floats) and R_cam_marker
    as 9 floats row by row (``R_cam_marker_flat``)."""
    L, R = R_level_cam_xy_flat, R_cam_marker_flat
    x0 = L[0] * R[0] + L[1] * R[3] + L[2] * R[6]
    x1 = L[3] * R[0] + L[4] * R[3] + L[5] * R[6]
    return math.atan2(x1, x0)
