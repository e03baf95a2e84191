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
#: a marker's side, metres: positive and at most 1 km (a larger one is a slip of the unit, and 1e308
#: overflowed every distance to inf)
MarkerSizeM = Annotated[float, Field(gt=0, le=1000.0)]


class Strict(BaseModel):
    """Base for every schema: unknown keys are errors, values are checked on assignment,
    and no number is infinite or NaN (YAML's .inf / .nan)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


M = TypeVar("M", bound=BaseModel)


# ---------------------------------------------------------------------------
# Reading YAML and turning validation errors into one line per problem.
# ---------------------------------------------------------------------------


#: Largest config file read (YAML or an OpenCV FileStorage calibration): 1 MiB. The largest real one
#: (a calibration listing hundreds of views) is under 100 kB; a bigger file is a mistake (a video or a
#: disk image named as a config) and is refused before it is read, not read into memory.
MAX_CONFIG_BYTES = 1 << 20

#: file kinds whose empty file is refused: a world, mission or study that sets nothing would fly a whole
#: run on every default without a word (an empty markers, vehicle or project file stays "the defaults",
#: as the README says; an empty camera or target file lacks its required keys)
EMPTY_REFUSED = frozenset({"world", "mission", "study"})


def special_kind(st_mode: int) -> str:
    """What a file that is not a regular file is, in words ("a named pipe", "a device" ...)."""
    import stat

    if stat.S_ISFIFO(st_mode):
        return "a named pipe"
    if stat.S_ISCHR(st_mode) or stat.S_ISBLK(st_mode):
        return "a device"
    return "a socket" if stat.S_ISSOCK(st_mode) else "a special file"


def check_config_file(path: str | Path, kind: str) -> int:
    """The size in bytes of the config file `path`; ConfigError (one line) if it is missing, a folder,
    not a regular file (a named pipe would block the read forever, a device never ends) or over
    :data:`MAX_CONFIG_BYTES`. Looks only at the file's metadata: nothing is opened."""
    import os
    import stat

    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise ConfigError(f"{p}: {kind} file not found") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read {kind} file ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"{p}: is a folder, expected a {kind} YAML file")
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"{p}: not a regular file ({special_kind(st.st_mode)}), expected a {kind} YAML file")
    if st.st_size > MAX_CONFIG_BYTES:
        raise ConfigError(f"{p}: {st.st_size / 2**20:.1f} MiB is too large for a {kind} file (at most "
                          f"{MAX_CONFIG_BYTES // 2**20} MiB): not a config file?")
    return st.st_size


def read_config_bytes(path: str | Path, kind: str) -> bytes:
    """The bytes of a config file, checked by :func:`check_config_file` first, read at most
    :data:`MAX_CONFIG_BYTES` + 1 (a file that grows meanwhile is refused, not read on)."""
    p = Path(path)
    check_config_file(p, kind)
    try:
        with open(p, "rb") as f:
            data = f.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read {kind} file ({exc.strerror or exc})") from exc
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{p}: too large for a {kind} file (at most {MAX_CONFIG_BYTES // 2**20} MiB)")
    return data


#: the tag of YAML's merge key (``<<: *defaults``): not a key of its own, and a key given beside it
#: replaces the merged one (the YAML rule), so it is not a key given twice
MERGE_TAG = "tag:yaml.org,2002:merge"


def _unique_key_loader():
    """yaml.SafeLoader that refuses a key given twice in one mapping (PyYAML keeps the last one silently);
    merge keys (``<<: *anchor``) work as in YAML."""
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        def construct_mapping(self, node, deep=False):
            seen: dict = {}
            for key_node, _ in node.value:
                if key_node.tag == MERGE_TAG:
                    continue  # flattened by SafeLoader's construct_mapping
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                try:
                    if key in seen:
                        raise yaml.constructor.ConstructorError(
                            None, None, f"key '{key}' given twice (lines {seen[key]} and {line})",
                            key_node.start_mark)
                    seen[key] = line
                except TypeError:
                    continue  # an unhashable key: construct_mapping says so itself
            return super().construct_mapping(node, deep=deep)

    return UniqueKeyLoader


def read_yaml(path: str | Path, kind: str) -> Any:
    """Parse a YAML file; one clear error for a missing, unreadable, special (pipe, device), oversized,
    binary, broken or (kinds in :data:`EMPTY_REFUSED`) empty file, or a key given twice."""
    import yaml  # here, not at the top: a run that reads no file needs no YAML parser

    p = Path(path)
    data = read_config_bytes(p, kind)
    if b"\0" in data:
        raise ConfigError(f"{p}: not a {kind} YAML file (binary data, not UTF-8 text)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a {kind} YAML file (binary data, not UTF-8 text)") from None
    try:
        doc = yaml.load(text, Loader=_unique_key_loader())  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{p}: not valid YAML{where}: {problem}") from exc
    if (doc is None or doc == {}) and kind in EMPTY_REFUSED:  # `{}` sets nothing either
        raise ConfigError(f"{p}: the {kind} file is empty (no keys; an empty file is refused rather than run "
                          "as every default)")
    return doc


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
