"""Property tests of markercli.frames (hypothesis, derandomized so runs repeat)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from markercli import frames as F
from scipy.spatial.transform import Rotation

PROPS = settings(derandomize=True, max_examples=150, deadline=None)

angles = st.floats(-math.pi, math.pi, allow_nan=False)
pitches = st.floats(-math.pi / 2 + 1e-6, math.pi / 2 - 1e-6, allow_nan=False)
any_angle = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
vectors = st.tuples(*[st.floats(-1e3, 1e3, allow_nan=False)] * 3).map(np.array)


@st.composite
def quaternions(draw):
    q = np.array(draw(st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4)))
    assume(np.linalg.norm(q) > 0.1)
    return q / np.linalg.norm(q)


rotations = quaternions().map(F.R_from_quat_wxyz)


def ang_diff(a, b) -> float:
    """|a - b| on the circle, radians."""
    return abs(F.wrap_pi(a - b))


def assert_rotation(R):
    assert R.shape == (3, 3)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
    assert F.is_rotation(R)


# ---------------------------------------------------------------------------
# elementary rotations and orthonormality
# ---------------------------------------------------------------------------


@PROPS
@given(any_angle)
def test_elementary_rotations_are_rotations(a):
    for R in (F.rot_x(a), F.rot_y(a), F.rot_z(a)):
        assert_rotation(R)


def test_elementary_rotations_follow_the_right_hand_rule():
    q = math.pi / 2
    np.testing.assert_allclose(F.rot_z(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(F.rot_x(q) @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(F.rot_y(q) @ [0, 0, 1], [1, 0, 0], atol=1e-12)


@PROPS
@given(angles, angles, angles)
def test_euler_matrix_is_a_rotation_and_the_thesis_product(yaw, pitch, roll):
    R = F.R_from_euler_zyx(yaw, pitch, roll)
    assert_rotation(R)
    np.testing.assert_allclose(R, F.rot_z(yaw) @ F.rot_y(pitch) @ F.rot_x(roll), atol=1e-12)
    # the entries eqs. 4.3.3 - 4.3.5 read
    assert R[2, 0] == pytest.approx(-math.sin(pitch), abs=1e-12)
    assert R[1, 0] == pytest.approx(math.sin(yaw) * math.cos(pitch), abs=1e-12)
    assert R[2, 1] == pytest.approx(math.cos(pitch) * math.sin(roll), abs=1e-12)


@PROPS
@given(rotations, st.integers(0, 2**32 - 1))
def test_nearest_rotation(R, seed):
    noisy = R + np.random.default_rng(seed).normal(0, 1e-3, (3, 3))
    Rn = F.nearest_rotation(noisy)
    assert_rotation(Rn)
    assert np.abs(Rn - R).max() < 1e-2
    np.testing.assert_allclose(F.nearest_rotation(R), R, atol=1e-12)
    assert not F.is_rotation(-R)          # det -1
    assert not F.is_rotation(2 * R)


# ---------------------------------------------------------------------------
# round trips: rvec <-> R <-> quaternion <-> Euler
# ---------------------------------------------------------------------------


@PROPS
@given(rotations)
def test_rvec_round_trip(R):
    rvec = F.rvec_from_R(R)
    assert rvec.shape == (3,)
    assert np.linalg.norm(rvec) <= math.pi + 1e-9
    np.testing.assert_allclose(F.R_from_rvec(rvec), R, atol=1e-9)


@PROPS
@given(vectors)
def test_rvec_from_R_inverts_R_from_rvec(v):
    angle = np.linalg.norm(v)
    assume(1e-6 < angle)
    v = v / angle * (angle % (math.pi - 1e-3))      # angle in [0, pi): the vector is unique
    assume(np.linalg.norm(v) > 1e-6)
    np.testing.assert_allclose(F.rvec_from_R(F.R_from_rvec(v)), v, atol=1e-8)


@PROPS
@given(quaternions())
def test_quaternion_round_trip(q):
    R = F.R_from_quat_wxyz(q)
    assert_rotation(R)
    q2 = F.quat_wxyz_from_R(R)
    assert q2[0] >= 0 and np.linalg.norm(q2) == pytest.approx(1.0)
    assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-9      # q and -q are one rotation
    np.testing.assert_allclose(F.R_from_quat_wxyz(q2), R, atol=1e-9)
    np.testing.assert_allclose(F.quat_wxyz_from_xyzw(F.quat_xyzw_from_wxyz(q)), q)
    assert F.quat_xyzw_from_wxyz(q)[3] == q[0]


def test_quaternion_convention_is_wxyz_active():
    q = [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]           # +90 deg about z
    np.testing.assert_allclose(F.R_from_quat_wxyz(q), F.rot_z(math.pi / 2), atol=1e-12)
    np.testing.assert_allclose(F.quat_wxyz_from_R(F.rot_z(math.pi / 2)), q, atol=1e-12)


@PROPS
@given(rotations)
def test_euler_from_any_R_rebuilds_R(R):
    yaw, pitch, roll = F.euler_zyx_from_R(R)
    assert -math.pi < yaw <= math.pi and -math.pi / 2 <= pitch <= math.pi / 2 and -math.pi < roll <= math.pi
    np.testing.assert_allclose(F.R_from_euler_zyx(yaw, pitch, roll), R, atol=1e-9)


@PROPS
@given(angles, pitches, angles)
def test_euler_round_trip_away_from_gimbal_lock(yaw, pitch, roll):
    y2, p2, r2 = F.euler_zyx_from_R(F.R_from_euler_zyx(yaw, pitch, roll))
    tol = 1e-9 / max(math.cos(pitch), 1e-3) + 1e-9
    assert ang_diff(y2, yaw) < tol
    assert p2 == pytest.approx(pitch, abs=1e-9)
    assert ang_diff(r2, roll) < tol


@PROPS
@given(angles, st.sampled_from([math.pi / 2, -math.pi / 2]), angles)
def test_euler_at_pitch_plus_minus_90(yaw, pitch, roll):
    """Gimbal lock: yaw and roll are not separable; we return yaw = 0, the whole
    turn about the vertical in roll, and the angles still rebuild R."""
    R = F.R_from_euler_zyx(yaw, pitch, roll)
    y2, p2, r2 = F.euler_zyx_from_R(R)
    assert p2 == pytest.approx(pitch, abs=1e-7)
    assert y2 == 0.0
    np.testing.assert_allclose(F.R_from_euler_zyx(y2, p2, r2), R, atol=1e-9)
    # only roll - yaw (pitch +90) or roll + yaw (pitch -90) is defined
    combined = roll - yaw if pitch > 0 else roll + yaw
    assert ang_diff(r2, combined) < 1e-9


@PROPS
@given(angles, st.floats(1e-12, 1e-6), st.sampled_from([1.0, -1.0]), angles)
def test_euler_just_off_gimbal_lock_still_rebuilds(yaw, eps, sign, roll):
    R = F.R_from_euler_zyx(yaw, sign * (math.pi / 2 - eps), roll)
    np.testing.assert_allclose(F.R_from_euler_zyx(*F.euler_zyx_from_R(R)), R, atol=1e-7)


@PROPS
@given(angles, pitches, angles)
def test_attitude_round_trip(roll, pitch, yaw):
    R = F.R_ned_body_from_attitude(roll, pitch, yaw)
    r2, p2, y2 = F.attitude_from_R_ned_body(R)
    np.testing.assert_allclose(F.R_ned_body_from_attitude(r2, p2, y2), R, atol=1e-9)
    # level frame = NED turned by the heading
    np.testing.assert_allclose(F.rot_z(yaw) @ F.R_level_body_from_attitude(roll, pitch), R, atol=1e-12)


def test_attitude_signs_are_aircraft_signs():
    # yaw 90 deg: nose points east
    np.testing.assert_allclose(F.R_ned_body_from_attitude(0, 0, math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # pitch up: nose rises (NED z negative)
    assert (F.R_ned_body_from_attitude(0, 0.3, 0) @ [1, 0, 0])[2] < 0
    # roll right: right wing goes down (NED z positive)
    assert (F.R_ned_body_from_attitude(0.3, 0, 0) @ [0, 1, 0])[2] > 0


# ---------------------------------------------------------------------------
# transforms
# ---------------------------------------------------------------------------


@PROPS
@given(rotations, vectors, vectors)
def test_transform_inverse(R, t, p):
    T = F.T_from_R_t(R, t)
    np.testing.assert_allclose(F.T_inverse(T) @ T, np.eye(4), atol=1e-9)
    np.testing.assert_allclose((T @ np.append(p, 1))[:3], R @ p + t, atol=1e-9)
    Tc = F.T_cam_marker_from_rvec_tvec(F.rvec_from_R(R), t)
    np.testing.assert_allclose(Tc[:3, :3], R, atol=1e-9)
    np.testing.assert_allclose(Tc[:3, 3], t)


# ---------------------------------------------------------------------------
# body frames FRD <-> FLU, world frames NED <-> ENU
# ---------------------------------------------------------------------------


@PROPS
@given(vectors)
def test_flu_frd_round_trip(v):
    np.testing.assert_allclose(F.frd_from_flu(F.flu_from_frd(v)), v)
    np.testing.assert_allclose(F.flu_from_frd(F.frd_from_flu(v)), v)
    np.testing.assert_allclose(F.frd_from_flu(v), F.R_frd_flu @ v)
    batch = np.stack([v, 2 * v])
    np.testing.assert_allclose(F.frd_from_flu(batch), batch @ F.R_frd_flu.T)


def test_flu_frd_axes():
    np.testing.assert_allclose(F.frd_from_flu([1, 0, 0]), [1, 0, 0])      # forward stays forward
    np.testing.assert_allclose(F.frd_from_flu([0, 1, 0]), [0, -1, 0])     # left is minus right
    np.testing.assert_allclose(F.frd_from_flu([0, 0, 1]), [0, 0, -1])     # up is minus down
    np.testing.assert_allclose(F.R_frd_flu @ F.R_flu_frd, np.eye(3))
    assert_rotation(F.R_frd_flu)


@PROPS
@given(vectors)
def test_ned_enu_round_trip(v):
    np.testing.assert_allclose(F.ned_from_enu(F.enu_from_ned(v)), v)
    np.testing.assert_allclose(F.enu_from_ned(F.ned_from_enu(v)), v)
    np.testing.assert_allclose(F.enu_from_ned(v), F.R_enu_ned @ v)


def test_ned_enu_axes():
    np.testing.assert_allclose(F.enu_from_ned([1, 0, 0]), [0, 1, 0])      # north
    np.testing.assert_allclose(F.enu_from_ned([0, 1, 0]), [1, 0, 0])      # east
    np.testing.assert_allclose(F.enu_from_ned([0, 0, 1]), [0, 0, -1])     # down
    assert_rotation(F.R_enu_ned)


@PROPS
@given(rotations)
def test_pybullet_boundary_round_trip(R_ned_frd):
    R_enu_flu = F.R_enu_flu_from_R_ned_frd(R_ned_frd)
    assert_rotation(R_enu_flu)
    np.testing.assert_allclose(F.R_ned_frd_from_R_enu_flu(R_enu_flu), R_ned_frd, atol=1e-12)


@PROPS
@given(angles)
def test_pybullet_boundary_heading(yaw):
    """A level vehicle at heading `yaw` (clockwise from north) is, in PyBullet's
    ENU/FLU, turned by pi/2 - yaw counter-clockwise from east."""
    R_enu_flu = F.R_enu_flu_from_R_ned_frd(F.R_ned_body_from_attitude(0, 0, yaw))
    np.testing.assert_allclose(R_enu_flu, F.rot_z(math.pi / 2 - yaw), atol=1e-12)


# ---------------------------------------------------------------------------
# camera mounts and the thesis's eq. 4.3.2
# ---------------------------------------------------------------------------


def test_mounts():
    np.testing.assert_allclose(F.R_body_cam_from_mount(-math.pi / 2), F.R_body_cam_down, atol=1e-12)
    np.testing.assert_allclose(F.R_body_cam_from_mount(0.0), F.R_body_cam_forward, atol=1e-12)
    for R in (F.R_body_cam_down, F.R_body_cam_forward, F.R_flu_cam_thesis):
        assert_rotation(R)
    # down camera: optical axis down, image top (-y_cam) toward the nose
    np.testing.assert_allclose(F.R_body_cam_down @ [0, 0, 1], [0, 0, 1])
    np.testing.assert_allclose(F.R_body_cam_down @ [0, -1, 0], [1, 0, 0])
    np.testing.assert_allclose(F.R_body_cam_down @ [1, 0, 0], [0, 1, 0])   # image right = body right
    # forward camera: optical axis forward, image top up
    np.testing.assert_allclose(F.R_body_cam_forward @ [0, 0, 1], [1, 0, 0])
    np.testing.assert_allclose(F.R_body_cam_forward @ [0, -1, 0], [0, 0, -1])


def test_thesis_eq_4_3_2_is_the_flu_form_of_our_frd_mount():
    np.testing.assert_allclose(F.R_frd_flu @ F.R_flu_cam_thesis, F.R_body_cam_down)
    np.testing.assert_allclose(F.R_flu_cam_thesis, F.R_flu_cam_thesis.T)    # symmetric, as the thesis uses it


@PROPS
@given(st.floats(-math.pi / 2, math.pi / 2), angles, angles)
def test_mount_angles(pitch, yaw, roll):
    R = F.R_body_cam_from_mount(pitch, yaw, roll)
    assert_rotation(R)
    axis = R @ [0, 0, 1]              # optical axis in the body
    assert axis[2] == pytest.approx(-math.sin(pitch), abs=1e-12)    # pitch down (negative) looks down
    if abs(math.cos(pitch)) > 1e-6:
        assert ang_diff(math.atan2(axis[1], axis[0]), yaw) < 1e-9


# ---------------------------------------------------------------------------
# marker frames, thesis eq. 4.3.1 and the yaw to align
# ---------------------------------------------------------------------------


def test_marker_object_points_are_opencvs_order():
    P = F.marker_object_points(0.2)
    np.testing.assert_allclose(P, [[-0.1, 0.1, 0], [0.1, 0.1, 0], [0.1, -0.1, 0], [-0.1, -0.1, 0]])


@PROPS
@given(angles)
def test_marker_flat(yaw):
    R = F.R_ned_marker_flat(yaw)
    assert_rotation(R)
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 0, -1], atol=1e-12)          # z out of the print = up
    x = R @ [1, 0, 0]
    assert ang_diff(F.heading_rad_of(x), yaw) < 1e-9


@PROPS
@given(angles, angles)
def test_thesis_yaw_equals_yaw_to_align_on_a_level_vehicle(vehicle_yaw, marker_yaw):
    """A level vehicle with the down camera above a flat marker: the thesis's
    yaw of the drone relative to the marker (eq. 4.3.1, Euler of eqs. 4.3.3-5)
    is the clockwise heading change that points the nose along the marker's
    +X, and pitch and roll relative to the marker are zero."""
    R_ned_body = F.R_ned_body_from_attitude(0.0, 0.0, vehicle_yaw)
    R_ned_cam = R_ned_body @ F.R_body_cam_down
    R_cam_marker = R_ned_cam.T @ F.R_ned_marker_flat(marker_yaw)
    thesis_yaw, thesis_pitch, thesis_roll = F.euler_zyx_from_R(F.R_marker_flu_thesis(R_cam_marker))
    align = F.yaw_to_align_rad(F.R_body_cam_down @ R_cam_marker)
    assert ang_diff(thesis_yaw, align) < 1e-9
    assert ang_diff(align, marker_yaw - vehicle_yaw) < 1e-9
    assert -math.pi < align <= math.pi
    assert thesis_pitch == pytest.approx(0, abs=1e-9) and thesis_roll == pytest.approx(0, abs=1e-9)


@pytest.mark.parametrize("marker_yaw", [math.pi, -math.pi])
def test_yaw_half_turn_is_plus_pi(marker_yaw):
    """Ranges are (-pi, pi]: a marker pointing backwards gives +pi, never -pi."""
    R_cam_marker = F.R_body_cam_down.T @ F.R_ned_marker_flat(marker_yaw)
    assert F.yaw_to_align_rad(F.R_body_cam_down @ R_cam_marker) == pytest.approx(math.pi, abs=1e-12)
    yaw, pitch, roll = F.euler_zyx_from_R(F.R_marker_flu_thesis(R_cam_marker))
    assert yaw == pytest.approx(math.pi, abs=1e-12) and roll == 0.0 and pitch == 0.0
    assert F.euler_zyx_from_R(F.rot_z(-math.pi))[0] == pytest.approx(math.pi)


def test_yaw_to_align_is_clockwise():
    # marker +X points east, vehicle faces north: turn right (clockwise) by 90 degrees
    R_cam_marker = (F.R_ned_body_from_attitude(0, 0, 0) @ F.R_body_cam_down).T @ F.R_ned_marker_flat(math.pi / 2)
    assert F.yaw_to_align_rad(F.R_body_cam_down @ R_cam_marker) == pytest.approx(math.pi / 2)


@PROPS
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), angles, angles)
def test_yaw_to_align_ignores_tilt(roll, pitch, vehicle_yaw, marker_yaw):
    R_ned_body = F.R_ned_body_from_attitude(roll, pitch, vehicle_yaw)
    R_body_marker = R_ned_body.T @ F.R_ned_marker_flat(marker_yaw)
    align = F.yaw_to_align_rad(R_body_marker, roll, pitch)
    assert ang_diff(align, marker_yaw - vehicle_yaw) < 1e-9


# ---------------------------------------------------------------------------
# angle wrapping
# ---------------------------------------------------------------------------


@PROPS
@given(any_angle)
def test_wrap_pi(a):
    w = F.wrap_pi(a)
    assert -math.pi < w <= math.pi
    k = (a - w) / (2 * math.pi)
    assert k == pytest.approx(round(k), abs=1e-9)


@PROPS
@given(st.floats(-1e6, 1e6, allow_nan=False))
def test_wrap_degrees(a):
    w = F.wrap_180(a)
    assert -180 < w <= 180
    assert ((a - w) / 360) == pytest.approx(round((a - w) / 360), abs=1e-9)
    h = F.wrap_360(a)
    assert 0 <= h < 360
    assert ((a - h) / 360) == pytest.approx(round((a - h) / 360), abs=1e-9)


@pytest.mark.parametrize("a, w", [(math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi), (0.0, 0.0),
                                  (2 * math.pi + 0.5, 0.5), (-0.5, -0.5)])
def test_wrap_pi_edges(a, w):
    assert F.wrap_pi(a) == pytest.approx(w, abs=1e-12)


@pytest.mark.parametrize("a, w180, w360", [(180, 180, 180), (-180, 180, 180), (540, 180, 180), (360, 0, 0),
                                           (-90, -90, 270), (-1e-20, -1e-20, 0.0), (725, 5, 5)])
def test_wrap_degree_edges(a, w180, w360):
    assert F.wrap_180(a) == pytest.approx(w180, abs=1e-12)
    assert F.wrap_360(a) == pytest.approx(w360, abs=1e-12)
    assert 0 <= F.wrap_360(a) < 360


def test_heading_of():
    assert F.heading_rad_of([0, 1, 5]) == pytest.approx(math.pi / 2)
    assert F.heading_rad_of([-1, 0, 0]) == pytest.approx(math.pi)
    assert F.heading_rad_of([0, -1, 0]) == pytest.approx(-math.pi / 2)


def test_quaternion_matches_scipy():
    rng = np.random.default_rng(3)
    mats = [F.R_from_euler_zyx(*rng.uniform(-math.pi, math.pi, 3)) for _ in range(300)]
    mats += [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]),
             F.rot_z(math.pi), F.rot_x(math.pi - 1e-9)]
    for R in mats:
        a = F.quat_wxyz_from_R(R)
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        b = np.array([w, x, y, z]) * (1.0 if w >= 0 else -1.0)
        # q and -q are the same rotation; both functions pick w >= 0 (ties at w = 0 may differ)
        assert np.allclose(a, b, atol=1e-9) or (abs(a[0]) < 1e-9 and np.allclose(a, -b, atol=1e-9))
        assert F.R_from_quat_wxyz(a) == pytest.approx(R, abs=1e-9)


def test_rvec_matches_scipy():
    rng = np.random.default_rng(8)
    mats = [F.R_from_euler_zyx(*rng.uniform(-math.pi, math.pi, 3)) for _ in range(300)]
    mats += [np.eye(3), F.rot_x(1e-7), F.rot_z(-3e-6), F.rot_y(math.pi - 1e-7), F.rot_x(math.pi)]
    for R in mats:
        a, b = F.rvec_from_R(R), Rotation.from_matrix(R).as_rotvec()
        if np.linalg.norm(b) > math.pi - 1e-6:  # at pi, v and -v are the same rotation
            assert np.allclose(a, b, atol=1e-6) or np.allclose(a, -b, atol=1e-6)
        else:
            assert np.allclose(a, b, atol=1e-12, rtol=1e-9)
        assert F.R_from_rvec(a) == pytest.approx(R, abs=1e-9)


@given(st.floats(-math.pi, math.pi), st.floats(-50, 50), st.floats(-50, 50))
@settings(derandomize=True, max_examples=100)
def test_level_from_ned_matches_body_offset_of_a_level_vehicle(yaw, north, east):
    # for a level vehicle the level frame is the body frame: R_level_ned = R_body_ned
    v = F.level_from_ned([north, east, 1.5], yaw)
    expected = F.R_ned_body_from_attitude(0.0, 0.0, yaw).T @ np.array([north, east, 1.5])
    np.testing.assert_allclose(v, expected, atol=1e-9)
