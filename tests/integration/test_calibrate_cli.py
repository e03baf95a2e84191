"""`markercli calibrate` end to end: real photos, videos, outputs, and every bad-input case."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from markercli.config import load_camera
from markercli.outputs import RECORD_NAME

import calib_synth  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data" / "calibrate"
LEFT = sorted(DATA.glob("left*.jpg"))
CHESS_ARGS = ["--chessboard", "9x6", "--square-mm", "25"]


@pytest.fixture
def left_dir(tmp_path):
    d = tmp_path / "shots"
    d.mkdir()
    for p in LEFT:
        shutil.copy(p, d / p.name)
    return d


def test_calibrate_folder_writes_camera_report_and_previews(run_cli, tmp_path, left_dir, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (left_dir / "README.txt").write_text("not a picture")
    (left_dir / "corrupt.jpg").write_bytes(b"\xff\xd8\xff\xe0 truncated")
    r = run_cli("calibrate", left_dir, *CHESS_ARGS, "--output", "cam.yaml", "--report", "rep/report.png",
                "--undistort-preview", "prev")
    assert r.code == 0, r.err
    cam = load_camera(tmp_path / "cam.yaml")
    assert (cam.width, cam.height) == (640, 480)
    assert cam.fx == pytest.approx(536.07, rel=0.01) and cam.cy == pytest.approx(235.54, rel=0.01)
    info = cam.calibration
    assert info.rms_px <= 0.5 and info.model == "plumb_bob"
    assert len(info.views_used) == 13 and len(info.per_view_rms_px) == 13
    assert len(info.std_fx_fy_cx_cy_px) == 4 and len(info.std_distortion) == 5
    assert info.std_fx_fy_cx_cy_px[0] / cam.fx < 0.01 and "fx/fy are uncertain" not in r.err
    assert info.target == {"kind": "chessboard", "cols": 9, "rows": 6, "square_size_m": 0.025}
    skipped = {Path(v.source).name: v.reason for v in info.views_rejected}
    assert skipped == {"README.txt": "skipped: not an image or video file", "corrupt.jpg": "skipped: unreadable image"}
    # the terminal: summary table on stdout, skipped inputs and coverage warning on stderr
    for word in ("RMS", "fx", "fy", "cx", "cy", "views used / rejected", "13 / 2"):
        assert word in r.out
    assert "corrupt.jpg" in r.err and "unreadable" in r.err
    assert "warning:" in r.err and "left" in r.err  # OpenCV's photos never reach the left edge
    rep = cv2.imread(str(tmp_path / "rep" / "report.png"))
    assert rep is not None and rep.shape[1] > 1000
    previews = sorted((tmp_path / "prev").glob("*_undistorted.png"))
    assert len(previews) == 4
    assert cv2.imread(str(previews[0])).shape == (480, 1280, 3)
    assert [p.name for p in tmp_path.glob(".*")] == [RECORD_NAME]  # no temporary files left behind


def test_explicit_run_subcommand_glob_and_rational_model(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run_cli("calibrate", "run", str(DATA / "left0*.jpg"), *CHESS_ARGS, "--model", "rational", "-o", "c.yaml")
    assert r.code == 0, r.err
    cam = load_camera(tmp_path / "c.yaml")
    assert cam.distortion_model == "rational_polynomial" and cam.dist.shape == (8,)
    assert len(cam.calibration.views_used) == 9


def test_target_from_project_discovery_and_charuco(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "target.yaml").write_text(yaml.safe_dump({"target": {
        "kind": "charuco", "squares_x": 5, "squares_y": 7, "square_size_m": 0.04, "marker_size_m": 0.02,
        "dictionary": "DICT_6X6_250"}}))
    r = run_cli("calibrate", str(DATA / "img_0*.jpg"), "--min-views", "4", "-o", "charuco.yaml")
    assert r.code == 0, r.err
    cam = load_camera(tmp_path / "charuco.yaml")
    ref = load_camera(DATA / "tutorial_camera_charuco.yml")
    for a, b in ((cam.fx, ref.fx), (cam.fy, ref.fy), (cam.cx, ref.cx), (cam.cy, ref.cy)):
        assert a == pytest.approx(b, rel=0.02)
    assert cam.calibration.target["kind"] == "charuco"
    # four views pin fx only to ~3 % (OpenCV's tutorial says so too): the user is told, once
    std_fx = cam.calibration.std_fx_fy_cx_cy_px[0] / cam.fx
    assert std_fx > 0.01
    warned = [ln for ln in r.err.splitlines() if "fx/fy are uncertain" in ln]
    assert len(warned) == 1 and f"{std_fx:.1%}" in warned[0], r.err


def test_inline_charuco_flags(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run_cli("calibrate", str(DATA / "img_0*.jpg"), "--charuco", "5x7", "--square-mm", "40", "--marker-mm", "20",
                "--dictionary", "DICT_6X6_250", "--min-views", "4", "-o", "c.yaml")
    assert r.code == 0, r.err
    assert load_camera(tmp_path / "c.yaml").calibration.target["squares_y"] == 7


def test_video_input_with_duplicates_and_blur(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    views = calib_synth.synthetic_views(8, seed=31)
    frames = []
    for i, v in enumerate(views):
        frames += [v.image] * 4
        if i == 4:
            frames.append(cv2.GaussianBlur(v.image, (0, 0), 5.0))
    vw = cv2.VideoWriter(str(tmp_path / "pan.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (640, 480), False)
    for f in frames:
        vw.write(f)
    vw.release()
    r = run_cli("calibrate", "pan.avi", "--every", "2", *CHESS_ARGS, "-o", "cam.yaml",
                "--undistort-preview", "prev", "--preview-count", "2")
    assert r.code == 0, r.err
    info = load_camera(tmp_path / "cam.yaml").calibration
    assert len(info.views_used) == 8
    assert all("pan.avi#frame" in s for s in info.views_used)
    reasons = [v.reason for v in info.views_rejected]
    assert sum(x.startswith("near-duplicate") for x in reasons) == 8
    assert sum(x.startswith("too blurred") for x in reasons) == 1
    assert len(list((tmp_path / "prev").glob("pan_frame*_undistorted.png"))) == 2
    cam = load_camera(tmp_path / "cam.yaml")
    assert cam.fx == pytest.approx(calib_synth.TRUE_K[0, 0], rel=0.01)  # MJPG-compressed frames


def test_rescale_command(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert run_cli("calibrate", str(DATA / "left*.jpg"), *CHESS_ARGS, "-o", "cam.yaml").code == 0
    r = run_cli("calibrate", "rescale", "cam.yaml", "--size", "1280x960", "--output", "cam960.yaml")
    assert r.code == 0, r.err
    a, b = load_camera("cam.yaml"), load_camera("cam960.yaml")
    assert b.size == (1280, 960) and b.fx == pytest.approx(2 * a.fx) and b.cx == pytest.approx(2 * a.cx + 0.5)
    np.testing.assert_allclose(b.dist, a.dist)
    assert b.calibration.rescaled_from == [640, 480]
    r = run_cli("calibrate", "rescale", "cam.yaml", "--size", "1280x720", "--output", "cam720.yaml")
    assert r.code == 2 and "aspect ratio" in r.err and "--allow-crop" in r.err
    assert not (tmp_path / "cam720.yaml").exists()
    r = run_cli("calibrate", "rescale", "cam.yaml", "--size", "1280x720", "--output", "cam720.yaml", "--allow-crop")
    assert r.code == 0 and load_camera("cam720.yaml").size == (1280, 720)
    for size in ("0x0", "-640x480", "big"):
        r = run_cli("calibrate", "rescale", "cam.yaml", "--size", size, "--output", "bad.yaml")
        assert r.code == 2 and len(r.err_lines) == 1 and r.err_lines[0].startswith("error: --size: "), r.err
    assert "expected WxH in pixels such as 1280x960" in r.err
    assert not (tmp_path / "bad.yaml").exists()


# --- bad input: one clear message, non-zero exit, no output file ------------------------


def _one_error(r):
    assert "Traceback" not in r.err
    return r.err


def test_too_few_usable_views_says_how_many_and_why(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 200, np.uint8))
    r = run_cli("calibrate", *[str(p) for p in LEFT[:3]], blank, *CHESS_ARGS, "-o", "cam.yaml")
    assert r.code == 2
    err = _one_error(r)
    assert "only 3 usable views" in err and "need at least 5" in err
    assert "blank.png: pattern not found" in err
    assert not (tmp_path / "cam.yaml").exists()


def test_mixed_image_sizes_name_the_odd_files(run_cli, tmp_path, left_dir, monkeypatch):
    monkeypatch.chdir(tmp_path)
    g = cv2.imread(str(left_dir / "left03.jpg"))
    cv2.imwrite(str(left_dir / "left03.jpg"), cv2.resize(g, (800, 600)))
    r = run_cli("calibrate", left_dir, *CHESS_ARGS, "-o", "cam.yaml")
    assert r.code == 2
    err = _one_error(r)
    assert "different sizes" in err and "640x480" in err and "left03.jpg (800x600)" in err
    assert "left04" not in err


def test_pattern_never_found_suggests_inner_corners(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # the usual mistake: counting squares (10x7) instead of inner corners (9x6)
    r = run_cli("calibrate", str(DATA / "left0[1-5].jpg"), "--chessboard", "10x7", "--square-mm", "25", "-o", "c.yaml")
    assert r.code == 2
    err = _one_error(r)
    assert "not found in any of the 5 images" in err and "INNER corners" in err
    assert "--chessboard 9x6" in err


def test_charuco_wrong_dictionary_says_so(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run_cli("calibrate", str(DATA / "img_0*.jpg"), "--charuco", "5x7", "--square-mm", "40", "--marker-mm", "20",
                "--dictionary", "DICT_4X4_50", "--min-views", "4", "-o", "c.yaml")
    assert r.code == 2 and "no markers of DICT_4X4_50" in _one_error(r)


@pytest.mark.parametrize("args,needle", [
    ([], "no calibration target"),
    (["--chessboard", "9x6"], "needs --square-mm"),
    (["--chessboard", "nine", "--square-mm", "25"], "--chessboard: expected COLSxROWS"),
    (["--chessboard", "9x6", "--charuco", "5x7", "--square-mm", "25"], "not both"),
    (["--charuco", "5x7", "--square-mm", "40"], "needs --marker-mm"),
    (["--charuco", "5x7", "--square-mm", "40", "--marker-mm", "50"], "--marker-mm must be a positive number of "
     "millimetres smaller than --square-mm (40), got 50"),
    (["--charuco", "5x7", "--square-mm", "40", "--marker-mm", "0"], "--marker-mm must be a positive"),
    (["--chessboard", "9x6", "--square-mm", "-25"], "--square-mm must be a positive number of millimetres, got -25"),
    (["--chessboard", "9x6", "--square-mm", "nan"], "--square-mm must be a finite number, got nan"),
    (["--chessboard", "0x0", "--square-mm", "25"], "--chessboard: both numbers must be positive"),
    (["--chessboard", "9x6", "--square-mm", "25", "--model", "fisheye"], "--model"),
    (["--target", "missing.yaml"], "target file not found"),
])
def test_bad_target_options(run_cli, tmp_path, monkeypatch, args, needle):
    monkeypatch.chdir(tmp_path)
    r = run_cli("calibrate", str(DATA / "left01.jpg"), *args, "-o", "c.yaml")
    assert r.code == 2
    assert needle in _one_error(r)
    assert not (tmp_path / "c.yaml").exists()


def test_missing_inputs_are_an_error(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run_cli("calibrate", "nothing_here/", "*.jpg", *CHESS_ARGS)
    assert r.code == 2
    err = _one_error(r)
    assert "nothing_here/: no such file or folder" in err and "*.jpg: pattern matches no files" in err


def test_only_unreadable_files(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a.jpg").write_bytes(b"junk")
    (tmp_path / "b.jpg").write_bytes(b"")
    r = run_cli("calibrate", "a.jpg", *CHESS_ARGS)  # one input: one line that says why
    errors = [ln for ln in r.err.splitlines() if ln.startswith("error")]
    assert r.code == 2 and len(errors) == 1 and errors[0].startswith("error: a.jpg: not a readable image ("), r.err
    r = run_cli("calibrate", "a.jpg", "b.jpg", *CHESS_ARGS)  # several: the head line, then each file
    assert r.code == 2 and "no readable images" in _one_error(r) and "a.jpg: skipped" in r.err and "b.jpg" in r.err


def test_project_defaults_for_calibrate_run(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "markercli.yaml").write_text(
        "defaults:\n  calibrate run:\n    chessboard: 9x6\n    square_mm: 25\n    output: from_defaults.yaml\n")
    r = run_cli("calibrate", str(DATA / "left0*.jpg"))
    assert r.code == 0, r.err
    assert load_camera(tmp_path / "from_defaults.yaml").calibration.target["cols"] == 9


def _gen_charuco_shots(run_cli, tmp_path, monkeypatch, squares_y: str, n_views: int, *gen_args, **view_kwargs):
    """`gen charuco` a 7 x `squares_y` board PNG (+ board.yaml) in tmp_path and
    write `n_views` rendered views of it, seen by calib_synth's camera, to shots/."""
    from PIL import Image

    monkeypatch.chdir(tmp_path)
    r = run_cli("gen", "charuco", "--squares-x", "7", "--squares-y", squares_y, "--square-mm", "30", "--marker-mm",
                "22", "-d", "DICT_5X5_100", *gen_args, "-o", "board.png", "--dpi", "150")
    assert r.code == 0, r.err
    dpi = Image.open("board.png").info["dpi"][0]
    page = cv2.imread("board.png")
    size_m = (page.shape[1] / dpi * 0.0254, page.shape[0] / dpi * 0.0254)
    shots = tmp_path / "shots"
    shots.mkdir()
    for i, img in enumerate(calib_synth.plane_views(page, size_m, n_views, seed=6, **view_kwargs)):
        cv2.imwrite(str(shots / f"view{i:02d}.png"), img)
    return shots


def test_gen_charuco_board_rendered_partially_calibrates(run_cli, tmp_path, monkeypatch):
    """End to end: `gen charuco` PNG + its target YAML, seen by a known camera, partly out of view."""
    shots = _gen_charuco_shots(run_cli, tmp_path, monkeypatch, "5", 15)
    r = run_cli("calibrate", "shots", "--target", "board.yaml", "-o", "cam.yaml")
    assert r.code == 0, r.err
    cam = load_camera("cam.yaml")
    true = calib_synth.true_camera()
    assert cam.fx == pytest.approx(true.fx, rel=0.01) and cam.fy == pytest.approx(true.fy, rel=0.01)
    assert abs(cam.cx - true.cx) < 3 and abs(cam.cy - true.cy) < 3
    assert abs(cam.dist[0] - true.dist[0]) < 0.03
    # some views saw only part of the board (6 x 4 = 24 inner corners when whole)
    from markercli.calibrate import Detector
    from markercli.config import load_target

    det = Detector(load_target("board.yaml"))
    counts = [len(det.detect(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE))[0]) for p in sorted(shots.glob("*.png"))]
    assert min(counts) < 24 and max(counts) == 24


def test_bad_report_name_is_refused_before_any_work(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run_cli("calibrate", str(DATA / "left*.jpg"), *CHESS_ARGS, "--report", "report.txt")
    assert r.code == 2 and "--report" in _one_error(r)
    assert not (tmp_path / "camera.yaml").exists()


def test_blurred_still_is_dropped_with_its_reason(run_cli, tmp_path, left_dir, monkeypatch):
    monkeypatch.chdir(tmp_path)
    g = cv2.imread(str(left_dir / "left05.jpg"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(left_dir / "left05_shaky.png"), cv2.GaussianBlur(g, (0, 0), 2.5))  # still detected, but soft
    r = run_cli("calibrate", left_dir, *CHESS_ARGS, "-o", "cam.yaml")
    assert r.code == 0, r.err
    info = load_camera("cam.yaml").calibration
    assert [(Path(v.source).name, v.reason.split(" (")[0]) for v in info.views_rejected] == [
        ("left05_shaky.png", "too blurred")]
    assert len(info.views_used) == 13
    r = run_cli("calibrate", left_dir, *CHESS_ARGS, "-o", "cam2.yaml", "--edge-blur-ratio", "0")
    assert r.code == 0 and len(load_camera("cam2.yaml").calibration.views_used) == 14


def test_rerun_in_the_same_folder_ignores_its_own_outputs(run_cli, tmp_path, left_dir, monkeypatch):
    monkeypatch.chdir(left_dir)
    for p in sorted(left_dir.glob("*.jpg"))[6:]:
        p.unlink()
    args = ["calibrate", ".", *CHESS_ARGS, "-o", "camera.yaml", "--report", "report.png", "--undistort-preview", "prev"]
    assert run_cli(*args).code == 0
    r = run_cli(*args)  # report.png (1650 px wide) and prev/ must not be read as views
    assert r.code == 0, r.err
    assert len(load_camera("camera.yaml").calibration.views_rejected) == 0


def test_help_names_units(run_cli):
    """rich read '[mm]' in the help as markup and dropped it: the unit must reach the screen."""
    r = run_cli("calibrate", "run", "--help")
    assert r.code == 0
    text = " ".join(r.out.replace("│", " ").split())
    assert "--square-mm MM Side of one square, millimetres (inline target" in text
    assert "Side of one marker's black square, millimetres (inline ChArUco" in text
    assert "variance of the Laplacian, in grey levels squared" in text
    r = run_cli("calibrate", "rescale", "--help")
    assert r.code == 0 and "in pixels" in r.out


def test_unwritable_outputs_are_refused_before_the_work(run_cli, tmp_path, monkeypatch):
    """A report or preview folder that cannot be written used to fail after camera.yaml was written."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    for args, blocked in ((["-o", "c.yaml", "--report", "afile/r.png"], "afile/r.png"),
                          (["-o", "c.yaml", "--undistort-preview", "afile/prev"], "afile/prev"),
                          (["-o", "afile/cam.yaml"], "afile/cam.yaml")):
        r = run_cli("calibrate", str(DATA / "left0*.jpg"), *CHESS_ARGS, *args)
        assert r.code == 2, r.err
        assert r.err_lines[-1] == f"error: cannot write {blocked}: afile is a file, not a folder"
        assert "views used" not in r.out and not (tmp_path / "c.yaml").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_all_images_too_blurred_is_not_called_unreadable(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run_cli("calibrate", str(DATA / "left0[1-3].jpg"), *CHESS_ARGS, "--min-sharpness", "1e12")
    assert r.code == 2 and not (tmp_path / "camera.yaml").exists()
    errors = [ln for ln in r.err_lines if ln.startswith("error:")]
    assert errors[0] == "error: no usable images in the inputs: all 3 were rejected"
    assert "too blurred (sharpness" in errors[1]


def test_gen_charuco_legacy_board_calibrates_from_its_target_yaml(run_cli, tmp_path, monkeypatch):
    """`gen charuco --legacy` (even rows, pre-OpenCV-4.6 layout) + its YAML (legacy_pattern: true):
    calibrate uses the legacy layout directly (no auto-detect note) and records it."""
    _gen_charuco_shots(run_cli, tmp_path, monkeypatch, "6", 10, "--legacy", depth_m=(0.3, 0.5))
    r = run_cli("calibrate", "shots", "--target", "board.yaml", "-o", "cam.yaml")
    assert r.code == 0, r.err
    assert "legacy pattern" in r.err and "detected with setLegacyPattern" not in r.err
    cam = load_camera("cam.yaml")
    true = calib_synth.true_camera()
    assert cam.fx == pytest.approx(true.fx, rel=0.01) and cam.fy == pytest.approx(true.fy, rel=0.01)
    assert abs(cam.cx - true.cx) < 3 and abs(cam.cy - true.cy) < 3
    assert cam.calibration.target["legacy_pattern"] is True
    assert len(cam.calibration.views_used) >= 8
    # the same shots with a target that does not say it: found by trying, with the note, recorded
    t = yaml.safe_load(Path("board.yaml").read_text())
    del t["target"]["legacy_pattern"]
    Path("plain.yaml").write_text(yaml.safe_dump(t))
    r = run_cli("calibrate", "shots", "--target", "plain.yaml", "-o", "cam2.yaml")
    assert r.code == 0, r.err
    assert "detected with setLegacyPattern" in r.err
    assert load_camera("cam2.yaml").calibration.target["legacy_pattern"] is True


def test_misspelt_subcommand_is_named(run_cli, tmp_path, monkeypatch):
    """`calibrate rescal` used to be read as an input called 'rescal' and answered 'No such option: --size'."""
    monkeypatch.chdir(tmp_path)
    r = run_cli("calibrate", "rescal", "cam.yaml", "--size", "640x480", "-o", "x.yaml")
    assert r.code == 2
    assert r.err_lines == ["error: calibrate: no such command or input 'rescal'; did you mean 'calibrate rescale'?"]
    (tmp_path / "rescal").mkdir()  # a real folder of that name is an input, as before
    r = run_cli("calibrate", "rescal", "--chessboard", "9x6", "--square-mm", "25")
    assert "did you mean" not in r.err
