"""sim.camera / sim.world / sim.textures: camera model, poses, scene, both renderers, recorder."""

from __future__ import annotations

import csv
import math

import cv2
import numpy as np
import pytest

from markercli import frames
from markercli.config import MountAngles, VehicleConfig, load_camera, parse_model
from sim.config import WorldConfig, WorldMarker, load_world
from markercli.errors import ConfigError, InputError
from sim import textures
from sim.camera import FrameRecorder, SimCamera, gl_projection_from_K, sim_camera_model
from sim.render_fast import TexturedPlane
from sim.world import GROUND_DEPTH_M, build_scene, marker_corners_ned

EXAMPLE_WORLD = "examples/world.yaml"
_SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)


def _world(**kw) -> WorldConfig:
    base = dict(ground_texture="plain", markers=[WorldMarker(id=3, size_m=0.3, north_m=2.0, east_m=-1.0, yaw_deg=40.0)])
    base.update(kw)
    return WorldConfig(**base)


def _aruco_corners(img: np.ndarray, dictionary: str = "DICT_6X6_250") -> dict[int, np.ndarray]:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), params)
    corners, ids, _ = det.detectMarkers(img)
    return {} if ids is None else {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners)}


def _projected(cam: SimCamera, T_ned_cam: np.ndarray, pts_ned: np.ndarray) -> np.ndarray:
    T = frames.T_inverse(T_ned_cam)
    p_cam = pts_ned @ T[:3, :3].T + T[:3, 3]
    model = cam.camera_model()
    uv, _ = cv2.projectPoints(p_cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), model.K, model.dist)
    return uv.reshape(-1, 2)


# ---------------------------------------------------------------- camera model and pose


def test_camera_model_from_fov_and_distortion(tmp_path):
    w = _world(camera_width=640, camera_height=480, camera_hfov_deg=60.0, camera_distortion=[-0.1, 0.02, 0.0, 0.0, 0.0])
    model = sim_camera_model(w)
    assert model.fx == pytest.approx(320.0 / math.tan(math.radians(30.0)))
    assert model.fy == model.fx
    assert (model.cx, model.cy) == (319.5, 239.5)
    assert model.dist.tolist() == [-0.1, 0.02, 0.0, 0.0, 0.0]
    cam = SimCamera(w)
    try:
        path = cam.write_camera_yaml(tmp_path / "camera.yaml")
    finally:
        cam.close()
    back = load_camera(path)
    np.testing.assert_allclose(back.K, model.K)
    np.testing.assert_allclose(back.dist, model.dist)
    assert (back.width, back.height) == (640, 480)


def test_bad_renderer_and_world_camera_are_clear_errors():
    with pytest.raises(InputError, match="renderer"):
        SimCamera(_world(), renderer="opengl")
    # model_copy(update=...) skips validation: the camera model still refuses
    with pytest.raises(InputError, match="camera_distortion"):
        sim_camera_model(_world().model_copy(update={"camera_distortion": [0.1, 0.2, 0.3]}))
    with pytest.raises(ConfigError, match=r"w.yaml: camera_distortion: expected 4, 5 or 8"):
        parse_model(WorldConfig, {"camera_distortion": [0.1, 0.2, 0.3]}, "w.yaml")
    with pytest.raises(ConfigError, match=r"w.yaml: markers\[0\]: id 250 is not in DICT_6X6_250"):
        parse_model(WorldConfig, {"markers": [{"id": 250, "north_m": 1.0, "east_m": 0.0}]}, "w.yaml")
    with pytest.raises(ConfigError, match=r"distractors\[0\].size_m"):
        parse_model(WorldConfig, {"distractors": [{"north_m": 1.0, "east_m": 0.0, "size_m": [1.0, 2.0]}]}, "w.yaml")


def test_camera_pose_follows_the_mount():
    cam = SimCamera(_world())
    try:
        yaw = math.radians(30.0)
        R_ned_body = frames.R_ned_body_from_attitude(0.0, 0.0, yaw)
        T = cam.T_ned_cam([1.0, 2.0, -4.0], R_ned_body)
        # down-looking: optical axis = NED down; image top (-y_cam) = the nose
        np.testing.assert_allclose(T[:3, 2], [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(-T[:3, 1], [math.cos(yaw), math.sin(yaw), 0], atol=1e-12)
        np.testing.assert_allclose(T[:3, 3], [1.0, 2.0, -4.0])
    finally:
        cam.close()
    veh = VehicleConfig(mount=MountAngles(pitch_deg=0.0), camera_offset_frd_m=[0.1, 0.0, 0.05])
    cam = SimCamera(_world(), vehicle=veh)
    try:
        T = cam.T_ned_cam([0.0, 0.0, -4.0], np.eye(3))
        np.testing.assert_allclose(T[:3, 2], [1, 0, 0], atol=1e-12)   # looks north
        np.testing.assert_allclose(T[:3, 3], [0.1, 0.0, -3.95])
    finally:
        cam.close()


def test_opengl_camera_pose_at_the_pybullet_boundary():
    """frames.T_enu_glcam_from_T_ned_cam: a point seen by the OpenCV camera at
    (x, y, z) is at (x, -y, -z) in OpenGL eye coordinates of the ENU world."""
    T_ned_cam = frames.T_from_R_t(frames.R_ned_body_from_attitude(0.1, -0.2, 0.7) @ frames.R_body_cam_down, [1.0, -2.0, -3.0])
    p_cam = np.array([0.3, -0.4, 2.5])
    p_ned = T_ned_cam[:3, :3] @ p_cam + T_ned_cam[:3, 3]
    view = frames.T_inverse(frames.T_enu_glcam_from_T_ned_cam(T_ned_cam))
    eye = view @ np.append(frames.enu_from_ned(p_ned), 1.0)
    np.testing.assert_allclose(eye[:3], [0.3, 0.4, -2.5], atol=1e-12)
    assert frames.is_rotation(view[:3, :3])


def test_gl_projection_maps_K_pixels():
    K = np.array([[500.0, 0, 300.0], [0, 510.0, 200.0], [0, 0, 1]])
    P = gl_projection_from_K(K, 640, 480, 0.1, 100.0)
    p_cv = np.array([0.3, -0.2, 2.0])
    p_gl = frames.R_cam_glcam @ p_cv
    clip = P @ np.append(p_gl, 1.0)
    ndc = clip[:3] / clip[3]
    u = (ndc[0] + 1) / 2 * 640          # TinyRenderer's window x of pixel column u
    v = 480 - 1 - (ndc[1] + 1) / 2 * 480
    assert u == pytest.approx(500 * 0.15 + 300)
    assert v == pytest.approx(510 * -0.1 + 200)
    assert -1 < ndc[2] < 1


# ---------------------------------------------------------------- scene


def test_scene_of_example_world():
    w = load_world(EXAMPLE_WORLD)
    scene = build_scene(w)
    assert scene.names[0] == "ground"
    assert scene.planes[0].tile_m is not None and scene.planes[0].T_world_plane[2, 3] == GROUND_DEPTH_M
    m = w.markers[0]
    k = scene.names.index(f"marker {m.id}")
    T = scene.planes[k].T_world_plane
    np.testing.assert_allclose(T[:3, 3], [m.north_m, m.east_m, -m.on_box_m])
    np.testing.assert_allclose(T[:3, 0], [math.cos(math.radians(m.yaw_deg)), math.sin(math.radians(m.yaw_deg)), 0], atol=1e-12)
    assert T[2, 2] == pytest.approx(-1.0)     # faces up
    # the box's 4 sides stand around it, facing out, from the ground to the top
    sides = [p for n, p in zip(scene.names, scene.planes) if n.startswith(f"marker {m.id} box")]
    assert len(sides) == 4
    for s in sides:
        out = s.T_world_plane[:3, 3] - T[:3, 3]
        assert s.T_world_plane[:3, 2] @ out > 0
        assert s.T_world_plane[2, 3] == pytest.approx(-m.on_box_m / 2)
        assert s.size_m[1] == pytest.approx(m.on_box_m)
    # the distractor: top + 4 sides
    assert sum(n.startswith("distractor 0") for n in scene.names) == 5


def test_marker_sheet_keeps_marker_scale():
    tex, side_m = textures.marker_sheet("DICT_6X6_250", 7, 0.2)
    assert side_m == pytest.approx(0.2 * 10 / 8)
    big, big_m = textures.marker_sheet("DICT_6X6_250", 7, 0.2, sheet_m=0.5)
    assert big_m == pytest.approx(0.5, rel=0.02)
    # the black marker keeps 0.2 m: its pixel width / texture width = 0.2 / sheet side
    dark = np.where(big[:, :, 0].min(axis=0) < 128)[0]
    assert (dark.max() - dark.min() + 1) / big.shape[1] * big_m == pytest.approx(0.2, rel=0.01)


def test_textures_are_seeded_and_tile_seamlessly():
    a = textures.ground_texture("grass", 5).image
    b = textures.ground_texture("grass", 5).image
    c = textures.ground_texture("grass", 6).image
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    g = a.astype(float)
    seam = np.abs(g[:, 0] - g[:, -1]).mean() + np.abs(g[0] - g[-1]).mean()
    inner = np.abs(g[:, 1] - g[:, 0]).mean() + np.abs(g[1] - g[0]).mean()
    assert seam < 1.5 * inner + 1.0
    for kind in textures.GROUND_KINDS:
        img = textures.ground_texture(kind, 1).image
        assert img.dtype == np.uint8 and img.ndim == 3
        assert img.min() > 30            # nothing marker-black on the ground
    with pytest.raises(InputError, match="ground texture"):
        textures.ground_texture("lava", 1)


# ---------------------------------------------------------------- renderers


DISTORTIONS = [[0.0] * 5, [-0.18, 0.04, 0.001, -0.0008, 0.0]]


@pytest.mark.parametrize("renderer, mean_px, max_px", [("fast", 0.02, 0.08), ("tiny", 0.1, 0.6)])
@pytest.mark.parametrize("distortion", DISTORTIONS)
def test_chessboard_corners_land_where_opencv_projects_them(renderer, mean_px, max_px, distortion):
    """Pixel-exactness of each renderer, lens included: sub-pixel chessboard
    corners vs cv2.projectPoints of the board's corners (tiny: no
    anti-aliasing, so edges are quantised to whole pixels)."""
    cols, rows, sq = 9, 6, 0.1
    tex, (sx, sy) = textures.chessboard(cols, rows, 40)
    T_board = frames.T_from_R_t(frames.R_ned_marker_flat(0.3), [1.0, 0.5, -0.01])
    board = TexturedPlane(tex, T_board, ((sx + 2) * sq, (sy + 2) * sq))
    obj = np.array([[(i - (cols - 1) / 2) * sq, ((rows - 1) / 2 - j) * sq, 0.0] for j in range(rows) for i in range(cols)])
    cam = SimCamera(_world(markers=[], camera_distortion=distortion), renderer=renderer, extra_planes=[board])
    try:
        T = frames.T_from_R_t(frames.R_ned_body_from_attitude(0.1, 0.05, 0.2) @ frames.R_body_cam_down, [1.1, 0.4, -2.2])
        grey = cv2.cvtColor(cam.render_camera(T), cv2.COLOR_BGR2GRAY)
        ok, c = cv2.findChessboardCorners(grey, (cols, rows))
        assert ok
        c = cv2.cornerSubPix(grey, np.ascontiguousarray(c, np.float32), (5, 5), (-1, -1), _SUBPIX).reshape(-1, 2)
        expect = _projected(cam, T, obj @ T_board[:3, :3].T + T_board[:3, 3])
        if np.abs(c[::-1] - expect).mean() < np.abs(c - expect).mean():
            c = c[::-1]      # OpenCV may order the corners from the other end
        d = c - expect
        assert np.all(np.abs(d.mean(axis=0)) < mean_px)
        assert np.abs(d).max() < max_px
    finally:
        cam.close()


@pytest.mark.parametrize("renderer, tol_px", [("fast", 0.8), ("tiny", 1.5)])
@pytest.mark.parametrize("distortion", DISTORTIONS)
def test_rendered_marker_corners_match_projection(renderer, tol_px, distortion):
    """ArUco finds the marker where it should be (its corner refinement itself is ~0.5 px)."""
    w = _world(camera_distortion=distortion)
    m = w.markers[0]
    cam = SimCamera(w, renderer=renderer)
    try:
        # off-centre so the lens distortion matters
        p = np.array([m.north_m - 0.9, m.east_m + 1.1, -3.0])
        R = frames.R_ned_body_from_attitude(0.08, -0.05, math.radians(20))
        img = cam.render(p, R)
        assert img.shape == (480, 640, 3) and img.dtype == np.uint8
        found = _aruco_corners(img)
        assert list(found) == [m.id]
        expect = _projected(cam, cam.T_ned_cam(p, R), marker_corners_ned(m))
        assert np.abs(found[m.id] - expect).max() < tol_px
    finally:
        cam.close()


def test_marker_on_box_is_drawn_at_box_height():
    w = _world(markers=[WorldMarker(id=5, size_m=0.2, north_m=0.0, east_m=0.0, on_box_m=0.2)])
    for renderer in ("fast", "tiny"):
        cam = SimCamera(w, renderer=renderer)
        try:
            p = np.array([0.0, 0.0, -1.5])
            img = cam.render(p, np.eye(3))
            found = _aruco_corners(img)
            expect = _projected(cam, cam.T_ned_cam(p, np.eye(3)), marker_corners_ned(w.markers[0]))
            assert np.abs(found[5] - expect).max() < 0.7
            # the same corners assumed on the ground would be ~15% smaller
            flat = WorldMarker(id=5, size_m=0.2, north_m=0.0, east_m=0.0)
            wrong = _projected(cam, cam.T_ned_cam(p, np.eye(3)), marker_corners_ned(flat))
            assert np.abs(found[5] - wrong).max() > 5
        finally:
            cam.close()


def test_ground_and_sky_and_no_false_markers():
    w = WorldConfig(ground_texture="grass", seed=3)
    cam = SimCamera(w, vehicle=VehicleConfig(mount=MountAngles(pitch_deg=-10.0)))
    try:
        img = cam.render([0.0, 0.0, -2.0], np.eye(3))
        # sky above the horizon, ground below
        assert tuple(img[5, 320]) == (235, 206, 160)
        assert img[470, 320, 1] > img[470, 320, 0]      # green grass
        assert _aruco_corners(img) == {}
        down = cam.render_camera(frames.T_from_R_t(frames.R_body_cam_down, [0.0, 0.0, -3.0]))
        assert _aruco_corners(down) == {}
    finally:
        cam.close()


def test_tiny_renderer_leaves_physics_client_alone():
    import pybullet as p

    phys = p.connect(p.DIRECT)
    try:
        body = p.createMultiBody(baseMass=1.0, baseCollisionShapeIndex=p.createCollisionShape(p.GEOM_SPHERE, radius=0.1, physicsClientId=phys),
                                 basePosition=[0, 0, 1], physicsClientId=phys)
        cam = SimCamera(load_world(EXAMPLE_WORLD), renderer="tiny")
        tmp = cam._renderer._tmp
        assert tmp.exists()
        cam.render([0.0, 0.0, -4.0], np.eye(3))
        cam.close()
        assert not tmp.exists()
        assert p.getNumBodies(physicsClientId=phys) == 1
        pos, _ = p.getBasePositionAndOrientation(body, physicsClientId=phys)
        assert pos == pytest.approx((0, 0, 1))
    finally:
        p.disconnect(physicsClientId=phys)


# ---------------------------------------------------------------- recorder


def test_frame_recorder_writes_pngs_and_csv(tmp_path):
    folder = tmp_path / "rec"
    img = np.full((48, 64, 3), 100, np.uint8)
    img[10:20, 10:30] = (0, 0, 255)
    with FrameRecorder(folder) as rec:
        for k in range(3):
            R = frames.R_ned_body_from_attitude(0.0, 0.0, math.radians(10.0 * k))
            rec.write(img, 0.1 * k, [k, 2.0, -4.0], R)
    files = sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))  # .markercli-outputs.json
    assert files == ["frame_000001.png", "frame_000002.png", "frame_000003.png", "frames.csv"]
    assert np.array_equal(cv2.imread(str(folder / "frame_000002.png")), img)
    with open(folder / "frames.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["file"] for r in rows] == files[:3]
    assert float(rows[2]["time_s"]) == pytest.approx(0.2)
    assert float(rows[2]["north_m"]) == 2.0 and float(rows[2]["down_m"]) == -4.0
    assert float(rows[2]["yaw_deg"]) == pytest.approx(20.0)


def test_frame_recorder_refuses_a_file_as_folder(tmp_path):
    f = tmp_path / "x.png"
    f.write_bytes(b"x")
    with pytest.raises(InputError, match="not a folder"):
        FrameRecorder(f)


@pytest.mark.parametrize("distortion", DISTORTIONS)
@pytest.mark.parametrize("pitch_deg", [-90.0, -10.0])
def test_fast_culling_changes_no_pixel(distortion, pitch_deg):
    """Dropping the planes out of view gives the very image of drawing them all
    (down- and forward-looking, camera above and below the box tops)."""
    from sim import render_fast
    from sim.camera import SKY_BGR

    w = load_world(EXAMPLE_WORLD).model_copy(update={"camera_distortion": distortion})
    cam = SimCamera(w, vehicle=VehicleConfig(mount=MountAngles(pitch_deg=pitch_deg)), renderer="fast")
    try:
        m, d = w.markers[0], w.distractors[0]
        poses = [([m.north_m, m.east_m, -4.0], 0.0), ([m.north_m - 1.9, m.east_m + 2.0, -3.0], 0.5),
                 ([d.north_m + 1.5, d.east_m - 1.0, -4.0], -1.0), ([d.north_m + 2.5, d.east_m, -0.5], math.pi),
                 ([d.north_m - 0.6, d.east_m + 0.2, -0.7], 0.3), ([-30.0, 0.0, -4.0], 2.0)]
        kept = []
        for p, yaw in poses:
            T = cam.T_ned_cam(p, frames.R_ned_body_from_attitude(0.05, -0.04, yaw))
            kept.append(len(cam._renderer.visible(T)))
            full = render_fast.render(cam.scene.planes, cam.camera_model(), T, background_bgr=SKY_BGR)
            assert np.array_equal(cam.render_camera(T), full)
        assert kept[-1] == 1 and max(kept) >= 3      # only the ground far away; boxes where they are
    finally:
        cam.close()


def test_tiled_ground_matches_opencv_wrap_reference():
    """render_fast samples the infinite ground from a pre-tiled copy (fast
    BORDER_REPLICATE) instead of BORDER_WRAP: the pixels must be the same."""
    from sim import render_fast
    from sim.camera import SKY_BGR

    g = textures.grass(2)
    plane = TexturedPlane(g.image, frames.T_from_R_t(frames.R_ned_marker_flat(0.0), [0.0, 0.0, 0.0]), tile_m=g.tile_m)
    cam = sim_camera_model(_world())
    th, tw = g.image.shape[:2]
    A = np.array([[tw / g.tile_m, 0.0, 0.5 * tw - 0.5], [0.0, -th / g.tile_m, 0.5 * th - 0.5], [0.0, 0.0, 1.0]])
    for p, yaw in (([1.3, -2.2, -4.0], 0.7), ([-37.0, 55.5, -3.0], -2.0)):
        T_ned_cam = frames.T_from_R_t(frames.R_ned_body_from_attitude(0.05, 0.02, yaw) @ frames.R_body_cam_down, p)
        T_cam_plane = frames.T_inverse(T_ned_cam) @ plane.T_world_plane
        H_pc = np.column_stack([T_cam_plane[:3, 0], T_cam_plane[:3, 1], T_cam_plane[:3, 3]])
        Ht_pix = A @ np.linalg.inv(H_pc) @ np.linalg.inv(cam.K)
        ref = cv2.warpPerspective(g.image, Ht_pix, (cam.width, cam.height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                  borderMode=cv2.BORDER_WRAP)
        got = render_fast.render([plane], cam, T_ned_cam, background_bgr=SKY_BGR)
        diff = np.abs(got.astype(int) - ref)
        assert diff.max() <= 1 and (diff > 0).mean() < 0.01
