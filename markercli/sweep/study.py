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
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel, Field, ValidationError, model_validator

from markercli.config import (MissionConfig, Strict, VehicleConfig, camera_file_of, load_camera, parse_model,
                              read_yaml, validation_problems)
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
    """A parsed study: the source name, the file's fields, the validated base dicts."""

    source: str
    file: StudyFile
    base: dict           # {"world": dict, "mission": dict, "vehicle": dict, "camera": dict | None}
    runs: list[RunSpec]

    @property
    def varied(self) -> list[str]:
        return list(self.file.vary)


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


def plan_runs(file: StudyFile, base: dict, source: str, schemas: dict[str, type[BaseModel]]) -> list[RunSpec]:
    """Every run of the study, validated against `schemas` (:func:`section_schemas`);
    ConfigError with one line per problem (at most 10)."""
    grid = [p for p, d in file.vary.items() if d.grid is not None]
    combos = list(itertools.product(*(file.vary[p].grid for p in grid)))
    base_key = digest(base)
    runs, problems = [], []
    for k in range(file.runs):
        seed_k = run_seed(file.seed, k)
        drawn = {p: draw_value(d, seed_k, p) for p, d in file.vary.items() if d.grid is None}
        for g, combo in enumerate(combos):
            values = {**dict(zip(grid, combo)), **drawn}
            params = {p: values[p] for p in file.vary}  # in the study's order
            task = copy.deepcopy(base)
            task["world"]["seed"] = seed_k
            for p, v in params.items():
                section, keys = split_path(p)
                _set(task[section], keys, v)
            run = k * len(combos) + g
            problems += _run_problems(task, params, run, source, schemas)
            if len(problems) >= 10:
                raise ConfigError(problems[:10] + ["(more runs have problems: fix these first)"])
            runs.append(RunSpec(run, seed_k, digest({"base": base_key, "params": params, "seed": seed_k}),
                                params, task))
    if problems:
        raise ConfigError(problems)
    return runs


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
    """Read, validate and expand a study file; ConfigError with one line per problem.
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
    return Study(source, file, base, plan_runs(file, base, source, schemas))
