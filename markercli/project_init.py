"""`markercli init`: write the commented starter project files."""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from markercli.errors import InputError
from markercli.outputs import Outputs


def example_names() -> list[str]:
    """Names of the example YAML files shipped with markercli."""
    return sorted(p.name for p in resources.files("markercli.examples").iterdir() if p.name.endswith(".yaml"))


def example_text(name: str) -> str:
    """Text of one shipped example file (e.g. ``"world.yaml"``)."""
    return resources.files("markercli.examples").joinpath(name).read_text(encoding="utf-8")


def write_starter_files(folder: str | Path, force: bool = False) -> tuple[list[Path], list[Path]]:
    """Copy every example file into `folder`. Returns (written, kept-existing).

    An existing file is kept (markercli never overwrites a file it did not make), unless `force`.
    The simulator's camera is written as ``sim_camera.yaml``: a ``camera.yaml`` would be taken for
    the user's calibration by `detect` and `geolocate` (which look for ./camera.yaml)."""
    dest = Path(folder)
    if dest.exists() and not dest.is_dir():
        raise InputError(f"{dest} is a file, expected a folder")
    guard = Outputs("init", force=force)
    written, skipped = [], []
    for name in example_names():
        target = dest / name
        if os.path.lexists(target) and not force:
            skipped.append(target)
            continue
        guard.write_text(target, example_text(name))
        written.append(target)
    return written, skipped
