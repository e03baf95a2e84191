"""markercli.config: the example files, camera formats (ROS camera_info and
OpenCV FileStorage), one error line per problem, and project discovery."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from markercli import config, frames
from markercli.errors import ConfigError
from sim.config import WorldConfig, load_world

LOADERS = {
    "camera": config.load_camera,
    "sim_camera": config.load_camera,
    "markers": config.load_markers,
    "target": config.load_target,
    "vehicle": config.load_vehicle,
    "world": load_world,
    "mission": getattr(config, "load_mission", None),
    "markercli": lambda p: config.load_project(p),
    "study": lambda p: __import__("markercli.sweep", fromlist=["load_study"]).load_study(p, WorldConfig),
}

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples").glob("*.yaml"))


def problems(exc_info) -> list[str]:
    return exc_info.value.lines


# ---------------------------------------------------------------------------
# examples
# ---------------------------------------------------------------------------


def test_there_are_examples():
    assert {p.stem for p in EXAMPLES} >= {"sim_camera", "markers", "target", "vehicle", "world", "markercli"}


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_every_example_loads(path):
    loader = LOADERS.get(path.stem)
    assert loader is not None, f"no loader known for examples/{path.name}: add it to LOADERS"
    assert loader(path) is not None
    assert path.read_text().lstrip().startswith("#"), "examples are commented"


def test_example_values(examples_dir):
    cam = config.load_camera(examples_dir / "sim_camera.yaml")
    assert (cam.width, cam.height) == (640, 480)
    assert cam.fx == pytest.approx(320 / np.tan(np.radians(30)))
    ref = config.Camera.from_fov(640, 480, 60.0)
    np.testing.assert_allclose(cam.K, ref.K)
    m = config.load_markers(examples_dir / "markers.yaml")
    assert m.dictionary == "DICT_6X6_250" and m.size_of(23) == 0.5 and m.size_of(7) == m.size_m
    assert m.is_wanted(7) and not m.is_wanted(8)
    t = config.load_target(examples_dir / "target.yaml")
    assert (t.kind, t.cols, t.rows) == ("chessboard", 9, 6)
    v = config.load_vehicle(examples_dir / "vehicle.yaml")
    np.testing.assert_allclose(v.R_body_cam_matrix(), frames.R_body_cam_down, atol=1e-12)
    project = config.load_project(examples_dir / "markercli.yaml")
    assert project.root == examples_dir.resolve()
    for kind in ("markers", "target", "vehicle", "world"):
        assert project.path_for(kind).exists()
    assert project.path_for("camera") is None  # sim_camera.yaml is not taken for the user's camera


def test_commented_alternatives_in_examples_are_valid(examples_dir):
    """The commented-out alternatives (ChArUco target, R_body_cam) validate too."""
    text = (examples_dir / "target.yaml").read_text()
    alt = "\n".join(line[2:] for line in text.splitlines() if line.startswith("# ") and
                    ("target:" in line or line.startswith("#   ")))
    data = yaml.safe_load(alt)
    t = config.parse_model(config.TargetFile, data, "alt").target
    assert t.kind == "charuco"
    text = (examples_dir / "vehicle.yaml").read_text()
    start = text.index("# R_body_cam:")
    block = "\n".join(line[2:] for line in text[start:].splitlines()[:4])
    v = config.parse_model(config.VehicleConfig, yaml.safe_load(block), "alt")
    np.testing.assert_allclose(v.R_body_cam_matrix(), frames.R_body_cam_down)


# ---------------------------------------------------------------------------
# camera files
# ---------------------------------------------------------------------------

# As ROS camera_calibration (cameracalibrator.py, calibrator.py yaml()) writes it.
ROS_CAMERA_INFO = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [535.915700, 0.000000, 342.283200,
         0.000000, 535.915700, 235.570800,
         0.000000, 0.000000, 1.000000]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.266370, -0.038590, 0.001783, -0.000281, 0.238390]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.000000, 0.000000, 0.000000,
         0.000000, 1.000000, 0.000000,
         0.000000, 0.000000, 1.000000]
projection_matrix:
  rows: 3
  cols: 4
  data: [535.915700, 0.000000, 342.283200, 0.000000,
         0.000000, 535.915700, 235.570800, 0.000000,
         0.000000, 0.000000, 1.000000, 0.000000]
"""


def test_ros_camera_info_loads_unchanged(tmp_path):
    p = tmp_path / "ost.yaml"
    p.write_text(ROS_CAMERA_INFO)
    cam = config.load_camera(p)
    np.testing.assert_allclose(cam.K, [[535.9157, 0, 342.2832], [0, 535.9157, 235.5708], [0, 0, 1]])
    np.testing.assert_allclose(cam.dist, [-0.26637, -0.03859, 0.001783, -0.000281, 0.23839])
    assert (cam.width, cam.height, cam.name, cam.distortion_model) == (640, 480, "narrow_stereo", "plumb_bob")


def test_camera_calibration_parsers_layout_without_model_loads(tmp_path):
    # camera_calibration_parsers of older ROS versions leave out distortion_model
    text = "\n".join(line for line in ROS_CAMERA_INFO.splitlines() if not line.startswith("distortion_model"))
    (tmp_path / "c.yaml").write_text(text)
    assert config.load_camera(tmp_path / "c.yaml").distortion_model == "plumb_bob"


def test_save_camera_writes_the_ros_layout(tmp_path):
    (tmp_path / "in.yaml").write_text(ROS_CAMERA_INFO)
    cam = config.load_camera(tmp_path / "in.yaml")
    out = config.save_camera(cam, tmp_path / "out.yaml")
    data = yaml.safe_load(out.read_text())
    assert list(data)[:4] == ["image_width", "image_height", "camera_name", "camera_matrix"]
    for key in ("camera_matrix", "distortion_coefficients", "rectification_matrix", "projection_matrix"):
        assert set(data[key]) == {"rows", "cols", "data"}
    assert data["distortion_model"] == "plumb_bob"
    back = config.load_camera(out)
    np.testing.assert_allclose(back.K, cam.K)
    np.testing.assert_allclose(back.dist, cam.dist)
    assert out.read_text().startswith("#")


def test_opencv_filestorage_yaml_loads(data_dir):
    cam = config.load_camera(data_dir / "config" / "tutorial_camera_charuco.yml")
    assert (cam.width, cam.height) == (640, 480)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx((452.51072, 456.76708, 317.70297, 277.75156), abs=1e-4)
    assert cam.dist.shape == (5,) and cam.dist[0] == pytest.approx(0.12136925618707872)


@pytest.mark.parametrize("suffix", [".xml", ".yml"])
def test_file_written_by_cv2_filestorage_loads(tmp_path, suffix):
    K = np.array([[600.0, 0, 320.5], [0, 601.0, 240.25], [0, 0, 1]])
    dist = np.array([[0.1, -0.2, 0.001, 0.002, 0.05, 0.0, 0.0, 0.01]])
    p = tmp_path / f"calib{suffix}"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", dist)
    fs.release()
    cam = config.load_camera(p)
    np.testing.assert_allclose(cam.K, K)
    np.testing.assert_allclose(cam.dist, dist.ravel())
    assert (cam.width, cam.height) == (640, 480)
    assert cam.distortion_model == "rational_polynomial"


def test_opencv_file_without_image_size_names_the_field(tmp_path):
    p = tmp_path / "c.xml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.eye(3))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()
    with pytest.raises(ConfigError) as e:
        config.load_camera(p)
    (line,) = problems(e)
    assert str(p) in line and "image_width" in line


# ---------------------------------------------------------------------------
# bad files: one line per problem, naming the file and the field
# ---------------------------------------------------------------------------


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_bad_camera_one_line_per_problem(tmp_path):
    bad = (ROS_CAMERA_INFO.replace("image_width: 640", "image_width: -640")
           .replace("  data: [-0.266370, -0.038590, 0.001783, -0.000281, 0.238390]", "  data: [-0.266370]")
           .replace("camera_name: narrow_stereo", "camera_name: narrow_stereo\nframe: left"))
    p = write(tmp_path, "camera.yaml", bad)
    with pytest.raises(ConfigError) as e:
        config.load_camera(p)
    lines = problems(e)
    assert len(lines) == 3, lines
    assert all(line.startswith(f"{p}: ") for line in lines)
    joined = "\n".join(lines)
    assert "image_width:" in joined and "greater than 0" in joined
    assert "distortion_coefficients:" in joined and "data has 1 numbers" in joined
    assert "frame: unknown key" in joined


@pytest.mark.parametrize("loader, text, field, words", [
    (config.load_markers, "dictionary: DICT_6X6_25\n", "dictionary", ["DICT_6X6_250", "expected one of"]),
    (config.load_markers, "size_m: -0.2\n", "size_m", ["greater than 0"]),
    (config.load_markers, "dictionary: DICT_4X4_50\ntarget_ids: [7, 50]\n", "(top level)", ["[50]", "0 to 49"]),
    (config.load_markers, "size_mm: 200\n", "size_mm", ["unknown key"]),
    (config.load_markers, "boards:\n  - kind: hex\n", "boards[0]", []),
    (config.load_target, "target: {kind: chessboard, cols: 9, rows: 6}\n", "target.chessboard.square_size_m", ["missing"]),
    (config.load_target, "target: {kind: charuco, squares_x: 5, squares_y: 7, square_size_m: 0.02, marker_size_m: 0.03}\n",
     "target.charuco", ["smaller than square_size_m"]),
    (config.load_target, "kind: chessboard\n", "the pattern's keys", ["under 'target:'"]),
    (config.load_target, "cols: 9\n", "target", ["missing"]),
    (config.load_vehicle, "mount: {pitch_deg: -90}\nR_body_cam: [[1,0,0],[0,1,0],[0,0,1]]\n", "(top level)", ["not both"]),
    (config.load_vehicle, "R_body_cam: [[1,0,0],[0,1,0],[0,0,2]]\n", "(top level)", ["rotation"]),
    (config.load_vehicle, "mount: {pitch: -90}\n", "mount.pitch", ["unknown key"]),
    (load_world, "markers:\n  - {id: 1, north_m: 1}\n", "markers[0].east_m", ["missing"]),
])
def test_bad_files_name_file_and_field(tmp_path, loader, text, field, words):
    p = write(tmp_path, "f.yaml", text)
    with pytest.raises(ConfigError) as e:
        loader(p)
    lines = problems(e)
    assert any(line.startswith(f"{p}: {field}") for line in lines), lines
    for w in words:
        assert any(w in line for line in lines), (w, lines)


def test_not_yaml_not_a_mapping_missing(tmp_path):
    p = write(tmp_path, "m.yaml", "dictionary: [unclosed\n")
    with pytest.raises(ConfigError) as e:
        config.load_markers(p)
    (line,) = problems(e)
    assert line.startswith(f"{p}: not valid YAML at line")
    p = write(tmp_path, "l.yaml", "- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        config.load_markers(p)
    with pytest.raises(ConfigError, match="markers file not found"):
        config.load_markers(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="camera file not found"):
        config.load_camera(tmp_path / "nope.yaml")
    assert config.load_markers(write(tmp_path, "empty.yaml", "")).dictionary == "DICT_6X6_250"


def test_custom_dictionary_is_relative_to_the_markers_file(tmp_path, data_dir):
    (tmp_path / "sub").mkdir()
    shutil.copy(data_dir / "config" / "tutorial_dict.yml", tmp_path / "sub" / "d.yml")
    m = config.load_markers(write(tmp_path / "sub", "markers.yaml", "dictionary: d.yml\n"))
    assert Path(m.dictionary) == tmp_path / "sub" / "d.yml"
    # validated, not patched in: a later assignment is checked too, and the folder comes only from the file
    with pytest.raises(ValueError, match="unknown dictionary"):
        m.dictionary = "DICT_NOPE"
    assert config.parse_model(config.MarkersConfig, {"dictionary": "d.yml"}, "inline").dictionary == "d.yml"


def test_vehicle_mount_forms_agree(tmp_path):
    a = config.load_vehicle(write(tmp_path, "a.yaml", "mount: {pitch_deg: -90, yaw_deg: 0, roll_deg: 0}\n"))
    b = config.load_vehicle(write(tmp_path, "b.yaml", "R_body_cam: [[0, -1, 0], [1, 0, 0], [0, 0, 1]]\n"))
    c = config.load_vehicle(write(tmp_path, "c.yaml", ""))
    for v in (a, b, c):
        np.testing.assert_allclose(v.R_body_cam_matrix(), frames.R_body_cam_down, atol=1e-12)
    f = config.load_vehicle(write(tmp_path, "f.yaml", "mount: {pitch_deg: 0}\n"))
    np.testing.assert_allclose(f.R_body_cam_matrix(), frames.R_body_cam_forward, atol=1e-12)


# ---------------------------------------------------------------------------
# project discovery
# ---------------------------------------------------------------------------


def test_discovery_default_names(tmp_path):
    project = config.load_project(None, cwd=tmp_path)
    assert project.source is None
    assert project.path_for("camera") is None
    (tmp_path / "camera.yaml").write_text(ROS_CAMERA_INFO)
    assert project.path_for("camera") == tmp_path / "camera.yaml"
    assert project.path_for("camera", "other.yaml") == Path("other.yaml")          # the flag wins
    with pytest.raises(ConfigError) as e:
        project.require("markers", None, "markers")
    (line,) = problems(e)
    assert "--markers FILE" in line and "'markers:' in markercli.yaml" in line and "markers.yaml" in line
    with pytest.raises(ConfigError) as e:
        project.require("camera", tmp_path / "gone.yaml", "camera")
    assert "gone.yaml" in problems(e)[0] and "--camera" in problems(e)[0]


def test_discovery_project_file(tmp_path):
    (tmp_path / "cams").mkdir()
    (tmp_path / "cams" / "gopro.yaml").write_text(ROS_CAMERA_INFO)
    (tmp_path / "camera.yaml").write_text(ROS_CAMERA_INFO)
    (tmp_path / "markercli.yaml").write_text("camera: cams/gopro.yaml\nmarkers: m/missing.yaml\n"
                                              "defaults:\n  calibrate: {every: 10}\n")
    project = config.load_project(None, cwd=tmp_path)
    assert project.source == tmp_path / "markercli.yaml"
    assert project.path_for("camera") == tmp_path / "cams" / "gopro.yaml"        # the project file wins over ./camera.yaml
    assert project.require("camera") == tmp_path / "cams" / "gopro.yaml"
    assert project.path_for("camera", "flag.yaml") == Path("flag.yaml")          # the flag wins over both
    assert project.config.defaults == {"calibrate": {"every": 10}}
    with pytest.raises(ConfigError) as e:
        project.require("markers", None, "markers")
    (line,) = problems(e)
    assert "m/missing.yaml" in line and "'markers:' in" in line and "markercli.yaml" in line


def test_discovery_with_config_flag(tmp_path):
    (tmp_path / "proj").mkdir()
    (tmp_path / "proj" / "camera.yaml").write_text(ROS_CAMERA_INFO)
    (tmp_path / "proj" / "p.yaml").write_text("camera: camera.yaml\n")
    project = config.load_project(tmp_path / "proj" / "p.yaml", cwd=tmp_path)
    assert project.require("camera") == (tmp_path / "proj" / "camera.yaml").resolve()
    with pytest.raises(ConfigError, match="project file not found .from --config"):
        config.load_project(tmp_path / "nope.yaml")


def test_project_file_unknown_key(tmp_path):
    (tmp_path / "markercli.yaml").write_text("camera: c.yaml\ncamrea: d.yaml\ndefaults: {gen marker: 3}\n")
    with pytest.raises(ConfigError) as e:
        config.load_project(None, cwd=tmp_path)
    lines = problems(e)
    assert len(lines) == 2
    assert any("camrea: unknown key" in line for line in lines)
    assert any("defaults.gen marker" in line for line in lines)
    assert all(line.startswith(str(tmp_path / "markercli.yaml")) for line in lines)


def test_target_keys_at_top_level_get_a_hint(tmp_path):
    p = tmp_path / "target.yaml"
    p.write_text("kind: chessboard\ncols: 9\nrows: 6\nsquare_size_m: 0.025\n")
    with pytest.raises(ConfigError) as exc:
        config.load_target(p)
    assert exc.value.problems == [f"{p}: the pattern's keys (kind, cols, rows, square_size_m) must sit under "
                                  "'target:' (see examples/target.yaml)"]


def test_mission_settle_s_is_retired_with_one_line(tmp_path):
    """settle_s was documented and never read (issue 12): a file that still has it gets one line
    naming the file and the key, and the shipped example no longer has it."""
    p = write(tmp_path, "mission.yaml", "altitude_m: 4.0\nsettle_s: 1.5\n")
    with pytest.raises(ConfigError) as e:
        config.load_mission(p)
    lines = problems(e)
    assert len(lines) == 1 and lines[0].startswith(f"{p}: ") and "settle_s" in lines[0], lines
    assert "settle_s" not in config.MissionConfig.model_fields
    examples = Path(__file__).resolve().parents[2] / "examples"
    assert "settle_s" not in (examples / "mission.yaml").read_text()


def test_config_split_keeps_core_names_and_leaves_the_world_to_sim():
    """markercli.config re-exports every core kind from its module; the world schema is sim's."""
    from markercli.config import camera, markers, mission, project, target, vehicle

    assert config.Camera is camera.Camera and config.MarkersConfig is markers.MarkersConfig
    assert config.MissionConfig is mission.MissionConfig and config.Project is project.Project
    assert config.CharucoTarget is target.CharucoTarget and config.VehicleConfig is vehicle.VehicleConfig
    assert not hasattr(config, "WorldConfig") and not hasattr(config, "load_world")
    assert WorldConfig.__module__ == "sim.config"


def test_one_charuco_description_for_target_board_and_print():
    """calibrate's target, detect's pooled board and gen's print are one CharucoLayout, built by
    one function: the same layout gives the same OpenCV board (corners, marker corners, ids)."""
    import cv2

    from markercli import dictionaries, gen_markers

    layout = dict(squares_x=5, squares_y=4, square_size_m=0.04, marker_size_m=0.03, legacy_pattern=True)
    tgt = config.CharucoTarget(kind="charuco", dictionary="DICT_5X5_100", **layout)
    spec = config.CharucoBoardSpec(kind="charuco", **layout)
    assert isinstance(tgt, config.CharucoLayout) and isinstance(spec, config.CharucoLayout)
    d = dictionaries.get_dictionary("DICT_5X5_100")
    boards = [config.charuco_board(tgt, tgt.dictionary), config.charuco_board(spec, d),
              gen_markers.charuco_board(5, 4, 40.0, 30.0, "DICT_5X5_100", legacy=True)]
    scale = [1.0, 1.0, 1e-3]
    ref = cv2.aruco.CharucoBoard((5, 4), 0.04, 0.03, d)
    ref.setLegacyPattern(True)
    for b, k in zip(boards, scale):
        assert b.getLegacyPattern()
        np.testing.assert_allclose(b.getChessboardCorners() * k, ref.getChessboardCorners(), atol=1e-6)
        np.testing.assert_allclose(np.asarray(b.getObjPoints()) * k, np.asarray(ref.getObjPoints()), atol=1e-6)
        assert list(b.getIds().ravel()) == list(ref.getIds().ravel())
    shifted = config.charuco_board(spec.model_copy(update={"legacy_pattern": False}), d, first_id=20)
    assert list(shifted.getIds().ravel()) == list(range(20, 30)) and not shifted.getLegacyPattern()
    # one rule for the layout's geometry, whichever file it is in
    for bad in (dict(layout, marker_size_m=0.05),):
        with pytest.raises(ValueError, match="smaller than square_size_m"):
            config.CharucoBoardSpec(kind="charuco", **bad)
        with pytest.raises(ValueError, match="smaller than square_size_m"):
            config.CharucoTarget(kind="charuco", **bad)


@pytest.mark.parametrize("text", ["altitude_m: auto\n", "altitude_m: AUTO\nmax_altitude_m: 30\n"])
def test_mission_altitude_auto_parses(tmp_path, text):
    """altitude_m: auto (issue 24 part 2) is kept as 'auto' for fly to resolve; the heights that do not
    depend on it are still checked."""
    m = config.load_mission(write(tmp_path, "mission.yaml", text))
    assert m.altitude_m == "auto" and m.auto_altitude
    assert not config.MissionConfig().auto_altitude and config.MissionConfig(altitude_m=6).altitude_m == 6.0


@pytest.mark.parametrize("text, says", [
    ("altitude_m: high\n", "altitude_m: must be a height in metres (a number above 0) or 'auto', not 'high'"),
    ("altitude_m: true\n", "or 'auto', not True"),
    ("altitude_m: null\n", "or 'auto', not None"),
    ("altitude_m: 0\n", "altitude_m: must be above 0 m (or 'auto'), not 0"),
    ("altitude_m: -3\n", "altitude_m: must be above 0 m (or 'auto'), not -3"),
    ("altitude_m: auto\nmin_altitude_m: 10\nmax_altitude_m: 5\nfinal_altitude_m: 4\nland: true\n",
     "max_altitude_m 5 is below min_altitude_m 10"),
    ("altitude_m: auto\nmax_altitude_m: 3\nfinal_altitude_m: 4\n", "final_altitude_m must not be above max_altitude_m"),
    ("altitude_m: auto\nmin_altitude_m: 3\nfinal_altitude_m: 2\n", "min_altitude_m must not be above final_altitude_m"),
])
def test_mission_bad_altitude_is_refused_in_one_line(tmp_path, text, says):
    p = write(tmp_path, "mission.yaml", text)
    with pytest.raises(ConfigError) as e:
        config.load_mission(p)
    lines = problems(e)
    assert len(lines) == 1 and lines[0].startswith(f"{p}: ") and says in lines[0], lines
