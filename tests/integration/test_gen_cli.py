"""`markercli gen ...` run for real (in-process through markercli.cli.main)."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
from PIL import Image

from markercli import config, dictionaries
from markercli.outputs import RECORD_NAME


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_issue_commands(here, run_cli):
    from pypdf import PdfReader

    r = run_cli("gen", "marker", "--dictionary", "DICT_6X6_250", "--id", "7", "--size-mm", "200", "--output", "marker.pdf")
    assert r.code == 0, r.err
    assert "marker.pdf" in r.out and "marker.yaml" in r.out
    m = config.load_markers(here / "marker.yaml")
    assert (m.dictionary, m.size_m, m.target_ids) == ("DICT_6X6_250", 0.2, [7])
    assert len(PdfReader(here / "marker.pdf").pages) == 1

    r = run_cli("gen", "chessboard", "--cols", "9", "--rows", "6", "--square-mm", "25", "--output", "board.pdf")
    assert r.code == 0, r.err
    t = config.load_target(here / "board.yaml")
    assert (t.kind, t.cols, t.rows, t.square_size_m) == ("chessboard", 9, 6, 0.025)

    r = run_cli("gen", "charuco", "--squares-x", "7", "--squares-y", "5", "--square-mm", "40", "--marker-mm", "30",
                "--dictionary", "DICT_5X5_100", "--output", "charuco.pdf")
    assert r.code == 0, r.err
    t = config.load_target(here / "charuco.yaml")
    assert (t.kind, t.squares_x, t.squares_y, t.square_size_m, t.marker_size_m, t.dictionary) == (
        "charuco", 7, 5, 0.04, 0.03, "DICT_5X5_100")
    names = sorted(p.name for p in here.iterdir() if p.name != RECORD_NAME)
    assert names == ["board.pdf", "board.yaml", "charuco.pdf", "charuco.yaml", "marker.pdf", "marker.yaml"]


def test_sheet_png_decodes_and_yaml_lists_the_ids(here, run_cli):
    r = run_cli("gen", "marker", "-d", "4x4_50", "--ids", "0-5,9", "--size-mm", "30", "--page", "letter",
                "--dpi", "100", "-o", "sheet.png")
    assert r.code == 0, r.err
    m = config.load_markers(here / "sheet.yaml")
    assert m.dictionary == "DICT_4X4_50" and m.target_ids == [0, 1, 2, 3, 4, 5, 9] and m.size_m == 0.03
    with Image.open(here / "sheet.png") as im:
        assert im.info["dpi"] == pytest.approx((100, 100), abs=0.05)
        assert im.size == (round(215.9 * 100 / 25.4), round(279.4 * 100 / 25.4))
    img = cv2.imread(str(here / "sheet.png"), cv2.IMREAD_GRAYSCALE)
    det = cv2.aruco.ArucoDetector(dictionaries.get_dictionary("DICT_4X4_50"))
    _, ids, _ = det.detectMarkers(img)
    assert sorted(ids.ravel()) == [0, 1, 2, 3, 4, 5, 9]


def test_ids_without_page_default_to_a4(here, run_cli):
    from pypdf import PdfReader

    r = run_cli("gen", "marker", "--ids", "0-3", "--size-mm", "50", "-o", "s.pdf")
    assert r.code == 0 and "A4" in r.err
    box = PdfReader(here / "s.pdf").pages[0].mediabox
    assert (float(box.width) * 25.4 / 72, float(box.height) * 25.4 / 72) == pytest.approx((210, 297), abs=0.1)


def test_svg_and_no_label(here, run_cli):
    r = run_cli("gen", "charuco", "--squares-x", "5", "--squares-y", "4", "--square-mm", "30", "--marker-mm", "20",
                "--no-label", "-o", "c.svg")
    assert r.code == 0, r.err
    text = (here / "c.svg").read_text()
    assert 'width="' in text and "<text" not in text
    assert config.load_target(here / "c.yaml").squares_y == 4


def test_custom_dictionary_file_is_named_relative_to_the_yaml(here, run_cli, data_dir):
    shutil.copy(data_dir / "config" / "tutorial_dict.yml", here / "dict.yml")
    r = run_cli("gen", "marker", "-d", "dict.yml", "--id", "34", "--size-mm", "40", "-o", "out/m.png", "--dpi", "100")
    assert r.code == 0, r.err
    m = config.load_markers(here / "out" / "m.yaml")
    assert (here / "out" / "m.yaml").read_text().count("../dict.yml") == 1
    img = cv2.imread(str(here / "out" / "m.png"), cv2.IMREAD_GRAYSCALE)
    det = cv2.aruco.ArucoDetector(dictionaries.get_dictionary(m.dictionary))
    _, ids, _ = det.detectMarkers(img)
    assert ids.ravel().tolist() == [34]
    r = run_cli("gen", "marker", "-d", "dict.yml", "--id", "35", "--size-mm", "40", "-o", "m2.png")
    assert r.code == 2 and "valid ids are 0 to 34" in r.err


@pytest.mark.parametrize("args, words", [
    (["marker", "--dictionary", "DICT_6X6_25", "--id", "7", "--size-mm", "200"], ["unknown dictionary", "DICT_APRILTAG_36h11"]),
    (["marker", "--id", "250", "--size-mm", "200"], ["250", "0 to 249"]),
    (["marker", "--id", "3", "--size-mm", "0"], ["--size-mm", "positive"]),
    (["marker", "--id", "3", "--size-mm", "-5"], ["positive"]),
    (["marker", "--id", "3", "--size-mm", "300", "--page", "a4"], ["A4", "--size-mm"]),
    (["marker", "--ids", "0-40", "--size-mm", "50", "--page", "a4", "-o", "s.svg"], ["holds one page"]),
    (["marker", "--ids", "5-2", "--size-mm", "50"], ["backwards"]),
    (["marker", "--id", "1", "--ids", "2", "--size-mm", "50"], ["not both"]),
    (["marker", "--size-mm", "50"], ["--id"]),
    (["marker", "--id", "1", "--size-mm", "50", "-o", "m.jpg"], ["unknown output format"]),
    (["marker", "--id", "1", "--size-mm", "50", "-o", "m.png", "--dpi", "-3"], ["--dpi"]),
    (["marker", "--id", "1", "--size-mm", "0.01", "-o", "m.png"], ["0.015 px", "--dpi 20321"]),
    (["marker", "--id", "1", "--size-mm", "1e308", "-o", "m.pdf"], ["--size-mm 1e+308 is out of range", "at most 1e+06"]),
    (["marker", "--id", "1", "--size-mm", "100000", "-o", "m.pdf"], ["larger than PDF allows", ".svg"]),
    (["chessboard", "--square-mm", "1000", "-o", "b.pdf"], ["12000 x 9008 mm page is larger than PDF allows"]),
    (["chessboard", "--square-mm", "0"], ["--square-mm"]),
    (["chessboard", "--cols", "1"], ["--cols"]),
    (["chessboard", "--cols", "3000", "--rows", "3000", "--square-mm", "1"], ["--cols 3000", "at most 100"]),
    (["charuco", "--squares-x", "7", "--squares-y", "101"], ["--squares-y 101", "at most 100"]),
    (["chessboard", "--square-mm", "40", "--page", "letter"], ["letter"]),
    (["charuco", "--square-mm", "30", "--marker-mm", "30"], ["smaller"]),
    (["charuco", "--squares-x", "11", "--squares-y", "11", "-d", "DICT_4X4_50"], ["needs 60 markers"]),
    (["charuco", "-d", "DICT_9X9"], ["unknown dictionary"]),
])
def test_errors_are_one_line_exit_2_and_leave_nothing(here, run_cli, args, words):
    r = run_cli("gen", *args)
    assert r.code == 2
    assert len(r.err_lines) == 1, r.err
    line = r.err_lines[0]
    assert line.startswith("error: ")
    for w in words:
        assert w in line
    assert list(here.iterdir()) == []          # no output, no YAML, no temporary files


def test_existing_output_survives_a_failed_run(here, run_cli):
    assert run_cli("gen", "marker", "--id", "1", "--size-mm", "50").code == 0
    before = (here / "marker.pdf").read_bytes(), (here / "marker.yaml").read_text()
    r = run_cli("gen", "marker", "--id", "1", "--size-mm", "500", "--page", "a4")
    assert r.code == 2
    assert ((here / "marker.pdf").read_bytes(), (here / "marker.yaml").read_text()) == before
    assert sorted(p.name for p in here.iterdir() if p.name != RECORD_NAME) == ["marker.pdf", "marker.yaml"]


def test_project_defaults_apply_to_gen(here, run_cli):
    (here / "markercli.yaml").write_text("defaults:\n  gen marker:\n    dpi: 150\n    dictionary: DICT_4X4_50\n")
    r = run_cli("gen", "marker", "--id", "3", "--size-mm", "30", "-o", "m.png")
    assert r.code == 0, r.err
    with Image.open(here / "m.png") as im:
        assert im.info["dpi"] == pytest.approx((150, 150), abs=0.05)
    assert config.load_markers(here / "m.yaml").dictionary == "DICT_4X4_50"
    # a flag still wins over the project default
    assert run_cli("gen", "marker", "--id", "3", "--size-mm", "30", "-o", "n.png", "--dpi", "72").code == 0
    with Image.open(here / "n.png") as im:
        assert im.info["dpi"] == pytest.approx((72, 72), abs=0.05)


def test_project_defaults_use_the_option_names_of_help(here, run_cli):
    """`id` is --id (Python parameter marker_id), `size-mm` and `size_mm` both work."""
    (here / "markercli.yaml").write_text("defaults:\n  gen marker: {id: 9, size-mm: 30, output: d.svg}\n")
    r = run_cli("gen", "marker")
    assert r.code == 0, r.err
    m = config.load_markers(here / "d.yaml")
    assert (m.target_ids, m.size_m) == ([9], 0.03)


def test_project_defaults_unknown_option_is_an_error(here, run_cli):
    (here / "markercli.yaml").write_text("defaults:\n  gen marker:\n    dpii: 150\n")
    r = run_cli("gen", "marker", "--id", "3", "--size-mm", "30", "-o", "m.png")
    assert r.code == 2
    (line,) = r.err_lines
    assert line.startswith("error: ") and line.endswith("markercli.yaml: defaults.gen marker.dpii: 'gen marker' has no option --dpii")
    assert not (here / "m.png").exists()


def test_help_names_units(run_cli):
    for cmd, words in (("marker", ["--size-mm", "mm", "--dpi", "--ids", "--page"]),
                       ("chessboard", ["INNER", "--square-mm"]), ("charuco", ["--marker-mm", "--squares-x"])):
        r = run_cli("gen", cmd, "--help")
        assert r.code == 0
        for w in words:
            assert w in r.out, (cmd, w)


def test_generated_marker_pose_scale_is_right(here, run_cli):
    """A PNG marker seen head-on by an ideal camera gives the right distance:
    the size in the YAML and the size in the image agree."""
    assert run_cli("gen", "marker", "--id", "7", "--size-mm", "100", "--dpi", "254", "-o", "m.png").code == 0
    img = cv2.imread(str(here / "m.png"), cv2.IMREAD_GRAYSCALE)      # 10 px per mm
    m = config.load_markers(here / "m.yaml")
    det = cv2.aruco.ArucoDetector(dictionaries.get_dictionary(m.dictionary))
    corners, ids, _ = det.detectMarkers(img)
    # treat the image as a camera view with f = 1000 px: the print is at z = f / (px per m)
    f = 1000.0
    K = np.array([[f, 0, img.shape[1] / 2], [0, f, img.shape[0] / 2], [0, 0, 1.0]])
    h = m.size_of(7) / 2
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
    ok, _, tvec = cv2.solvePnP(obj, corners[0].reshape(4, 2), K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    assert ok and float(tvec[2, 0]) == pytest.approx(f / 10_000.0, rel=0.01)


def test_generated_yaml_drives_detect(here, run_cli):
    """What gen writes is what detect reads: `detect --markers marker.yaml`."""
    assert run_cli("gen", "marker", "-d", "DICT_5X5_50", "--id", "3", "--size-mm", "30", "--dpi", "100",
                   "-o", "m.png").code == 0
    r = run_cli("detect", "m.png", "--markers", "m.yaml")
    assert r.code == 0, r.err
    assert "id 3" in r.out


def test_board_page_help_is_about_boards(run_cli):
    for cmd in ("chessboard", "charuco"):
        r = run_cli("gen", cmd, "--help")
        text = " ".join(r.out.replace("│", " ").split())
        assert r.code == 0 and "The board is placed on it" in text and "Markers are tiled" not in text


@pytest.mark.parametrize("content", [b"", b"\x89PNG\r\n\x1a\n\x00\x00binary", b"%YAML:1.0\n---\nnmarkers: [\n"])
def test_empty_binary_or_broken_dictionary_file_is_one_line(here, run_cli, data_dir, content):
    """cv2.FileStorage raised SystemError (a traceback) on these. The same name is read again when the file
    changes (the cache was keyed by the name alone: an earlier good dict.yml in another folder was used)."""
    shutil.copy(data_dir / "config" / "tutorial_dict.yml", here / "dict.yml")
    assert run_cli("gen", "marker", "-d", "dict.yml", "--id", "1", "--size-mm", "20", "-o", "ok.svg").code == 0
    for p in here.iterdir():
        if p.name != "dict.yml":
            p.unlink()
    (here / "dict.yml").write_bytes(content)
    r = run_cli("gen", "marker", "-d", "dict.yml", "--id", "1", "--size-mm", "20", "-o", "m.svg")
    assert r.code == 2
    assert r.err_lines == ["error: dict.yml: not an OpenCV dictionary file (an empty or unreadable file; needs "
                           "nmarkers, markersize, marker_0...)"]
    assert sorted(p.name for p in here.iterdir()) == ["dict.yml"]


def test_gen_charuco_legacy_flag(here, run_cli):
    """`gen charuco --legacy`: the pre-OpenCV-4.6 layout of an even-row board, and the YAML says so."""
    r = run_cli("gen", "charuco", "--squares-x", "5", "--squares-y", "4", "--square-mm", "40", "--marker-mm", "30",
                "-d", "DICT_4X4_50", "--legacy", "-o", "old.png", "--dpi", "15")
    assert r.code == 0, r.err
    t = config.load_target(here / "old.yaml")
    assert (t.squares_x, t.squares_y, t.dictionary, t.legacy_pattern) == (5, 4, "DICT_4X4_50", True)
    img = cv2.imread(str(here / "old.png"), cv2.IMREAD_GRAYSCALE)

    def corners(legacy: bool) -> int:
        board = cv2.aruco.CharucoBoard((5, 4), 0.04, 0.03, dictionaries.get_dictionary("DICT_4X4_50"))
        board.setLegacyPattern(legacy)
        _, ch_ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(img)
        return 0 if ch_ids is None else len(ch_ids)

    assert corners(True) == 12 and corners(False) < 12  # 4 x 3 inner corners
    r = run_cli("gen", "charuco", "--squares-x", "5", "--squares-y", "4", "--square-mm", "40", "--marker-mm", "30",
                "-d", "DICT_4X4_50", "--no-legacy", "-o", "new.png", "--dpi", "15")
    assert r.code == 0, r.err
    assert config.load_target(here / "new.yaml").legacy_pattern is False
    assert not np.array_equal(cv2.imread(str(here / "new.png"), cv2.IMREAD_GRAYSCALE), img)
