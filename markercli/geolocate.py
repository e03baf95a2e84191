"""Where a detected marker is on the earth: body-frame offset -> NED -> WGS84.

The offset of the marker in the body FRD frame (metres) is rotated into
local NED with the vehicle's full attitude (roll, pitch, yaw), so a tilted
vehicle does not shift the estimate, and the horizontal part is carried
along the direct geodesic on the WGS84 ellipsoid (geographiclib).

Not the thesis's shortcut (3.5.2, bearing = heading + the relative yaw
between the frames): the bearing comes from the direction of the horizontal
offset; the marker's own orientation does not change where it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from markercli import frames, geodesy
from markercli.errors import InputError


@dataclass(frozen=True)
class GeoFix:
    """A marker's position. lat_deg, lon_deg: WGS84. north_m, east_m, down_m:
    marker minus vehicle in local NED (metres). ground_distance_m: horizontal
    distance. bearing_deg: true bearing from the vehicle, clockwise from north,
    [0, 360). alt_m: the marker's altitude (vehicle altitude minus down_m) when
    the vehicle's altitude was given, else None."""

    lat_deg: float
    lon_deg: float
    north_m: float
    east_m: float
    down_m: float
    ground_distance_m: float
    bearing_deg: float
    alt_m: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "lat": round(self.lat_deg, 9),
            "lon": round(self.lon_deg, 9),
            "alt_m": None if self.alt_m is None else round(self.alt_m, 3),
            "north_m": round(self.north_m, 4),
            "east_m": round(self.east_m, 4),
            "down_m": round(self.down_m, 4),
            "ground_distance_m": round(self.ground_distance_m, 4),
            "bearing_deg": round(self.bearing_deg, 3),
        }


def offset_ned_of(marker_offset_frd_m: ArrayLike, roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """The body-frame offset (3,) [forward, right, down] rotated into NED (3,)."""
    v = np.asarray(marker_offset_frd_m, dtype=float).reshape(3)
    return frames.R_ned_body_from_attitude(roll_rad, pitch_rad, yaw_rad) @ v


def geolocate_offset(marker_offset_frd_m: ArrayLike, lat_deg: float, lon_deg: float,
                     roll_rad: float, pitch_rad: float, yaw_rad: float,
                     alt_m: float | None = None) -> GeoFix:
    """The WGS84 position of a marker seen at `marker_offset_frd_m` (3,) metres
    in the body FRD frame of a vehicle at (lat_deg, lon_deg[, alt_m]) with
    attitude roll, pitch, yaw (radians; yaw = heading, clockwise from north)."""
    geodesy.check_lat_lon(lat_deg, lon_deg)
    for name, a in (("roll", roll_rad), ("pitch", pitch_rad), ("yaw", yaw_rad)):
        if not math.isfinite(a):
            raise InputError(f"{name} must be a finite angle, got {a}")
    north, east, down = (float(x) for x in offset_ned_of(marker_offset_frd_m, roll_rad, pitch_rad, yaw_rad))
    lat, lon = geodesy.offset_ned(lat_deg, lon_deg, north, east)
    bearing = frames.wrap_360(math.degrees(math.atan2(east, north))) if (north or east) else 0.0
    return GeoFix(lat, lon, north, east, down, math.hypot(north, east), bearing,
                  None if alt_m is None else alt_m - down)


def geolocate_spherical(marker_offset_frd_m: ArrayLike, lat_deg: float, lon_deg: float,
                        roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float]:
    """Reference: the same fix through the thesis's spherical formula
    (eqs. 3.4.24, 3.4.25) with the correct bearing. Returns (lat_deg, lon_deg)."""
    geodesy.check_lat_lon(lat_deg, lon_deg)
    north, east, _ = offset_ned_of(marker_offset_frd_m, roll_rad, pitch_rad, yaw_rad)
    bearing = math.degrees(math.atan2(east, north))
    return geodesy.destination_spherical(lat_deg, lon_deg, bearing, math.hypot(north, east))


def geojson(fixes: list[tuple[dict[str, Any], GeoFix]], vehicle: dict[str, Any] | None = None) -> dict[str, Any]:
    """A GeoJSON FeatureCollection: one Point per (properties, fix), plus the
    vehicle's position when `vehicle` = {lat, lon, alt_m?, ...} is given.
    Coordinates are [lon, lat(, alt)] as GeoJSON (RFC 7946) wants."""
    feats = []
    if vehicle is not None:
        coords = [vehicle["lon"], vehicle["lat"]] + ([vehicle["alt_m"]] if vehicle.get("alt_m") is not None else [])
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": coords},
                      "properties": {"kind": "vehicle", **{k: v for k, v in vehicle.items() if k not in ("lat", "lon")}}})
    for props, fix in fixes:
        coords = [round(fix.lon_deg, 9), round(fix.lat_deg, 9)] + ([round(fix.alt_m, 3)] if fix.alt_m is not None else [])
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": coords},
                      "properties": {"kind": "marker", **props, **fix.to_json()}})
    return {"type": "FeatureCollection", "features": feats}
