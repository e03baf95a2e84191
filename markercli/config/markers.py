"""markers.yaml: the dictionary, marker sizes, wanted ids, the detector's settings and boards."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from markercli import dictionaries
from markercli.config.base import MarkerSizeM, Strict, dictionary_name, load_model
from markercli.config.charuco import CharucoLayout

class GridBoardSpec(Strict):
    """An ArUco grid board (cv2.aruco.GridBoard): markers_x x markers_y markers."""

    kind: Literal["grid"]
    name: str = "grid"
    markers_x: int = Field(gt=0)
    markers_y: int = Field(gt=0)
    marker_size_m: MarkerSizeM
    separation_m: float = Field(ge=0)
    first_id: int = Field(0, ge=0)


class CharucoBoardSpec(CharucoLayout):
    """A ChArUco board (cv2.aruco.CharucoBoard) used as one pooled marker, in the markers'
    dictionary, marker ids from first_id."""

    kind: Literal["charuco"]
    name: str = "charuco"
    first_id: int = Field(0, ge=0)


class OpenCVDetectorParams(Strict):
    """OpenCV ArUco detector parameters (cv2.aruco.DetectorParameters); unset = the preset's."""

    adaptive_thresh_win_size_min: int | None = Field(None, ge=3)
    adaptive_thresh_win_size_max: int | None = Field(None, ge=3)
    adaptive_thresh_win_size_step: int | None = Field(None, ge=1)
    min_marker_perimeter_rate: float | None = Field(None, gt=0, le=4)
    error_correction_rate: float | None = Field(None, ge=0, le=1)
    corner_refinement: Literal["subpix", "contour", "apriltag", "none"] | None = None


class AprilTagDetectorParams(Strict):
    """AprilTag 3 library parameters (apriltag_detector_t); unset = the preset's."""

    quad_decimate: float | None = Field(None, ge=1)
    quad_sigma: float | None = Field(None, ge=0)
    refine_edges: bool | None = None
    decode_sharpening: float | None = Field(None, ge=0)
    nthreads: int | None = Field(None, ge=1, le=64)
    max_hamming: int | None = Field(None, ge=0, le=2)
    #: grey levels a quad's inside and outside must differ by (qtp.min_white_black_diff; library default 5)
    min_white_black_diff: int | None = Field(None, ge=0, le=255)


class DetectorConfig(Strict):
    """markers.yaml ``detector:``: backend (auto: AprilTag library for AprilTag
    families, OpenCV for the rest), preset, and per-backend parameters."""

    backend: Literal["auto", "opencv", "apriltag"] = "auto"
    preset: Literal["default", "small", "fast"] = "default"
    opencv: OpenCVDetectorParams = OpenCVDetectorParams()
    apriltag: AprilTagDetectorParams = AprilTagDetectorParams()
    #: the smallest marker side, in pixels (its narrowest extent in the image), a full-frame
    #: search must find. From 20 px, candidates are searched at half scale and every one again
    #: at full resolution (markercli/pyramid.py): a 1080p frame with no marker costs about a
    #: quarter. Unset: full resolution (detect); fly derives it from the marker size, the search
    #: altitude and the camera. ArUco and tag16h5/25h9/36h10/36h11 (other families: no effect).
    min_marker_side_px: float | None = Field(None, ge=1)


class MarkersConfig(Strict):
    """Which markers to look for and how big they are.

    `dictionary`: an OpenCV dictionary name (DICT_6X6_250, ...), an AprilTag
    family (tag36h11, tagStandard41h12, ...; DICT_APRILTAG_36h11 = tag36h11)
    or the path of an OpenCV dictionary file. `size_m`: side of every marker
    not listed in `sizes_m` (per-id sizes): the black square for ArUco and
    classic AprilTag tags, AprilTag's tag_size (the detected square) for
    Standard/Circle/Custom tags; None = unknown (ids and corners, no metric
    pose). `target_ids`: the id(s) a mission flies to; empty means any id.
    `on_ground`: markers lie flat (on the ground or level tops); with the
    vehicle's attitude known the pose facing up is taken. `detector`: backend,
    preset and parameters.
    """

    dictionary: str = "DICT_6X6_250"
    size_m: MarkerSizeM | None = None
    sizes_m: dict[int, MarkerSizeM] = {}
    target_ids: list[int] = []
    on_ground: bool = True
    detector: DetectorConfig = DetectorConfig()
    boards: list[Annotated[GridBoardSpec | CharucoBoardSpec, Field(discriminator="kind")]] = []

    @field_validator("dictionary")
    @classmethod
    def _check_dictionary(cls, v: str, info: ValidationInfo) -> str:
        """The canonical name; a custom dictionary file is relative to the markers file
        (``context["folder"]``, given by :func:`load_markers`)."""
        name = dictionary_name(v)
        folder = (info.context or {}).get("folder")
        if folder is not None and name not in dictionaries.DICTIONARY_NAMES and not Path(name).is_absolute():
            name = str(Path(folder) / name)
        return name

    @model_validator(mode="after")
    def _ids(self) -> MarkersConfig:
        if self.dictionary in dictionaries.DICTIONARY_NAMES:
            n = dictionaries.dictionary_size(self.dictionary)
            bad = sorted({i for i in [*self.sizes_m, *self.target_ids] if not 0 <= i < n})
            if bad:
                raise ValueError(f"ids {bad} are not in {self.dictionary} (valid ids 0 to {n - 1})")
        return self

    def size_of(self, marker_id: int) -> float | None:
        """Side length in metres of marker `marker_id`; None when no size is known."""
        return self.sizes_m.get(marker_id, self.size_m)

    @property
    def has_size(self) -> bool:
        """True when every marker has a size (size_m set)."""
        return self.size_m is not None

    def is_wanted(self, marker_id: int) -> bool:
        return not self.target_ids or marker_id in self.target_ids


def load_markers(path: str | Path) -> MarkersConfig:
    """Load a markers file. An empty or comments-only file is a MarkersConfig
    with no size (ids and corners only), not an error. A custom dictionary file
    is relative to the markers file."""
    return load_model(MarkersConfig, path, "markers")
