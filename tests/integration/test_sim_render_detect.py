"""The simulator's camera and markercli's detector together: a rendered marker
is found at its true offset from the vehicle, both renderers agree, and the
`detect` command works on a saved frame with the camera.yaml the sim writes."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from markercli import frames
from markercli.cli import main
from markercli.config import MarkersConfig
from sim.config import WorldConfig, load_world
from markercli.detect import MarkerDetector
from markercli.fileio import atomic_path
from sim.camera import SimCamera
from sim.world import T_ned_marker

EXAMPLE_WORLD = "examples/world.yaml"

#: vehicle poses relative to the marker: (north, east offset m, altitude above ground m, roll, pitch, yaw deg)
POSES = [
    (0.0, 0.0, 4.0, 0.0, 0.0, 0.0),
    (-1.2, 0.6, 4.0, 3.0, -4.0, 35.0),
    (0.5, -0.9, 3.0, -5.0, 6.0, -120.0),
    (0.1, 0.1, 1.8, 2.0, 2.0, 170.0),
]


def _truth(world: WorldConfig, p_ned: np.ndarray, R_ned_body: np.ndarray) -> tuple[np.ndarray, float]:
    """The marker's centre in the body frame (FRD, m) and the heading change that aligns the body with its +X."""
    T = T_ned_marker(world.markers[0])
    offset = R_ned_body.T @ (T[:3, 3] - p_ned)
    _, _, yaw = frames.attitude_from_R_ned_body(R_ned_body)
    return offset, math.degrees(frames.wrap_pi(math.radians(world.markers[0].yaw_deg) - yaw))


def _pose(world: WorldConfig, dn, de, alt, roll, pitch, yaw):
    m = world.markers[0]
    p = np.array([m.north_m + dn, m.east_m + de, -alt])
    return p, frames.R_ned_body_from_attitude(math.radians(roll), math.radians(pitch), math.radians(yaw))


def _markers(world: WorldConfig) -> MarkersConfig:
    m = world.markers[0]
    return MarkersConfig(dictionary=m.dictionary, size_m=m.size_m)


@pytest.fixture(scope="module")
def world() -> WorldConfig:
    return load_world(EXAMPLE_WORLD)


@pytest.fixture(scope="module")
def detections(world):
    """{renderer: [(Detection, true offset, true yaw_to_align_deg)]} for POSES."""
    out = {}
    for renderer in ("fast", "tiny"):
        cam = SimCamera(world, renderer=renderer)
        det = MarkerDetector(_markers(world), cam.camera_model(), cam.vehicle)
        rows = []
        try:
            for pose in POSES:
                p, R = _pose(world, *pose)
                found = det.detect(cam.render(p, R), attitude_rad=(math.radians(pose[3]), math.radians(pose[4])))
                assert [d.id for d in found] == [world.markers[0].id], f"{renderer} {pose}"
                rows.append((found[0], *_truth(world, p, R)))
        finally:
            cam.close()
        out[renderer] = rows
    return out


@pytest.mark.parametrize("renderer, rel", [("fast", 0.01), ("tiny", 0.02)])
def test_detected_offset_is_the_true_offset(detections, renderer, rel):
    for d, offset, yaw_align in detections[renderer]:
        dist = float(np.linalg.norm(offset))
        assert np.linalg.norm(d.marker_offset_frd_m - offset) < rel * dist
        assert d.distance_m == pytest.approx(dist, rel=rel)
        assert abs(frames.wrap_180(d.yaw_to_align_deg - yaw_align)) < 1.0


def test_fast_and_tiny_agree_on_detected_pose(detections):
    for (a, offset, _), (b, _, _) in zip(detections["fast"], detections["tiny"]):
        assert np.linalg.norm(a.marker_offset_frd_m - b.marker_offset_frd_m) < 0.02 * np.linalg.norm(offset)
        assert abs(frames.wrap_180(a.yaw_to_align_deg - b.yaw_to_align_deg)) < 1.0


@pytest.mark.parametrize("renderer", ["fast", "tiny"])
def test_detect_command_on_a_distorted_sim_frame(tmp_path, capsys, world, renderer):
    w = world.model_copy(update={"camera_distortion": [-0.15, 0.03, 0.0005, -0.0005, 0.0]})
    cam = SimCamera(w, renderer=renderer)
    try:
        # marker near the image corner, where the distortion is strongest
        p, R = _pose(w, 0.9, -1.2, 3.5, 0.0, 0.0, 10.0)
        image = cam.render(p, R)
        cam.write_camera_yaml(tmp_path / "camera.yaml")
    finally:
        cam.close()
    with atomic_path(tmp_path / "frame.png") as tmp:
        cv2.imwrite(str(tmp), image)
    m = w.markers[0]
    code = main(["detect", str(tmp_path / "frame.png"), "--camera", str(tmp_path / "camera.yaml"),
                 "--dictionary", m.dictionary, "--size-m", str(m.size_m), "--json"])
    assert code == 0
    rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    (d,) = rec["detections"]
    assert d["id"] == m.id
    offset, _ = _truth(w, p, R)
    got = np.asarray(d["marker_offset_frd_m"])
    assert np.linalg.norm(got - offset) < 0.02 * np.linalg.norm(offset)
