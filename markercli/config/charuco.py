"""The one description of a ChArUco board and the one function that builds OpenCV's board from it.

A ChArUco board is a calibration target (target.yaml, :class:`~markercli.config.target.CharucoTarget`),
a pooled marker (markers.yaml ``boards:``, :class:`~markercli.config.markers.CharucoBoardSpec`) and a
print (``markercli gen charuco``): all three are a :class:`CharucoLayout`, and calibrate, detect and
gen all get their ``cv2.aruco.CharucoBoard`` from :func:`charuco_board`.
"""

from __future__ import annotations

import cv2
import numpy as np
from pydantic import Field, model_validator

from markercli import dictionaries
from markercli.config.base import PositiveFloat, Strict


class CharucoLayout(Strict):
    """A ChArUco board's geometry: squares_x x squares_y squares (OpenCV's (x, y) size),
    markers in the white squares, lengths in metres."""

    squares_x: int = Field(ge=2, le=250)  # as config.target.MAX_BOARD_SIDE
    squares_y: int = Field(ge=2, le=250)
    square_size_m: PositiveFloat
    marker_size_m: PositiveFloat
    #: True: the pre-OpenCV-4.6 layout of boards with an even number of rows (OpenCV < 4.6,
    #: calib.io prints; ``CharucoBoard.setLegacyPattern(True)``). No effect for an odd number.
    legacy_pattern: bool = False

    @model_validator(mode="after")
    def _fits(self) -> CharucoLayout:
        if self.marker_size_m >= self.square_size_m:
            raise ValueError("marker_size_m must be smaller than square_size_m")
        return self

    @property
    def n_markers(self) -> int:
        """Markers on the board (one per white square)."""
        return (self.squares_x * self.squares_y) // 2


def charuco_board(layout: CharucoLayout, dictionary: str | cv2.aruco.Dictionary, *, first_id: int = 0,
                  length_scale: float = 1.0) -> cv2.aruco.CharucoBoard:
    """The cv2.aruco.CharucoBoard of `layout` (OpenCV >= 4.6 layout unless layout.legacy_pattern).

    dictionary: a dictionary name (or file) or an OpenCV dictionary. Marker ids run from
    `first_id`. Lengths are layout's metres times `length_scale` (1000: millimetres)."""
    d = dictionaries.get_dictionary(dictionary) if isinstance(dictionary, str) else dictionary
    ids = np.arange(first_id, first_id + layout.n_markers, dtype=np.int32)
    board = cv2.aruco.CharucoBoard((layout.squares_x, layout.squares_y), layout.square_size_m * length_scale,
                                   layout.marker_size_m * length_scale, d, ids)
    board.setLegacyPattern(bool(layout.legacy_pattern))
    return board
