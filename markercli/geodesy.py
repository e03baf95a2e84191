"""WGS84 geodesy: local NED offsets <-> latitude/longitude, bearings, distances.

Latitudes and longitudes are degrees (named ``*_deg``), distances metres.
The ellipsoidal solutions come from well-kept libraries: geographiclib
(Karney's direct/inverse geodesic) and pymap3d (geodetic <-> local NED).
The thesis's spherical destination formula (eqs. 3.4.24, 3.4.25) is kept as
a reference to compare against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d
from geographiclib.geodesic import Geodesic

from markercli.errors import InputError

_WGS84 = Geodesic.WGS84
#: Mean earth radius (m) for the thesis's spherical formula.
EARTH_RADIUS_M = 6371008.8


def check_lat_lon(lat_deg: float, lon_deg: float) -> None:
    """InputError for a latitude outside [-90, 90] or a longitude outside [-180, 180]."""
    if not (math.isfinite(lat_deg) and -90.0 <= lat_deg <= 90.0):
        raise InputError(f"latitude {lat_deg} is out of range: expected -90 to 90 degrees")
    if not (math.isfinite(lon_deg) and -180.0 <= lon_deg <= 180.0):
        raise InputError(f"longitude {lon_deg} is out of range: expected -180 to 180 degrees")


@dataclass(frozen=True)
class GeoPoint:
    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


def destination(lat_deg: float, lon_deg: float, bearing_deg: float, distance_m: float) -> tuple[float, float]:
    """Direct geodesic on WGS84: the point `distance_m` away along `bearing_deg`
    (clockwise from true north). Returns (lat_deg, lon_deg)."""
    r = _WGS84.Direct(lat_deg, lon_deg, bearing_deg, distance_m)
    return r["lat2"], _wrap_lon(r["lon2"])


def inverse(lat1_deg: float, lon1_deg: float, lat2_deg: float, lon2_deg: float) -> tuple[float, float]:
    """Inverse geodesic on WGS84: (distance_m, initial bearing_deg in [0, 360)) from 1 to 2."""
    r = _WGS84.Inverse(lat1_deg, lon1_deg, lat2_deg, lon2_deg)
    return r["s12"], r["azi1"] % 360.0


def destination_spherical(lat_deg: float, lon_deg: float, bearing_deg: float, distance_m: float,
                          radius_m: float = EARTH_RADIUS_M) -> tuple[float, float]:
    """Thesis eqs. 3.4.24 and 3.4.25 on a sphere of `radius_m` (reference only)."""
    phi1, lam1 = math.radians(lat_deg), math.radians(lon_deg)
    theta, delta = math.radians(bearing_deg), distance_m / radius_m
    phi2 = math.asin(math.sin(phi1) * math.cos(delta) + math.cos(phi1) * math.sin(delta) * math.cos(theta))
    lam2 = lam1 + math.atan2(math.sin(theta) * math.sin(delta) * math.cos(phi1),
                             math.cos(delta) - math.sin(phi1) * math.sin(phi2))
    return math.degrees(phi2), _wrap_lon(math.degrees(lam2))


def offset_ned(lat_deg: float, lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """The point `north_m`, `east_m` from (lat, lon), along the direct geodesic."""
    dist = math.hypot(north_m, east_m)
    if dist == 0.0:
        return lat_deg, lon_deg
    return destination(lat_deg, lon_deg, math.degrees(math.atan2(east_m, north_m)), dist)


def ned_from_geodetic(lat_deg: float, lon_deg: float, alt_m: float,
                      lat0_deg: float, lon0_deg: float, alt0_m: float) -> np.ndarray:
    """Local NED position (3,) in metres of a point relative to an origin (WGS84)."""
    n, e, d = pymap3d.geodetic2ned(lat_deg, lon_deg, alt_m, lat0_deg, lon0_deg, alt0_m)
    return np.array([float(n), float(e), float(d)])


def geodetic_from_ned(p_ned_m, lat0_deg: float, lon0_deg: float, alt0_m: float) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m) of a local NED position (metres) relative to an origin."""
    n, e, d = (float(x) for x in np.asarray(p_ned_m, dtype=float).reshape(3))
    lat, lon, alt = pymap3d.ned2geodetic(n, e, d, lat0_deg, lon0_deg, alt0_m)
    return float(lat), _wrap_lon(float(lon)), float(alt)


def _wrap_lon(lon_deg: float) -> float:
    return ((lon_deg + 180.0) % 360.0) - 180.0 if not -180.0 <= lon_deg <= 180.0 else lon_deg
