"""study.yaml for ``markercli sweep``: a base scenario, the parameters to vary, and the runs it makes.

A study names a base world / mission / vehicle (each: a YAML file, relative
to the study file, or a mapping of changes to the shipped example; default:
the shipped scenario) and optionally the detector's camera calibration
(default: the simulator's own camera model), then ``vary``: one entry per
parameter path with exactly one of

- ``grid: [v1, v2, ...]``: every value, multiplying the random draws;
- ``uniform: [low, high]``, ``normal: [mean, std]`` (optional ``min`` / ``max``
  clip the draws) and ``choice: [v1, v2, ...]``: one draw per random draw.

Paths: ``marker.F`` = field F of the world's first marker, ``mission.F`` and
``vehicle.F`` = mission / vehicle fields, anything else = a world field
(``wind.speed_mps``, ``gps_noise_m``, ``camera_distortion.0``, ``sim.boot_s``);
a number picks a list element.

``runs`` random draws x every grid combination = the runs. Draw k has the seed
``SeedSequence([seed, k])``: it seeds the simulator's world (wind gusts, GPS
noise, packet loss) and, with a hash of the path, each parameter's own
generator, so a draw does not change when another parameter is added, and
every grid point sees the same draws (common random numbers).

The runs are counted from the study (:func:`count_runs`) and made one at a
time (:meth:`Study.plan`), never all at once: a study may make millions. A
run's resume key holds its base scenario, seed, varied values and the
markercli version (:func:`run_key`).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel, Field, ValidationError, model_validator

from markercli.config import (MissionConfig, Strict, VehicleConfig, camera_file_of, load_camera, parse_model,
                              read_yaml, validation_problems)
from markercli import __version__
from markercli.errors import ConfigError
from markercli.project_init import example_text

KINDS = ("grid", "uniform", "normal", "choice")
SECTIONS = ("world", "mission", "vehicle")


def section_schemas(world_schema: type[BaseModel]) -> dict[str, type[BaseModel]]:
    """The schema of each section. The world's is the simulator's (sim.config.WorldConfig),
    handed in by the CLI: the core never imports the simulator."""
    return {"world": world_schema, "mission": MissionConfig, "vehicle": VehicleConfig}


class Draw(Strict):
    """How one parameter varies: exactly one of grid / uniform / normal / choice."""

    grid: list[Any] | None = Field(None, min_length=1)
    uniform: list[float] | None = Field(None, min_length=2, max_length=2)
    normal: list[float] | None = Field(None, min_length=2, max_length=2)
    choice: list[Any] | None = Field(None, min_length=1)
    min: float | None = None
    max: float | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> Draw:
        given = [k for k in KINDS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of {', '.join(KINDS)} (got {', '.join(given) or 'none'})")
        if self.uniform is not None and not self.uniform[0] < self.uniform[1]:
            raise ValueError("uniform: [low, high] needs low < high")
        if self.normal is not None and not self.normal[1] > 0:
            raise ValueError("normal: [mean, std] needs std > 0")
        if (self.min is not None or self.max is not None) and self.uniform is None and self.normal is None:
            raise ValueError("min / max clip uniform or normal draws only")
        if self.min is not None and self.max is not None and not self.min < self.max:
            raise ValueError("min must be below max")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in KINDS if getattr(self, k) is not None)


class StudyFile(Strict):
    """study.yaml (see the module docstring)."""

    runs: int = Field(1, ge=1, le=10_000_000)
    seed: int = Field(0, ge=0)
    world: str | dict | None = None
    mission: str | dict | None = None
    vehicle: str | dict | None = None
    camera: str | None = None
    vary: dict[str, Draw] = {}


@dataclass(frozen=True)
class RunSpec:
    """One run: its number, seed, resume key, varied values (path -> value) and the
    task shipped to a worker: {"world", "mission", "vehicle", "camera"} plain dicts."""

    run: int
    seed: int
    key: str
    params: dict
    task: dict


@dataclass
class Study:
    """A parsed study: the source name, the file's fields, the validated base dicts and the
    section schemas. Its runs are made one at a time (:meth:`plan`), never all at once: a
    study may make millions. :meth:`check` validates every run before any is flown."""

    source: str
    file: StudyFile
    base: dict           # {"world": dict, "mission": dict, "vehicle": dict, "camera": dict | None}
    schemas: dict[str, type[BaseModel]]

    @property
    def varied(self) -> list[str]:
        return list(self.file.vary)

    @property
    def count(self) -> int:
        """The number of runs (random draws x grid points), known without making them."""
        return count_runs(self.file)

    @property
    def base_key(self) -> str:
        return digest(self.base)

    def plan(self) -> Iterator[RunSpec]:
        """Every run in order, made as it is asked for."""
        base_key = self.base_key
        for run, seed, params in run_points(self.file):
            yield run_spec(self.base, base_key, run, seed, params)

    def keys(self) -> Iterator[str]:
        """The resume key of every run in order (cheaper than :meth:`plan`: no configs are made)."""
        base_key = self.base_key
        return (run_key(base_key, seed, params) for _, seed, params in run_points(self.file))

    def check(self, tick: Callable[[int], None] | None = None) -> None:
        """ConfigError with one line per problem (at most 10) if a run's varied values make its
        configs invalid. tick(runs_checked) is called now and then (a progress bar)."""
        touched = {split_path(p)[0] for p in self.file.vary}  # the other sections are the valid base
        schemas = {n: m for n, m in self.schemas.items() if n in touched}
        problems: list[str] = []
        for i, spec in enumerate(self.plan()):
            problems += _run_problems(spec.task, spec.params, spec.run, self.source, schemas)
            if len(problems) >= 10:
                raise ConfigError(problems[:10] + ["(more runs have problems: fix these first)"])
            if tick is not None and i % 1000 == 999:
                tick(i + 1)
        if problems:
            raise ConfigError(problems)


def _base_section(name: str, model: type[BaseModel], given, folder: Path, source: str) -> dict:
    """The validated base world / mission / vehicle (schema `model`) as a plain dict."""
    shipped = yaml.safe_load(example_text(f"{name}.yaml")) or {}
    if given is None:
        data = shipped
    elif isinstance(given, str):
        data = read_yaml(folder / given, name)
    else:
        data = _merged(shipped, given)
    return parse_model(model, data, f"{source}: {name}").model_dump(mode="json")


def _merged(base: dict, changes: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in changes.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def split_path(path: str) -> tuple[str, list]:
    """('world' | 'mission' | 'vehicle', keys) of a parameter path; numbers index lists."""
    parts: list = [int(p) if p.isdigit() else p for p in path.split(".")]
    head = parts[0]
    if head == "marker":
        return "world", ["markers", 0, *parts[1:]]
    if head in ("mission", "vehicle"):
        return head, parts[1:]
    return "world", parts


def _path_problem(path: str, base: dict) -> str | None:
    """Why `path` names no existing field of the base, or None."""
    section, keys = split_path(path)
    if not keys:
        return f"'{path}' names a whole section, not a field"
    node = base[section]
    for i, k in enumerate(keys):
        where = ".".join(str(x) for x in keys[:i]) or section
        if isinstance(node, list) and isinstance(k, int):
            if k >= len(node):
                what = "the world has no markers" if keys[:1] == ["markers"] else f"{where} has {len(node)} items"
                return f"no element {k}: {what}"
        elif not isinstance(node, dict) or k not in node:
            known = ", ".join(map(str, node)) if isinstance(node, dict) else "none"
            return f"no field '{k}' in {where} (fields: {known})"
        node = node[k]
    if isinstance(node, dict):
        return f"'{path}' is a group of fields, vary one of them"
    return None


def _set(data: dict, keys: list, value) -> None:
    for k in keys[:-1]:
        data = data[k]
    data[keys[-1]] = value


def run_seed(seed: int, k: int) -> int:
    """The seed of random draw k (a uint32)."""
    return int(np.random.SeedSequence([seed, k]).generate_state(1)[0])


def draw_value(d: Draw, seed_k: int, path: str):
    """One random draw of `path` for the draw with seed `seed_k`."""
    rng = np.random.default_rng([seed_k, zlib.crc32(path.encode())])
    if d.choice is not None:
        return d.choice[int(rng.integers(len(d.choice)))]
    v = float(rng.uniform(*d.uniform)) if d.uniform is not None else float(rng.normal(*d.normal))
    lo = -np.inf if d.min is None else d.min
    hi = np.inf if d.max is None else d.max
    return float(np.clip(v, lo, hi))


def digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _grids(file: StudyFile) -> tuple[list[str], list[list]]:
    """The grid parameters (in the study's order) and their values."""
    grid = [p for p, d in file.vary.items() if d.grid is not None]
    return grid, [file.vary[p].grid for p in grid]


def count_runs(file: StudyFile) -> int:
    """How many runs the study makes (random draws x grid points), without making them."""
    return file.runs * math.prod(len(v) for v in _grids(file)[1])


def run_points(file: StudyFile) -> Iterator[tuple[int, int, dict]]:
    """(run, seed, params) of every run in order, one at a time: params = path -> value, in the
    study's order. Run k * G + g is random draw k at grid point g (G grid points)."""
    grid, values = _grids(file)
    n_grid = math.prod(len(v) for v in values)
    for k in range(file.runs):
        seed_k = run_seed(file.seed, k)
        drawn = {p: draw_value(d, seed_k, p) for p, d in file.vary.items() if d.grid is None}
        for g, combo in enumerate(itertools.product(*values)):
            merged = {**dict(zip(grid, combo)), **drawn}
            yield k * n_grid + g, seed_k, {p: merged[p] for p in file.vary}


def run_key(base_key: str, seed: int, params: dict) -> str:
    """The resume key of a run: its base scenario, seed, varied values and the markercli version
    (a finished run is reused only by the same version)."""
    return digest({"base": base_key, "params": params, "seed": seed, "markercli": __version__})


def run_spec(base: dict, base_key: str, run: int, seed: int, params: dict) -> RunSpec:
    """One run's RunSpec: the base with the varied values set and the world seeded."""
    task = copy.deepcopy(base)
    task["world"]["seed"] = seed
    for p, v in params.items():
        section, keys = split_path(p)
        _set(task[section], keys, v)
    return RunSpec(run, seed, run_key(base_key, seed, params), params, task)


def _run_problems(task: dict, params: dict, run: int, source: str, schemas: dict[str, type[BaseModel]]) -> list[str]:
    """One line per field of this run's configs that the varied values make invalid."""
    out = []
    shown = ", ".join(f"{p} = {v!r}" for p, v in params.items())
    for name, model in schemas.items():
        try:
            model.model_validate(task[name])
        except ValidationError as exc:
            for line in validation_problems(f"{source}: run {run} ({shown}): {name}", exc):
                out.append(line)
    return out


def load_study(path: str | Path, world_schema: type[BaseModel]) -> Study:
    """Read and validate a study file (its base scenario and the paths it varies; the runs
    themselves: :meth:`Study.check`); ConfigError with one line per problem.
    world_schema: the simulator's world schema (sim.config.WorldConfig; the CLI passes it)."""
    schemas = section_schemas(world_schema)
    p = Path(path)
    source = str(p)
    file = parse_model(StudyFile, read_yaml(p, "study"), source)
    folder = p.parent
    problems, base = [], {}
    for name in SECTIONS:
        try:
            base[name] = _base_section(name, schemas[name], getattr(file, name), folder, source)
        except ConfigError as exc:
            problems += exc.lines
    base["camera"] = None
    if file.camera is not None:
        try:
            base["camera"] = camera_file_of(load_camera(folder / file.camera)).model_dump(mode="json")
        except ConfigError as exc:
            problems += exc.lines
    if problems:
        raise ConfigError(problems)
    for vp in file.vary:
        why = _path_problem(vp, base)
        if why is not None:
            problems.append(f"{source}: vary.{vp}: {why}")
    if problems:
        raise ConfigError(problems)
    return Study(source, file, base, schemas)
