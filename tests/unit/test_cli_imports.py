"""`markercli --help` in a shell loop must not pay for OpenCV, PyBullet, Matplotlib or SciPy (issue 13):
the CLI package imports its libraries inside the commands that use them; and a `gen` or `detect` of one
image loads what its work needs, not the simulator, the plots, MAVLink, Ray or the PDF library."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("pybullet", "matplotlib", "scipy", "cv2", "pymavlink", "numpy", "yaml")  # typer brings pydantic itself
#: what no one-image gen or detect needs (sim: the simulator package; reportlab: only .pdf output)
NOT_FOR_ONE_IMAGE = ("pybullet", "matplotlib", "scipy", "pymavlink", "ray", "pyarrow", "sim", "reportlab")
DETECT_DATA = Path(__file__).resolve().parents[1] / "data" / "detect"

_PROBE = """
import json, sys
from markercli.cli import main
code = {call}
print(json.dumps([code, [m for m in {heavy!r} if m in sys.modules]]))
"""


def _probe(call: str, heavy: tuple[str, ...] = HEAVY, cwd: Path | None = None) -> tuple[int, list[str]]:
    """(exit code of `call`, the modules of `heavy` loaded) in a fresh interpreter."""
    p = subprocess.run([sys.executable, "-c", _PROBE.format(call=call, heavy=heavy)], capture_output=True,
                       text=True, timeout=60, cwd=cwd)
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


def test_gen_marker_png_loads_only_what_it_draws_with(tmp_path):
    """A .png marker: OpenCV, NumPy, Pillow, PyYAML; its one line printed without rich."""
    args = ["gen", "marker", "--dictionary", "DICT_6X6_250", "--id", "7", "--size-mm", "140", "-o", "m.png"]
    code, loaded = _probe(f"main({args!r})", NOT_FOR_ONE_IMAGE + ("rich",), cwd=tmp_path)
    assert code == 0 and (tmp_path / "m.png").is_file() and (tmp_path / "m.yaml").is_file()
    assert loaded == []


@pytest.mark.parametrize("extra", [[], ["--camera", "camera_tutorial.yaml", "--markers", "markers_single.yaml",
                                        "--json"]], ids=["ids", "pose-json"])
def test_detect_of_one_image_loads_no_simulator_plots_or_mavlink(extra):
    args = ["detect", "singlemarkersoriginal.jpg", *extra]
    quiet = ("rich",) if "--json" in extra else ()  # JSON lines and notes are plain text
    code, loaded = _probe(f"main({args!r})", NOT_FOR_ONE_IMAGE + quiet, cwd=DETECT_DATA)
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
