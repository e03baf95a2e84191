"""`markercli init`, `--version`, and project-file errors through the real CLI."""

from __future__ import annotations

import pytest

from markercli import __version__, config
from markercli.project_init import example_names, example_text
from markercli.outputs import RECORD_NAME
from sim.config import load_world


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_init_writes_the_examples_and_they_load(here, run_cli, examples_dir):
    r = run_cli("init", "proj")
    assert r.code == 0, r.err
    names = sorted(p.name for p in (here / "proj").iterdir() if p.name != RECORD_NAME)
    assert names == example_names() == sorted(p.name for p in examples_dir.glob("*.yaml"))
    for name in names:
        assert (here / "proj" / name).read_text() == (examples_dir / name).read_text() == example_text(name)
        assert f"wrote proj/{name}" in r.out
    project = config.load_project(here / "proj" / "markercli.yaml")
    # the simulator's camera is sim_camera.yaml, so that detect never takes it for a real camera's calibration
    assert config.load_camera(here / "proj" / "sim_camera.yaml").width == 640
    assert project.path_for("camera") is None
    assert config.load_markers(project.require("markers")).dictionary == "DICT_6X6_250"


def test_init_keeps_existing_files_unless_forced(here, run_cli):
    assert run_cli("init").code == 0
    (here / "markers.yaml").write_text("size_m: 0.5\n")
    r = run_cli("init")
    assert r.code == 0
    assert "kept existing markers.yaml" in r.err
    assert (here / "markers.yaml").read_text() == "size_m: 0.5\n"
    r = run_cli("init", "--force")
    assert r.code == 0 and "wrote markers.yaml" in r.out
    assert (here / "markers.yaml").read_text() == example_text("markers.yaml")


def test_commands_run_in_an_initialised_folder(here, run_cli):
    """The starter markercli.yaml (its defaults too) is valid for the real commands."""
    assert run_cli("init").code == 0
    r = run_cli("gen", "marker", "--id", "7", "--size-mm", "40", "-o", "m.svg")
    assert r.code == 0, r.err


def test_init_into_a_file_is_exit_2(here, run_cli):
    (here / "afile").write_text("x")
    r = run_cli("init", "afile")
    assert r.code == 2
    assert r.err_lines == ["error: afile is a file, expected a folder"]


def test_bad_project_file_is_exit_2_one_line_per_problem(here, run_cli):
    (here / "markercli.yaml").write_text("camrea: cams/gopro.yaml\nworld: w.yaml\nmission: [1, 2]\n")
    r = run_cli("init", "sub")
    assert r.code == 2
    assert len(r.err_lines) == 2, r.err
    assert all(line.startswith("error: ") and "markercli.yaml: " in line for line in r.err_lines)
    assert any("camrea: unknown key" in line for line in r.err_lines)
    assert any("mission:" in line for line in r.err_lines)
    assert not (here / "sub").exists()


def test_project_defaults_for_unknown_command(here, run_cli):
    (here / "markercli.yaml").write_text("defaults:\n  genn marker: {dpi: 100}\n")
    r = run_cli("init", "sub")
    assert r.code == 2
    assert len(r.err_lines) == 1 and "defaults.genn marker: no such command" in r.err_lines[0]


def test_config_flag(here, run_cli):
    r = run_cli("--config", "nope.yaml", "init", "sub")
    assert r.code == 2
    assert r.err_lines == ["error: nope.yaml: project file not found (from --config)"]
    (here / "p.yaml").write_text("defaults:\n  gen marker: {dpi: 123}\n")
    r = run_cli("--config", "p.yaml", "gen", "marker", "--id", "1", "--size-mm", "20", "-o", "m.png")
    assert r.code == 0, r.err
    from PIL import Image

    with Image.open(here / "m.png") as im:
        assert im.info["dpi"] == pytest.approx((123, 123), abs=0.05)


def test_version_and_help(run_cli):
    r = run_cli("--version")
    assert r.code == 0 and r.out.strip() == f"markercli {__version__}"
    r = run_cli("--help")
    assert r.code == 0
    for cmd in ("init", "gen"):
        assert cmd in r.out
    r = run_cli("init", "--help")
    assert r.code == 0 and "--force" in r.out


def test_bad_config_file_through_a_command_is_exit_2(here, run_cli):
    """A command that loads a config file: one line per problem, file and field named."""
    (here / "bad.yaml").write_text("dictionary: DICT_6X6_25\nsize_m: -1\nsizemm: 3\n")
    r = run_cli("detect", "nothing.png", "--markers", "bad.yaml")
    assert r.code == 2
    assert len(r.err_lines) == 3, r.err
    assert r.err_lines[0].startswith("error: bad.yaml: dictionary: unknown dictionary 'DICT_6X6_25'")
    assert r.err_lines[1] == "error: bad.yaml: size_m: Input should be greater than 0"
    assert r.err_lines[2] == "error: bad.yaml: sizemm: unknown key (check the spelling)"
    r = run_cli("detect", "nothing.png", "--markers", "missing.yaml")
    assert r.code == 2 and r.err_lines == ["error: missing.yaml: markers file not found (from --markers)"]


def test_errors_say_where_a_name_or_value_came_from(here, run_cli):
    """A file named in markercli.yaml that is missing, or a bad value in its defaults, points at markercli.yaml."""
    (here / "markercli.yaml").write_text("camera: cams/none.yaml\ndefaults:\n  gen marker: {id: x}\n")
    (here / "photo.png").write_bytes(b"not reached")
    r = run_cli("detect", "photo.png")
    assert r.code == 2
    assert r.err_lines == [f"error: {here / 'cams/none.yaml'}: camera file not found (from 'camera:' in "
                           f"{here / 'markercli.yaml'})"]
    r = run_cli("gen", "marker", "--size-mm", "20")
    assert r.code == 2 and len(r.err_lines) == 1
    assert r.err_lines[0].startswith("error: Invalid value for '--id': ")
    assert r.err_lines[0].endswith(f"(the value comes from 'defaults:' in {here / 'markercli.yaml'})")
    assert not (here / "marker.pdf").exists()


def test_written_files_get_the_usual_permissions(here, run_cli):
    """Atomic writes go through mkstemp (0600); the result must be readable like a plain open()'s file."""
    import os

    mask = os.umask(0o022)
    try:
        assert run_cli("init").code == 0
        assert (here / "markers.yaml").stat().st_mode & 0o777 == 0o644
        (here / "markers.yaml").chmod(0o640)
        assert run_cli("init", "--force").code == 0
        assert (here / "markers.yaml").stat().st_mode & 0o777 == 0o640  # a replaced file keeps its mode
    finally:
        os.umask(mask)


def test_usage_errors_are_one_line_exit_2(here, run_cli):
    """click's own errors (missing/unknown option, bad value, a folder for a file) are one line, not a box."""
    r = run_cli("geolocate", "x.png", "--lon-deg", "1", "--alt-m", "3", "--heading-deg", "0")
    assert r.code == 2
    assert r.err_lines == ["error: Missing option '--lat-deg' / '--lat' (see 'markercli geolocate --help')"]
    r = run_cli("gen", "marker", "--id", "1")  # neither --size-mm nor --size-m
    assert r.code == 2 and len(r.err_lines) == 1 and "--size-mm MM" in r.err_lines[0]
    r = run_cli("gen", "marker", "--id", "x", "--size-mm", "3")
    assert r.code == 2 and len(r.err_lines) == 1 and "Invalid value for '--id'" in r.err_lines[0]
    r = run_cli("gen", "marker", "--id", "1", "--size-mm", "3", "-o", str(here))
    assert r.code == 2 and len(r.err_lines) == 1 and "is a directory" in r.err_lines[0]
    r = run_cli("nosuch")
    assert r.code == 2 and r.err_lines == ["error: No such command 'nosuch' (see 'markercli --help')"]
    assert list(here.iterdir()) == []
    assert run_cli("--help").code == 0


def test_starter_markers_and_world_agree_on_the_marker_size(here, run_cli):
    """`init` then `fly`: the starter markers.yaml must not contradict the starter world (fly warned 'off by x2')."""
    assert run_cli("init").code == 0
    markers = config.load_markers(here / "markers.yaml")
    world = load_world(here / "world.yaml")
    assert world.markers
    for wm in world.markers:
        if markers.is_wanted(wm.id):
            assert markers.size_of(wm.id) == pytest.approx(wm.size_m), wm.id


def test_help_lists_the_commands_in_workflow_order(run_cli):
    r = run_cli("--help")
    assert r.code == 0
    section = r.out.split("Commands:", 1)[1]
    listed = [ln.split()[0] for ln in section.splitlines() if ln.strip()]
    listed = [n for n in listed if n in ("init", "gen", "calibrate", "detect", "geolocate", "sim", "fly")]
    assert listed == ["init", "gen", "calibrate", "detect", "geolocate", "sim", "fly"], r.out


def test_help_works_even_with_a_broken_project_file(here, run_cli):
    """The project file is read before any subcommand: a typo in it made every `--help` fail too."""
    (here / "markercli.yaml").write_text("camrea: cams/gopro.yaml\n")
    for args in (["detect", "--help"], ["calibrate", "run", "-h"], ["--help"]):
        r = run_cli(*args)
        assert r.code == 0 and "Usage: markercli" in r.out, (args, r.err)
    r = run_cli("detect", "x.jpg")
    assert r.code == 2 and r.err_lines == [f"error: {here / 'markercli.yaml'}: camrea: unknown key (check the spelling)"]
