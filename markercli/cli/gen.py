"""`markercli gen marker|chessboard|charuco`: printable targets at exact size, each with its YAML."""

from pathlib import Path
from typing import Annotated, Optional

import typer

from markercli.cli.app import app, err, out, project_of
from markercli.cli.options import ForceOpt, PlainCommand, length_mm
from markercli.errors import InputError

gen_app = typer.Typer(
    help="Make printable markers, chessboards and ChArUco boards at exact size (.pdf, .svg or .png), "
    "each with a markers/target YAML beside it (same name, .yaml). Lengths in millimetres as printed "
    "(--size-mm, --square-mm, --marker-mm; or in metres: --size-m, ...). The defaults fit A4 and US letter.",
    no_args_is_help=True,
)
app.add_typer(gen_app, name="gen")

_GEN_PAGE_HELP = "Paper: a4 or letter. Markers are tiled with cut marks; sizes that do not fit are refused. " \
    "Default: a page just big enough for the output."
_GEN_BOARD_PAGE_HELP = "Paper: a4 or letter. The board is placed on it (turned landscape if it must); a board " \
    "that does not fit is refused. Default: a page just big enough for the output."
_GEN_DPI_HELP = "Resolution of .png output in dots per inch (stored in the file)."
_GEN_LABEL_HELP = "Print a label (what it is, its size) outside the white border."
_GEN_OUTPUT_HELP = "Output file; format from the suffix: .pdf, .svg, .png."

PageOpt = Annotated[Optional[str], typer.Option("--page", metavar="PAPER", help=_GEN_PAGE_HELP)]
BoardPageOpt = Annotated[Optional[str], typer.Option("--page", metavar="PAPER", help=_GEN_BOARD_PAGE_HELP)]
DpiOpt = Annotated[float, typer.Option("--dpi", metavar="N", help=_GEN_DPI_HELP)]
LabelOpt = Annotated[bool, typer.Option("--label/--no-label", help=_GEN_LABEL_HELP)]
SquareMmOpt = Annotated[Optional[float], typer.Option("--square-mm", help="Side of one square, millimetres "
                                                      "(or --square-m).")]
SquareMOpt = Annotated[Optional[float], typer.Option("--square-m", help="Side of one square, metres.")]

#: defaults that fit A4 and US letter at 100 % (tests/integration/test_readme_gen.py prints them on both)
CHESSBOARD_DEFAULT = (9, 6, 20.0)            # inner corners across, down; square mm: board 200 x 140 mm
CHARUCO_DEFAULT = (5, 7, 35.0, 26.0)         # squares across, down; square, marker mm: board 175 x 245 mm


def _fits_note(result) -> None:
    """A page without --page that is larger than A4 and letter: say so before someone prints it scaled."""
    from markercli.gen_markers import fits_common_paper

    pg = result.pages[0]
    if len(result.pages) == 1 and not fits_common_paper(pg.width_mm, pg.height_mm):
        err.print(f"note: the page is {pg.width_mm:.0f} x {pg.height_mm:.0f} mm, larger than A4 and US letter: "
                  "print it on bigger paper at 100 %, or make it smaller (--page a4 says how small)", markup=False)


@gen_app.command("marker", cls=PlainCommand)
def gen_marker_cmd(
    ctx: typer.Context,
    size_mm: Annotated[Optional[float], typer.Option("--size-mm", help="Side of the black square, millimetres "
                                                     "as printed (OpenCV's marker length; AprilTag's tag_size, for "
                                                     "Standard/Circle/Custom tags the inner edge of the black ring). "
                                                     "Or --size-m.")] = None,
    size_m: Annotated[Optional[float], typer.Option("--size-m", help="Side of the black square, metres.")] = None,
    dictionary: Annotated[str, typer.Option("--dictionary", "-d", metavar="NAME", help="OpenCV dictionary (DICT_4X4_50 ... DICT_ARUCO_MIP_36h12), an AprilTag family (tag36h11, tagStandard41h12, tagCircle21h7, ...: drawn like the official images) or a dictionary .yml file.")] = "DICT_6X6_250",
    marker_id: Annotated[Optional[int], typer.Option("--id", help="Id of the one marker to make.")] = None,
    ids: Annotated[Optional[str], typer.Option("--ids", metavar="LIST", help="Several ids: a list and ranges, e.g. 0-11,15 (tiled on --page; default a4).")] = None,
    output: Annotated[Path, typer.Option("--output", "-o", help=_GEN_OUTPUT_HELP, dir_okay=False)] = Path("marker.pdf"),
    page: PageOpt = None,
    dpi: DpiOpt = 300.0,
    label: LabelOpt = True,
    force: ForceOpt = False,
) -> None:
    """Make an ArUco/AprilTag marker, or a sheet of them, with a white quiet zone of one module."""
    from markercli import gen_markers

    if marker_id is not None and ids is not None:
        raise InputError("give --id or --ids, not both")
    if marker_id is None and ids is None:
        raise InputError("which marker? give --id N, or --ids 0-11 for a sheet")
    side_mm = length_mm(ctx, size_mm, size_m, "size_mm", "size_m", "the marker size")
    if side_mm is None:
        raise InputError("how big? give --size-mm MM (the side of the black square on paper; 140 fits A4 and "
                         "letter), or --size-m M")
    id_list = [marker_id] if marker_id is not None else gen_markers.parse_ids(ids)
    default_page = len(id_list) > 1 and page is None
    result = gen_markers.gen_marker(dictionary, id_list, side_mm, output, page="a4" if default_page else page,
                                    dpi=dpi, label=label,
                                    outputs=gen_markers.gen_outputs(force, (dictionary, project_of(ctx).source)))
    out.print(gen_markers.describe(result), markup=False)
    if default_page:
        err.print("note: several ids, so they are tiled on A4 pages (--page letter for US letter)")
    elif page is None:
        _fits_note(result)


@gen_app.command("chessboard", cls=PlainCommand)
def gen_chessboard_cmd(
    ctx: typer.Context,
    cols: Annotated[int, typer.Option("--cols", help="Inner corners per row (squares across minus 1), as OpenCV counts.")] = CHESSBOARD_DEFAULT[0],
    rows: Annotated[int, typer.Option("--rows", help="Inner corners per column (squares down minus 1).")] = CHESSBOARD_DEFAULT[1],
    square_mm: SquareMmOpt = None,
    square_m: SquareMOpt = None,
    output: Annotated[Path, typer.Option("--output", "-o", help=_GEN_OUTPUT_HELP, dir_okay=False)] = Path("board.pdf"),
    page: BoardPageOpt = None,
    dpi: DpiOpt = 300.0,
    label: LabelOpt = True,
    force: ForceOpt = False,
) -> None:
    """Make a chessboard calibration target (cols x rows INNER corners) with a one-square white border.

    Default: 9 x 6 inner corners of 20 mm squares (a 200 x 140 mm board: fits A4 and US letter).
    """
    from markercli import gen_markers

    side_mm = length_mm(ctx, square_mm, square_m, "square_mm", "square_m", "the square size")
    result = gen_markers.gen_chessboard(cols, rows, CHESSBOARD_DEFAULT[2] if side_mm is None else side_mm, output,
                                        page=page, dpi=dpi, label=label,
                                        outputs=gen_markers.gen_outputs(force, (project_of(ctx).source,)))
    out.print(gen_markers.describe(result), markup=False)
    if page is None:
        _fits_note(result)


@gen_app.command("charuco", cls=PlainCommand)
def gen_charuco_cmd(
    ctx: typer.Context,
    squares_x: Annotated[int, typer.Option("--squares-x", help="Squares across (not corners).")] = CHARUCO_DEFAULT[0],
    squares_y: Annotated[int, typer.Option("--squares-y", help="Squares down (not corners).")] = CHARUCO_DEFAULT[1],
    square_mm: SquareMmOpt = None,
    square_m: SquareMOpt = None,
    marker_mm: Annotated[Optional[float], typer.Option("--marker-mm", help="Side of the markers' black square, "
                                                       "millimetres, less than the square (or --marker-m).")] = None,
    marker_m: Annotated[Optional[float], typer.Option("--marker-m", help="Side of the markers' black square, "
                                                      "metres.")] = None,
    dictionary: Annotated[str, typer.Option("--dictionary", "-d", metavar="NAME", help="OpenCV dictionary of the markers.")] = "DICT_5X5_100",
    output: Annotated[Path, typer.Option("--output", "-o", help=_GEN_OUTPUT_HELP, dir_okay=False)] = Path("charuco.pdf"),
    page: BoardPageOpt = None,
    dpi: DpiOpt = 300.0,
    label: LabelOpt = True,
    legacy: Annotated[bool, typer.Option("--legacy/--no-legacy", help="Draw the pre-OpenCV-4.6 layout (as OpenCV "
                                         "< 4.6 and calib.io print it; differs only for an even --squares-y); "
                                         "the YAML says legacy_pattern: true.")] = False,
    force: ForceOpt = False,
) -> None:
    """Make a ChArUco board laid out exactly as cv2.aruco.CharucoBoard (markers from id 0).

    Default: 5 x 7 squares of 35 mm with 26 mm markers (a 175 x 245 mm board: fits A4 and US letter).
    """
    from markercli import gen_markers

    sq = length_mm(ctx, square_mm, square_m, "square_mm", "square_m", "the square size")
    mk = length_mm(ctx, marker_mm, marker_m, "marker_mm", "marker_m", "the marker size")
    if sq is None and mk is None:
        sq, mk = CHARUCO_DEFAULT[2], CHARUCO_DEFAULT[3]
    elif sq is None or mk is None:  # one without the other: keep the default's marker/square ratio
        ratio = CHARUCO_DEFAULT[3] / CHARUCO_DEFAULT[2]
        sq, mk = (sq, round(sq * ratio, 3)) if mk is None else (round(mk / ratio, 3), mk)
        err.print(f"note: square {sq:g} mm, marker {mk:g} mm (give both --square-mm and --marker-mm to choose)",
                  markup=False)
    result = gen_markers.gen_charuco(squares_x, squares_y, sq, mk, dictionary, output,
                                     page=page, dpi=dpi, label=label, legacy=legacy,
                                     outputs=gen_markers.gen_outputs(force, (dictionary, project_of(ctx).source)))
    out.print(gen_markers.describe(result), markup=False)
    if page is None:
        _fits_note(result)
