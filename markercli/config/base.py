"""The plumbing every config file kind shares: the strict pydantic base, reading YAML,
and turning validation errors into one line per problem (``file: field: message``).

Every loader raises :class:`~markercli.errors.ConfigError` with one line per
problem, naming the file, the field and what was expected. Unknown keys are
errors (they are usually typos).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from markercli.errors import ConfigError, InputError

PositiveFloat = Annotated[float, Field(gt=0)]


class Strict(BaseModel):
    """Base for every schema: unknown keys are errors, values are checked on assignment,
    and no number is infinite or NaN (YAML's .inf / .nan)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


M = TypeVar("M", bound=BaseModel)


# ---------------------------------------------------------------------------
# Reading YAML and turning validation errors into one line per problem.
# ---------------------------------------------------------------------------


def read_yaml(path: str | Path, kind: str) -> Any:
    """Parse a YAML file; one clear error for a missing, unreadable or broken file."""
    import yaml  # here, not at the top: a run that reads no file needs no YAML parser

    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: {kind} file not found")
    if p.is_dir():
        raise ConfigError(f"{p}: is a folder, expected a {kind} YAML file")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a {kind} YAML file (binary data, not UTF-8 text)") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read {kind} file ({exc.strerror or exc})") from exc
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{p}: not valid YAML{where}: {problem}") from exc


def _loc(loc: tuple) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif isinstance(item, str) and ("function-after" in item or "function-before" in item):
            continue
        else:
            parts.append(("." if parts else "") + str(item))
    return "".join(parts) or "(top level)"


def validation_problems(source: str, exc: ValidationError) -> list[str]:
    """One line per pydantic error: ``source: field: message``."""
    lines = []
    for err in exc.errors():
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling)"
        elif err["type"] == "missing":
            msg = "required field is missing"
        elif msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        lines.append(f"{source}: {_loc(err['loc'])}: {msg}")
    return lines


def parse_model(model: type[M], data: Any, source: str, context: dict | None = None) -> M:
    """Validate `data` against `model`; ConfigError with one line per problem.
    context: pydantic's validation context (e.g. ``{"folder": ...}`` for paths relative to the file)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of keys to values, got {type(data).__name__}")
    try:
        return model.model_validate(data, context=context)
    except ValidationError as exc:
        raise ConfigError(validation_problems(source, exc)) from None


def load_model(model: type[M], path: str | Path, kind: str) -> M:
    """Read and validate a YAML file of the given kind; validators see ``context["folder"]``,
    the file's folder (paths in a file are relative to it)."""
    return parse_model(model, read_yaml(path, kind), str(path), context={"folder": Path(path).parent})


def dump_yaml(data: dict, header: str = "") -> str:
    """YAML text for `data`, keys in the given order, optional comment header."""
    import yaml

    body = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, allow_unicode=True)
    if header:
        body = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines()) + body
    return body


def dictionary_name(v: str) -> str:
    """Field validator body: the canonical dictionary name (ValueError listing valid names)."""
    from markercli import dictionaries

    try:
        return dictionaries.canonical_name(v)
    except InputError as exc:
        raise ValueError(str(exc)) from None
