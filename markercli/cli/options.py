"""Options and file lookup shared by `detect` and `geolocate`: camera, markers, vehicle."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from markercli.cli.app import err, project_of
from markercli.errors import InputError


def detect_setup(ctx: typer.Context, camera: Optional[Path], markers: Optional[Path], vehicle: Optional[Path],
                  dictionary: Optional[str], size_m: Optional[float], require_camera: bool,
                  detector: Optional[str] = None, preset: Optional[str] = None, no_camera: bool = False):
    """Load camera / markers / vehicle through project discovery for detect and geolocate.

    no_camera: use no calibration even if one is found (detect --no-camera: ids and corners only)."""
    from markercli import dictionaries
    from markercli.config import MarkersConfig, load_camera, load_markers, load_vehicle

    project = project_of(ctx)

    def existing(kind: str, flag: Optional[Path]) -> Optional[Path]:
        # a missing file says where its name came from (the flag or markercli.yaml)
        return project.require(kind, flag) if project.path_for(kind, flag) is not None else None

    if no_camera and camera is not None:
        raise InputError("give --camera FILE or --no-camera, not both")
    if no_camera:
        cam_path = None
    else:
        cam_path = project.require("camera", camera) if require_camera else existing("camera", camera)
    cam = load_camera(cam_path) if cam_path is not None else None
    mk_path = existing("markers", markers)
    if mk_path is not None:
        mk = load_markers(mk_path)
    else:
        mk = MarkersConfig()
        if dictionary is None or size_m is None:
            err.print(f"note: no markers.yaml: using {dictionary or mk.dictionary}"
                      f"{'' if cam is None or size_m is None else f', marker size {size_m} m'} (give --markers FILE)",
                      markup=False)
    if dictionary is not None:
        dictionaries.dictionary_size(dictionary)  # unknown name or file -> one clear line
        mk = mk.model_copy(update={"dictionary": dictionaries.canonical_name(dictionary)})
    if size_m is not None:
        if not size_m > 0:
            raise InputError(f"--size-m must be positive, got {size_m}")
        mk = mk.model_copy(update={"size_m": size_m, "sizes_m": {}})
    if detector is not None or preset is not None:
        upd = {k: v for k, v in (("backend", detector), ("preset", preset)) if v is not None}
        mk = mk.model_copy(update={"detector": mk.detector.model_copy(update=upd)})
    if cam is not None and mk.size_m is None:
        where = f"{mk_path} has no size_m" if mk_path is not None else "no marker size"
        err.print(f"note: {where}: ids and corners only, no metric pose"
                  f"{' except ids ' + ','.join(map(str, sorted(mk.sizes_m))) if mk.sizes_m else ''} "
                  "(give size_m in metres, or --size-m)", markup=False)
    veh_path = existing("vehicle", vehicle)
    veh = load_vehicle(veh_path) if veh_path is not None else None
    return cam, mk, veh


#: detector backends and presets (markercli.backends.BACKENDS / PRESETS; listed here so --help loads no OpenCV)
DETECTOR_BACKENDS = ("auto", "opencv", "apriltag")
DETECTOR_PRESETS = ("default", "small", "fast")


def check_detector_opts(detector: Optional[str], preset: Optional[str]) -> None:
    if detector is not None and detector not in DETECTOR_BACKENDS:
        raise InputError(f"--detector {detector}: expected one of {', '.join(DETECTOR_BACKENDS)}")
    if preset is not None and preset not in DETECTOR_PRESETS:
        raise InputError(f"--preset {preset}: expected one of {', '.join(DETECTOR_PRESETS)}")


def output_file(value: Optional[str], flag: str) -> Optional[Path]:
    """The file an output option names (None stays None). InputError if the name ends in a slash: it
    names a folder, and a Path would drop the slash and write the file `x.txt` for `x.txt/`."""
    import os

    if value is None:
        return None
    if value.endswith(("/", os.sep)) or (os.altsep and value.endswith(os.altsep)):
        raise InputError(f"{flag} {value}: ends in '/', so names a folder: give a file name")
    return Path(value)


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
DictOpt = Annotated[Optional[str], typer.Option("--dictionary", "-d", metavar="NAME", help="Override the markers.yaml dictionary: DICT_6X6_250 ..., an AprilTag family (tag36h11, tagStandard41h12, ...) or a .yml file.")]
SizeOpt = Annotated[Optional[float], typer.Option("--size-m", help="Override every marker's side length, metres (AprilTag: its tag_size).")]
DetectorOpt = Annotated[Optional[str], typer.Option("--detector", help="Detector backend: auto (AprilTag library for AprilTag families, OpenCV for ArUco), opencv, apriltag. Overrides markers.yaml detector.backend.")]
PresetOpt = Annotated[Optional[str], typer.Option("--preset", help="Detector preset: default, small (far/small markers), fast. Overrides markers.yaml detector.preset.")]


def world_of(project, flag: Optional[Path]):
    """The simulator's world: --world, else the project's or ./world.yaml, else the shipped thesis scenario.

    Returns (sim.config.WorldConfig, a short description of where it came from)."""
    from sim.config import load_world, shipped_world

    path = project.path_for("world", flag)
    if path is not None:
        return load_world(project.require("world", flag)), str(path)
    return shipped_world(), "the shipped thesis scenario (examples/world.yaml; --world FILE for another)"


# ---------------------------------------------------------------------------------------------------------------
# The naming scheme of options (docs/conventions.md, "Command-line options"): help that reads like a person wrote it.
# ---------------------------------------------------------------------------------------------------------------

#: metavar of a value option by the unit its name ends with (--size-mm MM, --heading-deg DEG, --duration-s S)
UNIT_METAVARS = {"mm": "MM", "m": "M", "deg": "DEG", "s": "S", "hz": "HZ", "px": "PX", "mps": "M/S"}


#: metavar of an option by its name (the same idea has the same metavar in every command; not --out: sim's is
#: a connection, sweep's a folder, and each command names its own)
NAME_METAVARS = {"--dictionary": "NAME", "--sitl": "CONNECTION", "--listen": "CONNECTION",
                 "--gcs": "CONNECTION", "--camera-source": "SOURCE", "--page": "PAPER", "--size": "WxH",
                 "--detector": "NAME", "--preset": "NAME", "--model": "NAME", "--pose-prior": "NAME",
                 "--speedup": "FACTOR", "--packet-loss": "FRACTION"}


def _default_metavar(param) -> str | None:
    """The metavar of a value option that names none: its unit, else FILE / DIR / N / NUMBER / TEXT."""
    longest = max((o for o in param.opts if o.startswith("--")), key=len, default="")
    unit = longest.rsplit("-", 1)[-1].lower() if longest.count("-") > 2 else ""
    if unit in UNIT_METAVARS:
        return UNIT_METAVARS[unit]
    if longest in NAME_METAVARS:
        return NAME_METAVARS[longest]
    desc = getattr(param, "type_descriptor", None)  # Typer >= 0.2x keeps the annotation here
    if desc is None:
        return None
    if desc.is_choice:
        return None  # typer lists the choices
    if desc.is_path:
        return desc.path_type.upper()
    ann = desc.annotation
    kinds = set(getattr(ann, "__args__", ())) | {ann}
    if bool in kinds:
        return None
    if int in kinds:
        return "N"
    if float in kinds:
        return "NUMBER"
    return "TEXT"


def _argument_name(param) -> str:
    name = param.metavar or param.name.upper()
    return name + ("..." if param.nargs != 1 else "")


def _plain_extras(help_text: str) -> str:
    """The trailing ``[default: 10; x>=1]`` of an option's help in words: ``[default: 10; at least 1]``,
    ``0.05<=x<=200`` as ``0.05 to 200``, and ``300.0`` as ``300``."""
    import re

    m = re.search(r"\[([^\[\]]*)\]\s*$", help_text)
    if m is None:
        return help_text
    extra = m.group(1)
    extra = re.sub(r"(?<![\w.])(-?\d+)\.0(?![\d.])", r"\1", extra)
    extra = re.sub(r"(\S+)<=x<=(\S+)", r"\1 to \2", extra)
    extra = re.sub(r"x>=(\S+)", r"at least \1", extra)
    extra = re.sub(r"x<=(\S+)", r"at most \1", extra)
    return help_text[:m.start()] + f"[{extra}]"


def refuse_non_finite(ctx) -> None:
    """InputError naming the first number option given as inf or nan: no option of markercli means
    "forever" or "unbounded" by inf (`sim --duration-s inf` overflowed a timer, `calibrate
    --blur-ratio inf` dropped every frame)."""
    import math

    for p in ctx.command.params:
        v = ctx.params.get(p.name)
        if isinstance(v, float) and not math.isfinite(v):
            flag = max((o for o in p.opts if o.startswith("--")), key=len, default=p.name)
            raise InputError(f"{flag} must be a finite number, got {v}")


def _is_float_option(param) -> bool:
    desc = getattr(param, "type_descriptor", None)
    if desc is None or param.param_type_name != "option" or param.multiple or param.nargs != 1:
        return False
    ann = desc.annotation
    return float in (set(getattr(ann, "__args__", ())) | {ann})


def _refusing_non_finite(param):
    """`param`'s process_value that refuses inf and nan before Typer checks its range: Typer's range
    check said "Input should be less than or equal to 0.9" for `--packet-loss nan` (nan compares false)."""
    import math

    process = param.process_value
    flag = max((o for o in param.opts if o.startswith("--")), key=len, default=param.name)

    def process_value(ctx, value):
        if isinstance(value, (str, float)):
            try:
                v = float(value)
            except ValueError:
                v = 0.0  # not a number at all: Typer says so
            if not math.isfinite(v):
                raise InputError(f"{flag} must be a finite number, got {v}")
        return process(ctx, value)

    return process_value


class FiniteCommand(typer.core.TyperCommand):
    """A command whose number options refuse inf and nan in one line ("--packet-loss must be a finite
    number, got nan"), before their range is checked. Use as ``@app.command(cls=FiniteCommand)``
    (:class:`PlainCommand` does this too)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        for p in self.params:
            if _is_float_option(p):
                p.process_value = _refusing_non_finite(p)  # (refuse_non_finite sees the values after the ranges)


class PlainCommand(FiniteCommand):
    """A command whose help reads like a person wrote it, and that says so when Ctrl-C stops it (exit 130).

    Help: positional arguments as ``INPUT...`` and ``FILE``
    (Typer writes ``{INPUT}...`` in the usage and ``INPUT <list[str]>`` in the list), and every value option
    with a metavar (its unit, FILE, DIR, N ...) instead of ``<float>`` or ``<path>``.

    Use as ``@app.command(cls=PlainCommand)``."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        for p in self.params:
            if p.param_type_name == "option" and not getattr(p, "is_flag", False) and p.metavar is None:
                p.metavar = _default_metavar(p)

    def invoke(self, ctx):
        refuse_non_finite(ctx)
        # Typer turns Ctrl-C into a silent exit 130 before markercli.cli.app.main sees it: say what happened
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt as exc:
            from markercli.errors import stopped_by

            err.print(f"interrupted: stopped by {stopped_by(exc)}; nothing half-written was kept", markup=False)
            raise typer.Exit(130) from None

    def collect_usage_pieces(self, ctx) -> list[str]:
        rv = [self.options_metavar] if self.options_metavar else []
        for p in self.get_params(ctx):
            if p.param_type_name == "argument":
                rv.append(_argument_name(p) if p.required else f"[{_argument_name(p)}]")
            else:
                rv.extend(p.get_usage_pieces(ctx))
        return rv

    def format_options(self, ctx, formatter) -> None:
        args, opts = [], []
        for p in self.get_params(ctx):
            if p.param_type_name == "argument":
                extra = "" if p.required or p.default is None else f"  [default: {p.default}]"
                args.append((_argument_name(p), (p.help or "") + extra))
            elif (rv := p.get_help_record(ctx)) is not None:
                opts.append((rv[0], _plain_extras(rv[1])))
        if args:
            with formatter.section("Arguments"):
                formatter.write_dl(args)
        if opts:
            with formatter.section("Options"):
                formatter.write_dl(opts)


#: longest marker, square or board side a command takes, metres (a larger one is a slip of the unit, and
#: 1e308 m overflowed every distance to inf, then into --json as bare Infinity)
MAX_LENGTH_M = 1000.0
#: shortest marker side detect and geolocate take, metres: 1 mm (no camera resolves a smaller one, and
#: --size-m 1e-308 gave every distance as 0)
MIN_MARKER_M = 0.001


def length_m(ctx: typer.Context, mm: Optional[float], m: Optional[float], mm_param: str, m_param: str,
             what: str, min_m: float = 0.0) -> Optional[float]:
    """One length given in millimetres (--X-mm) or metres (--X-m), in metres (None if neither).

    Both on the command line is an error; one from markercli.yaml `defaults:` and the other on the command
    line: the command line wins. Non-positive, non-finite, under `min_m` or over MAX_LENGTH_M values are
    refused, naming the flag."""
    import math

    flag_mm, flag_m = f"--{mm_param.replace('_', '-')}", f"--{m_param.replace('_', '-')}"
    if mm is not None and m is not None:
        def from_defaults(name: str) -> bool:
            src = ctx.get_parameter_source(name)
            return src is not None and src.name in ("DEFAULT_MAP", "DEFAULT")

        if from_defaults(mm_param) and not from_defaults(m_param):
            mm = None
        elif from_defaults(m_param) and not from_defaults(mm_param):
            m = None
        else:
            raise InputError(f"give {what} once: {flag_mm} (millimetres) or {flag_m} (metres), not both")
    for flag, v, unit, scale in ((flag_mm, mm, "millimetres", 1000.0), (flag_m, m, "metres", 1.0)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(f"{flag} must be a positive number of {unit}, got {v:g}")
        if v is not None and v > MAX_LENGTH_M * scale:
            raise InputError(f"{flag} {v:g} is out of range: at most {MAX_LENGTH_M * scale:g} {unit}")
        if v is not None and v < min_m * scale:
            least = f"{min_m:g} metres ({min_m * 1000:g} mm)" if scale == 1.0 else f"{min_m * 1000:g} mm"
            raise InputError(f"{flag} {v:g} is out of range: at least {least}")
    if mm is not None:
        return round(mm / 1000.0, 12)
    return m


def length_mm(ctx: typer.Context, mm: Optional[float], m: Optional[float], mm_param: str, m_param: str,
              what: str) -> Optional[float]:
    """:func:`length_m` in millimetres (rounded to a nanometre, so 0.14 m is 140 mm, not 140.00000000000003)."""
    v = length_m(ctx, mm, m, mm_param, m_param, what)
    return None if v is None else round(v * 1000.0, 6)


#: the other spelling of the markers' side (detect/geolocate: --size-m; gen: --size-mm): same idea, same names
SizeMmOpt = Annotated[Optional[float], typer.Option("--size-mm", help="Override every marker's side length, "
                                                    "millimetres (or --size-m).")]
