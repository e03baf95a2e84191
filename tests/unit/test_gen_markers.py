"""markercli.gen_markers: generated markers and boards decode with OpenCV's own
detectors, and the vector files declare the exact physical size."""

from __future__ import annotations

import io
import re
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest
from PIL import Image

from markercli import apriltag_lib, dictionaries
from markercli import gen_markers as gm
from markercli.config import MarkersConfig
from markercli.detect import MarkerDetector
from markercli.errors import InputError

PX_PER_MM_DPI = 25.4          # at this DPI one pixel is one millimetre


def detect_ids(img: np.ndarray, dictionary: str) -> list[int]:
    """Ids the detector reads (OpenCV for ArUco, the AprilTag library for AprilTag families)."""
    return sorted(d.id for d in MarkerDetector(MarkersConfig(dictionary=dictionary)).detect(img))


def detect_corners(img: np.ndarray, dictionary: str) -> dict[int, np.ndarray]:
    """id -> (4, 2) corners, markercli's order (corner 0 = the printed top-left)."""
    return {d.id: d.corners_px for d in MarkerDetector(MarkersConfig(dictionary=dictionary)).detect(img)}


# ---------------------------------------------------------------------------
# ids and building blocks
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("text, ids", [
    ("7", [7]), ("0-3", [0, 1, 2, 3]), ("0-2,15", [0, 1, 2, 15]), (" 5 , 3-4 ,5", [5, 3, 4]), ("9-9", [9]),
])
def test_parse_ids(text, ids):
    assert gm.parse_ids(text) == ids


@pytest.mark.parametrize("text", ["", "a", "3-1", "1,,2", "-1", "1-2-3", "0-100000"])
def test_parse_ids_rejects(text):
    with pytest.raises(InputError):
        gm.parse_ids(text)


def test_marker_bits_are_opencvs():
    d = dictionaries.get_dictionary("DICT_6X6_250")
    bits = gm.marker_bits("DICT_6X6_250", 7)
    ref = cv2.aruco.generateImageMarker(d, 7, 8 * 10, borderBits=1)
    assert bits.shape == (8, 8)
    np.testing.assert_array_equal(np.kron(bits, np.ones((10, 10), bool)), ref < 128)
    assert bits[0].all() and bits[-1].all() and bits[:, 0].all() and bits[:, -1].all()   # black border


def test_bits_rects_cover_exactly_the_black_modules():
    rng = np.random.default_rng(3)
    bits = rng.random((7, 9)) < 0.5
    rects = gm.bits_rects(bits, 2.0, 3.0, 1.5)
    grid = np.zeros_like(bits)
    for r in rects:
        c0, r0 = round((r.x_mm - 2.0) / 1.5), round((r.y_mm - 3.0) / 1.5)
        c1, r1 = round((r.x_mm + r.w_mm - 2.0) / 1.5), round((r.y_mm + r.h_mm - 3.0) / 1.5)
        assert r1 - r0 == 1 and not grid[r0, c0:c1].any()
        grid[r0, c0:c1] = True
    np.testing.assert_array_equal(grid, bits)


# ---------------------------------------------------------------------------
# markers decode back, for every predefined dictionary
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("dictionary", dictionaries.DICTIONARY_NAMES)
def test_every_dictionary_decodes_to_the_same_id(dictionary):
    n = dictionaries.dictionary_size(dictionary)
    size_mm = 10.0 * gm.module_count(dictionary)        # 10 px per module at 25.4 dpi
    for marker_id in (0, n // 2, n - 1):
        (pg,) = gm.marker_pages(dictionary, [marker_id], size_mm, label=False)
        img = gm.raster(pg, PX_PER_MM_DPI)
        assert detect_ids(img, dictionary) == [marker_id]


def test_png_file_has_its_dpi_and_size(tmp_path):
    out = tmp_path / "m.png"
    res = gm.gen_marker("DICT_6X6_250", [7], 50.0, out, dpi=200)
    with Image.open(out) as im:
        assert im.info["dpi"] == pytest.approx((200, 200), abs=0.05)
        assert im.mode == "L"
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    corners = detect_corners(img, "DICT_6X6_250")
    assert list(corners) == [7]
    side_px = np.linalg.norm(corners[7][1] - corners[7][0])
    assert side_px == pytest.approx(50.0 * 200 / 25.4, abs=1.5)
    # the marker is upright: OpenCV's corner 0 is the top-left of the print
    pl = res.pages[0].placements[0]
    ppm = 200 / 25.4
    assert corners[7][0] == pytest.approx([pl.x_mm * ppm - 0.5, pl.y_mm * ppm - 0.5], abs=1.0)


def test_single_marker_page_geometry():
    (pg,) = gm.marker_pages("DICT_6X6_250", [7], 200.0, label=True)
    (pl,) = pg.placements
    module = 200.0 / 8
    assert pl.w_mm == pl.h_mm == 200.0
    assert pl.y_mm == pytest.approx(module)                        # quiet zone of one module above
    assert pl.x_mm >= module - 1e-9 and pg.width_mm - pl.x_mm - 200.0 >= module - 1e-9
    (lb,) = pg.labels
    assert lb.y_mm > pl.y_mm + 200.0 + module                      # label outside the quiet zone
    assert "DICT_6X6_250" in lb.text and "id 7" in lb.text and "200 mm" in lb.text
    (pg2,) = gm.marker_pages("DICT_6X6_250", [7], 200.0, label=False)
    assert not pg2.labels and pg2.height_mm == pytest.approx(200.0 + 2 * module)


@pytest.mark.parametrize("family", dictionaries.APRILTAG_FAMILIES)
def test_apriltag_markers_are_drawn_bit_for_bit_like_the_official_images(family):
    """gen's page, rasterised at 10 px a module and sampled at module centres, is
    the official image (rendered from the library's code table; for classic tags
    its white outer ring is gen's quiet zone); the detector reads its corner 0 at
    the printed top-left."""
    info = apriltag_lib.family_info(family)
    n = info.ncodes
    for tag_id in (0, n - 1):
        (pg,) = gm.marker_pages(family, [tag_id], 1.0 * info.width_at_border, label=False)  # 1 mm a module
        img = gm.raster(pg, 254.0)  # 10 px per mm = 10 px per module
        (pl,) = pg.placements
        off = (info.total_width - info.width_at_border) // 2
        x0, y0 = round(pl.x_mm * 10) - off * 10, round(pl.y_mm * 10) - off * 10
        centres = img[y0 + 5:y0 + info.total_width * 10:10, x0 + 5:x0 + info.total_width * 10:10]
        assert np.array_equal(centres > 127, dictionaries.apriltag_image(family, tag_id) > 127), tag_id
        corners = detect_corners(img, family)
        assert list(corners) == [tag_id]
        assert corners[tag_id][0] == pytest.approx([pl.x_mm * 10 - 0.5, pl.y_mm * 10 - 0.5], abs=1.0)


def test_opencv_apriltag_names_draw_the_official_orientation_too():
    (a,) = gm.marker_pages("DICT_APRILTAG_36h11", [5], 80.0, label=False)
    (b,) = gm.marker_pages("tag36h11", [5], 80.0, label=False)
    assert np.array_equal(gm.raster(a, 100), gm.raster(b, 100))
    cv = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), 5, 8, borderBits=1)
    assert np.array_equal(gm.marker_bits("tag36h11", 5), np.rot90(cv, 2) < 128)


def test_tiny_marker_page_still_fits_its_label():
    (pg,) = gm.marker_pages("DICT_APRILTAG_36h11", [586], 10.0)
    (lb,) = pg.labels
    assert gm.text_width_mm(lb.text, lb.size_pt) < pg.width_mm


@pytest.mark.parametrize("text", ["DICT_6X6_250, id 7, 140 mm", "tagStandard41h12, id 586, 10 mm",
                                  "".join(chr(c) for c in range(32, 127)), "", "étiquette µm", "tab\there"])
@pytest.mark.parametrize("size_pt", [gm.LABEL_PT, 7.0, 6.0, 5.0, 6.5])
def test_label_width_is_reportlabs_helvetica_without_reportlab(text, size_pt):
    """The ASCII width table lays labels out exactly as the PDF's font measures them (other text asks reportlab)."""
    from reportlab.pdfbase.pdfmetrics import stringWidth

    assert gm.text_width_mm(text, size_pt) == stringWidth(text, "Helvetica", size_pt) * gm.PT_MM


# ---------------------------------------------------------------------------
# sheets (--ids with --page)
# ---------------------------------------------------------------------------


def test_sheet_tiles_all_ids_with_cut_marks_outside_cells():
    ids = gm.parse_ids("0-11,15")
    pages = gm.marker_pages("DICT_4X4_50", ids, 40.0, page="a4")
    assert len(pages) == 2
    q = 40.0 / 6
    found = []
    for pg in pages:
        assert (pg.width_mm, pg.height_mm) == (210.0, 297.0)
        cells = [(p.x_mm - q, p.y_mm - q, p.w_mm + 2 * q, p.h_mm + 2 * q + gm.LABEL_BAND_MM) for p in pg.placements]
        for x, y, w, h in cells:
            assert x >= gm.PAGE_MARGIN_MM - 1e-9 and x + w <= 210.0 - gm.PAGE_MARGIN_MM + 1e-9
            assert y >= gm.PAGE_TOP_MM - 1e-9 and y + h <= 297.0 - gm.PAGE_MARGIN_MM + 1e-9
        assert len(pg.lines) == 8 * len(cells)
        for ln in pg.lines:
            lx0, lx1 = sorted((ln.x0_mm, ln.x1_mm))
            ly0, ly1 = sorted((ln.y0_mm, ln.y1_mm))
            assert 0 <= lx0 and lx1 <= 210 and 0 <= ly0 and ly1 <= 297
            for x, y, w, h in cells:       # no cut mark enters a cell
                assert lx1 <= x + 1e-9 or lx0 >= x + w - 1e-9 or ly1 <= y + 1e-9 or ly0 >= y + h - 1e-9
        for p in pg.placements:
            assert any(f"id {p.marker_id}" in lb.text for lb in pg.labels)
        img = gm.raster(pg, 60)
        found += detect_ids(img, "DICT_4X4_50")
    assert sorted(found) == sorted(ids)


def test_letter_sheet_and_refusals():
    pages = gm.marker_pages("DICT_6X6_250", [1, 2], 150.0, page="letter")
    assert (pages[0].width_mm, pages[0].height_mm) == (215.9, 279.4)
    with pytest.raises(InputError, match=r"needs .* mm .* US letter page: use --size-mm"):
        gm.marker_pages("DICT_6X6_250", [1], 180.0, page="letter")
    with pytest.raises(InputError, match="A4"):
        gm.marker_pages("DICT_6X6_250", [1, 2], 250.0, page="a4")
    # the size the error proposes does fit
    msg = ""
    try:
        gm.marker_pages("DICT_6X6_250", [1, 2], 250.0, page="a4")
    except InputError as exc:
        msg = str(exc)
    biggest = float(re.search(r"--size-mm ([\d.]+)", msg).group(1))
    assert len(gm.marker_pages("DICT_6X6_250", [1, 2], biggest, page="a4")) >= 1
    with pytest.raises(InputError, match="--page"):
        gm.marker_pages("DICT_6X6_250", [1, 2], 50.0)
    with pytest.raises(InputError, match="page size"):
        gm.marker_pages("DICT_6X6_250", [1], 50.0, page="a3")


@pytest.mark.parametrize("kwargs, match", [
    (dict(dictionary="DICT_6X6_25", ids=[1], size_mm=50), "unknown dictionary 'DICT_6X6_25': expected one of DICT_4X4_50"),
    (dict(dictionary="DICT_4X4_50", ids=[50], size_mm=50), "valid ids are 0 to 49"),
    (dict(dictionary="DICT_4X4_50", ids=[-1], size_mm=50), "not in DICT_4X4_50"),
    (dict(dictionary="DICT_4X4_50", ids=[1], size_mm=0), "positive"),
    (dict(dictionary="DICT_4X4_50", ids=[1], size_mm=float("nan")), "positive"),
    (dict(dictionary="DICT_4X4_50", ids=[], size_mm=10), "no marker ids"),
])
def test_marker_errors(kwargs, match):
    with pytest.raises(InputError, match=match):
        gm.marker_pages(**kwargs)


# ---------------------------------------------------------------------------
# chessboard
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("cols, rows", [(9, 6), (5, 8), (4, 3)])
def test_chessboard_decodes_with_the_same_pattern(cols, rows):
    pg = gm.chessboard_page(cols, rows, 20.0, label=False)
    (pl,) = pg.placements
    assert (pl.w_mm, pl.h_mm) == ((cols + 1) * 20.0, (rows + 1) * 20.0)
    assert pl.x_mm == pytest.approx(20.0) and pl.y_mm == pytest.approx(20.0)    # one-square white border
    img = gm.raster(pg, PX_PER_MM_DPI)
    ok, corners = cv2.findChessboardCorners(img, (cols, rows))
    assert ok and corners.shape[0] == cols * rows
    corners = cv2.cornerSubPix(img, corners, (5, 5), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)).reshape(-1, 2)
    expected = np.array([[pl.x_mm + 20.0 * (i + 1), pl.y_mm + 20.0 * (j + 1)]
                         for j in range(rows) for i in range(cols)]) - 0.5
    # OpenCV may start from either end of the board; compare as point sets
    d = np.linalg.norm(corners[:, None, :] - expected[None, :, :], axis=2)
    assert d.min(axis=1).max() < 0.5
    assert not cv2.findChessboardCorners(img, (cols + 1, rows))[0]


def test_chessboard_errors_and_page():
    with pytest.raises(InputError, match="--cols"):
        gm.chessboard_page(1, 6, 25.0)
    with pytest.raises(InputError, match="--square-mm"):
        gm.chessboard_page(9, 6, -25.0)
    with pytest.raises(InputError, match="300 x 210 mm plus its label, .* either way round"):
        gm.chessboard_page(9, 6, 30.0, page="a4")
    # the usual 9 x 6 inner corners, 25 mm board (250 x 175 mm) fits A4 landscape only
    pg = gm.chessboard_page(9, 6, 25.0, page="a4")
    assert (pg.width_mm, pg.height_mm) == (297.0, 210.0)
    (pl,) = pg.placements
    assert pl.x_mm >= gm.PAGE_MARGIN_MM - 1e-9 and pl.x_mm + pl.w_mm <= 297 - gm.PAGE_MARGIN_MM + 1e-9
    assert pl.y_mm >= gm.PAGE_TOP_MM - 1e-9
    label = next(lb for lb in pg.labels if lb.text.startswith("chessboard"))
    assert pl.y_mm + pl.h_mm + 3.0 < label.y_mm <= 210 - gm.PAGE_MARGIN_MM
    img = gm.raster(pg, 40)
    assert cv2.findChessboardCorners(img, (9, 6))[0]
    pg = gm.chessboard_page(5, 4, 25.0, page="letter")       # small: portrait, centred
    assert (pg.width_mm, pg.height_mm) == (215.9, 279.4)
    assert pg.placements[0].x_mm == pytest.approx((215.9 - 150.0) / 2)


# ---------------------------------------------------------------------------
# ChArUco
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("sx, sy, legacy, dictionary", [
    (7, 5, False, "DICT_5X5_100"), (5, 4, False, "DICT_4X4_50"), (5, 4, True, "DICT_4X4_50"),
    (6, 6, True, "DICT_6X6_250"), (5, 6, False, "DICT_APRILTAG_36h11"),
])
def test_charuco_layout_is_opencvs(sx, sy, legacy, dictionary):
    """Pixel for pixel what cv2.aruco.CharucoBoard.generateImage draws, including
    OpenCV's legacy pattern (even number of rows starts with a white square)."""
    k = gm.module_count(dictionary)
    square, marker = 10.0 * k, 6.0 * k              # whole pixels at 25.4 dpi, even margins
    pg = gm.charuco_page(sx, sy, square, marker, dictionary, label=False, legacy=legacy)
    (pl,) = pg.placements
    img = gm.raster(pg, PX_PER_MM_DPI)
    x0, y0 = round(pl.x_mm), round(pl.y_mm)
    crop = img[y0:y0 + round(sy * square), x0:x0 + round(sx * square)]
    board = gm.charuco_board(sx, sy, square, marker, dictionary, legacy)
    ref = board.generateImage((round(sx * square), round(sy * square)), marginSize=0, borderBits=1)
    np.testing.assert_array_equal(crop, ref)
    assert pl.x_mm == pytest.approx(marker / k)        # white border of one marker module


@pytest.mark.parametrize("sx, sy, legacy", [(7, 5, False), (6, 4, True)])
def test_charuco_decodes_to_the_same_corners(sx, sy, legacy):
    square, marker = 40.0, 30.0
    pg = gm.charuco_page(sx, sy, square, marker, "DICT_5X5_100", label=True, legacy=legacy)
    (pl,) = pg.placements
    dpi = 0.4 * 25.4                                   # 0.4 px per mm: 16 px squares
    img = gm.raster(pg, dpi)
    board = gm.charuco_board(sx, sy, square, marker, "DICT_5X5_100", legacy)
    ch_corners, ch_ids, _, marker_ids = cv2.aruco.CharucoDetector(board).detectBoard(img)
    assert sorted(marker_ids.ravel()) == list(range((sx * sy) // 2))
    assert ch_ids is not None and sorted(ch_ids.ravel()) == list(range((sx - 1) * (sy - 1)))
    ppm = dpi / 25.4
    expected = (board.getChessboardCorners()[ch_ids.ravel(), :2] + [pl.x_mm, pl.y_mm]) * ppm - 0.5
    np.testing.assert_allclose(ch_corners.reshape(-1, 2), expected, atol=0.3)


@pytest.mark.parametrize("args, match", [
    ((7, 5, 40.0, 40.0, "DICT_5X5_100"), "must be smaller than --square-mm"),
    ((11, 11, 40.0, 30.0, "DICT_4X4_50"), "needs 60 markers but DICT_4X4_50 has 50"),
    ((1, 5, 40.0, 30.0, "DICT_5X5_100"), "--squares-x"),
    ((7, 5, 40.0, 0.0, "DICT_5X5_100"), "--marker-mm"),
    ((7, 5, 40.0, 30.0, "nope"), "unknown dictionary"),
])
def test_charuco_errors(args, match):
    with pytest.raises(InputError, match=match):
        gm.charuco_page(*args)


# ---------------------------------------------------------------------------
# vector files: exact physical size
# ---------------------------------------------------------------------------

MM_PER_PT = 25.4 / 72.0


def pdf_rects_mm(page) -> list[tuple[float, float, float, float]]:
    """Filled rectangles ('re' operators) of a pypdf page as (x, y_top, w, h) in
    mm from the page's top-left corner, following q/Q and cm."""
    from pypdf.generic import ContentStream

    height_pt = float(page.mediabox.height)
    ctm, stack, rects = np.eye(3), [], []
    for operands, op in ContentStream(page.get_contents(), page.pdf).operations:
        if op == b"q":
            stack.append(ctm.copy())
        elif op == b"Q":
            ctm = stack.pop()
        elif op == b"cm":
            a, b, c, d, e, f = (float(v) for v in operands)
            ctm = np.array([[a, b, 0], [c, d, 0], [e, f, 1]]) @ ctm
        elif op == b"re":
            x, y, w, h = (float(v) for v in operands)
            p0 = np.array([x, y, 1]) @ ctm
            p1 = np.array([x + w, y + h, 1]) @ ctm
            xs, ys = sorted((p0[0], p1[0])), sorted((p0[1], p1[1]))
            rects.append((xs[0] * MM_PER_PT, (height_pt - ys[1]) * MM_PER_PT,
                          (xs[1] - xs[0]) * MM_PER_PT, (ys[1] - ys[0]) * MM_PER_PT))
    return rects


def extent(rects):
    a = np.array(rects)
    return a[:, 0].min(), a[:, 1].min(), (a[:, 0] + a[:, 2]).max(), (a[:, 1] + a[:, 3]).max()


def test_pdf_declares_the_exact_size(tmp_path):
    from pypdf import PdfReader

    out = tmp_path / "marker.pdf"
    res = gm.gen_marker("DICT_6X6_250", [7], 200.0, out)
    pg = res.pages[0]
    reader = PdfReader(out)
    assert len(reader.pages) == 1
    page = reader.pages[0]
    assert float(page.mediabox.width) * MM_PER_PT == pytest.approx(pg.width_mm, abs=0.1)
    assert float(page.mediabox.height) * MM_PER_PT == pytest.approx(pg.height_mm, abs=0.1)
    x0, y0, x1, y1 = extent(pdf_rects_mm(page))
    assert x1 - x0 == pytest.approx(200.0, abs=0.1) and y1 - y0 == pytest.approx(200.0, abs=0.1)
    pl = pg.placements[0]
    assert (x0, y0) == pytest.approx((pl.x_mm, pl.y_mm), abs=0.1)
    assert "DICT_6X6_250" in page.extract_text()


def test_pdf_is_reproducible(tmp_path):
    a = gm.gen_marker("DICT_6X6_250", [7], 100.0, tmp_path / "a.pdf")
    b = gm.gen_marker("DICT_6X6_250", [7], 100.0, tmp_path / "b.pdf")
    assert a.output.read_bytes() == b.output.read_bytes()


def test_pdf_sheet_pages_are_a4(tmp_path):
    from pypdf import PdfReader

    out = tmp_path / "sheet.pdf"
    res = gm.gen_marker("DICT_4X4_50", list(range(13)), 40.0, out, page="a4")
    reader = PdfReader(out)
    assert len(reader.pages) == len(res.pages) == 2
    for page, pg in zip(reader.pages, res.pages):
        assert float(page.mediabox.width) * MM_PER_PT == pytest.approx(210.0, abs=0.1)
        assert float(page.mediabox.height) * MM_PER_PT == pytest.approx(297.0, abs=0.1)
        rects = pdf_rects_mm(page)
        for pl in pg.placements:      # each marker's rectangles span exactly 40 mm
            mine = [r for r in rects if pl.x_mm - 0.01 <= r[0] <= pl.x_mm + 40.01 and pl.y_mm - 0.01 <= r[1] <= pl.y_mm + 40.01]
            x0, y0, x1, y1 = extent(mine)
            assert (x1 - x0, y1 - y0) == pytest.approx((40.0, 40.0), abs=0.1)


def test_svg_declares_the_exact_size(tmp_path):
    out = tmp_path / "marker.svg"
    res = gm.gen_marker("DICT_6X6_250", [7], 200.0, out)
    pg = res.pages[0]
    root = ET.parse(out).getroot()
    ns = {"s": "http://www.w3.org/2000/svg"}
    assert root.get("width").endswith("mm") and root.get("height").endswith("mm")
    w, h = float(root.get("width")[:-2]), float(root.get("height")[:-2])
    assert (w, h) == pytest.approx((pg.width_mm, pg.height_mm), abs=0.1)
    assert [float(v) for v in root.get("viewBox").split()] == pytest.approx([0, 0, w, h], abs=1e-6)
    group = root.find("s:g[@id='marker-7']", ns)
    rects = [tuple(float(r.get(k)) for k in ("x", "y", "width", "height")) for r in group.findall("s:rect", ns)]
    x0, y0, x1, y1 = extent(rects)
    assert (x1 - x0, y1 - y0) == pytest.approx((200.0, 200.0), abs=0.1)
    # and the SVG rasterises back to the marker: rebuild its rects at 1 px/mm
    img = np.full((round(h), round(w)), 255, np.uint8)
    for x, y, rw, rh in rects:
        img[round(y):round(y + rh), round(x):round(x + rw)] = 0
    assert detect_ids(img, "DICT_6X6_250") == [7]


def test_board_vector_sizes(tmp_path):
    from pypdf import PdfReader

    res = gm.gen_chessboard(9, 6, 25.0, tmp_path / "board.pdf")
    x0, y0, x1, y1 = extent(pdf_rects_mm(PdfReader(res.output).pages[0]))
    assert (x1 - x0, y1 - y0) == pytest.approx((250.0, 175.0), abs=0.1)
    res = gm.gen_charuco(7, 5, 40.0, 30.0, "DICT_5X5_100", tmp_path / "charuco.svg")
    root = ET.parse(res.output).getroot()
    ns = {"s": "http://www.w3.org/2000/svg"}
    rects = [tuple(float(r.get(k)) for k in ("x", "y", "width", "height"))
             for g in root.findall("s:g", ns) if g.get("id") != "cut-marks" for r in g.findall("s:rect", ns)]
    x0, y0, x1, y1 = extent(rects)
    assert (x1 - x0, y1 - y0) == pytest.approx((280.0, 200.0), abs=0.1)
    marker0 = [tuple(float(r.get(k)) for k in ("x", "y", "width", "height"))
               for r in root.find("s:g[@id='marker-0']", ns).findall("s:rect", ns)]
    mx0, my0, mx1, my1 = extent(marker0)
    assert (mx1 - mx0, my1 - my0) == pytest.approx((30.0, 30.0), abs=0.1)


# ---------------------------------------------------------------------------
# rasterised PDFs decode too (pypdfium2)
# ---------------------------------------------------------------------------


def render_pdf(path, dpi: float, index: int = 0) -> np.ndarray:
    import pypdfium2 as pdfium

    pdf = pdfium.PdfDocument(str(path))
    try:
        pil = pdf[index].render(scale=dpi / 72.0).to_pil().convert("L")
    finally:
        pdf.close()
    return np.array(pil)


def test_rasterised_pdfs_decode(tmp_path):
    res = gm.gen_marker("DICT_APRILTAG_36h11", [586], 60.0, tmp_path / "m.pdf")
    img = render_pdf(res.output, 100)
    corners = detect_corners(img, "DICT_APRILTAG_36h11")
    assert list(corners) == [586]
    assert np.linalg.norm(corners[586][1] - corners[586][0]) == pytest.approx(60.0 * 100 / 25.4, abs=1.5)

    res = gm.gen_marker("DICT_4X4_50", gm.parse_ids("0-11,15"), 40.0, tmp_path / "sheet.pdf", page="a4")
    assert sorted(detect_ids(render_pdf(res.output, 60, 0), "DICT_4X4_50")
                  + detect_ids(render_pdf(res.output, 60, 1), "DICT_4X4_50")) == gm.parse_ids("0-11,15")

    res = gm.gen_chessboard(9, 6, 25.0, tmp_path / "board.pdf")
    img = render_pdf(res.output, 40)
    ok, corners = cv2.findChessboardCorners(img, (9, 6))
    assert ok and len(corners) == 54

    res = gm.gen_charuco(7, 5, 40.0, 30.0, "DICT_5X5_100", tmp_path / "charuco.pdf")
    img = render_pdf(res.output, 40)
    board = gm.charuco_board(7, 5, 40.0, 30.0, "DICT_5X5_100")
    ch_corners, ch_ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(img)
    assert ch_ids is not None and sorted(ch_ids.ravel()) == list(range(24))
    pg = res.pages[0]
    (pl,) = pg.placements
    # pdfium stretches the page to whole pixels, so the scale is per axis
    ppm = np.array([img.shape[1] / pg.width_mm, img.shape[0] / pg.height_mm])
    assert ppm == pytest.approx(40 / 25.4, rel=0.01)
    expected = (board.getChessboardCorners()[ch_ids.ravel(), :2] + [pl.x_mm, pl.y_mm]) * ppm - 0.5
    np.testing.assert_allclose(ch_corners.reshape(-1, 2), expected, atol=0.2)


# ---------------------------------------------------------------------------
# writers: formats, refusals
# ---------------------------------------------------------------------------


def test_output_suffix_and_page_count_checks(tmp_path):
    with pytest.raises(InputError, match="unknown output format '.jpg'"):
        gm.gen_marker("DICT_4X4_50", [1], 20.0, tmp_path / "m.jpg")
    with pytest.raises(InputError, match="holds one page"):
        gm.gen_marker("DICT_4X4_50", list(range(40)), 40.0, tmp_path / "m.png", page="a4")
    with pytest.raises(InputError, match="too large"):
        gm.gen_marker("DICT_4X4_50", [1], 200.0, tmp_path / "m.png", dpi=20000)
    with pytest.raises(InputError, match="--dpi"):
        gm.gen_marker("DICT_4X4_50", [1], 20.0, tmp_path / "m.png", dpi=0)
    assert list(tmp_path.iterdir()) == []          # nothing left behind


def test_png_buffer_round_trip():
    (pg,) = gm.marker_pages("DICT_5X5_50", [3], 35.0)
    buf = io.BytesIO()
    Image.fromarray(gm.raster(pg, 150)).save(buf, format="PNG", dpi=(150, 150))
    img = np.array(Image.open(io.BytesIO(buf.getvalue())))
    assert detect_ids(img, "DICT_5X5_50") == [3]


def test_custom_dictionary_file(data_dir):
    path = str(data_dir / "config" / "tutorial_dict.yml")
    (pg,) = gm.marker_pages(path, [12], 80.0)
    assert pg.labels[0].text.startswith("tutorial_dict.yml, id 12")
    assert detect_ids(gm.raster(pg, 50), path) == [12]
    with pytest.raises(InputError, match="valid ids are 0 to 34"):
        gm.marker_pages(path, [35], 80.0)


def test_gen_charuco_legacy_png_decodes_only_as_legacy_and_says_so_in_its_yaml(tmp_path):
    """An even-row board drawn with --legacy: every corner with setLegacyPattern(True), not
    with OpenCV >= 4.6's default layout; the YAML says legacy_pattern: true and loads back."""
    from markercli import config

    res = gm.gen_charuco(6, 4, 40.0, 30.0, "DICT_5X5_100", tmp_path / "old.png", dpi=0.4 * 25.4, legacy=True)
    img = cv2.imread(str(res.output), cv2.IMREAD_GRAYSCALE)
    legacy = gm.charuco_board(6, 4, 40.0, 30.0, "DICT_5X5_100", legacy=True)
    _, ch_ids, _, marker_ids = cv2.aruco.CharucoDetector(legacy).detectBoard(img)
    assert sorted(marker_ids.ravel()) == list(range(12))
    assert ch_ids is not None and sorted(ch_ids.ravel()) == list(range(15))  # 5 x 3 inner corners
    _, ch_new, _, m_new = cv2.aruco.CharucoDetector(gm.charuco_board(6, 4, 40.0, 30.0, "DICT_5X5_100")).detectBoard(img)
    assert m_new is not None and len(m_new) == 12                           # the markers are there ...
    assert ch_new is None or len(ch_new) < 15                               # ... the corners are not
    t = config.load_target(res.yaml)
    assert (t.squares_x, t.squares_y, t.legacy_pattern) == (6, 4, True)
    assert "legacy_pattern: true" in res.yaml.read_text()
    again = tmp_path / "again.yaml"
    again.write_text(config.dump_yaml({"target": t.model_dump()}, "round trip"))
    assert config.load_target(again) == t
    # the default layout writes no legacy_pattern key and loads as False
    res = gm.gen_charuco(6, 4, 40.0, 30.0, "DICT_5X5_100", tmp_path / "new.png", dpi=0.4 * 25.4)
    assert "legacy_pattern" not in res.yaml.read_text() and not config.load_target(res.yaml).legacy_pattern
