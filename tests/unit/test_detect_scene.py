"""detect + geolocate on rendered ground-truth scenes (markers on the ground,
distorted camera, vehicle with a known position and attitude)."""

import math

import numpy as np
import pytest

from marker_scenes import SceneMarker, distorted_camera, flight_path, marker_planes, render_scene  # noqa: E402

from markercli import frames, geodesy  # noqa: E402
from markercli.config import MarkersConfig, VehicleConfig  # noqa: E402
from markercli.detect import MarkerDetector  # noqa: E402
from markercli.geolocate import geolocate_offset  # noqa: E402

CAM = distorted_camera()
LAT, LON = -35.363261, 149.165230
D = math.radians


def _only(dets, marker_id):
    found = [d for d in dets if d.id == marker_id]
    assert len(found) == 1, [d.id for d in dets]
    return found[0]


def test_level_vehicle_4m_above_gives_0_0_4():
    scene = render_scene([SceneMarker(7, 0.4, 0.0, 0.0, yaw_deg=30.0)], CAM, (0.0, 0.0, -4.0))
    d = _only(MarkerDetector(MarkersConfig(size_m=0.4), CAM).detect(scene.image, (0.0, 0.0)), 7)
    assert d.marker_offset_frd_m == pytest.approx([0.0, 0.0, 4.0], abs=0.04)
    assert d.yaw_to_align_deg == pytest.approx(30.0, abs=1.0)
    assert d.reprojection_error_px < 0.5


CASES = [
    # (north, east, marker yaw), vehicle (n, e, d), roll, pitch, yaw
    ((1.0, 0.5, 30.0), (0.0, 0.0, -3.0), 0.0, 0.0, 0.0),
    ((2.0, -1.0, -100.0), (0.0, 0.0, -6.0), 5.0, -8.0, 20.0),
    ((-1.5, 2.0, 170.0), (0.5, 0.5, -8.0), -6.0, 4.0, -135.0),
    ((0.3, 0.2, 45.0), (0.0, 0.0, -1.5), 10.0, 10.0, 90.0),
    ((4.0, 1.0, 0.0), (0.0, 0.0, -10.0), 0.0, 10.0, 10.0),
]


@pytest.mark.parametrize("marker,pos,roll,pitch,yaw", CASES)
def test_offset_bearing_yaw_to_align_and_fix(marker, pos, roll, pitch, yaw):
    n, e, myaw = marker
    scene = render_scene([SceneMarker(3, 0.5, n, e, myaw)], CAM, pos, roll, pitch, yaw, seed=2, noise_sigma=2.0)
    truth = scene.truth[3]
    assert truth.in_view
    d = _only(MarkerDetector(MarkersConfig(size_m=0.5), CAM).detect(scene.image, (scene.roll_rad, scene.pitch_rad)), 3)
    dist = np.linalg.norm(truth.p_body_marker_m)
    # sub-pixel corners of a ~20 px marker at 10 m are good to ~0.5 px: 3 % of the range
    assert np.linalg.norm(d.marker_offset_frd_m - truth.p_body_marker_m) < 0.03 * dist
    assert abs(frames.wrap_180(d.bearing_deg - truth.bearing_deg)) < 2.0
    assert abs(frames.wrap_180(d.yaw_to_align_deg - truth.yaw_to_align_deg)) < 2.0
    # geolocation: compare with the truth's position carried along the geodesic
    lat_v, lon_v = geodesy.offset_ned(LAT, LON, pos[0], pos[1])
    fix = geolocate_offset(d.marker_offset_frd_m, lat_v, lon_v, scene.roll_rad, scene.pitch_rad, scene.yaw_rad)
    lat_t, lon_t = geodesy.offset_ned(LAT, LON, n, e)
    err_m, _ = geodesy.inverse(fix.lat_deg, fix.lon_deg, lat_t, lon_t)
    assert err_m < 0.03 * dist
    assert abs(frames.wrap_180(fix.bearing_deg - truth.true_bearing_deg)) < 2.0


def test_marker_straight_ahead_rotated_90_has_bearing_equal_heading():
    heading = 40.0
    ahead = 2.0
    n, e = ahead * math.cos(D(heading)), ahead * math.sin(D(heading))
    scene = render_scene([SceneMarker(9, 0.4, n, e, yaw_deg=heading + 90.0)], CAM, (0, 0, -5.0), 0, 0, heading)
    d = _only(MarkerDetector(MarkersConfig(size_m=0.4), CAM).detect(scene.image, (0.0, 0.0)), 9)
    assert d.bearing_deg == pytest.approx(0.0, abs=1.0)
    assert d.yaw_to_align_deg == pytest.approx(90.0, abs=1.5)
    fix = geolocate_offset(d.marker_offset_frd_m, LAT, LON, 0.0, 0.0, D(heading))
    assert fix.bearing_deg == pytest.approx(heading, abs=1.0)
    assert fix.ground_distance_m == pytest.approx(ahead, abs=0.05)
    # the thesis's shortcut would put it at heading + relative yaw = 130 deg
    assert abs(frames.wrap_180(fix.bearing_deg - (heading + d.yaw_to_align_deg))) > 80.0


@pytest.mark.parametrize("roll,pitch", [(10.0, 0.0), (0.0, 10.0), (10.0, -10.0)])
def test_tilted_vehicle_is_compensated_end_to_end(roll, pitch):
    """The marker right below a vehicle tilted by 10 degrees: with the attitude,
    the fix is under the vehicle; taking the vehicle as level shifts it ~0.9 m."""
    h = 5.0
    scene = render_scene([SceneMarker(4, 0.4, 0.0, 0.0, 15.0)], CAM, (0, 0, -h), roll, pitch, 70.0)
    d = _only(MarkerDetector(MarkersConfig(size_m=0.4), CAM).detect(scene.image, (scene.roll_rad, scene.pitch_rad)), 4)
    fix = geolocate_offset(d.marker_offset_frd_m, LAT, LON, scene.roll_rad, scene.pitch_rad, scene.yaw_rad)
    assert fix.ground_distance_m < 0.05
    assert fix.down_m == pytest.approx(h, abs=0.05)
    level = geolocate_offset(d.marker_offset_frd_m, LAT, LON, 0.0, 0.0, scene.yaw_rad)
    assert level.ground_distance_m > 0.8


def test_per_id_sizes():
    markers = [SceneMarker(1, 0.2, 0.6, -0.4, 0.0), SceneMarker(23, 0.5, -0.7, 0.6, 60.0)]
    scene = render_scene(markers, CAM, (0, 0, -4.0), 0, 0, 0)
    mk = MarkersConfig(size_m=0.2, sizes_m={23: 0.5})
    dets = MarkerDetector(mk, CAM).detect(scene.image, (0.0, 0.0))
    for m in markers:
        d = _only(dets, m.id)
        assert d.size_m == m.size_m
        assert d.distance_m == pytest.approx(np.linalg.norm(scene.truth[m.id].p_body_marker_m), rel=0.02)
    wrong = _only(MarkerDetector(MarkersConfig(size_m=0.2), CAM).detect(scene.image, (0.0, 0.0)), 23)
    assert wrong.distance_m == pytest.approx(_only(dets, 23).distance_m * 0.2 / 0.5, rel=1e-6)


def test_vehicle_mount_yaw_and_offset():
    """A down camera turned 90 deg right on its mount, 0.2 m ahead of the centre."""
    veh = VehicleConfig(mount={"pitch_deg": -90.0, "yaw_deg": 90.0}, camera_offset_frd_m=[0.2, 0.0, 0.1])
    scene = render_scene([SceneMarker(5, 0.4, 0.8, 0.3, -20.0)], CAM, (0, 0, -4.0), 3, -2, 0, vehicle=veh)
    d = _only(MarkerDetector(MarkersConfig(size_m=0.4), CAM, veh).detect(scene.image, (scene.roll_rad, scene.pitch_rad)), 5)
    assert np.linalg.norm(d.marker_offset_frd_m - scene.truth[5].p_body_marker_m) < 0.06
    assert abs(frames.wrap_180(d.yaw_to_align_deg - scene.truth[5].yaw_to_align_deg)) < 2.0


def test_tracking_matches_full_frame_search_on_a_flight():
    markers = [SceneMarker(7, 0.5, 0.0, 0.0, 30.0)]
    planes = marker_planes(markers, "grass", 0)
    full = MarkerDetector(MarkersConfig(size_m=0.5), CAM)
    tracked = MarkerDetector(MarkersConfig(size_m=0.5), CAM, tracking=True)
    seen = 0
    for p, roll, pitch, yaw in flight_path(40, altitude_m=5.0, speed_mps=1.0, seed=3):
        scene = render_scene(markers, CAM, p, roll, pitch, yaw, planes=planes)
        a = full.detect(scene.image, (scene.roll_rad, scene.pitch_rad))
        b = tracked.detect(scene.image, (scene.roll_rad, scene.pitch_rad))
        assert [d.id for d in a] == [d.id for d in b]
        for da, db in zip(a, b):
            assert np.abs(da.corners_px - db.corners_px).max() < 0.05
            assert np.allclose(da.tvec, db.tvec, atol=1e-3)
        seen += bool(a)
    assert seen >= 30
    assert tracked.stats["roi_hits"] >= 20


@pytest.mark.parametrize("pose_backend", ["ippe", "opencv"])
@pytest.mark.parametrize("marker_yaw_deg", [0.0, 15.0, -180.0])
def test_without_an_attitude_yaw_to_align_comes_from_the_pose_a_level_vehicle_sees(pose_backend, marker_yaw_deg):
    """Issue 23 item 7: yaw_to_align assumes a level vehicle, so it is read from the solution a flat marker
    under a level vehicle gives. On these clean renders the lower-error solution's yaw was 11.8-12.6 deg
    off; the pose reported (rvec, tvec) stays the lower-error one."""
    scene = render_scene([SceneMarker(7, 0.2, 1.5, -1.0, yaw_deg=marker_yaw_deg)], CAM, (0.0, 0.0, -4.0))
    det = MarkerDetector(MarkersConfig(size_m=0.2), CAM, pose_backend=pose_backend)
    d = _only(det.detect(scene.image), 7)
    assert abs(frames.wrap_180(d.yaw_to_align_deg - scene.truth[7].yaw_to_align_deg)) < 2.0
    level = _only(det.detect(scene.image, (0.0, 0.0)), 7)
    assert d.reprojection_error_px <= level.reprojection_error_px + 1e-9
