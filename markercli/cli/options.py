"""Options and file lookup shared by `detect` and `geolocate`: camera, markers, vehicle."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from markercli.cli.app import err, project_of
from markercli.errors import InputError


def detect_setup(ctx: typer.Context, camera: Optional[Path], markers: Optional[Path], vehicle: Optional[Path],
                  dictionary: Optional[str], size_m: Optional[float], require_camera: bool):
    """Load camera / markers / vehicle through project discovery for detect and geolocate."""
    from markercli import dictionaries
    from markercli.config import MarkersConfig, load_camera, load_markers, load_vehicle

    project = project_of(ctx)

    def existing(kind: str, flag: Optional[Path]) -> Optional[Path]:
        # a missing file says where its name came from (the flag or markercli.yaml)
        return project.require(kind, flag) if project.path_for(kind, flag) is not None else None

    cam_path = project.require("camera", camera) if require_camera else existing("camera", camera)
    cam = load_camera(cam_path) if cam_path is not None else None
    mk_path = existing("markers", markers)
    if mk_path is not None:
        mk = load_markers(mk_path)
    else:
        mk = MarkersConfig()
        if dictionary is None or size_m is None:
            err.print(f"note: no markers.yaml: using {dictionary or mk.dictionary}"
                      f"{'' if cam is None else f', marker size {size_m or mk.size_m} m'} (give --markers FILE)")
    if dictionary is not None:
        dictionaries.get_dictionary(dictionary)  # unknown name or file -> one clear line
        mk = mk.model_copy(update={"dictionary": dictionaries.canonical_name(dictionary)})
    if size_m is not None:
        if not size_m > 0:
            raise InputError(f"--size-m must be positive, got {size_m}")
        mk = mk.model_copy(update={"size_m": size_m, "sizes_m": {}})
    veh_path = existing("vehicle", vehicle)
    veh = load_vehicle(veh_path) if veh_path is not None else None
    return cam, mk, veh


#: --force of every command that writes files (markercli never overwrites a file it did not make)
ForceOpt = Annotated[bool, typer.Option("--force", help="Replace output files that exist and were not made by "
                                        "this command (never an input).")]

#: camera_name of the simulator's camera files (examples/sim_camera.yaml, `markercli sim --record`)
SIM_CAMERA_NAMES = ("sim_down", "markercli_sim")


def note_sim_camera(ctx: typer.Context, flag: Optional[Path], cam) -> None:
    """A camera file found on its own (not --camera) that is the simulator's: say so once, since real
    photos need a calibration of the real camera (an older `markercli init` wrote it as camera.yaml)."""
    if flag is None and cam is not None and cam.name in SIM_CAMERA_NAMES and cam.calibration is None:
        err.print(f"note: {project_of(ctx).path_for('camera')} is the simulator's camera (camera_name {cam.name}), "
                  "not a calibration of a real one: for real photos run `markercli calibrate`", markup=False)


def config_inputs(ctx: typer.Context, *flags: Optional[Path]) -> list[Path]:
    """The camera / markers / vehicle files a detect or geolocate run reads (outputs must not land on them)."""
    project = project_of(ctx)
    paths = [project.path_for(kind, flag) for kind, flag in zip(("camera", "markers", "vehicle"), flags)]
    return [p for p in (*paths, project.source) if p is not None]  # markercli.yaml is read too


def run_outputs(command: str, force: bool, *input_lists):
    """The output rule (markercli.outputs.Outputs) of one run, with its inputs."""
    from markercli.outputs import Outputs

    guard = Outputs(command, force=force, batch=command == "detect")  # detect: one file per video frame
    for paths in input_lists:
        guard.add_inputs(paths)
    return guard


CameraOpt = Annotated[Optional[Path], typer.Option("--camera", help="Camera calibration (camera.yaml). Without it: ids and corners only.", dir_okay=False)]
MarkersOpt = Annotated[Optional[Path], typer.Option("--markers", help="markers.yaml: dictionary, sizes, boards.", dir_okay=False)]
VehicleOpt = Annotated[Optional[Path], typer.Option("--vehicle", help="vehicle.yaml: camera mount (default: down-looking, image top to the nose).", dir_okay=False)]
DictOpt = Annotated[Optional[str], typer.Option("--dictionary", help="Override the markers.yaml dictionary (name or .yml file).")]
SizeOpt = Annotated[Optional[float], typer.Option("--size-m", help="Override every marker's side length, metres.")]


def world_of(project, flag: Optional[Path]):
    """The simulator's world: --world, else the project's or ./world.yaml, else the shipped thesis scenario.

    Returns (markercli.config.WorldConfig, a short description of where it came from)."""
    from markercli.config import WorldConfig, load_world, parse_model
    from markercli.project_init import example_text

    path = project.path_for("world", flag)
    if path is not None:
        return load_world(project.require("world", flag)), str(path)
    import yaml

    text = example_text("world.yaml")
    return parse_model(WorldConfig, yaml.safe_load(text), "shipped examples/world.yaml"), \
        "the shipped thesis scenario (examples/world.yaml; --world FILE for another)"
