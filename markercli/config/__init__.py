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

The names below are importable from this package (``from markercli.config import load_camera``), but
each schema module is imported only when one of its names is first asked for: ``markercli detect``
does not build the mission or target schemas, and ``--help`` builds none.
"""

from __future__ import annotations

import importlib

#: where each public name lives: a schema module is imported (and its pydantic models built) only when
#: one of its names is first used, so that a command pays for the file kinds it reads (issue 13)
_HOMES: dict[str, tuple[str, ...]] = {
    "base": ("MarkerSizeM", "PositiveFloat", "Strict", "dictionary_name", "dump_yaml", "load_model", "parse_model", "read_yaml",
             "validation_problems"),
    "camera": ("CalibrationInfo", "Camera", "CameraFile", "CameraSource", "RejectedView", "RosMatrix", "camera_file_of",
               "camera_from_file", "load_camera", "save_camera"),
    "charuco": ("CharucoLayout", "charuco_board"),
    "markers": ("AprilTagDetectorParams", "CharucoBoardSpec", "DetectorConfig", "GridBoardSpec", "MarkersConfig",
                "OpenCVDetectorParams", "load_markers"),
    "mission": ("MissionConfig", "SafeAction", "SearchArea", "StateTimeouts", "load_mission"),
    "project": ("FILE_KINDS", "Project", "ProjectConfig", "load_project"),
    "target": ("CharucoTarget", "ChessboardTarget", "Target", "TargetFile", "load_target"),
    "vehicle": ("MountAngles", "VehicleConfig", "load_vehicle"),
}
_MODULE_OF = {name: module for module, names in _HOMES.items() for name in names}

__all__ = [name for names in _HOMES.values() for name in names]


def __getattr__(name: str):
    """``markercli.config.X``: imported from its schema module on first use (PEP 562), then kept here."""
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
