"""Search plans, the QGC WPL 110 plan file, and geofence checks (pure: no I/O but files).

Plans are lists of :class:`Waypoint` in metres north/east of home at an
altitude above home, plus their WGS84 position. The thesis's plan (ch. 5.1)
is five MAV_CMD_NAV_WAYPOINT items on a square of side 8 m around the start:
the four corners and back to the first. The lawnmower plan sweeps a
rectangle with lines spaced by the camera's ground footprint at the search
altitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from markercli import geodesy
from markercli.config import Camera, MissionConfig, SearchArea
from markercli.errors import InputError
from markercli.fileio import atomic_write_text

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3


@dataclass(frozen=True)
class Waypoint:
    """A search waypoint: north_m, east_m from home, rel_alt_m above home,
    and its WGS84 lat/lon (degrees)."""

    north_m: float
    east_m: float
    rel_alt_m: float
    lat_deg: float
    lon_deg: float
    hold_s: float = 0.0


def _wp(home_lat: float, home_lon: float, north: float, east: float, alt: float) -> Waypoint:
    lat, lon = geodesy.offset_ned(home_lat, home_lon, north, east)
    return Waypoint(float(north), float(east), float(alt), lat, lon)


def square_plan(home_lat_deg: float, home_lon_deg: float, altitude_m: float, side_m: float = 8.0,
                centre_ne_m: tuple[float, float] = (0.0, 0.0)) -> list[Waypoint]:
    """The thesis's search square: 5 waypoints, the corners of a square of side
    `side_m` centred on `centre_ne_m` (metres from home), clockwise from the
    north-east corner, and back to it."""
    if side_m <= 0 or altitude_m <= 0:
        raise InputError("square side and altitude must be positive")
    h = side_m / 2.0
    cn, ce = centre_ne_m
    corners = [(h, h), (-h, h), (-h, -h), (h, -h), (h, h)]
    return [_wp(home_lat_deg, home_lon_deg, cn + n, ce + e, altitude_m) for n, e in corners]


def camera_footprint_m(camera: Camera, altitude_m: float) -> tuple[float, float]:
    """(width_m, height_m) of the ground seen by a down-looking camera at `altitude_m`:
    the image width and height through the focal lengths (pinhole, flat ground)."""
    if altitude_m <= 0:
        raise InputError("altitude must be positive")
    return altitude_m * camera.width / camera.fx, altitude_m * camera.height / camera.fy


def line_spacing_m(camera: Camera, altitude_m: float, overlap: float = 0.3) -> float:
    """Distance between lawnmower lines: the narrower footprint side times (1 - overlap),
    so the sweep covers the area whichever way the image is turned."""
    w, h = camera_footprint_m(camera, altitude_m)
    return min(w, h) * (1.0 - overlap)


def lawnmower_plan(home_lat_deg: float, home_lon_deg: float, altitude_m: float, area: SearchArea,
                   spacing_m: float, start_ne_m: tuple[float, float] = (0.0, 0.0)) -> list[Waypoint]:
    """Back-and-forth lines running north-south across `area`, `spacing_m` apart,
    the first and last half a spacing inside the east/west edges. The sweep starts at
    the corner nearest `start_ne_m` (metres from home: where the vehicle is)."""
    if spacing_m <= 0:
        raise InputError("lawnmower line spacing must be positive")
    width = area.east_max_m - area.east_min_m
    n_lines = max(1, math.ceil(width / spacing_m))
    step = width / n_lines
    best = None
    for west_first in (True, False):
        for south_first in (True, False):
            pts = []
            for i in range(n_lines):
                k = i if west_first else n_lines - 1 - i
                e = area.east_min_m + step * (k + 0.5)
                up = (i % 2 == 0) == south_first
                ns = (area.north_min_m, area.north_max_m) if up else (area.north_max_m, area.north_min_m)
                pts += [(ns[0], e), (ns[1], e)]
            d = math.hypot(pts[0][0] - start_ne_m[0], pts[0][1] - start_ne_m[1])
            if best is None or d < best[0] - 1e-9:
                best = (d, pts)
    return [_wp(home_lat_deg, home_lon_deg, n, e, altitude_m) for n, e in best[1]]


def plan_for(mission: MissionConfig, home_lat_deg: float, home_lon_deg: float, camera: Camera,
             start_ne_m: tuple[float, float] = (0.0, 0.0)) -> list[Waypoint]:
    """The search plan a mission config asks for: the square around home, or the lawnmower
    over `area` from its corner nearest `start_ne_m` (the footprint assumes a down-looking camera)."""
    if mission.pattern == "square":
        return square_plan(home_lat_deg, home_lon_deg, mission.altitude_m, mission.square_side_m)
    spacing = line_spacing_m(camera, mission.altitude_m, mission.footprint_overlap)
    return lawnmower_plan(home_lat_deg, home_lon_deg, mission.altitude_m, mission.area, spacing, start_ne_m)


def research_shift_m(mission: MissionConfig, camera: Camera) -> float:
    """How far the second search pass moves the tracks to each side (m): half a line spacing."""
    return line_spacing_m(camera, mission.altitude_m, mission.footprint_overlap) / 2.0


def research_plan(mission: MissionConfig, home_lat_deg: float, home_lon_deg: float, camera: Camera,
                  start_ne_m: tuple[float, float] = (0.0, 0.0)) -> list[Waypoint]:
    """The second search pass, flown when the first ends without the marker.

    The first pass sees a strip of about the narrower footprint side around the track it
    *thinks* it flies; a GPS error moves the real track, and a marker near the strip's edge on
    the wrong side is never in view (bench/approach_realistic.py: a 0.8 m drift on a 1.2 m
    strip; bench/approach_sitl.py: ArduCopter SITL with 1.8 m of drift while its receiver
    reported well under 1 m, so the reported accuracy cannot size the shift). The second pass
    flies the tracks again shifted to both sides by d = half a line spacing, the widest shift
    that leaves no gap between the two passes' strips:

    - square: the square shrunk and grown by d on every side (side - 2d, then side + 2d; the
      inner one is left out if nothing is left of it);
    - lawnmower: the lines half a spacing from the first pass's (between them and on both
      east/west edges of the area), the lines d longer at both ends.

    Together the passes see a marker up to d + half a footprint from the planned track, whatever
    the drift up to about d."""
    spacing = line_spacing_m(camera, mission.altitude_m, mission.footprint_overlap)
    d = research_shift_m(mission, camera)
    alt = mission.altitude_m
    if mission.pattern == "square":
        side = mission.square_side_m
        plan = square_plan(home_lat_deg, home_lon_deg, alt, side - 2 * d) if side - 2 * d > 0.5 else []
        return plan + square_plan(home_lat_deg, home_lon_deg, alt, side + 2 * d)
    a = mission.area
    width = a.east_max_m - a.east_min_m
    step = width / max(1, math.ceil(width / spacing))
    shifted = SearchArea(north_min_m=a.north_min_m - d, north_max_m=a.north_max_m + d,
                         east_min_m=a.east_min_m - step / 2, east_max_m=a.east_max_m + step / 2)
    return lawnmower_plan(home_lat_deg, home_lon_deg, alt, shifted, step * (1 + 1e-9), start_ne_m)


# ---------------------------------------------------------------------------
# QGC WPL 110
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class WplItem:
    """One line of a QGC WPL 110 file."""

    seq: int
    current: int
    frame: int
    command: int
    params: tuple[float, float, float, float]
    lat_deg: float
    lon_deg: float
    alt_m: float
    autocontinue: int = 1


def wpl_items(home_lat_deg: float, home_lon_deg: float, home_alt_m: float, plan: list[Waypoint],
              speed_mps: float | None = None) -> list[WplItem]:
    """Item 0 = home (MAV_FRAME_GLOBAL, altitude AMSL); with `speed_mps` a
    MAV_CMD_DO_CHANGE_SPEED (ground speed) next; then one NAV_WAYPOINT per plan
    point (MAV_FRAME_GLOBAL_RELATIVE_ALT)."""
    items = [WplItem(0, 1, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, (0, 0, 0, 0), home_lat_deg, home_lon_deg, home_alt_m)]
    if speed_mps is not None:
        items.append(WplItem(1, 0, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_DO_CHANGE_SPEED, (1, speed_mps, -1, 0),
                             0.0, 0.0, 0.0))
    for w in plan:
        items.append(WplItem(len(items), 0, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_WAYPOINT, (w.hold_s, 0, 0, 0),
                             w.lat_deg, w.lon_deg, w.rel_alt_m))
    return items


def wpl_text(items: list[WplItem]) -> str:
    """The QGC WPL 110 text (tab-separated, as QGroundControl and Mission Planner write it).
    Not ``pymavlink.mavwp``: its ``save`` writes every number with ``%f`` (6 decimals: latitude
    and longitude to ~0.1 m, not this file's 8) and not atomically, and its reader names no file
    or line in its errors (:func:`read_wpl` refuses with both)."""
    lines = ["QGC WPL 110"]
    for it in items:
        fields = [it.seq, it.current, it.frame, it.command, *(f"{p:.8f}" for p in it.params),
                  f"{it.lat_deg:.8f}", f"{it.lon_deg:.8f}", f"{it.alt_m:.6f}", it.autocontinue]
        lines.append("\t".join(str(f) for f in fields))
    return "\n".join(lines) + "\n"


def write_wpl(path: str | Path, items: list[WplItem]) -> Path:
    """Write a QGC WPL 110 file atomically."""
    return atomic_write_text(path, wpl_text(items))


def read_wpl(path: str | Path) -> list[WplItem]:
    """Parse a QGC WPL 110 file (InputError naming the line for anything malformed)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read waypoint file ({exc})") from exc
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines or not lines[0].startswith("QGC WPL 110"):
        raise InputError(f"{p}: not a QGC WPL 110 file (first line must be 'QGC WPL 110')")
    items = []
    for n, ln in enumerate(lines[1:], start=2):
        f = ln.split("\t") if "\t" in ln else ln.split()
        if len(f) != 12:
            raise InputError(f"{p}: line {n}: expected 12 fields, got {len(f)}")
        try:
            items.append(WplItem(int(f[0]), int(f[1]), int(f[2]), int(f[3]),
                                 tuple(float(x) for x in f[4:8]), float(f[8]), float(f[9]), float(f[10]),
                                 int(float(f[11]))))
        except ValueError as exc:
            raise InputError(f"{p}: line {n}: {exc}") from None
    return items


# ---------------------------------------------------------------------------
# geofence
# ---------------------------------------------------------------------------


def fence_problem(north_m: float, east_m: float, rel_alt_m: float, max_distance_m: float,
                  min_altitude_m: float, max_altitude_m: float = math.inf) -> str | None:
    """Why a target (metres from home, altitude above home) is outside the fence, or None."""
    if not all(math.isfinite(v) for v in (north_m, east_m, rel_alt_m)):
        return "target is not a finite position"
    d = math.hypot(north_m, east_m)
    if d > max_distance_m:
        return f"target {d:.1f} m from home is beyond max_distance_m {max_distance_m:g} m"
    if rel_alt_m < min_altitude_m - 1e-6:
        return f"target altitude {rel_alt_m:.2f} m is below min_altitude_m {min_altitude_m:g} m"
    if rel_alt_m > max_altitude_m + 1e-6:
        return f"target altitude {rel_alt_m:.2f} m is above max_altitude_m {max_altitude_m:g} m"
    return None


def plan_fence_problem(plan: list[Waypoint], max_distance_m: float, min_altitude_m: float,
                       max_altitude_m: float = math.inf) -> str | None:
    """The first waypoint outside the fence, as a reason, or None."""
    for i, w in enumerate(plan, start=1):
        why = fence_problem(w.north_m, w.east_m, w.rel_alt_m, max_distance_m, min_altitude_m, max_altitude_m)
        if why:
            return f"search waypoint {i}: {why}"
    return None


def plan_ne(plan: list[Waypoint]) -> np.ndarray:
    """(N, 2) north, east of the plan's waypoints."""
    return np.array([[w.north_m, w.east_m] for w in plan], dtype=float).reshape(-1, 2)
