"""`markercli detect` / `geolocate` / `gen` with AprilTag families, detector choice,
markers without a size, and the reason an image gave no markers (real photos)."""

import json
from pathlib import Path

import cv2
import pytest

from markercli.cli import main

DATA = Path(__file__).resolve().parents[1] / "data" / "detect"
APRIL = DATA / "apriltag"
PHOTO = APRIL / "test_image_multiple_01.png"
CAM = APRIL / "camera_multiple.yaml"


def run(capsys, *args):
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_tag36h11_photo_json_has_the_detector_fields(capsys):
    code, out, err = run(capsys, "detect", PHOTO, "--camera", CAM, "--markers", APRIL / "markers.yaml", "--json")
    assert code == 0, err
    (frame,) = [json.loads(line) for line in out.splitlines()]
    dets = frame["detections"]
    assert {d["id"] for d in dets} >= {85, 144}
    for d in dets:
        assert d["dictionary"] == "tag36h11" and d["backend"] == "apriltag" and d["refined"] is True
        assert d["hamming"] == 0 and d["decision_margin"] > 0 and d["pose_ambiguous"] in (True, False)
        assert 0.05 < d["distance_m"] < 3.0


@pytest.mark.parametrize("name", ["tag36h11", "DICT_APRILTAG_36h11", "36h11"])
def test_both_backends_and_every_spelling(capsys, name):
    ids = {}
    for backend in ("apriltag", "opencv"):
        code, out, err = run(capsys, "detect", PHOTO, "--dictionary", name, "--detector", backend, "--json")
        assert code == 0, err
        ids[backend] = {d["id"] for d in json.loads(out)["detections"]}
    assert ids["opencv"] <= ids["apriltag"] and len(ids["opencv"]) >= 4


def test_nothing_found_says_why(capsys):
    code, out, err = run(capsys, "detect", PHOTO, "--dictionary", "DICT_6X6_250")
    assert code == 0
    assert "no markers" in out
    line = next(x for x in err.splitlines() if "0 markers of DICT_6X6_250" in x)
    assert "candidate(s) rejected" in line and "decode as tag36h11 (ids 85, 144)" in line


@pytest.mark.parametrize("args,expect", [
    (["--detector", "fastest"], "--detector fastest: expected one of auto, opencv, apriltag"),
    (["--preset", "tiny"], "--preset tiny: expected one of default, small, fast"),
    (["--dictionary", "tagStandard41h12", "--detector", "opencv"], "OpenCV has no tagStandard41h12"),
    (["--dictionary", "DICT_4X4_50", "--detector", "apriltag"], "AprilTag families only"),
])
def test_bad_detector_choices_are_one_line(capsys, args, expect):
    code, out, err = run(capsys, "detect", PHOTO, *args)
    assert code == 2
    assert expect in err and "Traceback" not in err
    (line,) = [x for x in err.splitlines() if not x.startswith("note:")]  # one line besides notes
    assert line.startswith("error:")


@pytest.mark.parametrize("content", ["dictionary: tag36h11\n", "# nothing but a comment\n", ""])
def test_markers_file_without_size_gives_no_metric_pose(capsys, tmp_path, content):
    mk = tmp_path / "markers.yaml"
    mk.write_text(content)
    args = ["detect", PHOTO, "--camera", CAM, "--markers", mk, "--json"]
    if "tag36h11" not in content:
        args += ["--dictionary", "tag36h11"]
    code, out, err = run(capsys, *args)
    assert code == 0, err
    dets = json.loads(out)["detections"]
    assert dets and all(d["distance_m"] is None and d["tvec"] is None for d in dets)
    assert err.count(f"{mk} has no size_m") == 1


def test_geolocate_refuses_without_a_size(capsys, tmp_path):
    mk = tmp_path / "markers.yaml"
    mk.write_text("dictionary: tag36h11\n")
    code, out, err = run(capsys, "geolocate", PHOTO, "--camera", CAM, "--markers", mk, "--lat", "0", "--lon", "0",
                         "--alt-m", "1", "--heading-deg", "0")
    assert code == 2 and "size is unknown" in err and "Traceback" not in err


@pytest.mark.parametrize("family", ["tagStandard41h12", "tagCircle21h7", "tag36h11"])
def test_gen_then_detect_reads_the_marker_upright(capsys, tmp_path, family):
    out_png = tmp_path / "m.png"
    code, _, err = run(capsys, "gen", "marker", "--dictionary", family, "--id", "7", "--size-mm", "50", "-o", out_png,
                       "--dpi", "200")
    assert code == 0, err
    code, out, err = run(capsys, "detect", out_png, "--markers", tmp_path / "m.yaml", "--json")
    assert code == 0, err
    (d,) = json.loads(out)["detections"]
    assert d["id"] == 7 and d["dictionary"] == family
    (u0, v0), (u1, v1), (u2, v2), (u3, v3) = d["corners_px"]
    assert u0 < u1 and v0 < v3 and abs(v0 - v1) < 1 and abs(u0 - u3) < 1  # corner 0 top-left, upright
    assert u1 - u0 == pytest.approx(50 * 200 / 25.4, abs=2.0)  # size_m = AprilTag's tag_size
    img = cv2.imread(str(out_png), cv2.IMREAD_GRAYSCALE)
    assert img is not None


def test_fly_refuses_a_markers_file_without_size(capsys, tmp_path):
    mk = tmp_path / "markers.yaml"
    mk.write_text("dictionary: DICT_6X6_250\ntarget_ids: [7]\n")
    code, out, err = run(capsys, "fly", "--markers", mk, "--log-dir", tmp_path / "logs")
    assert code == 2 and "fly cannot fly to a marker of unknown size" in err and "Traceback" not in err
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize("family", ["tag36h11", "tagStandard41h12", "tagCircle21h7"])
def test_simulator_draws_apriltags_like_the_official_images(family):
    """A world with an AprilTag family (what `fly`'s embedded simulator renders):
    the detector finds it at its true offset and with the right heading change."""
    import math

    import numpy as np

    from markercli import frames
    from markercli.config import MarkersConfig
    from sim.config import load_world
    from markercli.detect import MarkerDetector
    from sim.camera import SimCamera
    from sim.world import T_ned_marker

    base = load_world("examples/world.yaml")
    m = base.markers[0].model_copy(update={"dictionary": family, "id": 3, "yaw_deg": 30.0})
    world = base.model_copy(update={"markers": [m], "distractors": []})
    cam = SimCamera(world, renderer="fast")
    try:
        p = np.array([m.north_m + 0.3, m.east_m - 0.2, -4.0])
        R = frames.R_ned_body_from_attitude(0.0, 0.0, math.radians(-20.0))
        (d,) = MarkerDetector(MarkersConfig(dictionary=family, size_m=m.size_m), cam.camera_model(),
                              cam.vehicle).detect(cam.render(p, R), attitude_rad=(0.0, 0.0))
    finally:
        cam.close()
    offset = R.T @ (T_ned_marker(m)[:3, 3] - p)
    assert d.id == 3 and np.linalg.norm(d.marker_offset_frd_m - offset) < 0.02 * np.linalg.norm(offset)
    assert d.yaw_to_align_deg == pytest.approx(30.0 - (-20.0), abs=2.0)
