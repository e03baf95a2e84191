"""Calibration accuracy, proven on real photos (OpenCV's references) and on synthetic ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from markercli import calibrate as cal
from markercli.config import CharucoTarget, ChessboardTarget, load_camera

import calib_synth  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data" / "calibrate"
CHESS = ChessboardTarget(kind="chessboard", cols=9, rows=6, square_size_m=0.025)
# OpenCV's ArUco calibration tutorial board (verified: every photo gives 17 markers, 24 corners)
TUTORIAL_CHARUCO = CharucoTarget(kind="charuco", squares_x=5, squares_y=7, square_size_m=0.04, marker_size_m=0.02,
                                 dictionary="DICT_6X6_250")

# MANIFEST.md: OpenCV 5.1, default flags (plumb_bob, nothing fixed), as our default solve
REF_LEFT_DEFAULT_FLAGS = {"fx": 536.07, "fy": 536.02, "cx": 342.37, "cy": 235.54}
# OpenCV's python test result for the same 13 views (flags 0, 5x5 cornerSubPix window)
REF_LEFT_PYTHON_TEST = {"fx": 532.80992189, "fy": 532.93346422, "cx": 342.4952186, "cy": 233.8879292}


def _intrinsics(cam):
    return {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy}


def _rel_err(got: dict, ref: dict) -> dict:
    return {k: abs(got[k] - ref[k]) / abs(ref[k]) for k in ref}


def test_real_chessboard_left01_14_matches_opencv_reference():
    paths = sorted(DATA.glob("left*.jpg"))
    assert len(paths) == 13
    run = cal.calibrate(paths, CHESS)
    assert not run.rejected
    assert run.solution.rms_px <= 0.5
    got = _intrinsics(run.camera)
    for ref in (REF_LEFT_DEFAULT_FLAGS, REF_LEFT_PYTHON_TEST):
        errs = _rel_err(got, ref)
        assert max(errs.values()) < 0.01, (got, ref, errs)
    # same lens: strong barrel distortion, k1 as in OpenCV's results (-0.265 .. -0.281)
    assert -0.30 < run.camera.dist[0] < -0.25
    # the std devs are those of a well-posed solve (well below the 1 % agreement)
    assert np.all(run.solution.std_intrinsics < 2.0)


def test_real_chessboard_sb_detector_agrees_too():
    run = cal.calibrate(sorted(DATA.glob("left*.jpg")), CHESS, cal.CalibrateOptions(sb=True))
    assert run.solution.rms_px <= 0.5
    # the references themselves differ by up to 0.6 % (sub-pixel windows); the SB
    # detector's corners are closest to the 5x5-window python test's
    assert max(_rel_err(_intrinsics(run.camera), REF_LEFT_PYTHON_TEST).values()) < 0.01


def test_real_charuco_four_views_match_opencv_tutorial_calibration():
    ref = load_camera(DATA / "tutorial_camera_charuco.yml")
    paths = sorted(DATA.glob("img_0*.jpg"))
    run = cal.calibrate(paths, TUTORIAL_CHARUCO, cal.CalibrateOptions(min_views=4))
    assert len(run.solution.views) == 4
    assert all(len(v.object_points) == 24 for v in run.solution.views)
    errs = _rel_err(_intrinsics(run.camera), _intrinsics(ref))
    assert max(errs.values()) < 0.02, errs
    assert run.solution.rms_px < 0.3  # OpenCV's own: 0.182


def _detected_views(images, det, names=None):
    views = []
    for i, img in enumerate(images):
        found = det.detect(img)
        assert not isinstance(found, str), f"view {i}: {found}"
        views.append(cal.View(names[i] if names else f"synthetic{i:02d}", *found))
    return views


def _check_truth(cam, true):
    assert cam.fx == pytest.approx(true.fx, rel=0.005)
    assert cam.fy == pytest.approx(true.fy, rel=0.005)
    assert abs(cam.cx - true.cx) < 2.0
    assert abs(cam.cy - true.cy) < 2.0
    assert abs(cam.dist[0] - true.dist[0]) < 0.02


@pytest.fixture(scope="module")
def synthetic20():
    return calib_synth.synthetic_views(20, seed=2024)


def test_synthetic_20_views_recover_the_true_camera(synthetic20):
    true = calib_synth.true_camera()
    views = _detected_views([v.image for v in synthetic20], cal.Detector(CHESS))
    sol = cal.solve(views, (640, 480))
    assert not sol.outliers
    _check_truth(sol.camera, true)
    assert sol.rms_px < 0.2


def test_synthetic_with_two_corrupted_views_drops_exactly_them(synthetic20):
    true = calib_synth.true_camera()
    good = [v.image for v in synthetic20]
    bent = calib_synth.corrupt_warp(synthetic20[4], seed=99, amplitude_px=4.0)
    wrong = calib_synth.other_camera_view(seed=77).image  # a photo from another camera
    images = good + [bent, wrong]
    names = [f"good{i:02d}" for i in range(20)] + ["bent", "other-camera"]
    det = cal.Detector(CHESS)
    views = _detected_views(images, det, names)
    # without rejection the corrupted views do pull the answer
    polluted = cal.solve(views, (640, 480), outlier_ratio=0)
    assert polluted.rms_px > 2 * cal.solve(views[:20], (640, 480)).rms_px
    sol = cal.solve(views, (640, 480))
    assert sorted(v.source for v, _e, _w in sol.outliers) == ["bent", "other-camera"]
    assert len(sol.views) == 20
    _check_truth(sol.camera, true)
