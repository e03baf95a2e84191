"""The survey's fusion (markercli.survey): sightings -> one position per marker with sigma_m."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from markercli import geodesy, survey
from markercli.errors import InputError
from markercli.survey import SurveySighting, fuse

HOME = (-35.363261, 149.165230, 584.0)


def sightings(pts, marker_id=5, dt=0.1, **kw):
    return [SurveySighting(i * dt, marker_id, n, e, d, **kw) for i, (n, e, d) in enumerate(pts)]


def test_mean_and_sigma_of_known_sightings():
    # four sightings a square of side 0.2 m around (2, 3), one 0.5 s look each
    pts = [(2.1, 3.1, 4.0), (1.9, 3.1, 4.0), (1.9, 2.9, 4.2), (2.1, 2.9, 4.2)]
    m = fuse(sightings(pts, dt=0.5), HOME)
    assert (m.north_m, m.east_m, m.down_m) == pytest.approx((2.0, 3.0, 4.1))
    assert m.alt_m == pytest.approx(HOME[2] - 4.1)
    assert (m.sightings, m.rejected, m.looks) == (4, 0, 4)
    # radial scatter: each sighting 0.1*sqrt(2) from the mean; with Bessel's n-1: sqrt(4 * 0.02 / 3)
    spread = math.sqrt(4 * 0.02 / 3)
    assert m.spread_m == pytest.approx(spread)
    assert m.sigma_m == pytest.approx(spread / 2)  # no receiver accuracy, no distance: the spread / sqrt(looks)
    lat, lon = geodesy.offset_ned(HOME[0], HOME[1], 2.0, 3.0)
    assert (m.lat_deg, m.lon_deg) == pytest.approx((lat, lon), abs=1e-10)


def test_sigma_adds_the_receiver_and_the_range_bias():
    pts = [(1.0, 1.0, 4.0)] * 5
    m = fuse(sightings(pts, distance_m=4.0, gps_h_acc_m=0.3), HOME)
    assert m.spread_m == 0.0
    assert m.sigma_m == pytest.approx(math.hypot(0.3, survey.POSE_BIAS_REL * 4.0))


def test_frames_of_one_look_are_not_independent():
    rng = np.random.default_rng(3)
    pts = [(float(a), float(b), 4.0) for a, b in rng.normal(0.0, 0.1, (20, 2))]
    one_look = fuse(sightings(pts, dt=0.01), HOME)  # 20 frames in 0.2 s: one look
    many = fuse(sightings(pts, dt=1.0), HOME)  # 20 s apart: 20 looks
    assert one_look.looks == 1 and many.looks == 20
    assert one_look.sigma_m == pytest.approx(one_look.spread_m)
    assert many.sigma_m == pytest.approx(many.spread_m / math.sqrt(20))


def test_an_outlier_is_rejected():
    rng = np.random.default_rng(1)
    pts = [(5.0 + float(a), -2.0 + float(b), 4.0) for a, b in rng.normal(0.0, 0.03, (12, 2))]
    clean = fuse(sightings(pts), HOME)
    bad = fuse(sightings(pts + [(7.0, 0.5, 1.0)]), HOME)  # a wrong pose 3 m away
    assert bad.rejected == 1 and bad.sightings == 12
    assert (bad.north_m, bad.east_m, bad.down_m) == pytest.approx((clean.north_m, clean.east_m, clean.down_m))
    assert math.hypot(bad.north_m - 5.0, bad.east_m + 2.0) < 0.03
    assert bad.sigma_m == pytest.approx(clean.sigma_m)


def test_a_tight_cluster_keeps_its_own_jitter():
    pts = [(0.0, 0.0, 4.0)] * 6 + [(0.05, 0.0, 4.0)]  # zero MAD: the gate's floor keeps the 5 cm one
    assert fuse(sightings(pts), HOME).rejected == 0


def test_refusals():
    with pytest.raises(InputError, match="no sightings"):
        fuse([], HOME)
    with pytest.raises(InputError, match="several markers"):
        fuse(sightings([(0, 0, 4)]) + sightings([(1, 1, 4)], marker_id=6), HOME)


def test_survey_names_a_marker_once_and_writes_its_files(tmp_path):
    sv = survey.Survey(HOME, min_sightings=3)
    news = [sv.add(s) for s in sightings([(1.0, 2.0, 4.0)] * 4, marker_id=9)]
    assert [n is not None for n in news] == [False, False, True, False]
    sv.add(SurveySighting(0.0, 4, 0.0, 0.0, None))  # seen once: not surveyed
    block = sv.summary()
    assert block["markers_found"] == 1 and block["ids"] == [9] and block["seen_too_few_times"] == [4]
    assert block["markers"]["9"]["sightings"] == 4
    paths = survey.write(tmp_path, sv.markers())
    assert [p.name for p in paths] == ["survey.geojson", "survey.csv"]
    g = json.loads((tmp_path / "survey.geojson").read_text())
    (f,) = g["features"]
    assert f["properties"]["id"] == 9 and f["properties"]["sightings"] == 4 and "sigma_m" in f["properties"]
    lat, lon = geodesy.offset_ned(HOME[0], HOME[1], 1.0, 2.0)
    assert f["geometry"]["coordinates"] == pytest.approx([lon, lat, HOME[2] - 4.0], abs=1e-8)
    rows = (tmp_path / "survey.csv").read_text().splitlines()
    assert rows[0] == "id,lat_deg,lon_deg,alt_m,sigma_m,sightings"
    assert rows[1].startswith("9,") and rows[1].endswith(",4")


def test_tlog_poses_interpolate_between_messages():
    from markercli.tlog_poses import TlogPoses

    pos = np.array([[10.0, -35.0, 149.0, 590.0, 6.0], [10.2, -35.0 + 2e-6, 149.0, 591.0, 7.0], [20.0, -35.0, 149.0, 590.0, 6.0]])
    yaw = [math.radians(179.0), math.radians(-179.0)]  # across +/-180: the short way round
    att = np.array([[10.0, 0.0, 0.1, yaw[0]], [10.2, 0.2, 0.1, np.unwrap(yaw)[1]], [20.0, 0.0, 0.0, 0.0]])
    p = TlogPoses(pos, att, HOME)
    t = p.at(10.1)
    assert (t.lat_deg, t.alt_amsl_m, t.rel_alt_m, t.roll_rad) == pytest.approx((-35.0 + 1e-6, 590.5, 6.5, 0.1))
    assert abs(abs(t.yaw_rad) - math.pi) < 1e-9
    assert p.at(9.9) is None and p.at(20.1) is None  # outside the log
    assert p.at(15.0) is None  # 4.8 s from any message: a gap in the telemetry, no pose
