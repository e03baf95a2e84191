"""target.yaml: the calibration pattern, a chessboard or a ChArUco board."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from markercli import dictionaries
from markercli.config.base import PositiveFloat, Strict, dictionary_name, parse_model, read_yaml
from markercli.config.charuco import CharucoLayout
from markercli.errors import ConfigError

#: most inner corners (chessboard) or squares (ChArUco) a side: an A0 sheet at 5 mm squares is 237 x 168;
#: OpenCV's corner finder and the object-point arrays grow with the square of it (100000 x 100000 asked
#: for 112 GiB)
MAX_BOARD_SIDE = 250


class ChessboardTarget(Strict):
    """A chessboard; cols x rows count INNER corners, as OpenCV does."""

    kind: Literal["chessboard"]
    cols: int = Field(ge=2, le=MAX_BOARD_SIDE)
    rows: int = Field(ge=2, le=MAX_BOARD_SIDE)
    square_size_m: PositiveFloat


class CharucoTarget(CharucoLayout):
    """A ChArUco board: squares_x x squares_y squares, markers (ids from 0) of `dictionary` in the
    white squares. legacy_pattern False: OpenCV >= 4.6's layout, and calibrate still tries the
    legacy one when markers show but no corners do."""

    kind: Literal["charuco"]
    dictionary: str = "DICT_5X5_100"

    _check_dictionary = field_validator("dictionary")(lambda cls, v: dictionary_name(v))

    @model_validator(mode="after")
    def _enough_markers(self) -> CharucoTarget:
        if self.dictionary in dictionaries.DICTIONARY_NAMES:
            have = dictionaries.dictionary_size(self.dictionary)
            if self.n_markers > have:
                raise ValueError(f"the board needs {self.n_markers} markers but {self.dictionary} has {have}")
        return self


class TargetFile(Strict):
    target: Annotated[ChessboardTarget | CharucoTarget, Field(discriminator="kind")]


Target = ChessboardTarget | CharucoTarget


def load_target(path: str | Path) -> Target:
    data = read_yaml(path, "target")
    if isinstance(data, dict) and "target" not in data and "kind" in data:
        # the pattern's keys at the top level: the usual slip, say how to fix it
        raise ConfigError(f"{path}: the pattern's keys ({', '.join(map(str, data))}) must sit under 'target:' "
                          "(see examples/target.yaml)")
    return parse_model(TargetFile, data, str(path)).target
