"""`markercli detect` and `markercli geolocate`, run as the real command (in-process)."""

import json
import math
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from markercli.outputs import RECORD_NAME

from marker_scenes import SceneMarker, distorted_camera, flight_path, marker_planes, render_scene  # noqa: E402

from markercli import geodesy  # noqa: E402
from markercli.cli import main  # noqa: E402
from markercli.config import save_camera  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data" / "detect"
PHOTO = DATA / "singlemarkersoriginal.jpg"
CAM_TUT = DATA / "camera_tutorial.yaml"
MK_SINGLE = DATA / "markers_single.yaml"
GOLD_IDS = {40, 98, 62, 23, 124, 203}
LAT, LON = -35.363261, 149.165230


def run(capsys, *args):
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def jsonl(text):
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def test_detect_json_contract(capsys):
    code, out, err = run(capsys, "detect", PHOTO, "--camera", CAM_TUT, "--markers", MK_SINGLE, "--json")
    assert code == 0, err
    (frame,) = jsonl(out)
    assert frame["source"] == str(PHOTO) and frame["frame"] == 0
    assert (frame["width"], frame["height"]) == (640, 480)
    assert {d["id"] for d in frame["detections"]} == GOLD_IDS
    for d in frame["detections"]:
        for key in ("id", "dictionary", "corners_px", "rvec", "tvec", "reprojection_error_px", "distance_m",
                    "marker_offset_frd_m", "bearing_deg", "yaw_to_align_deg", "euler_zyx_deg",
                    "quaternion_wxyz", "ambiguity"):
            assert d[key] is not None, key
        assert len(d["corners_px"]) == 4 and all(len(c) == 2 for c in d["corners_px"])
        assert set(d["euler_zyx_deg"]) == {"yaw", "pitch", "roll"}
        assert -180.0 < d["yaw_to_align_deg"] <= 180.0
        assert d["distance_m"] == pytest.approx(np.linalg.norm(d["tvec"]), abs=1e-4)


def test_detect_table_and_no_camera_note(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no markercli.yaml / camera.yaml here
    code, out, err = run(capsys, "detect", PHOTO, "--markers", MK_SINGLE)
    assert code == 0
    assert "pose needs a calibration" in err
    for i in GOLD_IDS:
        assert f"id {i}:" in out
    code, out, err = run(capsys, "detect", PHOTO, "--markers", MK_SINGLE, "--json")
    d = jsonl(out)[0]["detections"][0]
    assert d["tvec"] is None and d["marker_offset_frd_m"] is None and len(d["corners_px"]) == 4
    code, out, err = run(capsys, "detect", PHOTO, "--camera", CAM_TUT, "--markers", MK_SINGLE)
    assert code == 0 and "bearing" in out and "203" in out


def test_project_discovery(capsys, tmp_path, monkeypatch):
    shutil.copy(CAM_TUT, tmp_path / "cam.yaml")
    shutil.copy(MK_SINGLE, tmp_path / "markers.yaml")
    (tmp_path / "markercli.yaml").write_text("camera: cam.yaml\n")
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, "detect", PHOTO, "--json")
    assert code == 0, err
    d = jsonl(out)[0]["detections"]
    assert {x["id"] for x in d} == GOLD_IDS and all(x["size_m"] == 0.05 and x["tvec"] for x in d)


def test_folder_with_bad_files_goes_on(capsys, tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    shutil.copy(PHOTO, folder / "a.jpg")
    (folder / "b_broken.jpg").write_bytes(PHOTO.read_bytes()[:200])
    (folder / "c_empty.png").write_bytes(b"")
    (folder / "notes.txt").write_text("not an image")
    code, out, err = run(capsys, "detect", folder, "--json", "--markers", MK_SINGLE)
    assert code == 0, err
    frames = jsonl(out)
    assert [Path(f["source"]).name for f in frames] == ["a.jpg"]
    assert "skipped 2 unreadable files" in err and "b_broken.jpg" in err and "c_empty.png" in err
    assert "notes.txt" not in err
    # only bad files: an error
    (folder / "a.jpg").unlink()
    code, out, err = run(capsys, "detect", folder, "--markers", MK_SINGLE)
    assert code == 2 and "no readable images" in err


def test_glob(capsys, tmp_path):
    for name in ("x1.jpg", "x2.jpg"):
        shutil.copy(PHOTO, tmp_path / name)
    code, out, err = run(capsys, "detect", str(tmp_path / "x*.jpg"), "--json", "--markers", MK_SINGLE)
    assert code == 0 and len(jsonl(out)) == 2
    code, out, err = run(capsys, "detect", str(tmp_path / "nothing*.png"))
    assert code == 2 and "matches no files" in err


@pytest.mark.parametrize("case", ["missing", "corrupt", "size", "dictionary", "markers_file"])
def test_bad_input_one_line_and_exit_2(capsys, tmp_path, case):
    args = ["detect", PHOTO, "--camera", CAM_TUT, "--markers", MK_SINGLE]
    expect = {"missing": "no such file", "corrupt": "not a readable image", "size": "calibrate rescale",
              "dictionary": "unknown dictionary", "markers_file": "markers file not found"}[case]
    if case == "missing":
        args[1] = tmp_path / "nope.jpg"
    elif case == "corrupt":
        bad = tmp_path / "bad.jpg"
        bad.write_bytes(b"\xff\xd8\xff garbage")
        args[1] = bad
    elif case == "size":
        small = tmp_path / "small.png"
        cv2.imwrite(str(small), cv2.resize(cv2.imread(str(PHOTO)), (320, 240)))
        args[1] = small
    elif case == "dictionary":
        args += ["--dictionary", "DICT_9X9_1"]
    else:
        args[5] = tmp_path / "missing_markers.yaml"
    code, out, err = run(capsys, *args)
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and expect in lines[0], err
    assert "Traceback" not in err


def test_annotate_single_image(capsys, tmp_path):
    target = tmp_path / "out" / "annotated.png"
    code, out, err = run(capsys, "detect", PHOTO, "--camera", CAM_TUT, "--markers", MK_SINGLE, "--annotate", target)
    assert code == 0, err
    img = cv2.imread(str(target))
    assert img.shape == (480, 640, 3)
    src = cv2.imread(str(PHOTO))
    assert np.count_nonzero(np.any(img != src, axis=2)) > 500  # something was drawn
    assert [p.name for p in target.parent.iterdir() if p.name.startswith(".")] == [RECORD_NAME]  # no temp files left


def _write_video(path: Path, n: int, cam) -> list:
    markers = [SceneMarker(7, 0.5, 0.0, 0.0, 30.0)]
    planes = marker_planes(markers, "grass", 0)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (cam.width, cam.height))
    assert vw.isOpened()
    poses = flight_path(n, altitude_m=4.0, speed_mps=0.5, seed=1)
    for p, roll, pitch, yaw in poses:
        vw.write(render_scene(markers, cam, p, roll, pitch, yaw, planes=planes).image)
    vw.release()
    return poses


def test_video_frames_tracking_and_annotate_folder(capsys, tmp_path):
    cam = distorted_camera()
    cam_yaml = tmp_path / "camera.yaml"
    save_camera(cam, cam_yaml)
    mk = tmp_path / "markers.yaml"
    mk.write_text("dictionary: DICT_6X6_250\nsize_m: 0.5\n")
    video = tmp_path / "flight.avi"
    _write_video(video, 12, cam)
    ann = tmp_path / "ann"
    code, out, err = run(capsys, "detect", video, "--camera", cam_yaml, "--markers", mk, "--json", "--annotate", ann)
    assert code == 0, err
    frames = jsonl(out)
    assert [f["frame"] for f in frames] == list(range(12))
    assert all(f["t_s"] is not None for f in frames)
    assert sum(1 for f in frames if [d["id"] for d in f["detections"]] == [7]) >= 11
    assert len(list(ann.glob("flight_*.png"))) == 12
    code, out, err = run(capsys, "detect", video, "--camera", cam_yaml, "--markers", mk, "--json", "--max-frames", "3", "--no-track")
    assert [f["frame"] for f in jsonl(out)] == [0, 1, 2]


def _geo_scene(tmp_path, roll, pitch, heading):
    cam = distorted_camera()
    cam_yaml = tmp_path / "camera.yaml"
    save_camera(cam, cam_yaml)
    mk = tmp_path / "markers.yaml"
    mk.write_text("dictionary: DICT_6X6_250\nsize_m: 0.4\n")
    markers = [SceneMarker(7, 0.4, 1.2, -0.8, 75.0), SceneMarker(11, 0.4, -0.6, 1.0, -30.0)]
    scene = render_scene(markers, cam, (0.0, 0.0, -5.0), roll, pitch, heading)
    img = tmp_path / "view.png"
    cv2.imwrite(str(img), scene.image)
    return cam_yaml, mk, img, markers


def test_geolocate_json_and_geojson(capsys, tmp_path):
    roll, pitch, heading = 8.0, -6.0, 250.0
    cam_yaml, mk, img, markers = _geo_scene(tmp_path, roll, pitch, heading)
    gj = tmp_path / "out" / "markers.geojson"
    code, out, err = run(capsys, "geolocate", img, "--camera", cam_yaml, "--markers", mk, "--lat", LAT, "--lon", LON,
                         "--alt-m", 589.0, "--heading-deg", heading, "--pitch-deg", pitch, "--roll-deg", roll,
                         "--json", "--geojson", gj)
    assert code == 0, err
    res = json.loads(out)
    by_id = {m["id"]: m for m in res["markers"]}
    assert set(by_id) == {7, 11}
    for m in markers:
        got = by_id[m.id]
        lat_t, lon_t = geodesy.offset_ned(LAT, LON, m.north_m, m.east_m)
        err_m, _ = geodesy.inverse(got["lat"], got["lon"], lat_t, lon_t)
        assert err_m < 0.1
        assert got["north_m"] == pytest.approx(m.north_m, abs=0.1) and got["east_m"] == pytest.approx(m.east_m, abs=0.1)
        assert got["alt_m"] == pytest.approx(584.0, abs=0.1)
        assert got["bearing_deg"] == pytest.approx(math.degrees(math.atan2(m.east_m, m.north_m)) % 360.0, abs=2.0)
        assert got["ground_distance_m"] == pytest.approx(math.hypot(m.north_m, m.east_m), abs=0.1)
    geo = json.loads(gj.read_text())
    assert geo["type"] == "FeatureCollection"
    kinds = [f["properties"]["kind"] for f in geo["features"]]
    assert kinds.count("marker") == 2 and kinds.count("vehicle") == 1
    # the table
    code, out, err = run(capsys, "geolocate", img, "--camera", cam_yaml, "--markers", mk, "--lat", LAT, "--lon", LON,
                         "--alt-m", 589.0, "--heading-deg", heading, "--pitch-deg", pitch, "--roll-deg", roll)
    assert code == 0 and "bearing" in out and "11" in out


@pytest.mark.parametrize("opts,expect", [
    (["--lat", "95", "--lon", "10"], "latitude 95.0 is out of range"),
    (["--lat", "10", "--lon", "-200"], "longitude -200.0 is out of range"),
    (["--lat", "10", "--lon", "10", "--pitch-deg", "120"], "--pitch-deg"),
])
def test_geolocate_bad_numbers(capsys, tmp_path, opts, expect):
    cam_yaml, mk, img, _ = _geo_scene(tmp_path, 0, 0, 0)
    code, out, err = run(capsys, "geolocate", img, "--camera", cam_yaml, "--markers", mk, "--alt-m", 10,
                         "--heading-deg", 0, *opts)
    assert code == 2 and expect in err and not out


def test_geolocate_needs_camera_and_a_marker(capsys, tmp_path, monkeypatch):
    cam_yaml, mk, img, _ = _geo_scene(tmp_path, 0, 0, 0)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640, 3), 90, np.uint8))
    gj = tmp_path / "none.geojson"
    code, out, err = run(capsys, "geolocate", blank, "--camera", cam_yaml, "--markers", mk, "--lat", 1, "--lon", 1,
                         "--alt-m", 10, "--heading-deg", 0, "--geojson", gj)
    assert code == 1 and "no markers found" in err and not gj.exists()
    monkeypatch.chdir(tmp_path / "..")
    sub = tmp_path / "empty"
    sub.mkdir()
    monkeypatch.chdir(sub)
    code, out, err = run(capsys, "geolocate", img, "--markers", mk, "--lat", 1, "--lon", 1, "--alt-m", 10,
                         "--heading-deg", 0)
    assert code == 2 and "no camera file" in err


@pytest.mark.parametrize("source", ["corrupt.mp4", "7", "rtsp://127.0.0.1:1/none"])
def test_unopenable_video_camera_or_stream_is_one_line_without_opencv_noise(tmp_path, source):
    """OpenCV/FFmpeg print multi-line warnings on the process's stderr when a capture fails to open:
    only markercli's own line may be there (a real process, as a user runs it)."""
    import os
    import subprocess
    import sys

    (tmp_path / "corrupt.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(3000))
    env = {k: v for k, v in os.environ.items() if k not in ("OPENCV_LOG_LEVEL", "OPENCV_FFMPEG_LOGLEVEL")}
    p = subprocess.run([sys.executable, "-c", "from markercli.cli import run; run()", "detect", source,
                        "--camera", str(CAM_TUT), "--markers", str(MK_SINGLE)],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: {source}: OpenCV cannot open"), p.stderr


def test_annotate_image_name_for_several_frames_is_refused(capsys, tmp_path):
    """`--annotate one.png` with a video or several images would make a folder called one.png: refused up front."""
    shutil.copy(PHOTO, tmp_path / "a.jpg")
    shutil.copy(PHOTO, tmp_path / "b.jpg")
    code, out, err = run(capsys, "detect", tmp_path / "a.jpg", tmp_path / "b.jpg", "--markers", MK_SINGLE,
                         "--annotate", tmp_path / "one.png")
    assert code == 2 and not out
    assert err.strip().splitlines() == [f"error: --annotate {tmp_path / 'one.png'} names one image file, but the input "
                                        "has several images or a video: give a folder for the annotated frames"]
    assert not (tmp_path / "one.png").exists()


def test_binary_file_as_camera_is_one_clear_line(capsys, tmp_path):
    code, out, err = run(capsys, "detect", PHOTO, "--camera", PHOTO, "--markers", MK_SINGLE)
    assert code == 2
    assert err.strip().splitlines() == [f"error: {PHOTO}: not a camera YAML file (binary data, not UTF-8 text)"]


def test_geolocate_table_keeps_every_digit_when_piped(tmp_path):
    """Piped (not a terminal), the table is not squeezed to 80 columns: lat/lon are printed in full, not '-35.3632…'."""
    import os
    import subprocess
    import sys

    cam_yaml, mk, img, _ = _geo_scene(tmp_path, 0.0, 0.0, 30.0)
    env = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    p = subprocess.run([sys.executable, "-c", "from markercli.cli import run; run()", "geolocate", str(img),
                        "--camera", str(cam_yaml), "--markers", str(mk), "--lat", str(LAT), "--lon", str(LON),
                        "--alt-m", "589", "--heading-deg", "30"], env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "…" not in p.stdout
    rows = [ln for ln in p.stdout.splitlines() if ln.startswith("│")]
    assert len(rows) == 2 and all(re.search(r"-35\.\d{8} .*149\.\d{8} ", r) for r in rows), p.stdout


def test_geolocate_refuses_a_folder_or_several_files(capsys, tmp_path):
    """One position and attitude belong to one view: a folder (it used to take its first image) is refused."""
    cam_yaml, mk, img, _ = _geo_scene(tmp_path, 0.0, 0.0, 0.0)
    shutil.copy(img, tmp_path / "second.png")
    for source in (tmp_path, tmp_path / "*.png"):
        code, out, err = run(capsys, "geolocate", source, "--camera", cam_yaml, "--markers", mk, "--lat", LAT,
                             "--lon", LON, "--alt-m", 10, "--heading-deg", 0)
        assert code == 2 and not out
        assert err.strip().splitlines() == [f"error: {source}: geolocate takes one image (or a video, for its first "
                                            "frame), not a folder or several files: the position and attitude "
                                            "belong to one view"]


def test_geolocate_help_says_the_camera_is_required(capsys):
    assert main(["geolocate", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.replace("│", " ").split())
    assert "Camera calibration (camera.yaml); required" in text and "ids and corners only" not in text
    for unit in ("--lat-deg, --lat DEG Vehicle latitude, degrees", "--alt-m M Vehicle altitude, metres",
                 "--heading-deg DEG Vehicle heading (yaw), degrees clockwise from true north"):
        assert unit in text


def test_infinite_or_nan_numbers_in_config_files_are_refused(capsys, tmp_path):
    """YAML's .inf passed 'greater than 0' and gave a detector with infinite marker sizes."""
    mk = tmp_path / "markers.yaml"
    mk.write_text("dictionary: DICT_6X6_250\nsize_m: .inf\nsizes_m: {3: .nan}\n")
    veh = tmp_path / "vehicle.yaml"
    veh.write_text("mount: {pitch_deg: .nan}\n")
    code, out, err = run(capsys, "detect", PHOTO, "--markers", mk)
    assert code == 2 and not out
    assert [ln for ln in err.splitlines() if ln.strip()] == [f"error: {mk}: size_m: Input should be a finite number",
                                                             f"error: {mk}: sizes_m[3]: Input should be a finite number"]
    code, out, err = run(capsys, "detect", PHOTO, "--markers", MK_SINGLE, "--vehicle", veh)
    assert code == 2 and err.strip().splitlines() == [f"error: {veh}: mount.pitch_deg: Input should be a finite number"]


def test_annotate_inputs_with_the_same_name_do_not_overwrite(capsys, tmp_path):
    (tmp_path / "photos").mkdir()
    (tmp_path / "flight").mkdir()
    shutil.copy(PHOTO, tmp_path / "photos" / "a.jpg")
    img = cv2.imread(str(PHOTO))
    cv2.imwrite(str(tmp_path / "flight" / "a.png"), cv2.flip(img, 1))  # another picture, the same stem
    out_dir = tmp_path / "annotated"
    code, out, err = run(capsys, "detect", tmp_path / "photos" / "a.jpg", tmp_path / "flight" / "a.png",
                         "--markers", MK_SINGLE, "--annotate", out_dir)
    assert code == 0, err
    names = sorted(p.name for p in out_dir.iterdir() if p.name != RECORD_NAME)
    assert names == ["a.png", "a_2.png"]
    first, second = (cv2.imread(str(out_dir / n)) for n in names)
    assert np.count_nonzero(first != second) > 1000  # two different pictures, neither overwritten


def test_a_found_calibration_of_another_size_can_be_skipped(run_cli, tmp_path, monkeypatch):
    """Issue 11 item 7: ./camera.yaml of another camera made detect a dead end (rescale refuses the
    aspect change): the error names --no-camera, which gives ids and corners only."""
    from markercli.config import Camera, save_camera

    monkeypatch.chdir(tmp_path)
    save_camera(Camera.from_fov(1280, 720, 60.0), tmp_path / "camera.yaml")
    img = DATA / "singlemarkersoriginal.jpg"
    r = run_cli("detect", str(img), "--dictionary", "DICT_6X6_250")
    errors = [ln for ln in r.err_lines if ln.startswith("error:")]
    assert r.code == 2 and len(errors) == 1 and "Traceback" not in r.err
    assert "--no-camera" in errors[0] and "aspect ratio differs" in errors[0] and "rescale" not in errors[0]
    r = run_cli("detect", str(img), "--dictionary", "DICT_6X6_250", "--no-camera")
    assert r.code == 0 and "6 markers" in r.out, r.err
    assert run_cli("detect", str(img), "--camera", "camera.yaml", "--no-camera").code == 2
