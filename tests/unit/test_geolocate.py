"""geolocate_offset: body offset -> NED with the full attitude -> WGS84 (pure geometry)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from markercli import frames, geodesy
from markercli.errors import InputError
from markercli.geolocate import geojson, geolocate_offset, geolocate_spherical

LAT, LON = -35.363261, 149.165230
D = math.radians


def test_straight_ahead_heading_north_and_east():
    fix = geolocate_offset([10.0, 0.0, 4.0], LAT, LON, 0.0, 0.0, 0.0, alt_m=584.0)
    assert fix.north_m == pytest.approx(10.0) and fix.east_m == pytest.approx(0.0, abs=1e-12)
    assert fix.down_m == pytest.approx(4.0) and fix.alt_m == pytest.approx(580.0)
    assert fix.bearing_deg == pytest.approx(0.0, abs=1e-9) and fix.ground_distance_m == pytest.approx(10.0)
    assert fix.lat_deg > LAT and fix.lon_deg == pytest.approx(LON, abs=1e-12)
    dist, az = geodesy.inverse(LAT, LON, fix.lat_deg, fix.lon_deg)
    assert dist == pytest.approx(10.0, abs=1e-6) and az == pytest.approx(0.0, abs=1e-6)

    fix = geolocate_offset([10.0, 0.0, 4.0], LAT, LON, 0.0, 0.0, D(90.0))
    assert fix.north_m == pytest.approx(0.0, abs=1e-9) and fix.east_m == pytest.approx(10.0)
    assert fix.bearing_deg == pytest.approx(90.0)
    assert fix.alt_m is None


def test_right_of_the_nose_at_heading_300_is_bearing_30():
    fix = geolocate_offset([0.0, 5.0, 3.0], LAT, LON, 0.0, 0.0, D(300.0))
    assert fix.bearing_deg == pytest.approx(30.0)
    assert 0.0 <= geolocate_offset([-1.0, -0.0001, 3.0], LAT, LON, 0, 0, 0).bearing_deg < 360.0


@pytest.mark.parametrize("roll_deg,pitch_deg", [(10.0, 0.0), (0.0, 10.0), (-10.0, 10.0), (10.0, -10.0)])
def test_tilted_vehicle_is_compensated(roll_deg, pitch_deg):
    """The marker right below the vehicle, seen from a vehicle tilted by 10 deg:
    its body-frame offset is off the body z axis, but the fix stays under it."""
    h, yaw = 6.0, D(37.0)
    R_ned_body = frames.R_ned_body_from_attitude(D(roll_deg), D(pitch_deg), yaw)
    p_body_marker_m = R_ned_body.T @ np.array([0.0, 0.0, h])
    assert np.hypot(p_body_marker_m[0], p_body_marker_m[1]) > 0.9  # ~ h * tan(10 deg): what a naive fix would be off by
    fix = geolocate_offset(p_body_marker_m, LAT, LON, D(roll_deg), D(pitch_deg), yaw)
    assert fix.ground_distance_m < 1e-9 and fix.down_m == pytest.approx(h)
    naive = geolocate_offset(p_body_marker_m, LAT, LON, 0.0, 0.0, yaw)
    assert naive.ground_distance_m == pytest.approx(h * math.tan(D(max(abs(roll_deg), abs(pitch_deg)))), rel=0.02) or \
        naive.ground_distance_m > 1.0


def test_marker_orientation_does_not_move_the_fix():
    """The thesis's shortcut (bearing = heading + relative yaw) would rotate the
    fix with the marker; the offset alone decides. The offset of a marker
    straight ahead is [d, 0, h] whatever its yaw, so the bearing is the heading."""
    heading = 123.0
    fix = geolocate_offset([8.0, 0.0, 4.0], LAT, LON, 0.0, 0.0, D(heading))
    assert fix.bearing_deg == pytest.approx(heading)
    shortcut_bearing = heading + 90.0  # marker rotated 90 deg relative to the body
    assert abs(frames.wrap_180(fix.bearing_deg - shortcut_bearing)) == pytest.approx(90.0)


@pytest.mark.parametrize("lat", [-80.0, -35.36, 0.0, 45.0, 70.0])
@pytest.mark.parametrize("bearing", [0.0, 45.0, 90.0, 200.0, 315.0])
def test_ellipsoid_and_spherical_reference_agree_at_10m(lat, bearing):
    fwd = [10.0 * math.cos(D(bearing)), 10.0 * math.sin(D(bearing)), 5.0]
    fix = geolocate_offset(fwd, lat, 20.0, 0.0, 0.0, 0.0)
    lat_s, lon_s = geolocate_spherical(fwd, lat, 20.0, 0.0, 0.0, 0.0)
    apart, _ = geodesy.inverse(fix.lat_deg, fix.lon_deg, lat_s, lon_s)
    # a few centimetres at 10 m: the sphere's radius differs from the ellipsoid's
    # radii of curvature by up to 0.56 % (the meridian at the equator)
    assert apart < 0.06


@settings(max_examples=60, deadline=None)
@given(n=st.floats(-30, 30), e=st.floats(-30, 30), h=st.floats(0.5, 20),
       roll=st.floats(-30, 30), pitch=st.floats(-30, 30), yaw=st.floats(-180, 180),
       lat=st.floats(-85, 85), lon=st.floats(-179.9, 179.9))
def test_fix_round_trips_through_local_ned(n, e, h, roll, pitch, yaw, lat, lon):
    R_ned_body = frames.R_ned_body_from_attitude(D(roll), D(pitch), D(yaw))
    offset = R_ned_body.T @ np.array([n, e, h])
    fix = geolocate_offset(offset, lat, lon, D(roll), D(pitch), D(yaw))
    assert fix.north_m == pytest.approx(n, abs=1e-9) and fix.east_m == pytest.approx(e, abs=1e-9)
    back = geodesy.ned_from_geodetic(fix.lat_deg, fix.lon_deg, 0.0, lat, lon, 0.0)
    assert back[0] == pytest.approx(n, abs=2e-3) and back[1] == pytest.approx(e, abs=2e-3)


@pytest.mark.parametrize("lat,lon", [(91.0, 0.0), (-90.5, 0.0), (0.0, 181.0), (float("nan"), 0.0)])
def test_bad_latitude_longitude(lat, lon):
    with pytest.raises(InputError, match="out of range"):
        geolocate_offset([1.0, 0.0, 1.0], lat, lon, 0.0, 0.0, 0.0)


def test_nonfinite_attitude():
    with pytest.raises(InputError, match="yaw"):
        geolocate_offset([1.0, 0.0, 1.0], 0.0, 0.0, 0.0, 0.0, float("inf"))


def test_geojson_is_lon_lat():
    fix = geolocate_offset([10.0, 0.0, 4.0], LAT, LON, 0.0, 0.0, 0.0, alt_m=584.0)
    gj = geojson([({"id": 7}, fix)], vehicle={"lat": LAT, "lon": LON, "alt_m": 584.0})
    assert gj["type"] == "FeatureCollection" and len(gj["features"]) == 2
    veh, mk = gj["features"]
    assert veh["geometry"]["coordinates"] == [LON, LAT, 584.0]
    assert mk["geometry"]["coordinates"][:2] == [round(fix.lon_deg, 9), round(fix.lat_deg, 9)]
    assert mk["properties"]["id"] == 7 and mk["properties"]["bearing_deg"] == 0.0
