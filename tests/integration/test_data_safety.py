"""Issue 11: markercli never overwrites a file it did not make, never reads past a decompression bomb,
never lets two fly runs share a log folder.

Table-driven, per command: every refused case is exit 2, one line on stderr (``error: ...``, no
traceback) and every file that existed before is byte-identical (sha256) afterwards, with no file added.
Then the cases that must go on: skipped files listed, a command's own outputs replaced, --force.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from bad_files import bomb_png

from markercli.errors import InputError
from markercli.flight_log import FlightLog
from markercli.outputs import RECORD_NAME

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture
def ws(tmp_path, monkeypatch):
    """A user's folder: photos, calibration shots, config files, their own outputs, a bomb, bad links."""
    monkeypatch.chdir(tmp_path)
    shots = tmp_path / "shots"
    shots.mkdir()
    for i in (1, 2, 3):
        shutil.copy(DATA / "calibrate" / f"left0{i}.jpg", shots / f"left0{i}.jpg")
    shutil.copy(DATA / "detect" / "singlemarkersoriginal.jpg", "k.jpg")
    p = tmp_path / "p"
    p.mkdir()
    shutil.copy(DATA / "detect" / "gboriginal.jpg", p / "a.png")  # JPEG bytes named .png: decoders sniff
    shutil.copy(DATA / "detect" / "singlemarkersoriginal.jpg", p / "b.png")
    shutil.copy(DATA / "detect" / "camera_tutorial.yaml", "cam.yaml")
    shutil.copy(DATA / "detect" / "markers_single.yaml", "mk.yaml")
    shutil.copy(DATA / "detect" / "tutorial_dict.yml", "dict.yaml")
    shutil.copy(DATA.parent.parent / "examples" / "target.yaml", "tg.yaml")
    shutil.copy(DATA / "detect" / "camera_tutorial.yaml", "camera.yaml")  # a real calibration
    Path("markers.yaml").write_text("# edited by hand\ndictionary: DICT_6X6_250\nsize_m: 0.05\n")
    Path("user.yaml").write_text("mine: true\n")
    Path("user.png").write_bytes(b"not markercli's")
    Path("user.json").write_text("{}\n")
    Path("user.pdf").write_bytes(b"%PDF-1.4 the user's")
    Path("bomb.png").write_bytes(bomb_png())
    os.symlink("gone.png", "dangling.png")
    os.symlink("loop.png", "loop.png")
    os.symlink("shots/left03.jpg", "alias.jpg")
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "events.jsonl").write_text('{"user": "file"}\n')
    return tmp_path


def snapshot(root: Path) -> dict[str, str]:
    """Every entry under `root` -> sha256 of its bytes (a link: where it points; a folder: 'dir')."""
    snap = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            key = str(p.relative_to(root))
            if p.is_symlink():
                snap[key] = "-> " + os.readlink(p)
            elif p.is_dir():
                snap[key] = "dir"
            else:
                snap[key] = hashlib.sha256(p.read_bytes()).hexdigest()
    return snap


def assert_refused(run_cli, root: Path, args: list[str], expect: str) -> None:
    before = snapshot(root)
    r = run_cli(*args)
    assert r.code == 2, (r.code, r.err)
    assert len(r.err_lines) == 1, r.err
    assert r.err_lines[0].startswith("error: ") and expect in r.err_lines[0], r.err_lines
    assert "Traceback" not in r.err + r.out
    assert snapshot(root) == before  # every file byte-identical, none added (not even a record)


CAL = ["calibrate", "shots", "--chessboard", "9x6", "--square-mm", "25"]
CALIBRATE_CASES = {
    "output = input (-o onto a photo)": (CAL + ["-o", "shots/left01.jpg"], "is an input of this run"),
    "report = input": (CAL + ["-o", "c.yaml", "--report", "shots/left02.jpg"], "is an input of this run"),
    "output onto an input through a link": (CAL + ["-o", "alias.jpg"], "is an input of this run (shots/left03.jpg)"),
    "preview folder = input folder": (CAL + ["-o", "c.yaml", "--undistort-preview", "shots"], "is an input folder"),
    "existing user file": (CAL + ["-o", "user.yaml"], "exists and was not made by `markercli calibrate`"),
    "existing user report": (CAL + ["-o", "c.yaml", "--report", "user.png"], "not made by `markercli calibrate`"),
    "output = target file": (["calibrate", "shots", "--target", "tg.yaml", "-o", "tg.yaml"], "is an input"),
    "--force never writes onto an input": (CAL + ["-o", "shots/left01.jpg", "--force"], "is an input"),
    "decompression bomb named": (["calibrate", "bomb.png", "--chessboard", "9x6", "--square-mm", "25"],
                                 "bomb.png: header claims 10000 MP"),
    "dangling symlink named": (["calibrate", "dangling.png", "--chessboard", "9x6", "--square-mm", "25"],
                               "dangling.png: broken symbolic link"),
    "rescale onto its input": (["calibrate", "rescale", "camera.yaml", "--size", "320x240", "-o", "camera.yaml"],
                               "is an input of this run"),
    "rescale onto a user file": (["calibrate", "rescale", "camera.yaml", "--size", "320x240", "-o", "user.yaml"],
                                 "not made by `markercli calibrate rescale`"),
}

DET = ["--camera", "cam.yaml", "--markers", "mk.yaml"]
DETECT_CASES = {
    "output = input": (["detect", "k.jpg", *DET, "--annotate", "k.jpg"], "--annotate k.jpg: is an input"),
    "annotate folder = input folder": (["detect", "p", *DET, "--annotate", "p"], "--annotate p: is an input folder"),
    "annotated file lands on an input": (["detect", "p/a.png", "p/b.png", *DET, "--annotate", "p"],
                                         "--annotate p/a.png: is an input"),
    "one image onto another input": (["detect", "k.jpg", "p/a.png", *DET, "--annotate", "p"], "is an input"),
    "existing user file": (["detect", "k.jpg", *DET, "--annotate", "user.png"], "not made by `markercli detect`"),
    "decompression bomb": (["detect", "bomb.png", *DET], "bomb.png: header claims 10000 MP"),
    "dangling symlink": (["detect", "dangling.png", *DET], "dangling.png: broken symbolic link to gone.png"),
    "symlink loop": (["detect", "loop.png", *DET], "loop.png: symbolic link loop"),
}

GEO = ["--lat", "47.0", "--lon", "8.0", "--alt-m", "10", "--heading-deg", "0", *DET]
GEOLOCATE_CASES = {
    "output = input": (["geolocate", "k.jpg", *GEO, "--geojson", "k.jpg"], "--geojson k.jpg: is an input"),
    "output onto the camera file": (["geolocate", "k.jpg", *GEO, "--geojson", "cam.yaml"], "is an input"),
    "existing user file": (["geolocate", "k.jpg", *GEO, "--geojson", "user.json"],
                           "not made by `markercli geolocate`"),
    "decompression bomb": (["geolocate", "bomb.png", *GEO], "bomb.png: header claims 10000 MP"),
    "dangling symlink": (["geolocate", "dangling.png", *GEO], "broken symbolic link"),
}

GEN = ["gen", "marker", "--id", "7", "--size-mm", "30"]
GEN_CASES = {
    "YAML beside the output is a real camera.yaml": (GEN + ["-o", "camera.pdf"],
                                                     ("camera.yaml: exists and was not made by `markercli gen` "
                                                      "for camera.pdf")),
    "YAML beside the output is an edited markers.yaml": (GEN + ["-o", "markers.pdf"], "markers.yaml: exists"),
    "output = existing user file": (GEN + ["-o", "user.pdf"], "user.pdf: exists and was not made"),
    "YAML beside = the dictionary input": (["gen", "marker", "-d", "dict.yaml", "--id", "1", "--size-mm", "30",
                                            "-o", "dict.pdf"], "dict.yaml: is an input of this run"),
}


@pytest.mark.parametrize("case", CALIBRATE_CASES)
def test_calibrate_refuses(ws, run_cli, case):
    assert_refused(run_cli, ws, *CALIBRATE_CASES[case])


@pytest.mark.parametrize("case", DETECT_CASES)
def test_detect_refuses(ws, run_cli, case):
    assert_refused(run_cli, ws, *DETECT_CASES[case])


@pytest.mark.parametrize("case", GEOLOCATE_CASES)
def test_geolocate_refuses(ws, run_cli, case):
    assert_refused(run_cli, ws, *GEOLOCATE_CASES[case])


@pytest.mark.parametrize("case", GEN_CASES)
def test_gen_refuses(ws, run_cli, case):
    assert_refused(run_cli, ws, *GEN_CASES[case])


# ---------------------------------------------------------------------------
# what a command's own outputs, --force and folders may do
# ---------------------------------------------------------------------------


def test_the_project_file_is_an_input_of_every_command(ws, run_cli):
    Path("markercli.yaml").write_text("# the project\nmarkers: mk.yaml\n")
    assert_refused(run_cli, ws, GEN + ["-o", "markercli.pdf", "--force"], "markercli.yaml: is an input of this run")
    assert_refused(run_cli, ws, ["geolocate", "k.jpg", *GEO, "--geojson", "markercli.yaml", "--force"],
                   "is an input of this run")


def test_gen_replaces_only_its_own_unchanged_yaml(ws, run_cli):
    assert run_cli(*GEN, "-o", "m.pdf").code == 0
    assert run_cli(*GEN, "-o", "m.pdf").code == 0  # its own, unchanged: a re-run replaces it
    # the same YAML name for another output is not "its own": m.pdf's YAML would be lost
    assert_refused(run_cli, ws, ["gen", "chessboard", "-o", "m.png"], "m.yaml: exists and was not made by "
                   "`markercli gen` for m.png")
    Path("m.yaml").write_text(Path("m.yaml").read_text().replace("size_m: 0.03", "size_m: 0.0305"))
    assert_refused(run_cli, ws, GEN + ["-o", "m.pdf"], "m.yaml: was changed since `markercli gen` wrote it")
    r = run_cli(*GEN, "-o", "m.pdf", "--force")
    assert r.code == 0 and "size_m: 0.03\n" in Path("m.yaml").read_text()


def test_gen_after_init_keeps_the_edited_markers_yaml(ws, run_cli, tmp_path):
    proj = tmp_path / "proj"
    assert run_cli("init", str(proj)).code == 0
    assert (proj / "sim_camera.yaml").exists() and not (proj / "camera.yaml").exists()
    assert_refused(run_cli, ws, GEN + ["-o", str(proj / "markers.pdf")], "was not made by `markercli gen`")


def test_init_keeps_every_existing_file(ws, run_cli):
    before = snapshot(ws)
    r = run_cli("init")
    assert r.code == 0
    assert "kept existing markers.yaml" in r.err and "kept existing camera.yaml" not in r.err
    after = snapshot(ws)
    assert {k: v for k, v in after.items() if k in before} == before


def test_force_replaces_a_user_file_but_never_an_input(ws, run_cli):
    r = run_cli("detect", "k.jpg", *DET, "--annotate", "user.png", "--force")
    assert r.code == 0, r.err
    assert Path("user.png").read_bytes()[:4] == b"\x89PNG"
    r = run_cli("detect", "k.jpg", *DET, "--annotate", "user.png")  # now detect's own: replaced
    assert r.code == 0, r.err


def test_detect_lists_bad_files_in_folders_and_goes_on(ws, run_cli):
    shutil.copy("bomb.png", "p/bomb.png")
    os.symlink("nowhere.png", "p/dangling.png")
    os.symlink("loop.png", "p/loop.png")
    before = snapshot(ws)
    r = run_cli("detect", "p", "--markers", "mk.yaml", "--annotate", "out")
    assert r.code == 0, r.err
    assert "skipped 3 unreadable files:" in r.err
    assert "p/bomb.png: header claims 10000 MP" in r.err
    assert "p/dangling.png: broken symbolic link to nowhere.png" in r.err and "p/loop.png: symbolic link loop" in r.err
    assert "Traceback" not in r.err
    assert sorted(p.name for p in Path("out").iterdir()) == [RECORD_NAME, "a.png", "b.png"]
    assert {k: v for k, v in snapshot(ws).items() if not k.startswith("out")} == before


def test_annotate_file_name_onto_an_existing_folder(ws, run_cli):
    Path("a.png").mkdir()
    r = run_cli("detect", "k.jpg", *DET, "--annotate", "a.png")
    assert r.code == 0, r.err
    assert (ws / "a.png" / "k.png").is_file()


def test_calibrate_reruns_lists_bad_files_and_skips_its_own_outputs(ws, run_cli):
    for i in (4, 5, 6):
        shutil.copy(DATA / "calibrate" / f"left0{i}.jpg", ws / "shots")
    (ws / "shots" / "bomb.png").write_bytes(bomb_png())
    os.symlink("gone.jpg", ws / "shots" / "dangling.jpg")
    photos = {k: v for k, v in snapshot(ws / "shots").items()}
    args = CAL + ["-o", "shots/camera.yaml", "--report", "shots/report.png", "--min-views", "3"]
    r = run_cli(*args)
    assert r.code == 0, r.err
    assert "bomb.png" in r.err and "header claims" in r.err and "dangling.jpg" in r.err
    r = run_cli(*args)  # its own camera.yaml and report.png in the input folder: replaced, not read
    assert r.code == 0, r.err
    assert "report.png" not in r.err and "camera.yaml" not in r.err.replace("wrote", "")
    after = snapshot(ws / "shots")
    assert {k: after[k] for k in photos} == photos


# ---------------------------------------------------------------------------
# fly: one run per log folder
# ---------------------------------------------------------------------------


def test_log_folder_is_locked_between_threads(tmp_path):
    first = FlightLog(tmp_path / "log")
    errors = []

    def second():
        try:
            FlightLog(tmp_path / "log")
        except InputError as exc:
            errors.append(str(exc))

    t = threading.Thread(target=second)
    t.start()
    t.join()
    assert len(errors) == 1 and "another markercli fly run is writing its logs there" in errors[0]
    first.close()


_HOLDER = """
import sys
from markercli.flight_log import FlightLog
log = FlightLog(sys.argv[1])
log.event({"state": "HOLDER"})
print("ready", flush=True)
sys.stdin.read()
log.close()
"""


@pytest.fixture
def fly_here(ws, monkeypatch):
    """Fly from a folder of its own (the user's markers.yaml in `ws` is not the simulated world's)."""
    (ws / "flyhere").mkdir()
    monkeypatch.chdir(ws / "flyhere")
    return ws


def test_second_fly_on_a_log_folder_in_use_is_refused(fly_here, run_cli):
    """A real second process holds the folder (as a running `markercli fly` does); fly in this one refuses
    at once with one line, and the first run's files are untouched and complete afterwards."""
    ws = fly_here
    folder = ws / "shared"
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(folder)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "ready"
        assert_refused(run_cli, ws, ["fly", "--log-dir", str(folder)],
                       "another markercli fly run is writing its logs there; give another --log-dir")
    finally:
        holder.communicate("", timeout=30)
    assert holder.returncode == 0
    assert (folder / "events.jsonl").read_text() == '{"state":"HOLDER"}\n'
    assert sorted(p.name for p in folder.iterdir()) == ["detections.jsonl", "events.jsonl", "telemetry.jsonl"]


def test_fly_log_folder_with_a_users_file_is_refused(fly_here, run_cli):
    assert_refused(run_cli, fly_here, ["fly", "--log-dir", "../logs"], "logs: already holds events.jsonl")


def test_the_simulators_camera_is_never_taken_silently_for_a_real_one(tmp_path, monkeypatch, run_cli):
    monkeypatch.chdir(tmp_path)
    assert run_cli("init").code == 0
    shutil.copy(DATA / "calibrate" / "left01.jpg", "photo.jpg")  # 640x480, the simulator's size too
    r = run_cli("detect", "photo.jpg")
    assert r.code == 0 and "sim_camera" not in r.err and "no camera calibration" in r.err  # not picked up
    shutil.copy("sim_camera.yaml", "camera.yaml")  # as an older `markercli init` wrote it
    r = run_cli("detect", "photo.jpg")
    assert r.code == 0
    assert "camera.yaml is the simulator's camera (camera_name sim_down)" in r.err
