"""The guaranteed marker side of a search (markercli.search_scale): exact where
the geometry is simple, and never above what the detector measures on rendered
search frames within the tilt bound."""

from __future__ import annotations

import math

import numpy as np
import pytest

from markercli.config import Camera, MarkersConfig, VehicleConfig
from markercli.detect import MarkerDetector
from markercli.pyramid import width_px
from markercli.search_scale import SEARCH_TILT_DEG, mission_detector, mission_side_px, min_marker_side_px
from marker_scenes import SceneMarker, distorted_camera, render_scene


def test_width_of_a_square_is_its_side_and_of_a_flattened_one_its_height():
    sq = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], dtype=float)
    assert width_px(sq) == pytest.approx(10.0)
    turned = sq @ np.array([[math.cos(0.5), -math.sin(0.5)], [math.sin(0.5), math.cos(0.5)]]).T
    assert width_px(turned) == pytest.approx(10.0)
    assert width_px(np.array([[0, 0], [40, 0], [40, 6], [0, 6]], dtype=float)) == pytest.approx(6.0)


def test_level_pinhole_camera_looking_down_sees_the_same_side_everywhere():
    cam = Camera.from_fov(640, 480, 60.0)
    R = VehicleConfig().R_body_cam_matrix()
    assert min_marker_side_px(cam, R, 0.4, 5.0, max_tilt_deg=0.0) == pytest.approx(cam.fx * 0.4 / 5.0, rel=1e-6)
    # tilt and height only make it smaller
    assert min_marker_side_px(cam, R, 0.4, 5.0, 15.0) < cam.fx * 0.4 / 5.0
    assert min_marker_side_px(cam, R, 0.4, 10.0, 15.0) == pytest.approx(
        min_marker_side_px(cam, R, 0.4, 5.0, 15.0) / 2, rel=0.02)


def test_detected_markers_on_rendered_search_frames_are_never_smaller():
    cam = distorted_camera(1280, 720, 70.0)
    vehicle = VehicleConfig()
    alt_m, size_m = 8.0, 0.4
    bound = min_marker_side_px(cam, vehicle.R_body_cam_matrix(), size_m, alt_m, SEARCH_TILT_DEG)
    det = MarkerDetector(MarkersConfig(dictionary="DICT_6X6_250", size_m=size_m), cam)
    rng = np.random.default_rng(7)
    seen = []
    for k in range(30):
        m = SceneMarker(7, size_m, rng.uniform(-4.5, 4.5), rng.uniform(-7.5, 7.5), rng.uniform(-180, 180))
        roll, pitch = rng.uniform(-SEARCH_TILT_DEG, SEARCH_TILT_DEG, 2)
        scene = render_scene([m], cam, (0, 0, -alt_m), roll, pitch, rng.uniform(-180, 180), seed=k, noise_sigma=1.0)
        f = det.find(scene.image)
        seen += [width_px(c) for c in f.corners]
    assert len(seen) >= 10
    assert min(seen) >= bound - 0.5, (min(seen), bound)


def test_mission_side_uses_the_smallest_target_and_defers_to_markers_yaml():
    cam, vehicle = Camera.from_fov(640, 480, 60.0), VehicleConfig()
    R = vehicle.R_body_cam_matrix()
    mk = MarkersConfig(dictionary="DICT_6X6_250", size_m=0.4, sizes_m={3: 0.2}, target_ids=[7, 3])
    assert mission_side_px(mk, cam, R, 4.0) == pytest.approx(min_marker_side_px(cam, R, 0.2, 5.0, SEARCH_TILT_DEG))
    assert mission_side_px(MarkersConfig(dictionary="DICT_6X6_250"), cam, R, 4.0) is None
    own = MarkersConfig.model_validate({"dictionary": "DICT_6X6_250", "size_m": 0.4,
                                        "detector": {"min_marker_side_px": 50}})
    assert mission_side_px(own, cam, R, 4.0) is None
    assert mission_detector(own, cam, vehicle, 4.0).min_marker_side_px == 50
    # the thesis's search: a 0.4 m marker from 4 m with the simulator's camera: 1/2 scale
    assert mission_detector(MarkersConfig(dictionary="DICT_6X6_250", size_m=0.4), cam, vehicle, 4.0).search.level == 1
