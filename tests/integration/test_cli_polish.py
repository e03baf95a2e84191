"""Issue 15, a newcomer never stumbles: one naming scheme for options, help that reads like a person wrote it,
messages with the right plurals and units, Ctrl-C that says so."""

from __future__ import annotations

import json
import re
import shutil

import cv2
import numpy as np
import pytest

from markercli import config
from sim.config import WorldConfig

COMMANDS = [["init"], ["gen", "marker"], ["gen", "chessboard"], ["gen", "charuco"], ["calibrate", "run"],
            ["calibrate", "rescale"], ["geolocate"], ["sim"]]


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("cmd", COMMANDS, ids=" ".join)
def test_help_has_no_type_placeholders(cmd, run_cli):
    r = run_cli(*cmd, "--help")
    assert r.code == 0
    for bad in ("<bool>", "<float>", "<int>", "<str>", "<path>", "<file>", "<dir>", "list[str]", "{", "range>"):
        assert bad not in r.out, (bad, r.out)
    usage = r.out.splitlines()[0]
    assert re.fullmatch(r"Usage: markercli [a-z ]+ \[OPTIONS\]( \[?[A-Z]+(\.\.\.)?\]?)?", usage), usage


def test_metavars_name_the_unit_or_what_to_type(run_cli):
    out = run_cli("geolocate", "--help").out
    for piece in ("--lat-deg, --lat DEG", "--alt-m M", "--heading-deg DEG", "--camera FILE", "--size-mm MM",
                  "--size-m M", "--geojson FILE"):
        assert piece in out
    out = run_cli("sim", "--help").out
    for piece in ("--out CONNECTION", "--record DIR", "--duration-s S", "--speedup FACTOR", "0.05 to 200"):
        assert piece in out
    out = run_cli("sweep", "--help").out  # sweep's --out is a folder (it was labelled CONNECTION, as sim's)
    for piece in ("--out DIR", "--workers N", "--max-runs N"):
        assert piece in out
    assert "CONNECTION" not in out
    out = run_cli("calibrate", "run", "--help").out
    for piece in ("Usage: markercli calibrate run [OPTIONS] INPUT...", "--chessboard COLSxROWS", "--every N",
                  "-o, --output FILE", "--undistort-preview DIR", "-d, --dictionary NAME"):
        assert piece in out


def test_first_lines_are_imperative(run_cli):
    for cmd in COMMANDS:
        doc = run_cli(*cmd, "--help").out.split("\n\n")[1].strip()
        assert doc.split()[0] in ("Write", "Make", "Calibrate", "Rescale", "Locate", "Run"), (cmd, doc)


# ---------------------------------------------------------------- lengths: mm and m, the same names everywhere


def test_gen_takes_metres_too_and_writes_the_same_file(here, run_cli):
    assert run_cli("gen", "marker", "--id", "3", "--size-mm", "140", "-o", "a.svg").code == 0
    assert run_cli("gen", "marker", "--id", "3", "--size-m", "0.14", "-o", "b.svg").code == 0
    assert (here / "a.svg").read_bytes() == (here / "b.svg").read_bytes()
    assert config.load_markers(here / "b.yaml").size_m == 0.14
    assert run_cli("gen", "chessboard", "--square-m", "0.02", "-o", "c.svg").code == 0
    assert config.load_target(here / "c.yaml").square_size_m == 0.02


@pytest.mark.parametrize("args,words", [
    (["gen", "marker", "--id", "1", "--size-mm", "140", "--size-m", "0.14"], "not both"),
    (["gen", "marker", "--id", "1", "--size-m", "-1"], "--size-m must be a positive number of metres"),
    (["gen", "marker", "--id", "1"], "--size-mm MM"),
    (["gen", "charuco", "--square-mm", "30", "--square-m", "0.03"], "not both"),
    (["calibrate", "x.png", "--chessboard", "9x6", "--square-mm", "20", "--square-m", "0.02"], "not both"),
    (["geolocate", "x.png", "--lat-deg", "1", "--lon-deg", "2", "--alt-m", "3", "--heading-deg", "0",
      "--size-mm", "100", "--size-m", "0.1"], "not both"),
])
def test_two_spellings_of_one_length_are_one_clear_line(here, run_cli, args, words):
    r = run_cli(*args)
    assert r.code == 2 and len(r.err_lines) == 1 and words in r.err_lines[0], r.err
    assert [p.name for p in here.iterdir()] == []


def test_a_length_in_project_defaults_gives_way_to_the_command_line(here, run_cli):
    (here / "markercli.yaml").write_text("defaults:\n  gen marker: {size_mm: 50}\n")
    r = run_cli("gen", "marker", "--id", "1", "--size-m", "0.06", "-o", "m.svg")
    assert r.code == 0, r.err
    assert config.load_markers(here / "m.yaml").size_m == 0.06
    r = run_cli("gen", "marker", "--id", "1", "-o", "n.svg")
    assert config.load_markers(here / "n.yaml").size_m == 0.05


def test_charuco_one_length_keeps_the_default_ratio(here, run_cli):
    r = run_cli("gen", "charuco", "--square-mm", "30", "-o", "c.svg")
    assert r.code == 0 and "marker 22.286 mm" in r.err
    t = config.load_target(here / "c.yaml")
    assert (t.squares_x, t.squares_y, t.square_size_m) == (5, 7, 0.03)


# ---------------------------------------------------------------- renamed options keep their old names


def _sim_frame(tmp_path):
    """A rendered frame of the simulator's camera over a 0.4 m marker, 4 m up, and its camera file."""
    from markercli.project_init import example_text
    from sim.camera import SimCamera
    import yaml
    from markercli import frames

    world = config.parse_model(WorldConfig, yaml.safe_load(example_text("world.yaml")), "world")
    m = world.markers[0]
    cam = SimCamera(world)
    try:
        img = cam.render(np.array([m.north_m, m.east_m, -4.0]), frames.R_ned_body_from_attitude(0, 0, 0))
        cam.write_camera_yaml(tmp_path / "cam.yaml")
    finally:
        cam.close()
    cv2.imwrite(str(tmp_path / "view.png"), img)
    return world


def test_geolocate_lat_lon_old_and_new_names_agree(here, run_cli):
    world = _sim_frame(here)
    (here / "mk.yaml").write_text(f"dictionary: {world.markers[0].dictionary or 'DICT_6X6_250'}\nsize_m: "
                                  f"{world.markers[0].size_m}\n")
    common = ["view.png", "--camera", "cam.yaml", "--markers", "mk.yaml", "--alt-m", "4", "--heading-deg", "0",
              "--json"]
    new = run_cli("geolocate", *common, "--lat-deg", "-35.3", "--lon-deg", "149.1")
    old = run_cli("geolocate", *common, "--lat", "-35.3", "--lon", "149.1")
    assert new.code == 0 and old.code == 0, new.err + old.err
    assert json.loads(new.out)["markers"] == json.loads(old.out)["markers"]
    # and as names in the project's defaults, old and new
    for key in ("lat", "lat_deg"):
        (here / "markercli.yaml").write_text(f"defaults:\n  geolocate: {{{key}: -35.3, lon: 149.1}}\n")
        r = run_cli("geolocate", *common)
        assert r.code == 0, r.err
        assert json.loads(r.out)["markers"] == json.loads(new.out)["markers"]


def test_rescale_output_defaults_beside_the_input(here, run_cli, data_dir):
    cams = here / "cams"
    cams.mkdir()
    shutil.copy(data_dir / "calibrate" / "tutorial_camera_charuco.yml", cams / "cam.yml")
    cam = config.load_camera(cams / "cam.yml")
    w, h = cam.width * 2, cam.height * 2
    r = run_cli("calibrate", "rescale", "cams/cam.yml", "--size", f"{w}x{h}")
    assert r.code == 0, r.err
    out = cams / f"cam_{w}x{h}.yaml"
    assert f"wrote {out.relative_to(here)}" in r.out
    assert config.load_camera(out).width == w
    assert run_cli("calibrate", "rescale", "cams/cam.yml", "--size", f"{w}x{h}").code == 0  # its own file
    out.write_text(out.read_text() + "# edited\n")
    r = run_cli("calibrate", "rescale", "cams/cam.yml", "--size", f"{w}x{h}")
    assert r.code == 2 and "not overwritten" in r.err


@pytest.mark.parametrize("args,words", [
    (["--speedup", "0.01"], "greater than or equal to 0.05"),
    (["--speedup", "500"], "less than or equal to 200"),
    (["--speedup", "nan"], "--speedup"),
    (["--packet-loss", "0.95"], "less than or equal to 0.9"),
    (["--packet-loss", "-0.1"], "greater than or equal to 0"),
])
def test_sim_ranges_are_those_of_fly(here, run_cli, args, words):
    r = run_cli("sim", *args)
    assert r.code == 2 and len(r.err_lines) == 1 and words in r.err_lines[0], r.err


def test_fly_and_sim_speedup_and_packet_loss_ranges_match(run_cli):
    def ranges(cmd):
        text = " ".join(run_cli(cmd, "--help").out.split())
        found = {}
        for name in ("speedup", "packet-loss"):
            m = re.search(rf"--{name}\b.*?\[(?:default: [^;\]]*; )?([-\d.]+)(?:<=x<=| to )([-\d.]+)\]", text)
            found[name] = (float(m.group(1)), float(m.group(2)))
        return found

    assert ranges("sim") == ranges("fly") == {"speedup": (0.05, 200.0), "packet-loss": (0.0, 0.9)}


def test_ranges_and_defaults_read_as_words(run_cli):
    out = " ".join(run_cli("sim", "--help").out.split())
    assert "[default: 1; 0.05 to 200]" in out and "x<=" not in out
    out = " ".join(run_cli("calibrate", "run", "--help").out.split())
    assert "[default: 10; at least 1]" in out and "[default: 0.5; at least 0]" in out


# ---------------------------------------------------------------- messages


def test_one_image_is_singular(here, run_cli, data_dir):
    shutil.copy(data_dir / "calibrate" / "left01.jpg", here / "one.jpg")
    r = run_cli("calibrate", "one.jpg", "--chessboard", "7x5", "--square-mm", "20", "--min-views", "3")
    assert r.code == 2
    assert "1 images" not in r.err and "not found in the image" in r.err


def test_ctrl_c_in_calibrate_says_so_and_exits_130(here, run_cli, data_dir, monkeypatch):
    from markercli import calibrate

    for name in ("left01.jpg", "left02.jpg"):
        shutil.copy(data_dir / "calibrate" / name, here / name)

    def interrupted(self, gray):
        raise KeyboardInterrupt

    monkeypatch.setattr(calibrate.Detector, "detect", interrupted)
    r = run_cli("calibrate", ".", "--chessboard", "9x6", "--square-mm", "25", "-o", "cam.yaml")
    assert r.code == 130
    assert "interrupted: stopped by Ctrl-C" in r.err
    assert not (here / "cam.yaml").exists()


def test_video_times_are_rounded_to_the_microsecond(tmp_path):
    from markercli.sources import open_inputs

    path = tmp_path / "v.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    for k in range(12):
        vw.write(np.full((48, 64, 3), 20 * k, np.uint8))
    vw.release()
    times = [f.t_s for f in open_inputs([str(path)])]
    assert all(t is not None and t == round(t, 6) and len(json.dumps(t)) <= 9 for t in times), times
    assert times[3] == pytest.approx(0.1, abs=1e-6)
