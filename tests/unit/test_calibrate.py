"""Unit tests of markercli.calibrate: inputs, frame filters, detection, outliers, coverage, rescale."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from markercli import calibrate as cal
from markercli.config import CalibrationInfo, Camera, ChessboardTarget, charuco_board
from markercli.errors import InputError

import calib_synth  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data" / "calibrate"
CHESS = ChessboardTarget(kind="chessboard", cols=9, rows=6, square_size_m=0.025)


# --- inputs -----------------------------------------------------------------


@pytest.mark.parametrize("text,expected", [("9x6", (9, 6)), (" 7 X 5 ", (7, 5)), ("1280x720", (1280, 720))])
def test_parse_size(text, expected):
    assert cal.parse_size(text) == expected


@pytest.mark.parametrize("text", ["9", "9x", "ax6", "9x0", "-9x6", ""])
def test_parse_size_rejects(text):
    with pytest.raises(InputError, match="--chessboard"):
        cal.parse_size(text, "--chessboard")


def test_expand_inputs_folder_glob_file_and_duplicates(tmp_path):
    for name in ("b.jpg", "a.jpg", ".hidden.jpg", "notes.txt"):
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "sub").mkdir()
    got = cal.expand_inputs([tmp_path, str(tmp_path / "*.jpg"), tmp_path / "a.jpg"])
    assert [p.name for p in got] == ["a.jpg", "b.jpg", "notes.txt"]


def test_expand_inputs_missing_names_each_problem(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError) as exc:
        cal.expand_inputs([tmp_path / "nope.jpg", str(tmp_path / "*.png"), tmp_path / "empty"])
    lines = exc.value.lines
    assert len(lines) == 3
    assert "no such file" in lines[0] and "matches no files" in lines[1] and "no files" in lines[2]


def test_read_frames_lists_unreadable_and_non_images(tmp_path):
    shutil.copy(DATA / "left01.jpg", tmp_path / "good.jpg")
    (tmp_path / "broken.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    (tmp_path / "notes.txt").write_text("hello")
    items = list(cal.read_frames(cal.expand_inputs([tmp_path])))
    by_name = {Path(i.source).name: i for i in items}
    assert isinstance(by_name["good.jpg"], cal.Frame) and by_name["good.jpg"].gray.shape == (480, 640)
    assert by_name["broken.jpg"].reason == "skipped: unreadable image"
    assert by_name["notes.txt"].reason == "skipped: not an image or video file"


def test_sharpness_drops_with_blur():
    g = cv2.imread(str(DATA / "left01.jpg"), cv2.IMREAD_GRAYSCALE)
    assert cal.sharpness(cv2.GaussianBlur(g, (0, 0), 3)) < 0.2 * cal.sharpness(g)


def _write_video(path: Path, frames: list[np.ndarray], fps: float = 10.0) -> None:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h), False)
    assert vw.isOpened()
    for f in frames:
        vw.write(f)
    vw.release()


def test_video_every_blur_and_duplicate_filters(tmp_path):
    views = calib_synth.synthetic_views(5, seed=11)
    frames = []
    for i, v in enumerate(views):
        frames += [v.image] * 3  # the camera rests: near-duplicates
        if i == 2:
            frames.append(cv2.GaussianBlur(v.image, (0, 0), 4.0))  # a fast move: motion blur
    video = tmp_path / "pan.avi"
    _write_video(video, frames)
    items = list(cal.read_frames([video], every=1))
    assert len(items) == len(frames)
    kept = [i for i in items if isinstance(i, cal.Frame)]
    reasons = [i.reason for i in items if isinstance(i, cal.Rejection)]
    assert [k.frame for k in kept] == [0, 3, 6, 10, 13]
    assert sum(r.startswith("near-duplicate") for r in reasons) == 10
    assert sum(r.startswith("too blurred") for r in reasons) == 1
    # every 3rd frame: one sample per view (the blurred frame shifts the later ones)
    kept3 = [i.frame for i in cal.read_frames([video], every=3) if isinstance(i, cal.Frame)]
    assert kept3[:3] == [0, 3, 6]
    assert cal.count_work([video], 3) == math.ceil(len(frames) / 3)


def test_unreadable_video_is_skipped(tmp_path):
    bad = tmp_path / "clip.mp4"
    bad.write_bytes(b"definitely not a video")
    items = list(cal.read_frames([bad]))
    assert len(items) == 1 and items[0].reason.startswith("skipped")


# --- detection ----------------------------------------------------------------


def test_chessboard_detection_subpixel_matches_truth():
    view = calib_synth.synthetic_views(1, seed=3)[0]
    obj, img = cal.Detector(CHESS).detect(view.image)
    assert obj.shape == (54, 3) and img.shape == (54, 2)
    assert np.abs(img - view.image_points).max() < 0.3  # px
    obj_sb, img_sb = cal.Detector(CHESS, sb=True).detect(view.image)
    # the two detectors may number the corners from opposite ends (a 180 degree turn of
    # the board frame: a rigid motion, so it does not matter to a calibration)
    err_sb = min(np.abs(img_sb - view.image_points).max(), np.abs(img_sb[::-1] - view.image_points).max())
    assert err_sb < 0.3


def test_chessboard_not_found_reason():
    blank = np.full((480, 640), 128, np.uint8)
    assert cal.Detector(CHESS).detect(blank) == "pattern not found"


def test_charuco_partial_view_is_usable():
    from markercli.config import CharucoTarget

    tgt = CharucoTarget(kind="charuco", squares_x=5, squares_y=7, square_size_m=0.04, marker_size_m=0.02,
                        dictionary="DICT_6X6_250")
    img = cv2.imread(str(DATA / "img_01.jpg"), cv2.IMREAD_GRAYSCALE)
    det = cal.Detector(tgt)
    obj, pts = det.detect(img)
    assert len(obj) == 24
    # hide the left half of the board: still a usable (partial) view
    xmid = int(np.median(pts[:, 0]))
    partial = img.copy()
    partial[:, :xmid] = 255
    obj2, pts2 = det.detect(partial)
    assert 6 <= len(obj2) < 24
    assert set(map(tuple, obj2.round(4))) <= set(map(tuple, obj.round(4)))


# --- solve and outliers -------------------------------------------------------------


def _views_from(synth, det):
    out = []
    for i, v in enumerate(synth):
        obj, img = det.detect(v.image)
        out.append(cal.View(f"v{i}", obj, img))
    return out


def test_solve_rejects_a_corrupted_view_and_names_it():
    det = cal.Detector(CHESS)
    synth = calib_synth.synthetic_views(8, seed=5)
    views = _views_from(synth, det)
    bad_obj, bad_img = det.detect(calib_synth.corrupt_warp(synth[0], seed=1, amplitude_px=5.0))
    views.append(cal.View("bent", bad_obj, bad_img))
    sol = cal.solve(views, (640, 480))
    assert [v.source for v, _e, _w in sol.outliers] == ["bent"]
    assert "outlier" in sol.outliers[0][2]
    assert len(sol.views) == 8 and len(sol.per_view_rms_px) == 8
    assert sol.rounds == 2
    assert sol.std_intrinsics.shape == (4,) and sol.std_distortion.shape == (5,)
    assert np.all(sol.std_intrinsics > 0)


def test_solve_keeps_everything_with_outlier_ratio_zero_and_rational_model():
    det = cal.Detector(CHESS)
    views = _views_from(calib_synth.synthetic_views(8, seed=6), det)
    sol = cal.solve(views, (640, 480), model="rational", outlier_ratio=0)
    assert sol.camera.dist.shape == (8,)
    assert sol.camera.distortion_model == "rational_polynomial"
    assert len(sol.views) == 8 and not sol.outliers


def test_solve_too_few_views_and_bad_model():
    with pytest.raises(InputError, match="only 2 usable views"):
        cal.solve([cal.View("a", np.zeros((4, 3)), np.zeros((4, 2)))] * 2, (640, 480))
    with pytest.raises(InputError, match="--model"):
        cal.solve([], (640, 480), model="fisheye")


# --- coverage and distortion field ----------------------------------------------------------


def test_coverage_full_and_centre_only():
    w, h = 640, 480
    u, v = np.meshgrid(np.linspace(2, w - 3, 12), np.linspace(2, h - 3, 9))
    full = np.stack([u.ravel(), v.ravel()], 1)
    c = cal.coverage([full], (w, h))
    assert c.area_fraction > 0.95 and c.cell_fraction == 1.0 and not c.warnings
    centre = full * 0.3 + np.array([w, h]) * 0.35
    c2 = cal.coverage([centre], (w, h))
    assert c2.area_fraction < 0.15
    assert len(c2.warnings) == 2 and "left" in c2.warnings[1] and "bottom" in c2.warnings[1]


def test_distortion_field_direction():
    cam = calib_synth.true_camera()  # barrel (k1 < 0): the lens pulls edge pixels toward the centre
    u, v, du, dv = cal.distortion_field(cam, 80)
    assert du[0, 0] > 0 and dv[0, 0] > 0 and du[-1, -1] < 0 and dv[-1, -1] < 0
    ideal = Camera(K=cam.K, dist=np.zeros(5), width=640, height=480)
    _, _, du0, dv0 = cal.distortion_field(ideal, 80)
    assert np.abs(du0).max() < 1e-6 and np.abs(dv0).max() < 1e-6


# --- rescale -------------------------------------------------------------------


def _cam(w=640, h=480):
    K = np.array([[500.0, 0, 321.3], [0, 502.0, 238.7], [0, 0, 1]])
    info = CalibrationInfo(rms_px=0.2, date="2026-01-01", target={"kind": "chessboard"})
    return Camera(K=K, dist=np.array([-0.2, 0.05, 0.001, 0.0, 0.0]), width=w, height=h, calibration=info)


def _pixel(K, p):
    q = K @ p
    return q[:2] / q[2]


def test_rescale_same_aspect_keeps_pixel_centres():
    cam = _cam()
    new = cal.rescale_camera(cam, 1280, 960)
    assert (new.width, new.height) == (1280, 960)
    assert new.fx == pytest.approx(1000.0) and new.fy == pytest.approx(1004.0)
    assert new.cx == pytest.approx(2 * 321.8 - 0.5) and new.cy == pytest.approx(2 * 239.2 - 0.5)
    np.testing.assert_array_equal(new.dist, cam.dist)
    assert new.calibration.rescaled_from == [640, 480]
    # rescaling twice keeps the size it was calibrated at
    assert cal.rescale_camera(new, 320, 240).calibration.rescaled_from == [640, 480]


def test_rescale_keeps_latency_and_source_and_asks_the_device_for_the_new_size(tmp_path):
    from dataclasses import replace

    from markercli.config.camera import CameraSource, load_camera, save_camera

    cam = replace(_cam(), latency_s=0.07,
                  capture=CameraSource(device="/dev/video0", width=640, height=480, rate_hz=30, fourcc="MJPG"))
    new = cal.rescale_camera(cam, 1280, 960)
    back = load_camera(save_camera(new, tmp_path / "cam_1280x960.yaml"))
    assert back.latency_s == pytest.approx(0.07)
    assert (back.capture.device, back.capture.width, back.capture.height) == ("/dev/video0", 1280, 960)
    assert (back.capture.rate_hz, back.capture.fourcc) == (30, "MJPG")
    # a source that asks for no size stays so (a pipe's frames default to the calibration's size)
    piped = cal.rescale_camera(replace(_cam(), capture=CameraSource(device="pipe:cam", pixel_format="i420")), 1280, 960)
    assert (piped.capture.width, piped.capture.height, piped.capture.pixel_format) == (None, None, "i420")


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-0.4, 0.4), st.sampled_from([(1280, 720), (640, 360), (480, 480), (800, 480)]))
def test_rescale_with_crop_maps_points_like_the_image(x, y, size):
    """A ray lands where the old pixel lands after scaling the image and cropping its centre."""
    cam = _cam()
    w, h = size
    new = cal.rescale_camera(cam, w, h, allow_crop=True)
    s = max(w / 640, h / 480)
    p = np.array([x, y, 1.0])
    u, v = _pixel(cam.K, p)
    # image-space resampling: pixel centres at (i + 0.5) / s - 0.5
    u_img = (u + 0.5) * s - 0.5 - (640 * s - w) / 2
    v_img = (v + 0.5) * s - 0.5 - (480 * s - h) / 2
    np.testing.assert_allclose(_pixel(new.K, p), [u_img, v_img], atol=1e-9)
    # the rescaled camera describes what cv2.resize + crop produce
    assert new.fx == pytest.approx(new.fy * 500 / 502)


def test_rescale_refuses_aspect_change_without_allow_crop():
    with pytest.raises(InputError, match="aspect ratio.*--allow-crop"):
        cal.rescale_camera(_cam(), 1280, 720)
    with pytest.raises(InputError):
        cal.rescale_camera(_cam(), 0, 720)


def test_rescale_matches_a_resized_image_detection():
    """Detect a board in an image and in its 2x resize: the rescaled K reprojects the big one."""
    cam = calib_synth.true_camera()
    view = calib_synth.synthetic_views(1, seed=8, cam=cam)[0]
    big = cv2.resize(view.image, (1280, 960), interpolation=cv2.INTER_CUBIC)
    det = cal.Detector(CHESS)
    obj, img_big = det.detect(big)
    new = cal.rescale_camera(cam, 1280, 960)
    R, t = view.T_cam_board[:3, :3], view.T_cam_board[:3, 3]
    uv, _ = cv2.projectPoints(obj.astype(float), cv2.Rodrigues(R)[0], t, new.K, new.dist)
    assert np.abs(uv.reshape(-1, 2) - img_big).max() < 0.6


@pytest.mark.parametrize("sb", [False, True])
def test_big_frames_are_found_on_a_reduced_copy_and_refined_at_full_size(sb):
    g = cv2.imread(str(DATA / "left01.jpg"), cv2.IMREAD_GRAYSCALE)
    big = cv2.resize(g, (1920, 1440), interpolation=cv2.INTER_CUBIC)  # > 1600 px: detection runs on a copy
    _, small_pts = cal.Detector(CHESS).detect(g)
    _, big_pts = cal.Detector(CHESS, sb=sb).detect(big)  # sb: findChessboardCornersSB, then cornerSubPix
    expected = (small_pts + 0.5) * 3 - 0.5
    err = min(np.abs(big_pts - expected).max(), np.abs(big_pts[::-1] - expected).max())
    assert err < 1.0  # px at 3x: the same corners, refined at full resolution


def test_legacy_charuco_layout_is_detected_by_trying_it():
    """An even-row board printed with OpenCV < 4.6's layout: markers found, corners only in legacy mode."""
    from markercli import dictionaries
    from markercli.config import CharucoTarget

    tgt = CharucoTarget(kind="charuco", squares_x=5, squares_y=4, square_size_m=0.04, marker_size_m=0.03,
                        dictionary="DICT_5X5_100")
    old = cv2.aruco.CharucoBoard((5, 4), 0.04, 0.03, dictionaries.get_dictionary("DICT_5X5_100"))
    old.setLegacyPattern(True)
    page = cv2.copyMakeBorder(old.generateImage((500, 400)), 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)
    size_m = (page.shape[1] / 500 * 0.2, page.shape[0] / 400 * 0.16)
    img = calib_synth.plane_views(page, size_m, 1, seed=2, depth_m=(0.35, 0.4), max_tilt_deg=15)[0]
    plain = cv2.aruco.CharucoDetector(charuco_board(tgt, tgt.dictionary)).detectBoard(img)
    assert plain[3] is not None and len(plain[3]) >= 4 and (plain[1] is None or len(plain[1]) == 0)
    det = cal.Detector(tgt)
    obj, pts = det.detect(img)
    assert det.legacy and len(obj) == 12  # 4 x 3 inner corners


def test_explicit_legacy_target_is_used_directly_and_not_overridden():
    """legacy_pattern: true builds the legacy board up front; a default-layout view of the
    same board is then NOT rescued by switching back (the target's word stands)."""
    from markercli import gen_markers as gm
    from markercli.config import CharucoTarget

    tgt = CharucoTarget(kind="charuco", squares_x=5, squares_y=4, square_size_m=0.04, marker_size_m=0.03,
                        dictionary="DICT_5X5_100", legacy_pattern=True)
    det = cal.Detector(tgt)
    assert det.legacy and det.board.getLegacyPattern()
    assert "legacy pattern" in cal.describe_target(tgt)

    def view(legacy: bool) -> np.ndarray:
        pg = gm.charuco_page(5, 4, 40.0, 30.0, "DICT_5X5_100", label=False, legacy=legacy)
        page = gm.raster(pg, 2 * 25.4)  # 2 px per mm
        return calib_synth.plane_views(page, (pg.width_mm / 1000, pg.height_mm / 1000), 1, seed=2,
                                       depth_m=(0.3, 0.35), max_tilt_deg=15)[0]

    obj, _ = det.detect(view(legacy=True))
    assert len(obj) == 12  # 4 x 3 inner corners
    why = det.detect(view(legacy=False))
    assert isinstance(why, str) and "too few ChArUco corners" in why
    assert det.legacy and det.board.getLegacyPattern()
