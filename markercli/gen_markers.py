"""Printable ArUco/AprilTag markers, chessboards and ChArUco boards at exact size.

The layout is built once as a :class:`Page` (black rectangles, cut-mark lines and
text labels in millimetres, origin at the page's top-left corner, y down) and
then written as a vector PDF (reportlab), a hand-written SVG, or a PNG raster
with its DPI stored. Because every module of a marker is a filled rectangle of
exactly ``size_mm / (bits + 2)``, a 200 mm marker measures 200.0 mm on paper
when printed at 100 % scale.

Module bits come from OpenCV (``cv2.aruco.generateImageMarker``) and the
ChArUco layout from ``cv2.aruco.CharucoBoard`` itself (marker positions, which
squares are white, legacy pattern), so prints decode exactly as OpenCV expects.

Sizes: a marker's size is the side of its black square (the outer black
border included), as OpenCV's ``markerLength``. A white quiet zone of one
module surrounds every marker; a chessboard gets a white border one square
wide (``findChessboardCorners`` needs white space around the board); a
ChArUco board one marker module. On a paper size (``page='a4'``) a board's
white border is the blank paper around it, at least the page margin.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from markercli import config, dictionaries
from markercli.errors import InputError
from markercli.outputs import Outputs

#: Paper sizes (width, height) in millimetres, portrait.
PAGE_SIZES_MM: dict[str, tuple[float, float]] = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}

#: Output formats by file suffix.
SUFFIXES = (".pdf", ".svg", ".png")

PT_MM = 25.4 / 72.0          # one typographic point in millimetres
LABEL_PT = 8.0               # label font size
LABEL_BAND_MM = 8.0          # height of the label band under the quiet zone
HEADER_PT = 7.0
PAGE_MARGIN_MM = 12.0        # left, right and bottom margin of --page sheets
PAGE_TOP_MM = 14.0           # top margin (room for the header line)
GUTTER_MM = 8.0              # space between tiled cells (cut marks live here)
CUT_OFFSET_MM = 1.0          # cut marks start this far from a cell's corner
CUT_LENGTH_MM = 3.0
CUT_WIDTH_MM = 0.2
MAX_PIXELS = 200_000_000     # refuse absurd PNG sizes (--dpi typos)
MAX_BOARD_SQUARES = 100      # per side of a chessboard (inner corners) or ChArUco board (squares)


# ---------------------------------------------------------------------------
# The page model.
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Rect:
    """A filled black rectangle; top-left corner and size in mm (y down)."""

    x_mm: float
    y_mm: float
    w_mm: float
    h_mm: float


@dataclass(frozen=True)
class Line:
    """A thin black line (cut mark) from (x0, y0) to (x1, y1), mm."""

    x0_mm: float
    y0_mm: float
    x1_mm: float
    y1_mm: float


@dataclass(frozen=True)
class Label:
    """Text with its baseline at y_mm; anchor 'middle' centres it on x_mm, 'start' starts there."""

    x_mm: float
    y_mm: float
    text: str
    size_pt: float = LABEL_PT
    anchor: str = "middle"


@dataclass(frozen=True)
class Placement:
    """Where a marker or board's black extent is on the page (mm, y down).

    kind: 'marker', 'chessboard' or 'charuco'; marker_id for markers."""

    kind: str
    x_mm: float
    y_mm: float
    w_mm: float
    h_mm: float
    marker_id: int | None = None


@dataclass
class Group:
    """Rectangles drawn as one unit (one marker, one board), with an id for SVG."""

    name: str
    rects: list[Rect] = field(default_factory=list)


@dataclass
class Page:
    """One page: size in mm, black rectangle groups, cut marks, labels, placements."""

    width_mm: float
    height_mm: float
    groups: list[Group] = field(default_factory=list)
    lines: list[Line] = field(default_factory=list)
    labels: list[Label] = field(default_factory=list)
    placements: list[Placement] = field(default_factory=list)


# ---------------------------------------------------------------------------
# Input checks.
# ---------------------------------------------------------------------------


def check_positive(value: float, what: str) -> float:
    """InputError unless `value` is a finite number > 0."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise InputError(f"{what} must be a positive number, got {value}")
    return float(value)


#: PDF viewers and printers handle pages up to 200 in (14400 pt, the PDF 1.7 implementation limit)
MAX_PDF_PAGE_MM = 200 * 25.4


def check_pdf_page(width_mm: float, height_mm: float) -> None:
    """InputError if a PDF page would be larger than PDF allows (reportlab overflows far beyond)."""
    if max(width_mm, height_mm) > MAX_PDF_PAGE_MM:
        raise InputError(f"a {width_mm:.6g} x {height_mm:.6g} mm page is larger than PDF allows "
                         f"({MAX_PDF_PAGE_MM:.0f} mm, 200 in): make it smaller, or write .svg")


def fits_common_paper(width_mm: float, height_mm: float) -> bool:
    """True if a page of this size prints at 100 % on both A4 and US letter (either way round)."""
    short, long_ = sorted((width_mm, height_mm))
    return all(short <= min(W, H) + 1e-6 and long_ <= max(W, H) + 1e-6 for W, H in PAGE_SIZES_MM.values())


def check_suffix(path: str | os.PathLike) -> str:
    """The output format ('.pdf', '.svg', '.png') from a file name, or InputError."""
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise InputError(f"{path}: unknown output format '{suffix or '(none)'}': use .pdf, .svg or .png")
    return suffix


def check_page(page: str | None) -> str | None:
    if page is None:
        return None
    key = page.strip().lower()
    if key not in PAGE_SIZES_MM:
        raise InputError(f"unknown page size '{page}': use {' or '.join(PAGE_SIZES_MM)}")
    return key


_ID_ITEM = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*)?$")


def parse_ids(text: str) -> list[int]:
    """Marker ids from a list of ids and ranges: ``"0-11,15"`` -> [0, ..., 11, 15].

    Order is kept, repeats dropped. InputError for anything else."""
    ids: list[int] = []
    seen: set[int] = set()
    for item in str(text).split(","):
        m = _ID_ITEM.match(item)
        if not m:
            raise InputError(f"--ids '{text}': '{item.strip()}' is not an id or a range like 0-11")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise InputError(f"--ids '{text}': range {lo}-{hi} runs backwards")
        if hi - lo >= 100_000:
            raise InputError(f"--ids '{text}': range {lo}-{hi} is too long")
        for i in range(lo, hi + 1):
            if i not in seen:
                seen.add(i)
                ids.append(i)
    return ids


# ---------------------------------------------------------------------------
# Building blocks.
# ---------------------------------------------------------------------------


def marker_bits(dictionary: str, marker_id: int) -> np.ndarray:
    """Printed modules of a marker: bool (n, n), True = black, row 0 = the printed top.

    OpenCV dictionaries: ``cv2.aruco.generateImageMarker`` at one pixel per
    module, black border included. AprilTag families: the official image
    from the library's code tables (:func:`markercli.dictionaries.apriltag_image`),
    without a classic tag's white outer ring (the quiet zone is added here)."""
    return dictionaries.marker_modules(dictionary, marker_id)[0]


def _opencv_bits(d: cv2.aruco.Dictionary, marker_id: int) -> np.ndarray:
    side = int(d.markerSize) + 2
    return cv2.aruco.generateImageMarker(d, int(marker_id), side, borderBits=1) < 128


def module_count(dictionary: str) -> int:
    """Modules across the square that a marker's size measures (OpenCV: bits + 2;
    AprilTag: its tag_size, ``width_at_border``)."""
    return dictionaries.size_modules(dictionary)


def _size_words(dictionary: str) -> str:
    """What a marker's size measures, for labels."""
    if _outside_modules(dictionary):
        return "AprilTag tag_size: side of the inner edge of the black ring"
    return "side of the black square"


def _outside_modules(dictionary: str) -> int:
    """Modules printed outside the size square on each side (Standard/Circle/Custom AprilTags)."""
    return dictionaries.marker_modules(dictionary, 0)[1]


def bits_rects(bits: np.ndarray, x_mm: float, y_mm: float, module_mm: float) -> list[Rect]:
    """Black modules of `bits` (bool (rows, cols)) as rectangles, runs in a row merged.

    Edges are computed from the module index (never by accumulating widths),
    so the marker's extent is exactly cols * module_mm."""
    rects = []
    rows, cols = bits.shape
    for r in range(rows):
        c = 0
        while c < cols:
            if not bits[r, c]:
                c += 1
                continue
            start = c
            while c < cols and bits[r, c]:
                c += 1
            x0 = x_mm + start * module_mm
            x1 = x_mm + c * module_mm
            y0 = y_mm + r * module_mm
            y1 = y_mm + (r + 1) * module_mm
            rects.append(Rect(x0, y0, x1 - x0, y1 - y0))
    return rects


#: Helvetica's advance widths (1/1000 em) of the printable ASCII characters " " to "~", as reportlab has them
#: (its Helvetica AFM): a label is laid out without importing reportlab (~35 ms) for a .png or .svg
HELVETICA_ASCII_WIDTHS: tuple[int, ...] = (
    278, 278, 355, 556, 556, 889, 667, 191, 333, 333, 389, 584, 278, 333, 278, 278,
    556, 556, 556, 556, 556, 556, 556, 556, 556, 556, 278, 278, 584, 584, 584, 556,
    1015, 667, 667, 722, 722, 667, 611, 778, 722, 278, 500, 667, 556, 833, 722, 778,
    667, 778, 722, 667, 611, 722, 667, 944, 667, 667, 611, 278, 278, 278, 469, 556,
    333, 556, 556, 500, 556, 556, 278, 556, 556, 222, 222, 500, 222, 833, 556, 556,
    556, 556, 333, 500, 278, 556, 500, 722, 500, 500, 500, 334, 260, 334, 584,
)


def text_width_mm(text: str, size_pt: float) -> float:
    """Width of `text` in Helvetica (the PDF's label font) at `size_pt`, mm: reportlab's stringWidth
    (printable ASCII from :data:`HELVETICA_ASCII_WIDTHS`, other text from reportlab itself)."""
    if text.isascii() and text.isprintable():
        return sum(HELVETICA_ASCII_WIDTHS[ord(c) - 32] for c in text) * 0.001 * size_pt * PT_MM
    from reportlab.pdfbase.pdfmetrics import stringWidth

    return stringWidth(text, "Helvetica", size_pt) * PT_MM


def _fit_label(texts: list[str], max_w_mm: float, sizes_pt=(LABEL_PT, 7.0, 6.0, 5.0)) -> tuple[str, float] | None:
    """The first (text, size) among `texts` x `sizes_pt` that fits `max_w_mm`."""
    for text in texts:
        for pt in sizes_pt:
            if text_width_mm(text, pt) <= max_w_mm:
                return text, pt
    return None


def _cut_marks(x: float, y: float, w: float, h: float) -> list[Line]:
    """Crop marks at the four corners of a cell, outside it (extensions of its edges)."""
    o, n = CUT_OFFSET_MM, CUT_OFFSET_MM + CUT_LENGTH_MM
    lines = []
    for cx, sx in ((x, -1.0), (x + w, 1.0)):
        for cy, sy in ((y, -1.0), (y + h, 1.0)):
            lines.append(Line(cx + sx * o, cy, cx + sx * n, cy))   # horizontal, along the edge
            lines.append(Line(cx, cy + sy * o, cx, cy + sy * n))   # vertical
    return lines


def _fmt_mm(v: float) -> str:
    return f"{v:g} mm"


# ---------------------------------------------------------------------------
# Markers.
# ---------------------------------------------------------------------------


def _marker_group(dictionary: str, marker_id: int, x_mm: float, y_mm: float, size_mm: float) -> tuple[Group, Placement]:
    """A marker whose size square (size_mm) has its top-left at (x_mm, y_mm);
    a Standard/Circle/Custom AprilTag's outer data ring is drawn around it."""
    bits, outside = dictionaries.marker_modules(dictionary, marker_id)
    module = size_mm / module_count(dictionary)
    pad = outside * module
    group = Group(f"marker-{marker_id}", bits_rects(bits, x_mm - pad, y_mm - pad, module))
    return group, Placement("marker", x_mm, y_mm, size_mm, size_mm, marker_id)


def _dict_label(dictionary: str) -> str:
    """A dictionary's name for labels: a custom dictionary file by its file name."""
    return dictionary if dictionary in dictionaries.DICTIONARY_NAMES else Path(dictionary).name


def marker_label(dictionary: str, marker_id: int, size_mm: float) -> str:
    return f"{_dict_label(dictionary)}, id {marker_id}, {_fmt_mm(size_mm)}"


def marker_pages(dictionary: str, ids: list[int], size_mm: float, page: str | None = None,
                 label: bool = True) -> list[Page]:
    """Pages for markers `ids` of `dictionary`, black square side `size_mm`.

    Without `page`: exactly one id, on a page of the marker plus its quiet
    zone (one module) plus the label band. With `page` ('a4' or 'letter'):
    markers tiled row by row on as many pages as needed, each cell with cut
    marks at its corners; InputError if one cell does not fit the page."""
    dictionary = dictionaries.canonical_name(dictionary)
    size_mm = check_positive(size_mm, "--size-mm (marker size)")
    page = check_page(page)
    if not ids:
        raise InputError("no marker ids given: use --id N or --ids 0-11")
    for i in ids:
        dictionaries.check_id(dictionary, i)
    # quiet zone: one module, outside a Standard/Circle/Custom AprilTag's outer data ring
    q = size_mm / module_count(dictionary) * (1 + _outside_modules(dictionary))
    if page is None:
        if len(ids) != 1:
            raise InputError("several ids go on sheets: give --page a4 or --page letter")
        return [_single_marker_page(dictionary, ids[0], size_mm, q, label)]
    return _tiled_marker_pages(dictionary, ids, size_mm, q, page, label)


def _single_marker_page(dictionary: str, marker_id: int, size_mm: float, q: float, label: bool) -> Page:
    text = marker_label(dictionary, marker_id, size_mm)
    width = size_mm + 2 * q
    if label:
        width = max(width, text_width_mm(text, LABEL_PT) + 4.0)
    height = size_mm + 2 * q + (LABEL_BAND_MM if label else 0.0)
    x0 = (width - size_mm) / 2.0
    group, placement = _marker_group(dictionary, marker_id, x0, q, size_mm)
    pg = Page(width, height, [group], placements=[placement])
    if label:
        pg.labels.append(Label(width / 2.0, size_mm + 2 * q + LABEL_BAND_MM * 0.6, text))
    return pg


def _page_name(page: str) -> str:
    return {"a4": "an A4 page", "letter": "a US letter page"}[page]


def _usable_mm(page: str) -> tuple[float, float, float, float]:
    W, H = PAGE_SIZES_MM[page]
    return W, H, W - 2 * PAGE_MARGIN_MM, H - PAGE_TOP_MM - PAGE_MARGIN_MM


def _tiled_marker_pages(dictionary: str, ids: list[int], size_mm: float, q: float, page: str,
                        label: bool) -> list[Page]:
    W, H, uw, uh = _usable_mm(page)
    band = LABEL_BAND_MM if label else 0.0
    cw, ch = size_mm + 2 * q, size_mm + 2 * q + band
    eps = 1e-9
    ncol = int((uw + GUTTER_MM + eps) // (cw + GUTTER_MM))
    nrow = int((uh + GUTTER_MM + eps) // (ch + GUTTER_MM))
    if ncol < 1 or nrow < 1:
        k = 1.0 + 2.0 * q / size_mm
        biggest = min(uw / k, (uh - band) / k)
        raise InputError(
            f"a {_fmt_mm(size_mm)} marker needs {cw:.1f} x {ch:.1f} mm with its quiet zone"
            f"{' and label' if label else ''}, more than the {uw:.0f} x {uh:.0f} mm inside the margins "
            f"of {_page_name(page)}: use --size-mm {math.floor(biggest * 10) / 10:g} or less"
            + (", or leave out --page" if len(ids) == 1 else "")
        )
    per_page = ncol * nrow
    n_pages = -(-len(ids) // per_page)
    pages = []
    for p in range(n_pages):
        chunk = ids[p * per_page:(p + 1) * per_page]
        cols_used = min(ncol, len(chunk))
        total_w = cols_used * cw + (cols_used - 1) * GUTTER_MM
        x_start = (W - total_w) / 2.0
        pg = Page(W, H)
        header = (f"{_dict_label(dictionary)}: {_fmt_mm(size_mm)} markers ({_size_words(dictionary)}). "
                  f"Print at 100 % (actual size, no fit to page). Page {p + 1} of {n_pages}.")
        pg.labels.append(Label(PAGE_MARGIN_MM, PAGE_TOP_MM - 5.0, header, HEADER_PT, "start"))
        for k, marker_id in enumerate(chunk):
            r, c = divmod(k, ncol)
            cx = x_start + c * (cw + GUTTER_MM)
            cy = PAGE_TOP_MM + r * (ch + GUTTER_MM)
            group, placement = _marker_group(dictionary, marker_id, cx + q, cy + q, size_mm)
            pg.groups.append(group)
            pg.placements.append(placement)
            pg.lines.extend(_cut_marks(cx, cy, cw, ch))
            if label:
                fit = _fit_label([marker_label(dictionary, marker_id, size_mm), f"id {marker_id}"], cw - 1.0)
                if fit is not None:
                    pg.labels.append(Label(cx + cw / 2.0, cy + cw + LABEL_BAND_MM * 0.6, fit[0], fit[1]))
        pages.append(pg)
    return pages


# ---------------------------------------------------------------------------
# Boards.
# ---------------------------------------------------------------------------


def _board_page(kind: str, groups: list[Group], board_w: float, board_h: float, q: float,
                text: str, page: str | None, label: bool) -> Page:
    """Put a board (groups drawn with their top-left at (0, 0)) on a page.

    Without `page` the page is the board plus a white border `q` plus the
    label band. On a paper size the blank paper is the white border: the
    board must fit inside the page margins (at least PAGE_MARGIN_MM of white
    all round), portrait or else landscape."""
    band = LABEL_BAND_MM if label else 0.0
    if page is None:
        W = board_w + 2 * q
        if label:
            W = max(W, text_width_mm(text, LABEL_PT) + 4.0)
        H = board_h + 2 * q + band
        ox, oy, gap = (W - board_w) / 2.0, q, q
    else:
        pw, ph = PAGE_SIZES_MM[page]
        for W, H in ((pw, ph), (ph, pw)):        # portrait first, then landscape
            uw, uh = W - 2 * PAGE_MARGIN_MM, H - PAGE_TOP_MM - PAGE_MARGIN_MM
            if board_w <= uw + 1e-9 and board_h + band <= uh + 1e-9:
                break
        else:
            raise InputError(
                f"the {kind} is {board_w:g} x {board_h:g} mm{' plus its label' if label else ''}, more than "
                f"fits inside the margins of {_page_name(page)} ({pw - 2 * PAGE_MARGIN_MM:.0f} x "
                f"{ph - PAGE_TOP_MM - PAGE_MARGIN_MM:.0f} mm, either way round): "
                "use smaller squares, fewer squares, or leave out --page"
            )
        gap = min(q, uh - board_h - band) if label else 0.0
        ox = (W - board_w) / 2.0
        oy = PAGE_TOP_MM + (uh - (board_h + gap + band)) / 2.0
    pg = Page(W, H, placements=[Placement(kind, ox, oy, board_w, board_h)])
    for g in groups:
        pg.groups.append(Group(g.name, [Rect(r.x_mm + ox, r.y_mm + oy, r.w_mm, r.h_mm) for r in g.rects]))
    if label:
        pg.labels.append(Label(ox + board_w / 2.0, oy + board_h + gap + LABEL_BAND_MM * 0.6, text))
    if page is not None:
        pg.labels.append(Label(PAGE_MARGIN_MM, PAGE_TOP_MM - 5.0,
                               "Print at 100 % (actual size, no fit to page); measure a square after printing.",
                               HEADER_PT, "start"))
    return pg


def chessboard_page(cols: int, rows: int, square_mm: float, page: str | None = None, label: bool = True) -> Page:
    """A chessboard with `cols` x `rows` INNER corners (OpenCV's patternSize),
    i.e. (cols + 1) x (rows + 1) squares of `square_mm`, top-left square black,
    with a white border one square wide (on a paper size: the blank paper
    around it, at least the page margin)."""
    square_mm = check_positive(square_mm, "--square-mm")
    for v, name in ((cols, "--cols"), (rows, "--rows")):
        if int(v) != v or v < 2:
            raise InputError(f"{name} must be a whole number of inner corners, at least 2, got {v}")
        if v > MAX_BOARD_SQUARES:  # a 3000 x 3000 board took minutes, and no detector finds such a board
            raise InputError(f"{name} {v} is more than a calibration board can use: at most {MAX_BOARD_SQUARES}")
    page = check_page(page)
    nx, ny = int(cols) + 1, int(rows) + 1
    rects = [Rect(i * square_mm, j * square_mm, square_mm, square_mm)
             for j in range(ny) for i in range(nx) if (i + j) % 2 == 0]
    text = f"chessboard {cols} x {rows} inner corners ({nx} x {ny} squares), square {_fmt_mm(square_mm)}"
    return _board_page("chessboard", [Group("chessboard", rects)], nx * square_mm, ny * square_mm,
                       square_mm, text, page, label)


def charuco_target(squares_x: int, squares_y: int, square_mm: float, marker_mm: float, dictionary: str,
                   legacy: bool = False) -> config.CharucoTarget:
    """The board's one description (target.yaml's ChArUco target, metres) after checking the
    command-line values; InputError naming the option on bad ones."""
    dictionary = dictionaries.canonical_name(dictionary)
    square_mm = check_positive(square_mm, "--square-mm")
    marker_mm = check_positive(marker_mm, "--marker-mm")
    for v, name in ((squares_x, "--squares-x"), (squares_y, "--squares-y")):
        if int(v) != v or v < 2:
            raise InputError(f"{name} must be a whole number of squares, at least 2, got {v}")
        if v > MAX_BOARD_SQUARES:
            raise InputError(f"{name} {v} is more than a calibration board can use: at most {MAX_BOARD_SQUARES}")
    if marker_mm >= square_mm:
        raise InputError(f"--marker-mm ({marker_mm:g}) must be smaller than --square-mm ({square_mm:g})")
    need = (int(squares_x) * int(squares_y)) // 2
    have = dictionaries.dictionary_size(dictionary)
    if need > have:
        raise InputError(f"a {squares_x} x {squares_y} ChArUco board needs {need} markers but {dictionary} has {have}")
    return config.CharucoTarget(kind="charuco", squares_x=int(squares_x), squares_y=int(squares_y),
                                square_size_m=float(square_mm) / 1000.0, marker_size_m=float(marker_mm) / 1000.0,
                                dictionary=dictionary, legacy_pattern=bool(legacy))


def charuco_board(squares_x: int, squares_y: int, square_mm: float, marker_mm: float, dictionary: str,
                  legacy: bool = False) -> cv2.aruco.CharucoBoard:
    """The OpenCV board of :func:`charuco_target`, lengths in mm (built by config.charuco_board,
    as calibrate and detect build theirs)."""
    target = charuco_target(squares_x, squares_y, square_mm, marker_mm, dictionary, legacy)
    return config.charuco_board(target, target.dictionary, length_scale=1000.0)


def charuco_page(squares_x: int, squares_y: int, square_mm: float, marker_mm: float, dictionary: str,
                 page: str | None = None, label: bool = True, legacy: bool = False) -> Page:
    """A ChArUco board as ``cv2.aruco.CharucoBoard((squares_x, squares_y), ...)``
    lays it out: markers (ids from 0) in the white squares, the black squares
    wherever OpenCV puts no marker (so OpenCV's legacy pattern for an even
    number of rows follows from `legacy`). White border: one marker module."""
    board = charuco_board(squares_x, squares_y, square_mm, marker_mm, dictionary, legacy)
    dictionary = dictionaries.canonical_name(dictionary)
    page = check_page(page)
    nx, ny = int(squares_x), int(squares_y)
    white = set()
    groups = []
    for corners, marker_id in zip(board.getObjPoints(), board.getIds().ravel()):
        corners = np.asarray(corners, dtype=float)
        cx, cy = corners[:, 0].mean(), corners[:, 1].mean()
        white.add((int(cx // square_mm), int(cy // square_mm)))
        # OpenCV's corner 0 is the marker's top-left (board y runs down the print)
        x0, y0 = corners[:, 0].min(), corners[:, 1].min()
        bits = _opencv_bits(board.getDictionary(), int(marker_id))  # OpenCV's board: OpenCV's drawing
        groups.append(Group(f"marker-{int(marker_id)}", bits_rects(bits, x0, y0, marker_mm / bits.shape[0])))
    squares = [Rect(i * square_mm, j * square_mm, square_mm, square_mm)
               for j in range(ny) for i in range(nx) if (i, j) not in white]
    q = marker_mm / (int(board.getDictionary().markerSize) + 2)
    text = (f"ChArUco {nx} x {ny} squares, square {_fmt_mm(square_mm)}, marker {_fmt_mm(marker_mm)}, "
            f"{_dict_label(dictionary)}{', legacy pattern' if legacy else ''}")
    return _board_page("charuco", [Group("squares", squares), *groups], nx * square_mm, ny * square_mm,
                       q, text, page, label)


# ---------------------------------------------------------------------------
# Writers.
# ---------------------------------------------------------------------------


def _num(v: float) -> str:
    s = f"{v:.4f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def svg_text(pg: Page, title: str = "markercli") -> str:
    """The page as SVG: width/height in mm, viewBox in mm, one <rect> per black run."""
    W, H = pg.width_mm, pg.height_mm
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{_num(W)}mm" height="{_num(H)}mm" '
        f'viewBox="0 0 {_num(W)} {_num(H)}">',
        f"<title>{_xml(title)}</title>",
        f'<rect id="background" x="0" y="0" width="{_num(W)}" height="{_num(H)}" fill="#ffffff"/>',
    ]
    for g in pg.groups:
        out.append(f'<g id="{_xml(g.name)}" fill="#000000" shape-rendering="crispEdges">')
        out.extend(f'<rect x="{_num(r.x_mm)}" y="{_num(r.y_mm)}" width="{_num(r.w_mm)}" height="{_num(r.h_mm)}"/>'
                   for r in g.rects)
        out.append("</g>")
    if pg.lines:
        out.append(f'<g id="cut-marks" stroke="#000000" stroke-width="{_num(CUT_WIDTH_MM)}" fill="none">')
        out.extend(f'<line x1="{_num(ln.x0_mm)}" y1="{_num(ln.y0_mm)}" x2="{_num(ln.x1_mm)}" y2="{_num(ln.y1_mm)}"/>'
                   for ln in pg.lines)
        out.append("</g>")
    for lb in pg.labels:
        out.append(f'<text x="{_num(lb.x_mm)}" y="{_num(lb.y_mm)}" font-family="Helvetica, Arial, sans-serif" '
                   f'font-size="{_num(lb.size_pt * PT_MM)}" text-anchor="{lb.anchor}" fill="#000000">'
                   f"{_xml(lb.text)}</text>")
    out.append("</svg>")
    return "\n".join(out) + "\n"


def _xml(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;")


def write_pdf(pages: list[Page], path: str | os.PathLike, title: str = "markercli") -> None:
    """Vector PDF (reportlab), one PDF page per Page, media box = page size.

    Black modules are filled rectangles in one path per marker/board, so
    there are no hairline seams between neighbouring modules."""
    from reportlab.pdfgen import canvas

    for pg in pages:
        check_pdf_page(pg.width_mm, pg.height_mm)
    k = 72.0 / 25.4                      # mm -> pt
    c = canvas.Canvas(str(path), pagesize=(pages[0].width_mm * k, pages[0].height_mm * k), invariant=1)
    c.setTitle(title)
    c.setCreator("markercli")
    for pg in pages:
        c.setPageSize((pg.width_mm * k, pg.height_mm * k))
        H = pg.height_mm
        c.setFillColorRGB(0, 0, 0)
        c.setStrokeColorRGB(0, 0, 0)
        for g in pg.groups:
            p = c.beginPath()
            for r in g.rects:
                p.rect(r.x_mm * k, (H - r.y_mm - r.h_mm) * k, r.w_mm * k, r.h_mm * k)
            c.drawPath(p, stroke=0, fill=1)
        if pg.lines:
            c.setLineWidth(CUT_WIDTH_MM * k)
            for ln in pg.lines:
                c.line(ln.x0_mm * k, (H - ln.y0_mm) * k, ln.x1_mm * k, (H - ln.y1_mm) * k)
        for lb in pg.labels:
            c.setFont("Helvetica", lb.size_pt)
            draw = c.drawCentredString if lb.anchor == "middle" else c.drawString
            draw(lb.x_mm * k, (H - lb.y_mm) * k, lb.text)
        c.showPage()
    c.save()


def raster(pg: Page, dpi: float) -> np.ndarray:
    """The page as an 8-bit grey image (H, W), white 255, black 0, at `dpi`.

    Rectangle edges are rounded to the nearest pixel edge, so neighbouring
    modules never overlap or leave gaps; sizes are exact to half a pixel."""
    dpi = check_positive(dpi, "--dpi")
    ppm = dpi / 25.4
    w, h = round(pg.width_mm * ppm), round(pg.height_mm * ppm)
    if w * h > MAX_PIXELS:
        raise InputError(f"a {w} x {h} pixel PNG is too large: lower --dpi (now {dpi:g})")
    smallest_mm = min((min(r.w_mm, r.h_mm) for g in pg.groups for r in g.rects), default=None)
    if smallest_mm is not None and smallest_mm * ppm < 1.0:
        raise InputError(f"at --dpi {dpi:g} a module of {smallest_mm:.3g} mm is {smallest_mm * ppm:.2g} px, too small "
                         f"to draw: use --dpi {math.ceil(25.4 / smallest_mm)} or more, a bigger size, "
                         "or a .pdf/.svg output")
    img = np.full((max(h, 1), max(w, 1)), 255, np.uint8)
    for g in pg.groups:
        for r in g.rects:
            x0, x1 = round(r.x_mm * ppm), round((r.x_mm + r.w_mm) * ppm)
            y0, y1 = round(r.y_mm * ppm), round((r.y_mm + r.h_mm) * ppm)
            img[y0:y1, x0:x1] = 0
    thick = max(1, round(CUT_WIDTH_MM * ppm))
    for ln in pg.lines:
        cv2.line(img, (round(ln.x0_mm * ppm), round(ln.y0_mm * ppm)), (round(ln.x1_mm * ppm), round(ln.y1_mm * ppm)),
                 0, thick)
    font = cv2.FONT_HERSHEY_SIMPLEX
    (_, ref_h), _ = cv2.getTextSize("H", font, 1.0, 1)
    for lb in pg.labels:
        cap_px = 0.718 * lb.size_pt * PT_MM * ppm       # Helvetica's cap height
        if cap_px < 4:
            continue                                     # unreadable at this DPI anyway
        scale = cap_px / ref_h
        thickness = max(1, round(cap_px / 10))
        (tw, _), _ = cv2.getTextSize(lb.text, font, scale, thickness)
        room = (w - 2 * round(ppm)) if lb.anchor == "middle" else (w - round(lb.x_mm * ppm) - round(ppm))
        if tw > room > 0:
            scale *= room / tw
            (tw, _), _ = cv2.getTextSize(lb.text, font, scale, thickness)
        x = round(lb.x_mm * ppm) - (tw // 2 if lb.anchor == "middle" else 0)
        cv2.putText(img, lb.text, (x, round(lb.y_mm * ppm)), font, scale, 0, thickness, cv2.LINE_AA)
    return img


def write_png(pg: Page, path: str | os.PathLike, dpi: float) -> None:
    """PNG with its resolution in the pHYs chunk (Pillow), so it prints at size."""
    from PIL import Image

    Image.fromarray(raster(pg, dpi), mode="L").save(str(path), format="PNG", dpi=(float(dpi), float(dpi)))


def check_format_holds(pages: list[Page], path: str | os.PathLike) -> str:
    """The suffix of `path`; InputError if it is not a format for this many pages."""
    suffix = check_suffix(path)
    if suffix != ".pdf" and len(pages) > 1:
        raise InputError(f"{path}: the markers fill {len(pages)} pages but {suffix} holds one page: "
                         "write a .pdf, or give fewer ids")
    return suffix


def write_pages(pages: list[Page], path: str | os.PathLike, dpi: float = 300.0, title: str = "markercli") -> None:
    """Write pages to `path` in the suffix's format (not atomic: gen_* wrap it in atomic_path)."""
    suffix = check_format_holds(pages, path)
    if suffix == ".pdf":
        write_pdf(pages, path, title)
    elif suffix == ".svg":
        Path(path).write_text(svg_text(pages[0], title), encoding="utf-8")
    else:
        write_png(pages[0], path, dpi)


# ---------------------------------------------------------------------------
# The gen commands: output + YAML beside it, both atomic, YAML validated.
# ---------------------------------------------------------------------------


@dataclass
class GenResult:
    """What a gen wrote: the output file, the YAML beside it, and its pages."""

    output: Path
    yaml: Path
    pages: list[Page]


def yaml_path_for(output: str | os.PathLike) -> Path:
    """The YAML written beside an output: same folder, same stem, ``.yaml``."""
    return Path(output).with_suffix(".yaml")


def gen_outputs(force: bool = False, inputs: tuple = ()) -> Outputs:
    """The output rule of the gen commands: `force` replaces the user's files; `inputs` (a dictionary file)
    are never written. An existing YAML is replaced only if gen wrote it for the same output (the record
    :mod:`markercli.outputs` keeps says so and its bytes are unchanged): an edited size_m, a camera.yaml
    or the markers.yaml of `markercli init` are kept."""
    guard = Outputs("gen", force=force)
    guard.add_inputs(inputs)
    return guard


def _write_both(pages: list[Page], output: Path, yaml_text: str, load, dpi: float, title: str,
                outputs: Outputs | None = None) -> GenResult:
    check_format_holds(pages, output)
    yaml_file = yaml_path_for(output)
    guard = outputs if outputs is not None else gen_outputs()
    guard.check(output, "-o")
    guard.check(yaml_file, "", belongs_to=output.name)
    with guard.writing(yaml_file, "", belongs_to=output.name) as tmp_yaml:
        tmp_yaml.write_text(yaml_text, encoding="utf-8")
        load(tmp_yaml)                      # what we write must load back
        with guard.writing(output, "-o") as tmp_out:
            write_pages(pages, tmp_out, dpi, title)
    return GenResult(output, yaml_file, pages)


def _dictionary_for_yaml(dictionary: str, yaml_file: Path) -> str:
    if dictionary in dictionaries.DICTIONARY_NAMES:
        return dictionary
    # a custom dictionary file: the markers file names it relative to itself
    return os.path.relpath(Path(dictionary).resolve(), yaml_file.resolve().parent)


def gen_marker(dictionary: str, ids: list[int], size_mm: float, output: str | os.PathLike,
               page: str | None = None, dpi: float = 300.0, label: bool = True,
               outputs: Outputs | None = None) -> GenResult:
    """Write markers `ids` to `output` (.pdf/.svg/.png) and a markers YAML beside it.

    The YAML (markers schema: dictionary, size_m, target_ids = ids) is
    loaded back with :func:`markercli.config.load_markers` before anything is
    renamed into place."""
    output = Path(output)
    check_suffix(output)
    dpi = check_positive(dpi, "--dpi")
    dictionary = dictionaries.canonical_name(dictionary)
    pages = marker_pages(dictionary, ids, size_mm, page, label)
    yaml_file = yaml_path_for(output)
    data = {"dictionary": _dictionary_for_yaml(dictionary, yaml_file), "size_m": float(size_mm) / 1000.0,
            "target_ids": [int(i) for i in ids]}
    text = config.dump_yaml(data, (
        f"{yaml_file.name} for {output.name} (a markers file), written by `markercli gen marker`.\n"
        f"size_m is the {_size_words(dictionary)} as generated: measure the print\n"
        "and correct it if the printer scaled the page. Use with `detect --markers`."))
    return _write_both(pages, output, text, config.load_markers, dpi, f"{dictionary} markers",
                       outputs if outputs is not None else gen_outputs(inputs=(dictionary,)))


def gen_chessboard(cols: int, rows: int, square_mm: float, output: str | os.PathLike,
                   page: str | None = None, dpi: float = 300.0, label: bool = True,
                   outputs: Outputs | None = None) -> GenResult:
    """Write a chessboard (`cols` x `rows` inner corners) and a target YAML beside it."""
    output = Path(output)
    check_suffix(output)
    dpi = check_positive(dpi, "--dpi")
    pg = chessboard_page(cols, rows, square_mm, page, label)
    data = {"target": {"kind": "chessboard", "cols": int(cols), "rows": int(rows),
                       "square_size_m": float(square_mm) / 1000.0}}
    text = config.dump_yaml(data, (
        f"{yaml_path_for(output).name} for {output.name} (a target file), written by `markercli gen chessboard`.\n"
        "cols x rows count INNER corners. Measure a printed square and correct\n"
        "square_size_m if the printer scaled the page. Use with `calibrate --target`."))
    return _write_both([pg], output, text, config.load_target, dpi, f"chessboard {cols}x{rows}", outputs)


def gen_charuco(squares_x: int, squares_y: int, square_mm: float, marker_mm: float, dictionary: str,
                output: str | os.PathLike, page: str | None = None, dpi: float = 300.0,
                label: bool = True, legacy: bool = False, outputs: Outputs | None = None) -> GenResult:
    """Write a ChArUco board and a target YAML beside it. `legacy`: the pre-OpenCV-4.6
    layout (differs for an even number of rows), written as ``legacy_pattern: true``."""
    output = Path(output)
    check_suffix(output)
    dpi = check_positive(dpi, "--dpi")
    dictionary = dictionaries.canonical_name(dictionary)
    pg = charuco_page(squares_x, squares_y, square_mm, marker_mm, dictionary, page, label, legacy)
    target = charuco_target(squares_x, squares_y, square_mm, marker_mm, dictionary, legacy)
    yaml_file = yaml_path_for(output)
    data = {"target": {"kind": "charuco", **target.model_dump(include={"squares_x", "squares_y", "square_size_m",
                                                                         "marker_size_m"}),
                       "dictionary": _dictionary_for_yaml(dictionary, yaml_file)}}
    if target.legacy_pattern:
        data["target"]["legacy_pattern"] = True
    text = config.dump_yaml(data, (
        f"{yaml_file.name} for {output.name} (a target file), written by `markercli gen charuco`.\n"
        "Measure a printed square and marker and correct the sizes if the printer\n"
        "scaled the page. Use with `calibrate --target`."))
    return _write_both([pg], output, text, config.load_target, dpi, f"ChArUco {squares_x}x{squares_y}",
                       outputs if outputs is not None else gen_outputs(inputs=(dictionary,)))


def describe(result: GenResult) -> str:
    """One line for the user about what a gen wrote."""
    pg = result.pages[0]
    n = len(result.pages)
    pages = f"{n} pages" if n > 1 else f"page {pg.width_mm:.1f} x {pg.height_mm:.1f} mm"
    items = [p for page in result.pages for p in page.placements]
    if items and items[0].kind == "marker":
        what = f"{len(items)} marker{'s' if len(items) > 1 else ''} of {items[0].w_mm:g} mm"
    else:
        what = f"{items[0].kind} {items[0].w_mm:g} x {items[0].h_mm:g} mm"
    return f"wrote {result.output} ({what}, {pages}) and {result.yaml}"
