"""Boards (markers.yaml ``boards``): the markers of a grid board or a ChArUco
board pooled into one pose (one :class:`~markercli.detection.Detection` with
``board`` set). The board frame is re-centred like a marker's: origin at the
board centre, x to the right, y toward the printed top, z out of the print;
lengths in metres, image points in pixels."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from markercli.config import CharucoBoardSpec, GridBoardSpec, charuco_board
from markercli.detection import Detection
from markercli.errors import ConfigError
from markercli.pose import FrameContext, PoseSolver


@dataclass
class Board:
    spec: GridBoardSpec | CharucoBoardSpec
    board: Any  # cv2.aruco.GridBoard | cv2.aruco.CharucoBoard
    ids: frozenset[int]
    centre: NDArray[np.float64]  # (2,) board centre in OpenCV's board frame (x right, y down)
    outline: NDArray[np.float64]  # (4, 3) board outline in our (re-centred) board frame
    charuco: Any = None  # cv2.aruco.CharucoDetector


def _opencv_board(spec: GridBoardSpec | CharucoBoardSpec, dictionary: cv2.aruco.Dictionary):
    """(OpenCV board, its marker ids, width_m, height_m, CharucoDetector or None)."""
    if isinstance(spec, GridBoardSpec):
        n = spec.markers_x * spec.markers_y
        ids = np.arange(spec.first_id, spec.first_id + n, dtype=np.int32)
        board = cv2.aruco.GridBoard((spec.markers_x, spec.markers_y), spec.marker_size_m, spec.separation_m,
                                    dictionary, ids)
        w = spec.markers_x * spec.marker_size_m + (spec.markers_x - 1) * spec.separation_m
        h = spec.markers_y * spec.marker_size_m + (spec.markers_y - 1) * spec.separation_m
        return board, ids, w, h, None
    board = charuco_board(spec, dictionary, first_id=spec.first_id)
    ids = np.asarray(board.getIds()).ravel()
    w, h = spec.squares_x * spec.square_size_m, spec.squares_y * spec.square_size_m
    return board, ids, w, h, cv2.aruco.CharucoDetector(board)


def board_of(spec: GridBoardSpec | CharucoBoardSpec, dictionary: cv2.aruco.Dictionary, n_dict: int) -> Board:
    """The :class:`Board` of a markers.yaml board; ConfigError if its ids exceed the dictionary's `n_dict`."""
    board, ids, w, h, charuco = _opencv_board(spec, dictionary)
    if ids[-1] >= n_dict:
        raise ConfigError(f"board '{spec.name}' needs marker ids {ids[0]} to {ids[-1]} but the dictionary "
                          f"has ids 0 to {n_dict - 1}")
    outline = np.array([[-w / 2, h / 2, 0.0], [w / 2, h / 2, 0.0], [w / 2, -h / 2, 0.0], [-w / 2, -h / 2, 0.0]])
    return Board(spec, board, frozenset(int(i) for i in ids), np.array([w / 2, h / 2]), outline, charuco)


def _grid_points(board: Board, corners, ids):
    """Object/image points of a ChArUco board's markers (when too few chessboard corners were seen)."""
    obj_all = board.board.getObjPoints()
    board_ids = list(board.board.getIds().ravel())
    obj, img = [], []
    for c, i in zip(corners, ids.ravel()):
        obj.append(np.asarray(obj_all[board_ids.index(int(i))]).reshape(4, 3))
        img.append(c.reshape(4, 2))
    return np.concatenate(obj), np.concatenate(img)


def _board_points(board: Board, image, corners, ids):
    """(object points (N, 3) in our board frame, image points (N, 2) px), or None with fewer than 4."""
    if board.charuco is not None:
        ch_corners, ch_ids, _, _ = board.charuco.detectBoard(image, markerCorners=corners, markerIds=ids)
        if ch_ids is not None and len(ch_ids) >= 4:
            obj, img = board.board.matchImagePoints(ch_corners, ch_ids)
        else:
            obj, img = _grid_points(board, corners, ids)
    else:
        obj, img = board.board.matchImagePoints(corners, ids)
    if obj is None or len(obj) < 4:
        return None
    obj = obj.reshape(-1, 3).astype(np.float64)
    # OpenCV's board frame: origin top-left, y down, z into the print -> ours
    obj = np.column_stack([obj[:, 0] - board.centre[0], board.centre[1] - obj[:, 1], -obj[:, 2]])
    return obj, img.reshape(-1, 2).astype(np.float64)


def board_pose(board: Board, solver: PoseSolver, image, corners, ids, ctx: FrameContext,
               dictionary_name: str) -> Detection | None:
    """The pooled Detection of `board` from its markers' `corners` (tuple of (1, 4, 2) float32,
    OpenCV's order) and `ids` ((N, 1) int32) in `image`, or None when the pose cannot be solved."""
    points = _board_points(board, image, corners, ids)
    if points is None:
        return None
    obj, img = points
    K, dist = solver.K, solver.dist
    n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not n:
        return None
    i, _, ambiguity = solver.choose(rvecs, errs, ctx)
    # many points: polish the chosen solution with Levenberg-Marquardt
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvecs[i].copy(), tvecs[i].copy())
    rvec, tvec = rvec.ravel(), tvec.ravel()
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    outline, _ = cv2.projectPoints(board.outline, rvec, tvec, K, dist)
    det = Detection(board.spec.first_id, dictionary_name, outline.reshape(4, 2), size_m=None,
                    board=board.spec.name, marker_ids=sorted(int(x) for x in ids.ravel()))
    solver.fill_pose(det, rvec, tvec, cv2.Rodrigues(rvec)[0], err, ambiguity, ctx)
    return det


def pooled_detections(boards: list[Board], pooled: dict[int, list[int]], found, image, solver: PoseSolver,
                      ctx: FrameContext, dictionary_name: str, official_order: bool) -> list[Detection]:
    """One Detection per board with markers in `found` (a backends.Found); `pooled` maps
    id(board) -> indices into `found`. official_order: the backend gives AprilTag's official
    corner order, turned into OpenCV's (boards are OpenCV's layouts)."""
    order = [2, 3, 0, 1] if official_order else [0, 1, 2, 3]
    dets = []
    for board in boards:
        ks = pooled.get(id(board))
        if ks:
            corners = [found.corners[k][order].reshape(1, 4, 2).astype(np.float32) for k in ks]
            ids = np.array([found.ids[k] for k in ks], dtype=np.int32).reshape(-1, 1)
            det = board_pose(board, solver, image, corners, ids, ctx, dictionary_name)
            if det is not None:
                dets.append(det)
    return dets
