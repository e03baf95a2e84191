"""`markercli --help` in a shell loop must not pay for OpenCV, PyBullet, Matplotlib or SciPy (issue 13):
the CLI package imports its libraries inside the commands that use them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("pybullet", "matplotlib", "scipy", "cv2", "pymavlink", "numpy", "yaml")  # typer brings pydantic itself

_PROBE = """
import json, sys
from markercli.cli import main
code = {call}
print(json.dumps([code, [m for m in {heavy!r} if m in sys.modules]]))
"""


def _probe(call: str) -> tuple[int, list[str]]:
    p = subprocess.run([sys.executable, "-c", _PROBE.format(call=call, heavy=HEAVY)], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    code, loaded = json.loads(p.stdout.strip().splitlines()[-1])
    return code, loaded


def test_importing_the_cli_loads_no_heavy_library():
    assert _probe("0") == (0, [])


@pytest.mark.parametrize("args", [["--help"], ["detect", "--help"], ["fly", "--help"], ["gen", "marker", "--help"],
                                  ["calibrate", "--help"], ["sim", "--help"], ["geolocate", "--help"], ["sweep", "--help"]])
def test_help_loads_no_heavy_library(args):
    code, loaded = _probe(f"main({args!r})")
    assert code == 0
    assert loaded == []


def _callbacks(typer_app):
    """Every function Typer reads a signature from: commands, group callbacks, sub-apps'."""
    if typer_app.registered_callback is not None:
        yield typer_app.registered_callback.callback
    for info in typer_app.registered_commands:
        yield info.callback
    for group in typer_app.registered_groups:
        yield from _callbacks(group.typer_instance)


def test_command_signatures_are_objects_not_strings():
    """Typer resolves each command's annotations at every start: strings (``from __future__ import
    annotations`` in a command module) cost an eval apiece, ~15 ms over the CLI (issue 13)."""
    import inspect

    from markercli.cli import app

    callbacks = list(_callbacks(app))
    assert len(callbacks) > 10
    for cb in callbacks:
        strings = [name for name, ann in inspect.get_annotations(cb).items() if isinstance(ann, str)]
        assert strings == [], f"{cb.__module__}.{cb.__name__}: string annotations {strings}"
