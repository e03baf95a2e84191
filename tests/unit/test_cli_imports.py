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
