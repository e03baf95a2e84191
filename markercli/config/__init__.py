"""YAML configuration files: one validated schema per file kind, one module per kind, and discovery.

File kinds (each has a commented example in ``examples/``):

- camera   (``camera.yaml``,  :mod:`.camera`):  intrinsics in the ROS camera_info layout;
  OpenCV FileStorage YAML/XML calibrations are read too. See :func:`load_camera`.
- markers  (``markers.yaml``, :mod:`.markers`): dictionary, sizes, wanted ids, detector, boards.
- target   (``target.yaml``,  :mod:`.target`):  a calibration pattern (chessboard or ChArUco).
- vehicle  (``vehicle.yaml``, :mod:`.vehicle`): the camera mount on the vehicle.
- mission  (``mission.yaml``, :mod:`.mission`): the fly mission's parameters.
- project  (``markercli.yaml``, :mod:`.project`): names the files above and per-command defaults.
- world    (``world.yaml``): the simulator's world; its schema is the simulator's own
  (``sim.config``): the core never imports it.

:mod:`.base` holds the shared plumbing (the strict pydantic base, reading YAML, one line per
problem); :mod:`.charuco` the one ChArUco board description and builder, used by gen, calibrate
and detect. Every loader raises :class:`~markercli.errors.ConfigError` with one line per
problem, naming the file, the field and what was expected. Unknown keys are errors (they are
usually typos). Lengths are metres (``*_m``), angles degrees (``*_deg``) in files; loaders hand
out radians only where a field says so.
"""

from markercli.config.base import (PositiveFloat, Strict, dictionary_name, dump_yaml, load_model, parse_model,
                                   read_yaml, validation_problems)
from markercli.config.camera import (CalibrationInfo, Camera, CameraFile, RejectedView, RosMatrix, camera_file_of,
                                     camera_from_file, load_camera, save_camera)
from markercli.config.charuco import CharucoLayout, charuco_board
from markercli.config.markers import (AprilTagDetectorParams, CharucoBoardSpec, DetectorConfig, GridBoardSpec,
                                      MarkersConfig, OpenCVDetectorParams, load_markers)
from markercli.config.mission import MissionConfig, SafeAction, SearchArea, StateTimeouts, load_mission
from markercli.config.project import FILE_KINDS, Project, ProjectConfig, load_project
from markercli.config.target import CharucoTarget, ChessboardTarget, Target, TargetFile, load_target
from markercli.config.vehicle import MountAngles, VehicleConfig, load_vehicle

__all__ = [
    "PositiveFloat", "Strict", "dictionary_name", "dump_yaml", "load_model", "parse_model", "read_yaml",
    "validation_problems",
    "CalibrationInfo", "Camera", "CameraFile", "RejectedView", "RosMatrix", "camera_file_of", "camera_from_file",
    "load_camera", "save_camera",
    "CharucoLayout", "charuco_board",
    "AprilTagDetectorParams", "CharucoBoardSpec", "DetectorConfig", "GridBoardSpec", "MarkersConfig",
    "OpenCVDetectorParams", "load_markers",
    "MissionConfig", "SafeAction", "SearchArea", "StateTimeouts", "load_mission",
    "FILE_KINDS", "Project", "ProjectConfig", "load_project",
    "CharucoTarget", "ChessboardTarget", "Target", "TargetFile", "load_target",
    "MountAngles", "VehicleConfig", "load_vehicle",
]
