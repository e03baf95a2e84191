"""MarkerDetector on OpenCV's real photos, and the IPPE solution choice on exact projections."""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from markercli import frames
from markercli.config import Camera, MarkersConfig, VehicleConfig, load_camera, load_markers, parse_model
from markercli.detect import MarkerDetector, _angle_deg
from markercli.errors import ConfigError, InputError

DATA = Path(__file__).resolve().parents[1] / "data" / "detect"
GOLD = json.loads((DATA / "expected_gold.json").read_text())


def _gold(key):
    return {int(k): np.array(v, float).reshape(4, 2) for k, v in GOLD[key]["markers"].items()}


def _img(name):
    return cv2.imread(str(DATA / name))


@pytest.mark.parametrize("subpix", [False, True])
def test_single_markers_ids_and_corners(subpix):
    det = MarkerDetector(MarkersConfig(dictionary="DICT_6X6_250"), refine_subpix=subpix)
    dets = det.detect(_img("singlemarkersoriginal.jpg"))
    gold = _gold("singlemarkersoriginal.jpg")
    assert sorted(d.id for d in dets) == sorted(gold)
    for d in dets:
        assert d.corners_px.shape == (4, 2)
        assert np.abs(d.corners_px - gold[d.id]).max() <= 1.0
        assert not d.has_pose and d.to_json()["tvec"] is None and d.dictionary == "DICT_6X6_250"


def test_single_markers_pose_consistent_on_one_table():
    """All six markers lie on one table: with the tutorial calibration, every
    pose has the same normal (no flipped solution), and a small error."""
    cam = load_camera(DATA / "camera_tutorial.yaml")
    det = MarkerDetector(load_markers(DATA / "markers_single.yaml"), cam)
    dets = det.detect(_img("singlemarkersoriginal.jpg"))
    assert len(dets) == 6
    normals = np.array([frames.R_from_rvec(d.rvec)[:, 2] for d in dets])
    mean = normals.mean(axis=0) / np.linalg.norm(normals.mean(axis=0))
    angles = np.degrees(np.arccos(np.clip(normals @ mean, -1, 1)))
    assert angles.max() < 8.0, angles
    for d in dets:
        assert d.reprojection_error_px < 0.5
        assert d.distance_m == pytest.approx(np.linalg.norm(d.tvec))
        assert 0 <= d.ambiguity <= 1
        # default mount: down-looking, image top to the nose: cam x = right, cam y = aft
        assert d.marker_offset_frd_m == pytest.approx([-d.tvec[1], d.tvec[0], d.tvec[2]])


def test_grid_board_custom_dictionary_pooled_pose():
    cam = load_camera(DATA / "camera_tutorial.yaml")
    mk = load_markers(DATA / "markers_grid.yaml")
    img = _img("gboriginal.jpg")
    gold = _gold("gboriginal.jpg|gboriginal.png")
    corners_only = MarkerDetector(mk, refine_subpix=False).detect(img)
    assert sorted(d.id for d in corners_only) == sorted(gold) == list(range(35))
    for d in corners_only:
        assert np.abs(d.corners_px - gold[d.id]).max() <= 1.0
    # DICT_6X6_250 finds nothing in it (the custom dictionary is needed)
    assert MarkerDetector(MarkersConfig(dictionary="DICT_6X6_250")).detect(img) == []
    dets = MarkerDetector(mk, cam).detect(img)
    assert len(dets) == 1
    b = dets[0]
    assert b.board == "tutorial_grid" and b.marker_ids == list(range(35))
    assert b.reprojection_error_px < 3.0
    # the board outline (projected) encloses every marker (to the ~2 px the
    # tutorial calibration fits this photo)
    outline = b.corners_px.astype(np.float32).reshape(-1, 1, 2)
    for d in corners_only:
        for u, v in d.corners_px:
            assert cv2.pointPolygonTest(outline, (float(u), float(v)), True) > -6.0
    assert 0.3 < b.distance_m < 1.0


def test_charuco_board_pooled_pose():
    cam = load_camera(DATA / "camera_charuco.yaml")
    mk = load_markers(DATA / "markers_charuco.yaml")
    img = _img("choriginal.jpg")
    ids = sorted(d.id for d in MarkerDetector(mk).detect(img))
    assert ids == sorted(_gold("choriginal.jpg (== img_01.jpg)"))
    dets = MarkerDetector(mk, cam).detect(img)
    assert len(dets) == 1 and dets[0].board == "tutorial_charuco" and len(dets[0].marker_ids) == 17
    assert dets[0].reprojection_error_px < 1.0
    # the pooled pose agrees with a single marker's pose (marker 8 near the middle)
    singles = {d.id: d for d in MarkerDetector(MarkersConfig(dictionary="DICT_6X6_250", size_m=0.02), cam,
                                               pose_prior="lowest_error").detect(img)}
    Rb, Rm = frames.R_from_rvec(dets[0].rvec), frames.R_from_rvec(singles[8].rvec)
    assert np.degrees(np.arccos(np.clip(Rb[:, 2] @ Rm[:, 2], -1, 1))) < 10.0
    assert np.linalg.norm(dets[0].tvec - singles[8].tvec) < 0.05


def test_camera_size_mismatch_names_rescale():
    cam = load_camera(DATA / "camera_tutorial.yaml")
    det = MarkerDetector(MarkersConfig(), cam)
    small = cv2.resize(_img("singlemarkersoriginal.jpg"), (320, 240))
    with pytest.raises(InputError, match="calibrate rescale"):
        det.detect(small)


def test_unknown_dictionary():
    with pytest.raises(ConfigError, match="unknown dictionary"):
        parse_model(MarkersConfig, {"dictionary": "DICT_9X9_1"}, "markers.yaml")
    with pytest.raises(InputError, match="unknown dictionary"):
        MarkerDetector(MarkersConfig.model_construct(dictionary="DICT_9X9_1"))


def test_board_ids_outside_dictionary():
    mk = MarkersConfig(dictionary="DICT_4X4_50", boards=[dict(kind="grid", markers_x=8, markers_y=8,
                                                               marker_size_m=0.03, separation_m=0.01)])
    with pytest.raises(ConfigError, match="ids 0 to 63"):
        MarkerDetector(mk)


# ---------------------------------------------------------------------------
# the IPPE solution choice, on exact projections with seeded corner noise
# ---------------------------------------------------------------------------

CAM = Camera.from_fov(640, 480, 60.0)


def _corners(T_cam_marker, size_m, rng, sigma_px):
    obj = frames.marker_object_points(size_m)
    uv, _ = cv2.projectPoints(obj, frames.rvec_from_R(T_cam_marker[:3, :3]), T_cam_marker[:3, 3], CAM.K, CAM.dist)
    return uv.reshape(4, 2) + rng.normal(0.0, sigma_px, (4, 2))


def _pose_of(det, corners, attitude):
    return det.pose_from_corners(corners, 0, attitude)


@pytest.mark.parametrize("roll_deg,pitch_deg", [(0.0, 0.0), (8.0, -6.0)])
def test_flat_prior_never_flips_where_lowest_error_does(roll_deg, pitch_deg):
    """A 0.2 m marker on the ground seen from 3-8 m: the two IPPE solutions
    are nearly tied, and with 0.3 px corner noise the wrong one often fits
    better. The flat prior with the attitude known never picks it."""
    rng = np.random.default_rng(4)
    veh = VehicleConfig()
    roll, pitch = math.radians(roll_deg), math.radians(pitch_deg)
    flat = MarkerDetector(MarkersConfig(size_m=0.2), CAM, veh)
    lowest = MarkerDetector(MarkersConfig(size_m=0.2), CAM, veh, pose_prior="lowest_error")
    flips_flat = flips_lowest = 0
    for _ in range(150):
        yaw = rng.uniform(-math.pi, math.pi)
        h = rng.uniform(3.0, 8.0)
        R_ned_body = frames.R_ned_body_from_attitude(roll, pitch, yaw)
        R_ned_cam = R_ned_body @ veh.R_body_cam_matrix()
        p_marker = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 0.0]) * h
        R_ned_marker = frames.R_ned_marker_flat(rng.uniform(-math.pi, math.pi))
        T = frames.T_inverse(frames.T_from_R_t(R_ned_cam, [0, 0, -h])) @ frames.T_from_R_t(R_ned_marker, p_marker)
        c = _corners(T, 0.2, rng, 0.3)
        true_z = T[:3, 2]
        # the IPPE solution nearer the truth is the right one
        _, rvecs, _, _ = cv2.solvePnPGeneric(frames.marker_object_points(0.2), c, CAM.K, CAM.dist,
                                             flags=cv2.SOLVEPNP_IPPE_SQUARE)
        right = max(rvecs, key=lambda r: frames.R_from_rvec(r)[:, 2] @ true_z).ravel()
        wrong = min(rvecs, key=lambda r: frames.R_from_rvec(r)[:, 2] @ true_z).ravel()
        for det, is_flat in ((flat, True), (lowest, False)):
            d = _pose_of(det, c, (roll, pitch))
            # polished by LM: nearer the wrong IPPE solution than the right one
            flipped = (_angle_deg(d.R_cam_marker, frames.R_from_rvec(wrong))
                       < _angle_deg(d.R_cam_marker, frames.R_from_rvec(right)))
            if is_flat:
                flips_flat += flipped
            else:
                flips_lowest += flipped
    assert flips_flat == 0
    assert flips_lowest > 10  # the problem is real


def test_flat_prior_drops_a_solution_the_corners_rule_out():
    """A marker on a wall in front of a tilted hand-held camera: the flat
    solution does not fit the corners, so the better-fitting one is kept."""
    rng = np.random.default_rng(1)
    T = frames.T_from_R_t(frames.rot_x(math.radians(140.0)), [0.05, -0.02, 0.7])
    c = _corners(T, 0.2, rng, 0.05)
    d = _pose_of(MarkerDetector(MarkersConfig(size_m=0.2), CAM), c, None)
    assert frames.R_from_rvec(d.rvec)[:, 2] @ T[:3, 2] > 0.99
    assert d.ambiguity < 0.25


def test_yaw_to_align_and_euler_of_level_vehicle_above_marker():
    """Level vehicle 4 m above a marker whose +X points 30 deg right of the
    nose: offset [0, 0, 4], yaw_to_align +30; thesis (FLU, z up) yaw of the
    body relative to the marker +30, pitch and roll 0."""
    veh = VehicleConfig()
    det = MarkerDetector(MarkersConfig(size_m=0.2), CAM, veh)
    R_ned_cam = veh.R_body_cam_matrix()
    T = frames.T_inverse(frames.T_from_R_t(R_ned_cam, [0, 0, -4.0])) @ frames.T_from_R_t(
        frames.R_ned_marker_flat(math.radians(30.0)), [0.0, 0.0, 0.0])
    d = _pose_of(det, _corners(T, 0.2, np.random.default_rng(0), 0.0), (0.0, 0.0))
    assert d.marker_offset_frd_m == pytest.approx([0.0, 0.0, 4.0], abs=1e-6)
    assert d.distance_m == pytest.approx(4.0, abs=1e-6)
    assert d.yaw_to_align_deg == pytest.approx(30.0, abs=1e-5)
    assert d.euler_zyx_deg["yaw"] == pytest.approx(30.0, abs=1e-5)
    assert d.euler_zyx_deg["pitch"] == pytest.approx(0.0, abs=1e-5)
    assert d.euler_zyx_deg["roll"] == pytest.approx(0.0, abs=1e-5)
    q = np.asarray(d.quaternion_wxyz)
    assert np.linalg.norm(q) == pytest.approx(1.0) and q[0] >= 0
    assert frames.R_from_quat_wxyz(q) == pytest.approx(frames.R_marker_flu_thesis(frames.R_from_rvec(d.rvec)))
    assert d.reprojection_error_px < 1e-3


def test_camera_offset_and_forward_mount():
    """A forward-looking camera mounted 0.1 m ahead of the centre of mass sees
    a marker 5 m ahead on a wall-like plane facing the vehicle."""
    veh = VehicleConfig(mount={"pitch_deg": 0.0}, camera_offset_frd_m=[0.1, 0.0, 0.0])
    det = MarkerDetector(MarkersConfig(size_m=0.2), CAM, veh, pose_prior="lowest_error")
    # marker facing the camera: marker z = -cam z, marker y = -cam y (printed top up)
    T = frames.T_from_R_t(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 5.0])
    d = _pose_of(det, _corners(T, 0.2, np.random.default_rng(0), 0.0), None)
    assert d.marker_offset_frd_m == pytest.approx([5.1, 0.0, 0.0], abs=1e-5)
    assert d.bearing_deg == pytest.approx(0.0, abs=1e-4)


def test_yaw_to_align_matches_frames_helper_with_attitude():
    rng = np.random.default_rng(7)
    veh = VehicleConfig(mount={"pitch_deg": -80.0, "yaw_deg": 10.0, "roll_deg": 3.0})
    det = MarkerDetector(MarkersConfig(size_m=0.2), CAM, veh)
    for _ in range(20):
        roll, pitch, yaw = rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-3, 3)
        R_ned_body = frames.R_ned_body_from_attitude(roll, pitch, yaw)
        R_ned_cam = R_ned_body @ veh.R_body_cam_matrix()
        R_ned_marker = frames.R_ned_marker_flat(rng.uniform(-3, 3))
        T = frames.T_inverse(frames.T_from_R_t(R_ned_cam, [0, 0, -3.0])) @ frames.T_from_R_t(R_ned_marker, [0.2, -0.1, 0])
        d = _pose_of(det, _corners(T, 0.2, rng, 0.0), (roll, pitch))
        R_body_marker = veh.R_body_cam_matrix() @ frames.R_from_rvec(d.rvec)
        assert d.yaw_to_align_deg == pytest.approx(math.degrees(frames.yaw_to_align_rad(R_body_marker, roll, pitch)), abs=1e-9)
        true_yaw = math.degrees(frames.wrap_pi(frames.heading_rad_of(R_ned_marker[:, 0]) - yaw))
        assert d.yaw_to_align_deg == pytest.approx(true_yaw, abs=0.1)


def test_legacy_charuco_board_is_pooled_from_markers_yaml(tmp_path):
    """A `boards:` ChArUco entry with legacy_pattern: true (even rows, pre-OpenCV-4.6 layout)
    pools its markers into one board pose; read as the default layout the same view does not fit."""
    import calib_synth

    from markercli import gen_markers as gm

    pg = gm.charuco_page(6, 4, 40.0, 30.0, "DICT_5X5_100", label=False, legacy=True)
    page = gm.raster(pg, 2 * 25.4)  # 2 px per mm
    img = calib_synth.plane_views(page, (pg.width_mm / 1000, pg.height_mm / 1000), 1, seed=3,
                                  depth_m=(0.4, 0.45), max_tilt_deg=20)[0]
    cam = calib_synth.true_camera()
    (tmp_path / "markers.yaml").write_text(
        "dictionary: DICT_5X5_100\nsize_m: 0.03\nboards:\n  - kind: charuco\n    name: old_board\n"
        "    squares_x: 6\n    squares_y: 4\n    square_size_m: 0.04\n    marker_size_m: 0.03\n"
        "    legacy_pattern: true\n")
    mk = load_markers(tmp_path / "markers.yaml")
    assert mk.boards[0].legacy_pattern is True
    dets = MarkerDetector(mk, cam).detect(img)
    assert len(dets) == 1 and dets[0].board == "old_board" and dets[0].marker_ids == list(range(12))
    assert dets[0].reprojection_error_px < 1.0
    assert 0.35 < dets[0].distance_m < 0.5
    wrong = mk.model_copy(update={"boards": [mk.boards[0].model_copy(update={"legacy_pattern": False})]})
    (bad,) = MarkerDetector(wrong, cam).detect(img)
    assert bad.board == "old_board" and bad.reprojection_error_px > 5.0  # markers put in the wrong squares
