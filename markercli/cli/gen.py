"""`markercli gen marker|chessboard|charuco`: printable targets at exact size, each with its YAML."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from markercli.cli.app import app, err, out, project_of
from markercli.cli.options import ForceOpt
from markercli.errors import InputError

gen_app = typer.Typer(
    help="Printable markers, chessboards and ChArUco boards at exact size (.pdf, .svg or .png), "
    "each with a markers/target YAML beside it (same name, .yaml).",
    no_args_is_help=True,
)
app.add_typer(gen_app, name="gen")

_GEN_PAGE_HELP = "Paper: a4 or letter. Markers are tiled with cut marks; sizes that do not fit are refused. " \
    "Default: a page just big enough for the output."
_GEN_BOARD_PAGE_HELP = "Paper: a4 or letter. The board is placed on it (turned landscape if it must); a board " \
    "that does not fit is refused. Default: a page just big enough for the output."
_GEN_DPI_HELP = "Resolution of .png output in dots per inch (stored in the file)."
_GEN_LABEL_HELP = "Print a label (what it is, its size) outside the white border."


@gen_app.command("marker")
def gen_marker_cmd(
    ctx: typer.Context,
    size_mm: Annotated[float, typer.Option("--size-mm", help="Side of the black square in mm (OpenCV's marker length).")],
    dictionary: Annotated[str, typer.Option("--dictionary", "-d", help="OpenCV dictionary (DICT_4X4_50 ... DICT_APRILTAG_36h11) or a dictionary .yml file.")] = "DICT_6X6_250",
    marker_id: Annotated[Optional[int], typer.Option("--id", help="Id of the one marker to make.")] = None,
    ids: Annotated[Optional[str], typer.Option("--ids", help="Several ids: a list and ranges, e.g. 0-11,15 (needs --page; default a4).")] = None,
    output: Annotated[Path, typer.Option("--output", "-o", help="Output file; format from the suffix: .pdf, .svg, .png.", dir_okay=False)] = Path("marker.pdf"),
    page: Annotated[Optional[str], typer.Option("--page", help=_GEN_PAGE_HELP)] = None,
    dpi: Annotated[float, typer.Option("--dpi", help=_GEN_DPI_HELP)] = 300.0,
    label: Annotated[bool, typer.Option("--label/--no-label", help=_GEN_LABEL_HELP)] = True,
    force: ForceOpt = False,
) -> None:
    """An ArUco/AprilTag marker, or a sheet of them, with a white quiet zone of one module."""
    from markercli import gen_markers

    if marker_id is not None and ids is not None:
        raise InputError("give --id or --ids, not both")
    if marker_id is None and ids is None:
        raise InputError("which marker? give --id N, or --ids 0-11 for a sheet")
    id_list = [marker_id] if marker_id is not None else gen_markers.parse_ids(ids)
    default_page = len(id_list) > 1 and page is None
    result = gen_markers.gen_marker(dictionary, id_list, size_mm, output, page="a4" if default_page else page,
                                    dpi=dpi, label=label,
                                    outputs=gen_markers.gen_outputs(force, (dictionary, project_of(ctx).source)))
    out.print(gen_markers.describe(result), markup=False)
    if default_page:
        err.print("note: several ids, so they are tiled on A4 pages (--page letter for US letter)")


@gen_app.command("chessboard")
def gen_chessboard_cmd(
    ctx: typer.Context,
    cols: Annotated[int, typer.Option("--cols", help="Inner corners per row (squares across minus 1), as OpenCV counts.")] = 9,
    rows: Annotated[int, typer.Option("--rows", help="Inner corners per column (squares down minus 1).")] = 6,
    square_mm: Annotated[float, typer.Option("--square-mm", help="Side of one square in mm.")] = 25.0,
    output: Annotated[Path, typer.Option("--output", "-o", help="Output file; format from the suffix: .pdf, .svg, .png.", dir_okay=False)] = Path("board.pdf"),
    page: Annotated[Optional[str], typer.Option("--page", help=_GEN_BOARD_PAGE_HELP)] = None,
    dpi: Annotated[float, typer.Option("--dpi", help=_GEN_DPI_HELP)] = 300.0,
    label: Annotated[bool, typer.Option("--label/--no-label", help=_GEN_LABEL_HELP)] = True,
    force: ForceOpt = False,
) -> None:
    """A chessboard calibration target (cols x rows INNER corners) with a one-square white border."""
    from markercli import gen_markers

    result = gen_markers.gen_chessboard(cols, rows, square_mm, output, page=page, dpi=dpi, label=label,
                                        outputs=gen_markers.gen_outputs(force, (project_of(ctx).source,)))
    out.print(gen_markers.describe(result), markup=False)


@gen_app.command("charuco")
def gen_charuco_cmd(
    ctx: typer.Context,
    squares_x: Annotated[int, typer.Option("--squares-x", help="Squares across (not corners).")] = 7,
    squares_y: Annotated[int, typer.Option("--squares-y", help="Squares down (not corners).")] = 5,
    square_mm: Annotated[float, typer.Option("--square-mm", help="Side of one square in mm.")] = 40.0,
    marker_mm: Annotated[float, typer.Option("--marker-mm", help="Side of the markers' black square in mm (less than --square-mm).")] = 30.0,
    dictionary: Annotated[str, typer.Option("--dictionary", "-d", help="OpenCV dictionary of the markers.")] = "DICT_5X5_100",
    output: Annotated[Path, typer.Option("--output", "-o", help="Output file; format from the suffix: .pdf, .svg, .png.", dir_okay=False)] = Path("charuco.pdf"),
    page: Annotated[Optional[str], typer.Option("--page", help=_GEN_BOARD_PAGE_HELP)] = None,
    dpi: Annotated[float, typer.Option("--dpi", help=_GEN_DPI_HELP)] = 300.0,
    label: Annotated[bool, typer.Option("--label/--no-label", help=_GEN_LABEL_HELP)] = True,
    legacy: Annotated[bool, typer.Option("--legacy/--no-legacy", help="The pre-OpenCV-4.6 layout (as OpenCV < 4.6 "
                                         "and calib.io print it; differs only for an even --squares-y); the YAML "
                                         "says legacy_pattern: true.")] = False,
    force: ForceOpt = False,
) -> None:
    """A ChArUco board laid out exactly as cv2.aruco.CharucoBoard (markers from id 0)."""
    from markercli import gen_markers

    result = gen_markers.gen_charuco(squares_x, squares_y, square_mm, marker_mm, dictionary, output,
                                     page=page, dpi=dpi, label=label, legacy=legacy,
                                     outputs=gen_markers.gen_outputs(force, (dictionary, project_of(ctx).source)))
    out.print(gen_markers.describe(result), markup=False)


