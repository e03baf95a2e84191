"""Search plans, QGC WPL 110 round trip, footprint spacing and the geofence."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from markercli import geodesy
from markercli.config import Camera, MissionConfig, SearchArea
from markercli.errors import InputError
from markercli.missions import (
    camera_footprint_m,
    fence_problem,
    lawnmower_plan,
    line_spacing_m,
    plan_fence_problem,
    plan_for,
    plan_ne,
    read_wpl,
    research_plan,
    square_plan,
    wpl_items,
    write_wpl,
)

HOME = (-35.363261, 149.165230, 584.0)


def test_square_is_the_thesis_plan():
    plan = square_plan(HOME[0], HOME[1], 4.0, 8.0)
    assert len(plan) == 5
    ne = plan_ne(plan)
    assert np.allclose(ne[0], ne[-1])  # closes the square
    assert np.allclose(np.abs(ne), 4.0)
    sides = np.linalg.norm(np.diff(ne, axis=0), axis=1)
    assert np.allclose(sides, 8.0)
    for w in plan:  # lat/lon agree with the metres
        n, e, _ = geodesy.ned_from_geodetic(w.lat_deg, w.lon_deg, HOME[2], *HOME)
        assert abs(n - w.north_m) < 1e-3 and abs(e - w.east_m) < 1e-3
        assert w.rel_alt_m == 4.0


def test_footprint_and_spacing():
    cam = Camera.from_fov(640, 480, 60.0)
    w, h = camera_footprint_m(cam, 4.0)
    assert w == pytest.approx(2 * 4.0 * math.tan(math.radians(30)), rel=1e-3)
    assert h == pytest.approx(w * 480 / 640, rel=1e-3)
    assert line_spacing_m(cam, 4.0, overlap=0.0) == pytest.approx(h, rel=1e-9)
    assert line_spacing_m(cam, 8.0, overlap=0.5) == pytest.approx(h, rel=1e-3)
    with pytest.raises(InputError):
        camera_footprint_m(cam, 0.0)


def test_lawnmower_covers_the_area():
    cam = Camera.from_fov(640, 480, 60.0)
    area = SearchArea(north_min_m=-10, north_max_m=10, east_min_m=-6, east_max_m=6)
    spacing = line_spacing_m(cam, 4.0, 0.3)
    plan = lawnmower_plan(HOME[0], HOME[1], 4.0, area, spacing)
    ne = plan_ne(plan)
    lines_e = sorted(set(np.round(ne[:, 1], 6)))
    assert np.all(np.diff(lines_e) <= spacing + 1e-9)
    # every point of the area is within half a footprint width of a line
    assert lines_e[0] - area.east_min_m <= spacing / 2 + 1e-9
    assert area.east_max_m - lines_e[-1] <= spacing / 2 + 1e-9
    assert set(np.round(ne[:, 0], 6)) == {-10.0, 10.0}
    # alternate directions: consecutive lines run opposite ways
    assert ne[1, 0] == ne[2, 0]


def test_plan_for_config():
    cam = Camera.from_fov(640, 480, 60.0)
    assert len(plan_for(MissionConfig(), HOME[0], HOME[1], cam)) == 5
    lm = plan_for(MissionConfig(pattern="lawnmower"), HOME[0], HOME[1], cam)
    assert len(lm) % 2 == 0 and len(lm) >= 4


def test_wpl_round_trip(tmp_path):
    plan = square_plan(HOME[0], HOME[1], 4.0, 8.0)
    items = wpl_items(*HOME, plan)
    p = write_wpl(tmp_path / "plan.waypoints", items)
    text = p.read_text()
    assert text.startswith("QGC WPL 110\n")
    assert text.splitlines()[1].split("\t")[:4] == ["0", "1", "0", "16"]  # home, current, global frame
    back = read_wpl(p)
    assert len(back) == 6
    for a, b in zip(items, back):
        assert (a.seq, a.frame, a.command) == (b.seq, b.frame, b.command)
        assert a.lat_deg == pytest.approx(b.lat_deg, abs=1e-8) and a.alt_m == pytest.approx(b.alt_m, abs=1e-6)
    assert all(b.frame == 3 for b in back[1:])


def test_wpl_reader_errors(tmp_path):
    bad = tmp_path / "bad.waypoints"
    bad.write_text("hello\n")
    with pytest.raises(InputError, match="not a QGC WPL 110"):
        read_wpl(bad)
    bad.write_text("QGC WPL 110\n0\t1\t0\n")
    with pytest.raises(InputError, match="line 2: expected 12 fields"):
        read_wpl(bad)
    with pytest.raises(InputError, match="cannot read"):
        read_wpl(tmp_path / "missing.waypoints")


def test_fence():
    assert fence_problem(3, 4, 4, 10, 1) is None
    assert "beyond max_distance_m" in fence_problem(30, 40, 4, 10, 1)
    assert "below min_altitude_m" in fence_problem(1, 1, 0.5, 10, 1)
    assert "finite" in fence_problem(float("nan"), 0, 4, 10, 1)
    plan = square_plan(HOME[0], HOME[1], 4.0, 80.0)
    assert "waypoint 1" in plan_fence_problem(plan, 50.0, 1.0)
    assert plan_fence_problem(square_plan(HOME[0], HOME[1], 4.0, 8.0), 50.0, 1.0) is None


@settings(max_examples=40, deadline=None)
@given(side=st.floats(1, 200), alt=st.floats(1, 100))
def test_square_any_size(side, alt):
    ne = plan_ne(square_plan(HOME[0], HOME[1], alt, side))
    assert np.allclose(np.abs(ne), side / 2, atol=1e-9)


def test_mission_config_checks():
    from markercli.config import parse_model
    from markercli.errors import ConfigError

    with pytest.raises(ConfigError, match="final_altitude_m"):
        parse_model(MissionConfig, {"altitude_m": 4, "final_altitude_m": 5}, "mission.yaml")
    with pytest.raises(ConfigError, match="unknown key"):
        parse_model(MissionConfig, {"altitud_m": 4}, "mission.yaml")
    with pytest.raises(ConfigError, match="north_max_m"):
        parse_model(MissionConfig, {"area": {"north_min_m": 5, "north_max_m": 1}}, "mission.yaml")


def test_example_mission_is_the_defaults():
    from pathlib import Path

    from markercli.config import load_mission

    ex = load_mission(Path(__file__).resolve().parents[2] / "examples" / "mission.yaml")
    assert ex == MissionConfig()


def test_wpl_with_speed_item():
    plan = square_plan(HOME[0], HOME[1], 4.0, 8.0)
    items = wpl_items(*HOME, plan, speed_mps=2.5)
    assert [i.command for i in items] == [16, 178, 16, 16, 16, 16, 16]
    assert items[1].params[:2] == (1, 2.5) and [i.seq for i in items] == list(range(7))


def test_lawnmower_starts_at_the_nearest_corner():
    area = SearchArea(north_min_m=0, north_max_m=20, east_min_m=0, east_max_m=10)
    for start, first in (((0, 0), (0, "w")), ((20, 10), (20, "e")), ((19, 1), (20, "w")), ((1, 9), (0, "e"))):
        ne = plan_ne(lawnmower_plan(HOME[0], HOME[1], 4.0, area, 2.5, start_ne_m=start))
        assert ne[0, 0] == pytest.approx(first[0])
        assert (ne[0, 1] < 5) == (first[1] == "w")
        assert len(ne) == 8  # 4 lines, whatever the corner


def test_research_square_is_shrunk_and_grown_by_half_a_line_spacing():
    cam = Camera.from_fov(640, 480, 60.0)
    m = MissionConfig()
    half = line_spacing_m(cam, m.altitude_m, m.footprint_overlap) / 2
    ne = plan_ne(research_plan(m, HOME[0], HOME[1], cam))
    assert len(ne) == 10
    assert np.allclose(np.abs(ne[:5]), 4.0 - half) and np.allclose(np.abs(ne[5:]), 4.0 + half)


def test_research_lawnmower_flies_between_the_first_pass_lines_and_on_the_edges():
    cam = Camera.from_fov(640, 480, 60.0)
    m = MissionConfig(pattern="lawnmower", area={"north_min_m": -5, "north_max_m": 5, "east_min_m": -5,
                                                 "east_max_m": 5})
    first = sorted(set(np.round(plan_ne(plan_for(m, HOME[0], HOME[1], cam))[:, 1], 6)))
    ne = plan_ne(research_plan(m, HOME[0], HOME[1], cam))
    second = sorted(set(np.round(ne[:, 1], 6)))
    assert len(second) == len(first) + 1 and second[0] == -5.0 and second[-1] == 5.0
    mids = [(a + b) / 2 for a, b in itertools.pairwise(second)]
    assert np.allclose(mids, first)
    half = line_spacing_m(cam, m.altitude_m, m.footprint_overlap) / 2
    assert ne[:, 0].min() == pytest.approx(-5 - half) and ne[:, 0].max() == pytest.approx(5 + half)
