"""markercli.yaml (the project file) and discovery: which file of each kind a command uses."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from markercli.config.base import Strict, load_model
from markercli.errors import ConfigError


#: file kinds a project can name, and their default file names in the current folder
FILE_KINDS: dict[str, str] = {
    "camera": "camera.yaml",
    "markers": "markers.yaml",
    "target": "target.yaml",
    "vehicle": "vehicle.yaml",
    "mission": "mission.yaml",
    "world": "world.yaml",
}


class ProjectConfig(Strict):
    """markercli.yaml: which files to use, and per-command option defaults.

    `defaults` maps a command path ("calibrate", "detect", "gen marker", ...)
    to option values by option name (as in --help, with - or _), e.g.
    ``defaults: {calibrate: {output: camera.yaml, every: 10}}``.
    """

    camera: str | None = None
    markers: str | None = None
    target: str | None = None
    vehicle: str | None = None
    mission: str | None = None
    world: str | None = None
    #: MAVLink 2 signing for `fly` (key = SHA-256 of it); the file must then be readable by its owner only
    signing_passphrase: str | None = None
    defaults: dict[str, dict[str, Any]] = {}


@dataclass
class Project:
    """A loaded project: where its files are. `root` is the folder paths are relative to."""

    root: Path
    config: ProjectConfig = field(default_factory=ProjectConfig)
    source: Path | None = None

    def path_for(self, kind: str, flag: str | Path | None = None) -> Path | None:
        """The file of `kind` to use: the flag, else the project's entry, else
        ./<kind>.yaml if it exists, else None."""
        if flag is not None:
            return Path(flag)
        named = getattr(self.config, kind)
        if named is not None:
            p = Path(named)
            return p if p.is_absolute() else self.root / p
        default = self.root / FILE_KINDS[kind]
        return default if default.exists() else None

    def require(self, kind: str, flag: str | Path | None = None, flag_name: str | None = None) -> Path:
        """Like :meth:`path_for`, but a missing file is an error naming how to supply it."""
        p = self.path_for(kind, flag)
        if p is None:
            raise ConfigError(
                f"no {kind} file: give --{flag_name or kind} FILE, set '{kind}:' in markercli.yaml, "
                f"or put a {FILE_KINDS[kind]} in {self.root}"
            )
        if not p.exists():
            how = f"--{flag_name or kind}" if flag is not None else (
                f"'{kind}:' in {self.source}" if getattr(self.config, kind) else "the default name")
            raise ConfigError(f"{p}: {kind} file not found (from {how})")
        return p


def load_project(config: str | Path | None = None, cwd: str | Path | None = None) -> Project:
    """The project: `config` if given, else ./markercli.yaml if present, else defaults."""
    root = Path(cwd) if cwd is not None else Path.cwd()
    if config is not None:
        p = Path(config)
        if not p.exists():
            raise ConfigError(f"{p}: project file not found (from --config)")
        return Project(root=p.parent.resolve(), config=load_model(ProjectConfig, p, "project"), source=p)
    p = root / "markercli.yaml"
    if p.exists():
        return Project(root=root, config=load_model(ProjectConfig, p, "project"), source=p)
    return Project(root=root)
