"""mission.altitude_m: auto (issue 24 part 2): the highest search altitude the smallest marker allows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from markercli import search_altitude, search_scale
from markercli.config import Camera, MarkersConfig, MissionConfig, VehicleConfig
from markercli.errors import ConfigError
from markercli.missions import line_spacing_m, plan_for

R_DOWN = VehicleConfig().R_body_cam_matrix()


def pinhole(f_px: float = 500.0, width: int = 640, height: int = 480) -> Camera:
    K = np.array([[f_px, 0.0, (width - 1) / 2], [0.0, f_px, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(K=K, dist=np.zeros(5), width=width, height=height)


def test_level_camera_by_hand(monkeypatch):
    """No tilt, a down-looking pinhole: a flat marker lies in a plane parallel to the image, so its image
    is the marker scaled by f / depth everywhere in the view: side = 500 px x 0.41 m / (h + 1 m margin)
    >= 20 px holds up to h = 9.25 m, rounded down to 9.2 m (9.3 m: 205 / 10.3 = 19.9 px)."""
    monkeypatch.setattr(search_scale, "SEARCH_TILT_DEG", 0.0)
    a = search_altitude.auto_altitude(pinhole(), R_DOWN, 0.41, 1.0, 120.0)
    assert a.altitude_m == pytest.approx(9.2) and not a.capped
    assert a.side_px == pytest.approx(500 * 0.41 / 10.2, rel=1e-6)
    # the other margin figures by hand too: 2 m of altitude margin -> 205 / 20 - 2 = 8.25 -> 8.2 m
    monkeypatch.setattr(search_scale, "ALTITUDE_MARGIN_M", 2.0)
    assert search_altitude.auto_altitude(pinhole(), R_DOWN, 0.41, 1.0, 120.0).altitude_m == pytest.approx(8.2)
    # a longer focal length, higher: 900 x 0.41 / 20 - 2 = 16.45 -> 16.4 m
    assert search_altitude.auto_altitude(pinhole(900.0), R_DOWN, 0.41, 1.0, 120.0).altitude_m == pytest.approx(16.4)


def test_tilted_search_is_the_highest_step_that_holds():
    """With the search's 15 degrees of tilt the worst view is oblique, at the image's edge: the answer is
    the last 0.1 m step at which search_scale's guaranteed side is still 20 px, and below the level
    camera's 200 / 20 - 1 = 9 m; the example's simulator camera (640x480, 60 deg) and its 0.4 m marker: 5 m."""
    cam = pinhole()
    a = search_altitude.auto_altitude(cam, R_DOWN, 0.4, 1.0, 120.0)
    side = search_scale.mission_side_px(MarkersConfig(dictionary="DICT_6X6_250", size_m=0.4), cam, R_DOWN,
                                        a.altitude_m)
    assert side == pytest.approx(a.side_px) and side >= search_altitude.GUARANTEED_SIDE_PX
    above = search_scale.mission_side_px(MarkersConfig(dictionary="DICT_6X6_250", size_m=0.4), cam, R_DOWN,
                                         a.altitude_m + search_altitude.STEP_M)
    assert above < search_altitude.GUARANTEED_SIDE_PX
    assert 4.0 < a.altitude_m < 9.0
    sim_cam = Camera.from_fov(640, 480, 60.0)
    assert search_altitude.auto_altitude(sim_cam, R_DOWN, 0.4, 1.0, 120.0).altitude_m == pytest.approx(5.0)


def test_capped_by_max_altitude(monkeypatch):
    monkeypatch.setattr(search_scale, "SEARCH_TILT_DEG", 0.0)
    a = search_altitude.auto_altitude(pinhole(), R_DOWN, 0.41, 1.0, 6.0)
    assert a.altitude_m == 6.0 and a.capped and a.side_px == pytest.approx(205 / 7, rel=1e-6)
    assert "capped by max_altitude_m" in a.why


def test_refused_when_too_small_even_at_min_altitude(monkeypatch):
    """500 px x 0.05 m / (1 m + 1 m) = 12.5 px at min_altitude_m: no altitude works, one line."""
    monkeypatch.setattr(search_scale, "SEARCH_TILT_DEG", 0.0)
    with pytest.raises(ConfigError) as e:
        search_altitude.auto_altitude(pinhole(), R_DOWN, 0.05, 1.0, 120.0)
    line = str(e.value)
    assert "\n" not in line and "12.5 px" in line and "min_altitude_m 1 m" in line and "no search altitude" in line
    assert e.value.exit_code == 2
    # the floor is min_altitude_m: 0.21 m -> 105 / 4 = 26 px at 3 m, up to 105 / 20 - 1 = 4.25 -> 4.2 m;
    # refused from a floor of 5 m (105 / 6 = 17.5 px)
    assert search_altitude.auto_altitude(pinhole(), R_DOWN, 0.21, 3.0, 120.0).altitude_m == pytest.approx(4.2)
    with pytest.raises(ConfigError, match="17.5 px"):
        search_altitude.auto_altitude(pinhole(), R_DOWN, 0.21, 5.0, 120.0)


def test_resolve_the_mission(monkeypatch):
    """resolve: a number stays; auto becomes the altitude for the smallest wanted marker, the lawnmower's
    spacing from the footprint there; below final_altitude_m it is refused."""
    monkeypatch.setattr(search_scale, "SEARCH_TILT_DEG", 0.0)
    cam, v = pinhole(), VehicleConfig()
    mk = MarkersConfig(dictionary="DICT_6X6_250", size_m=0.8, sizes_m={3: 0.41}, target_ids=[3, 9])
    given = MissionConfig()
    assert search_altitude.resolve(given, mk, cam, v) == (given, None)
    m, auto = search_altitude.resolve(MissionConfig(altitude_m="auto", pattern="lawnmower"), mk, cam, v)
    assert m.altitude_m == pytest.approx(9.2) and auto.size_m == 0.41 and isinstance(m, MissionConfig)
    plan = plan_for(m, -35.0, 149.0, cam)
    assert {w.rel_alt_m for w in plan} == {9.2}
    east = sorted({round(w.east_m, 6) for w in plan})
    spacing = line_spacing_m(cam, 9.2, m.footprint_overlap)  # 9.2 x 480 / 500 x 0.7 = 6.18 m
    assert spacing == pytest.approx(9.2 * 480 / 500 * 0.7)
    assert len(east) == math.ceil(20 / spacing) and east[1] - east[0] <= spacing
    sq, _ = search_altitude.resolve(MissionConfig(altitude_m="auto"), mk, cam, v)
    assert [(w.north_m, w.east_m) for w in plan_for(sq, -35.0, 149.0, cam)] == \
        [(w.north_m, w.east_m) for w in plan_for(MissionConfig(), -35.0, 149.0, cam)]  # the square as defined
    with pytest.raises(ConfigError, match="4.2 m, is below final_altitude_m 6"):
        search_altitude.resolve(MissionConfig(altitude_m="auto", final_altitude_m=6.0),
                                MarkersConfig(dictionary="DICT_6X6_250", size_m=0.21), cam, v)
    with pytest.raises(ConfigError, match="no marker size"):
        search_altitude.resolve(MissionConfig(altitude_m="auto"), MarkersConfig(dictionary="DICT_6X6_250"), cam, v)


def test_the_controller_refuses_an_unresolved_auto():
    from markercli.mission_controller import MissionController

    with pytest.raises(ValueError, match="resolve it first"):
        MissionController(MissionConfig(altitude_m="auto"), pinhole())


def test_strip_area_and_rate():
    """A 10 m track seen 2 m wide: 10 x 2 + the two half-disc ends (pi); a square's strips overlap at the
    corners and are counted once; the rate is that per metre flown, per minute of search."""
    assert search_altitude.strip_area_m2(np.array([[0, 0], [10, 0]]), 2.0) == pytest.approx(20 + math.pi, rel=0.01)
    sq = np.array([[4, 4], [-4, 4], [-4, -4], [4, -4], [4, 4]], float)
    assert search_altitude.strip_area_m2(sq, 2.0) == pytest.approx(10 * 10 - 6 * 6 + (math.pi - 4), rel=0.01)
    r = search_altitude.searched_rate(sq, 2.0, 16.0, 30.0)
    assert r["plan_track_m"] == 32.0 and r["searched_area_m2"] == pytest.approx(r["plan_area_m2"] / 2, abs=0.01)
    assert r["area_per_min_m2"] == pytest.approx(r["searched_area_m2"] * 2, abs=0.05)
    assert search_altitude.searched_rate(sq, 2.0, 0.0, 0.0)["area_per_min_m2"] is None
