"""Issue 26 (items 2-5, 8): no input in the classes tiny, huge-header, unparseable, pipe, device or sparse
ends in a signal, a hang or a traceback; every refusal is one line and exit 2.

Each case runs the real CLI in a subprocess (a segfault or a blocked read must not take pytest with it)
with a timeout: a named pipe that blocked a read would hang forever, so the timeout is a hang detector,
not a speed test (it is generous because the test machine is shared). Big files are sparse.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from bad_files import png_bad_ancillary_crc, radiance_hdr, sparse_file

DATA = Path(__file__).resolve().parents[1] / "data"
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
#: a hang detector: every case here ends in well under a second of work
TIMEOUT_S = 60
GB = 1 << 30


def cli(cwd: Path, *args: str, timeout: float = TIMEOUT_S) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(Path(__file__).parents[2]),
                                                                      os.environ.get("PYTHONPATH")])))
    return subprocess.run([sys.executable, "-c", "from markercli.cli import run; run()", *map(str, args)],
                          cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)


def assert_one_line_refusal(p: subprocess.CompletedProcess, expect: str) -> None:
    """Exit 2, no traceback, and one error line (fly's progress lines before it are not errors)."""
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("error") or "Error" in ln or "error:" in ln]
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr
    assert len(errors) == 1 and errors[0].startswith("error: "), p.stderr
    assert expect in errors[0], errors[0]


@pytest.fixture
def ws(tmp_path):
    """A folder of bad files, a real photo, a calibration and the example configs."""
    shutil.copy(DATA / "detect" / "singlemarkersoriginal.jpg", tmp_path / "photo.jpg")
    shutil.copy(DATA / "detect" / "camera_tutorial.yaml", tmp_path / "cam.yaml")
    os.mkfifo(tmp_path / "fifo")
    sparse_file(tmp_path / "nul2g.yaml", 2 * GB)
    return tmp_path


# --- 26.2 / 23.1: images sized from the header OpenCV reads, before anything is decoded or read whole ---

IMAGE_CASES = [
    # (file name, how to make it, what the one line says)
    ("crc.png", lambda p: p.write_bytes(png_bad_ancillary_crc()), "header claims 225 MP (15000x15000 pixels)"),
    ("big.hdr", lambda p: p.write_bytes(radiance_hdr(13_500, 13_500)), "header claims 182 MP (13500x13500 pixels)"),
    ("zeros2g.png", lambda p: sparse_file(p, 2 * GB), "no image size in its header"),
    ("zeros4g.jpg", lambda p: sparse_file(p, 4 * GB), "no image size in its header"),
    ("tail4g.jpg", lambda p: sparse_file(p, 4 * GB, (DATA / "detect" / "singlemarkersoriginal.jpg").read_bytes()),
     "far more than the 640x480 image its header claims"),
]


@pytest.mark.parametrize("name,make,expect", IMAGE_CASES, ids=[c[0] for c in IMAGE_CASES])
@pytest.mark.parametrize("command", ["detect", "calibrate", "geolocate"])
def test_images_are_sized_from_their_header_before_decoding(ws, name, make, expect, command):
    make(ws / name)
    args = {"detect": ["detect", name],
            "calibrate": ["calibrate", name, "--chessboard", "9x6", "--square-mm", "20"],
            "geolocate": ["geolocate", name, "--camera", "cam.yaml", "--size-m", "0.05", "--lat-deg", "1",
                          "--lon-deg", "2", "--alt-m", "10", "--heading-deg", "0"]}[command]
    assert_one_line_refusal(cli(ws, *args), expect)


def test_a_small_radiance_image_is_still_read(ws):
    import cv2
    import numpy as np

    assert cv2.imwrite(str(ws / "small.hdr"), np.full((30, 40, 3), 0.5, np.float32))
    p = cli(ws, "detect", "small.hdr", "--json")
    assert p.returncode == 0, p.stderr
    assert '"width": 40, "height": 30' in p.stdout


# --- 26.3: no image is too small ---

TINY = [(1, 1), (2, 2), (3, 3), (4, 4), (4, 640), (640, 2), (7, 7)]


@pytest.mark.parametrize("dictionary", ["DICT_6X6_250", "tag36h11", "tagStandard41h12"])
def test_tiny_images_never_crash_and_a_folder_run_goes_on(ws, dictionary):
    import cv2
    import numpy as np

    folder = ws / "shots"
    folder.mkdir()
    for h, w in TINY:
        cv2.imwrite(str(folder / f"tiny_{h}x{w}.png"), np.full((h, w, 3), 200, np.uint8))
    shutil.copy(ws / "photo.jpg", folder / "zz_photo.jpg")  # sorted last: read after every tiny one
    p = cli(ws, "detect", "shots", "-d", dictionary, "--annotate", "out")
    assert p.returncode == 0, (p.returncode, p.stderr)
    assert f"{len(TINY) + 1} frames" in p.stderr
    if dictionary == "DICT_6X6_250":
        assert "zz_photo.jpg: 6 markers" in p.stdout
    p = cli(ws, "detect", "shots/tiny_1x1.png", "-d", dictionary, "--detector", "auto")
    assert p.returncode == 0 and "1 frame, 0 detections" in p.stderr, p.stderr


def test_tiny_images_never_crash_calibrate(ws):
    import cv2
    import numpy as np

    for h, w in TINY:
        cv2.imwrite(str(ws / f"tiny_{h}x{w}.png"), np.full((h, w), 200, np.uint8))
    p = cli(ws, "calibrate", *(f"tiny_{h}x{w}.png" for h, w in TINY), "--chessboard", "9x6", "--square-mm", "20")
    assert p.returncode in (1, 2) and "Traceback" not in p.stderr, (p.returncode, p.stderr)


# --- 26.4: config files that are pipes, devices or huge ---

SPECIAL = [("fifo", "a named pipe"), ("/dev/zero", "a device"), ("/dev/urandom", "a device"),
           ("nul2g.yaml", "too large")]
CONFIG_FLAGS = [
    ("markers", ["detect", "photo.jpg", "--markers", "{f}"]),
    ("camera", ["detect", "photo.jpg", "--camera", "{f}"]),
    ("project", ["--config", "{f}", "detect", "photo.jpg"]),
    ("mission", ["fly", "--mission", "{f}"]),
    ("world", ["sim", "--world", "{f}", "--duration-s", "1"]),
    ("study", ["sweep", "{f}", "--out", "o"]),
    ("camera", ["calibrate", "rescale", "{f}", "--size", "320x240"]),
    ("vehicle", ["detect", "photo.jpg", "--vehicle", "{f}"]),
    ("target", ["calibrate", "photo.jpg", "--target", "{f}"]),
    ("signing key", ["fly", "--signing-key", "{f}"]),
]


@pytest.mark.parametrize("special,expect", SPECIAL, ids=[s[0] for s in SPECIAL])
@pytest.mark.parametrize("kind,args", CONFIG_FLAGS, ids=[" ".join(a[:2]) for _, a in CONFIG_FLAGS])
def test_a_config_that_is_not_a_small_regular_file_is_refused_unread(ws, special, expect, kind, args):
    p = cli(ws, *(a.format(f=special) for a in args))
    assert_one_line_refusal(p, expect)
    assert f"{kind} " in p.stderr


def test_a_pipe_or_device_given_as_an_image_is_refused(ws):
    for name in ("fifo", "/dev/zero"):
        assert_one_line_refusal(cli(ws, "detect", name), "not a regular file")


# --- 26.5, 26.8: values and files that were accepted, crashed or ran silently ---

def _camera_with(ws, n: int) -> str:
    text = (ws / "cam.yaml").read_text()
    import yaml

    data = yaml.safe_load(text)
    data["distortion_coefficients"] = {"rows": 1, "cols": n, "data": [0.0] * n}
    (ws / f"cam{n}.yaml").write_text(yaml.safe_dump(data))
    return f"cam{n}.yaml"


@pytest.mark.parametrize("n", [2, 3, 6, 7])
def test_a_camera_file_with_a_distortion_length_opencv_refuses_is_refused(ws, n):
    cam = _camera_with(ws, n)
    assert_one_line_refusal(cli(ws, "detect", "photo.jpg", "--camera", cam, "--size-m", "0.05"),
                            f"distortion_coefficients: has {n} numbers")
    assert_one_line_refusal(cli(ws, "calibrate", "rescale", cam, "--size", "320x240"), "has {n} numbers".format(n=n))


def test_a_study_naming_such_a_camera_file_is_refused_before_any_run(ws):
    cam = _camera_with(ws, 2)
    (ws / "study.yaml").write_text(f"runs: 2\nseed: 7\ncamera: {cam}\nvary:\n  wind.speed_mps: {{choice: [0.0, 2.0]}}\n")
    assert_one_line_refusal(cli(ws, "sweep", "study.yaml", "--out", "o"), "distortion_coefficients: has 2 numbers")
    assert not (ws / "o").exists()


@pytest.mark.parametrize("n", [4, 5, 8])
def test_camera_files_with_opencvs_distortion_lengths_are_read(ws, n):
    p = cli(ws, "detect", "photo.jpg", "--camera", _camera_with(ws, n), "--size-m", "0.05", "--json")
    assert p.returncode == 0, p.stderr


VALUE_CASES = [
    (["calibrate", "photo.jpg", "--chessboard", "100000x6", "--square-mm", "20"],
     "--chessboard 100000x6: at most 250 x 250 inner corners"),
    (["calibrate", "photo.jpg", "--chessboard", "100000x100000", "--square-mm", "20"],
     "--chessboard 100000x100000: at most 250 x 250 inner corners"),  # one line for both sides, not two
    (["calibrate", "photo.jpg", "--charuco", "5x300", "--square-mm", "20", "--marker-mm", "10"],
     "--charuco 5x300: at most 250 x 250 squares"),
    (["sim", "--packet-loss", "nan"], "--packet-loss must be a finite number, got nan"),  # not "at most 0.9"
    (["fly", "--packet-loss", "nan"], "--packet-loss must be a finite number, got nan"),
    (["fly", "--speedup", "inf"], "--speedup must be a finite number, got inf"),
    (["detect", "photo.jpg", "--camera", "cam.yaml", "--size-m", "1e-308", "--json"],
     "--size-m 1e-308 is out of range: at least 0.001 metres (1 mm)"),  # it gave every distance as 0
    (["detect", "photo.jpg", "--camera", "cam.yaml", "--size-mm", "0.5"], "--size-mm 0.5 is out of range: at least 1 mm"),
    (["geolocate", "photo.jpg", "--camera", "cam.yaml", "--size-m", "1e-308", "--lat-deg", "1", "--lon-deg", "2",
      "--alt-m", "10", "--heading-deg", "0"], "--size-m 1e-308 is out of range: at least 0.001 metres"),
    (["sim", "--duration-s", "inf"], "--duration-s must be a finite number"),
    (["sim", "--duration-s", "1e308"], "--duration-s 1e+308 is out of range: at most 10,000,000 s"),
    (["detect", "photo.jpg", "--camera", "cam.yaml", "--size-m", "1e308", "--json"], "--size-m 1e+308 is out of range"),
    (["geolocate", "photo.jpg", "--camera", "cam.yaml", "--size-m", "0.05", "--lat-deg", "1", "--lon-deg", "2",
      "--alt-m", "1e308", "--heading-deg", "0"], "--alt-m 1e+308 is out of range"),
    (["geolocate", "photo.jpg", "--camera", "cam.yaml", "--size-m", "0.05", "--lat-deg", "1", "--lon-deg", "2",
      "--alt-m", "-1e308", "--heading-deg", "0"], "--alt-m -1e+308 is out of range"),
    (["geolocate", "photo.jpg", "--camera", "cam.yaml", "--size-m", "0.05", "--lat-deg", "1", "--lon-deg", "2",
      "--alt-m", "10", "--heading-deg", "1e308"], "--heading-deg 1e+308 is out of range"),
    (["calibrate", "photo.jpg", "--chessboard", "9x6", "--square-mm", "20", "--blur-ratio", "inf"],
     "--blur-ratio must be a finite number"),
    (["calibrate", "photo.jpg", "--chessboard", "9x6", "--square-mm", "20", "--duplicate-level", "inf"],
     "--duplicate-level must be a finite number"),
    (["geolocate", "photo.jpg", "--camera", "cam.yaml", "--size-m", "0.05", "--lat-deg", "1", "--lon-deg", "2",
      "--alt-m", "10", "--heading-deg", "0", "--geojson", "x.txt/"], "--geojson x.txt/: ends in '/'"),
    (["calibrate", "photo.jpg", "--chessboard", "9x6", "--square-mm", "20", "-o", "c.yaml/"], "-o c.yaml/: ends"),
    (["fly", "--sitl", "udpout:nonexistent.invalid:14550", "--camera-source", "sim"],
     "'nonexistent.invalid' is not an IPv4 address or a known host name"),
]


@pytest.mark.parametrize("args,expect", VALUE_CASES, ids=[f"{c[0][0]}: {c[1][:48]}" for c in VALUE_CASES])
def test_values_out_of_range_are_refused_in_one_line(ws, args, expect):
    assert_one_line_refusal(cli(ws, *args), expect)
    assert not (ws / "x.txt").exists() and not (ws / "c.yaml").exists()


@pytest.mark.parametrize("text", ["# nothing set\n", "{}\n"], ids=["comment", "empty mapping"])
@pytest.mark.parametrize("kind,args", [("world", ["sim", "--world", "{f}", "--duration-s", "1"]),
                                       ("mission", ["fly", "--mission", "{f}"]),
                                       ("study", ["sweep", "{f}", "--out", "o"])])
def test_empty_world_mission_and_study_files_are_refused(ws, kind, args, text):
    (ws / "empty.yaml").write_text(text)
    assert_one_line_refusal(cli(ws, *(a.format(f="empty.yaml") for a in args)), f"the {kind} file is empty")
    assert not (ws / "o").exists()


@pytest.mark.parametrize("source,args", [
    ("markers.yaml", ["detect", "photo.jpg", "--markers", "dup.yaml"]),
    ("world.yaml", ["sim", "--world", "dup.yaml", "--duration-s", "1"]),
    ("mission.yaml", ["fly", "--mission", "dup.yaml"]),
    ("study.yaml", ["sweep", "dup.yaml", "--out", "o"]),
])
def test_a_key_given_twice_is_refused_naming_it_and_its_lines(ws, source, args):
    lines = (EXAMPLES / source).read_text().splitlines()
    first = next(i for i, ln in enumerate(lines) if ln and not ln[0].isspace() and not ln.startswith("#"))
    key = lines[first].split(":")[0]
    text = "\n".join(lines) + f"\n{lines[first]}\n"
    (ws / "dup.yaml").write_text(text)
    assert_one_line_refusal(cli(ws, *args), f"key '{key}' given twice (lines {first + 1} and {len(lines) + 1})")


def test_a_key_given_twice_in_an_opencv_camera_file_is_refused(ws):
    text = (DATA / "config" / "tutorial_camera_charuco.yml").read_text()
    first = next(i for i, ln in enumerate(text.splitlines()) if ln.startswith("image_width:")) + 1
    (ws / "dup.yml").write_text(text.rstrip("\n") + "\nimage_width: 320\n")
    last = len((ws / "dup.yml").read_text().splitlines())
    for args in (["detect", "photo.jpg", "--camera", "dup.yml"], ["calibrate", "rescale", "dup.yml", "--size", "320x240"]):
        assert_one_line_refusal(cli(ws, *args), f"key 'image_width' given twice (lines {first} and {last})")


def test_yaml_merge_keys_are_not_keys_given_twice(ws):
    """`<<: *anchor` merges a mapping (a key beside it wins, as YAML says): not a duplicate key."""
    (ws / "mk.yaml").write_text("dictionary: DICT_6X6_250\nsize_m: 0.05\n"
                                "sizes_m:\n  <<: {40: 0.06, 98: 0.07}\n  98: 0.08\n")
    p = cli(ws, "detect", "photo.jpg", "--camera", "cam.yaml", "--markers", "mk.yaml", "--json")
    assert p.returncode == 0, p.stderr
    import json

    sizes = {d["id"]: d["size_m"] for d in json.loads(p.stdout)["detections"]}
    assert sizes[40] == 0.06 and sizes[98] == 0.08 and sizes[62] == 0.05


def test_a_study_refused_while_its_runs_are_checked_leaves_no_out_folder(ws):
    (ws / "neg.yaml").write_text("runs: 2\nseed: 7\nvary:\n  wind.speed_mps: {uniform: [-5.0, -1.0]}\n")
    p = cli(ws, "sweep", "neg.yaml", "--out", "o")
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert "run 0 (wind.speed_mps = " in p.stderr
    assert not (ws / "o").exists()


def test_json_never_holds_infinity_or_nan(ws):
    import json

    p = cli(ws, "detect", "photo.jpg", "--camera", "cam.yaml", "--size-m", "1000", "--json")
    assert p.returncode == 0, p.stderr
    for line in p.stdout.splitlines():
        json.loads(line, parse_constant=lambda c: pytest.fail(f"{c} in --json"))


def test_opencvs_own_log_lines_stay_off_stderr(ws):
    import cv2
    import numpy as np

    # (cut in half, this one makes libpng print "libpng error: PNG input buffer is incomplete" itself)
    cv2.imwrite(str(ws / "full.png"), (np.random.default_rng(0).random((200, 200, 3)) * 255).astype(np.uint8))
    data = (ws / "full.png").read_bytes()
    (ws / "cut.png").write_bytes(data[:len(data) // 2])
    p = cli(ws, "detect", "cut.png")
    assert_one_line_refusal(p, "cut.png: not a readable image")
    assert "libpng" not in p.stderr and "WARN" not in p.stderr


def _mount_tmpfs(folder: Path, size: str) -> bool:
    folder.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                          capture_output=True).returncode == 0


GEOLOCATE = ["geolocate", "photo.jpg", "--camera", "cam.yaml", "--size-m", "0.05", "--lat-deg", "1", "--lon-deg", "2",
             "--alt-m", "10", "--heading-deg", "0"]
FULL_DISK_CASES = [
    # (the command, the user's file the one line names)
    (["detect", "photo.jpg", "--annotate", "small/a.png"], "small/a.png"),
    ([*GEOLOCATE, "--geojson", "small/g.geojson"], "small/g.geojson"),
    (["calibrate", "rescale", "cam.yaml", "--size", "320x240", "-o", "small/c.yaml"], "small/c.yaml"),
    # a folder the command makes goes again when nothing could be written into it (the user's `small` stays)
    (["detect", "shots", "--annotate", "small/ann/deep"], "small/ann/deep/a.png"),
]


@pytest.mark.parametrize("args,shown", FULL_DISK_CASES, ids=[c[1] for c in FULL_DISK_CASES])
def test_a_full_disk_names_the_users_file(ws, args, shown):
    (ws / "shots").mkdir()
    for name in ("a.jpg", "b.jpg"):
        shutil.copy(ws / "photo.jpg", ws / "shots" / name)
    small = ws / "small"
    if not _mount_tmpfs(small, "64k"):
        pytest.skip("cannot mount a small tmpfs here")
    try:
        _fill(small)
        before = sorted(os.listdir(small))
        p = cli(ws, *args)
        assert_one_line_refusal(p, f"cannot write {shown}: No space left on device")
        assert sorted(os.listdir(small)) == before  # no hidden temporary file left behind
    finally:
        subprocess.run(["umount", str(small)], check=False)


def _fill(folder: Path) -> None:
    """Fill the file system of `folder` to the last byte."""
    try:
        with open(folder / "fill", "wb") as f:
            while True:
                f.write(b"\0" * 4096)
                f.flush()
    except OSError:
        pass


@pytest.mark.parametrize("args", [
    ["detect", "photo.jpg", "--json"],  # more than a buffer: the write itself fails
    ["detect", "photo.jpg", "--camera", "cam.yaml", "--size-m", "0.05"],  # a table
    ["detect", "tiny.png"],  # one short line: it fails when the buffer is flushed at the end
    ["--version"],
], ids=["detect --json", "detect table", "detect one line", "--version"])
def test_a_full_standard_output_is_one_line(ws, args):
    """`markercli detect IMAGE --json > /dev/full`: one line saying the standard output could not be
    written, exit 2 (it was `error: No space left on device`, exit 1)."""
    import cv2
    import numpy as np

    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full here")
    cv2.imwrite(str(ws / "tiny.png"), np.full((40, 40), 200, np.uint8))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(Path(__file__).parents[2]),
                                                                      os.environ.get("PYTHONPATH")])))
    with open("/dev/full", "w") as full:
        p = subprocess.run([sys.executable, "-c", "from markercli.cli import run; run()", *args], cwd=ws,
                           stdout=full, stderr=subprocess.PIPE, text=True, timeout=TIMEOUT_S, env=env)
    assert_one_line_refusal(p, "cannot write the standard output: No space left on device")
    assert "Exception ignored" not in p.stderr
