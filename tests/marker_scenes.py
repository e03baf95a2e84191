"""Ground-truth scenes for detect/geolocate tests and benches.

Markers lie flat on the ground (NED world, ground at down = 0), seen by a
distorted camera on a vehicle with a given NED position and attitude,
through the vehicle's camera mount. Images come from the shared renderer
(sim/render_fast.py), so the true pose of every marker is known exactly.

Usage::

    cam = distorted_camera()
    scene = render_scene([SceneMarker(7, 0.4, north_m=1.0, east_m=0.5, yaw_deg=30)],
                         cam, p_ned_vehicle=(0, 0, -4), roll_deg=5, pitch_deg=-3, yaw_deg=80)
    scene.image, scene.truth[7].p_body_marker_m, scene.truth[7].yaw_to_align_deg, ...
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from markercli import frames
from markercli.config import Camera, VehicleConfig
from sim.render_fast import TexturedPlane, marker_texture, render
from sim.textures import ground_texture

DICTIONARY = "DICT_6X6_250"


@dataclass(frozen=True)
class SceneMarker:
    """A marker lying flat: its centre `north_m`, `east_m` (and `down_m`,
    0 = on the ground), its +X axis pointing `yaw_deg` clockwise from north."""

    id: int
    size_m: float
    north_m: float
    east_m: float
    yaw_deg: float = 0.0
    down_m: float = 0.0
    dictionary: str = DICTIONARY


@dataclass
class Truth:
    """The exact answer for one marker. p_body_marker_m (3,): marker centre in the
    body frame. p_ned_m (3,): marker centre in NED. bearing_deg: body-relative
    atan2(right, forward). true_bearing_deg: from north, [0, 360).
    yaw_to_align_deg: heading change so the body forward points along the
    marker's +X. T_cam_marker (4, 4). corners_px (4, 2): projected corners.
    in_view: the marker and its quiet zone are inside the image."""

    p_body_marker_m: np.ndarray
    p_ned_m: np.ndarray
    bearing_deg: float
    true_bearing_deg: float
    yaw_to_align_deg: float
    T_cam_marker: np.ndarray
    corners_px: np.ndarray
    in_view: bool


@dataclass
class Scene:
    image: np.ndarray
    camera: Camera
    vehicle: VehicleConfig
    p_ned_vehicle: np.ndarray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    R_ned_body: np.ndarray
    markers: list[SceneMarker]
    truth: dict[int, Truth] = field(default_factory=dict)


def distorted_camera(width: int = 640, height: int = 480, hfov_deg: float = 70.0,
                     dist=(-0.12, 0.05, 0.0008, -0.0005, -0.01)) -> Camera:
    """A pinhole camera with barrel distortion (plumb_bob k1 k2 p1 p2 k3)."""
    cam = Camera.from_fov(width, height, hfov_deg, name="scene")
    return Camera(K=cam.K, dist=np.asarray(dist, dtype=float), width=width, height=height, name="scene")


@lru_cache(maxsize=256)
def _texture(dictionary: str, marker_id: int) -> tuple[np.ndarray, float]:
    return marker_texture(dictionary, marker_id, pixels_per_module=12)


@lru_cache(maxsize=4)
def _ground(kind: str, seed: int):
    return ground_texture(kind, seed)


def marker_planes(markers: list[SceneMarker], ground: str | None = "grass", seed: int = 0) -> list[TexturedPlane]:
    """Planes of the markers (and a tiled ground, 1 mm below them)."""
    planes = []
    if ground is not None:
        g = _ground(ground, seed)
        T = frames.T_from_R_t(frames.R_ned_marker_flat(0.0), [0.0, 0.0, 0.001])
        planes.append(TexturedPlane(g.image, T, tile_m=g.tile_m))
    for m in markers:
        tex, factor = _texture(m.dictionary, m.id)
        T = frames.T_from_R_t(frames.R_ned_marker_flat(math.radians(m.yaw_deg)), [m.north_m, m.east_m, m.down_m])
        side = m.size_m * factor
        planes.append(TexturedPlane(tex, T, size_m=(side, side)))
    return planes


def camera_pose(p_ned_vehicle, R_ned_body: np.ndarray, vehicle: VehicleConfig) -> np.ndarray:
    """T_ned_cam (4, 4) of the vehicle's camera."""
    R_ned_cam = R_ned_body @ vehicle.R_body_cam_matrix()
    p_cam = np.asarray(p_ned_vehicle, float) + R_ned_body @ np.asarray(vehicle.camera_offset_frd_m, float)
    return frames.T_from_R_t(R_ned_cam, p_cam)


def render_scene(markers: list[SceneMarker], camera: Camera, p_ned_vehicle=(0.0, 0.0, -4.0),
                 roll_deg: float = 0.0, pitch_deg: float = 0.0, yaw_deg: float = 0.0,
                 vehicle: VehicleConfig | None = None, ground: str | None = "grass", seed: int = 0,
                 noise_sigma: float = 0.0, planes: list[TexturedPlane] | None = None) -> Scene:
    """Render the markers from a vehicle at `p_ned_vehicle` (metres; down is
    negative above the ground) with the given attitude (degrees). Adds seeded
    Gaussian pixel noise of `noise_sigma` grey levels when > 0."""
    vehicle = vehicle or VehicleConfig()
    roll, pitch, yaw = (math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg))
    R_ned_body = frames.R_ned_body_from_attitude(roll, pitch, yaw)
    T_ned_cam = camera_pose(p_ned_vehicle, R_ned_body, vehicle)
    image = render(planes if planes is not None else marker_planes(markers, ground, seed), camera, T_ned_cam)
    if noise_sigma > 0:
        rng = np.random.default_rng(seed)
        image = np.clip(image + rng.normal(0.0, noise_sigma, image.shape), 0, 255).astype(np.uint8)
    scene = Scene(image, camera, vehicle, np.asarray(p_ned_vehicle, float), roll, pitch, yaw, R_ned_body, list(markers))
    T_cam_ned = frames.T_inverse(T_ned_cam)
    for m in markers:
        R_ned_marker = frames.R_ned_marker_flat(math.radians(m.yaw_deg))
        p = np.array([m.north_m, m.east_m, m.down_m])
        rel = p - scene.p_ned_vehicle
        offset = R_ned_body.T @ rel
        T_cam_marker = T_cam_ned @ frames.T_from_R_t(R_ned_marker, p)
        obj = frames.marker_object_points(m.size_m)
        pc = obj @ T_cam_marker[:3, :3].T + T_cam_marker[:3, 3]
        uv, _ = cv2.projectPoints(obj, frames.rvec_from_R(T_cam_marker[:3, :3]), T_cam_marker[:3, 3],
                                  camera.K, camera.dist)
        uv = uv.reshape(4, 2)
        # in view: the marker with its white quiet zone, 3 px from the border
        # (OpenCV's minDistanceToBorder); a detector cannot see more
        obj_q = frames.marker_object_points(m.size_m * _texture(m.dictionary, m.id)[1])
        uvq, _ = cv2.projectPoints(obj_q, frames.rvec_from_R(T_cam_marker[:3, :3]), T_cam_marker[:3, 3],
                                   camera.K, camera.dist)
        uvq = uvq.reshape(4, 2)
        pq = obj_q @ T_cam_marker[:3, :3].T + T_cam_marker[:3, 3]
        margin = 3
        in_view = bool(np.all(pc[:, 2] > 0) and np.all(pq[:, 2] > 0) and np.all(uvq >= margin)
                       and np.all(uvq[:, 0] <= camera.width - 1 - margin) and np.all(uvq[:, 1] <= camera.height - 1 - margin))
        scene.truth[m.id] = Truth(
            p_body_marker_m=offset,
            p_ned_m=p,
            bearing_deg=math.degrees(math.atan2(offset[1], offset[0])),
            true_bearing_deg=frames.wrap_360(math.degrees(math.atan2(rel[1], rel[0]))),
            yaw_to_align_deg=frames.wrap_180(m.yaw_deg - yaw_deg),
            T_cam_marker=T_cam_marker,
            corners_px=uv,
            in_view=in_view,
        )
    return scene


def flight_path(n_frames: int, altitude_m: float = 5.0, speed_mps: float = 2.0, rate_hz: float = 10.0,
                seed: int = 0) -> list[tuple[np.ndarray, float, float, float]]:
    """A seeded flight over the origin: (p_ned, roll_deg, pitch_deg, yaw_deg)
    per frame; a straight pass with gentle attitude wobble and slow yaw."""
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * math.pi, 3)
    out = []
    length = speed_mps * n_frames / rate_hz
    for k in range(n_frames):
        t = k / rate_hz
        s = -length / 2 + speed_mps * t
        p = np.array([s, 0.6 * math.sin(0.4 * t + phase[0]), -altitude_m + 0.2 * math.sin(0.7 * t)])
        roll = 4.0 * math.sin(1.1 * t + phase[1])
        pitch = -3.0 + 3.0 * math.sin(0.9 * t + phase[2])
        yaw = 15.0 * math.sin(0.3 * t)
        out.append((p, roll, pitch, yaw))
    return out
