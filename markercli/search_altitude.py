"""``mission.altitude_m: auto``: search as high as the marker allows.

The search's detector finds every marker whose image is at least
:data:`GUARANTEED_SIDE_PX` across (twice :data:`markercli.pyramid.SMALL_SIDE_PX`:
from there the frame is searched at half scale, and bench/search_frames.py
found every marker of 20 px or more, real and rendered). The higher the
search, the wider the strip each track sees and the faster the area is
covered, but the smaller the marker looks. The auto altitude is the highest
at which the smallest wanted marker still makes at least that image
everywhere in the view:

    search_scale.mission_side_px(altitude_m) >= GUARANTEED_SIDE_PX

that is, the least :func:`markercli.search_scale.width_px` of the marker
anywhere in the image (corners included, lens distortion included), at any
heading, with the body tilted up to :data:`~markercli.search_scale.SEARCH_TILT_DEG`
in roll and pitch on top of the camera's mount (vehicle.yaml), and
:data:`~markercli.search_scale.ALTITUDE_MARGIN_M` higher than commanded (the
margin: the guarantee still holds 1 m above the chosen altitude, for baro
and EKF drift). The answer is rounded down to :data:`STEP_M`, capped by
``max_altitude_m``; below ``min_altitude_m`` (or ``final_altitude_m``) the
mission is refused. The lawnmower's line spacing then follows from the
camera's footprint at that altitude (missions.line_spacing_m); the square
keeps its side; the approach descends from there as at any altitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from markercli import pyramid, search_scale
from markercli.errors import ConfigError

#: the marker side (pixels) the search's detector is guaranteed to find: from 2 x SMALL_SIDE_PX the
#: frame is halved and every marker of 20 px or more is still a candidate (bench/search_frames.py)
GUARANTEED_SIDE_PX = 2.0 * pyramid.SMALL_SIDE_PX
#: the auto altitude is rounded down to this, metres
STEP_M = 0.1


@dataclass(frozen=True)
class AutoAltitude:
    """The chosen search altitude (metres above home), the smallest marker's guaranteed side there
    (pixels), that marker's size (metres) and why (one line)."""

    altitude_m: float
    side_px: float
    size_m: float
    capped: bool
    why: str


def _side_px(camera, R_body_cam, size_m: float, altitude_m: float) -> float:
    return search_scale.min_marker_side_px(camera, R_body_cam, size_m, altitude_m + search_scale.ALTITUDE_MARGIN_M,
                                           search_scale.SEARCH_TILT_DEG)


def auto_altitude(camera, R_body_cam: NDArray[np.float64], size_m: float, min_altitude_m: float,
                  max_altitude_m: float, guaranteed_side_px: float = GUARANTEED_SIDE_PX) -> AutoAltitude:
    """The highest search altitude (metres above home, a multiple of :data:`STEP_M`, within
    `min_altitude_m` .. `max_altitude_m`) at which a flat `size_m` marker is at least
    `guaranteed_side_px` across everywhere in the view (see the module's doc). camera:
    markercli Camera; R_body_cam: (3, 3) the camera's mount. ConfigError (exit 2) when the marker
    is smaller than that even at `min_altitude_m`."""
    lo = max(min_altitude_m, STEP_M)
    side_lo = _side_px(camera, R_body_cam, size_m, lo)
    margin = f"{search_scale.ALTITUDE_MARGIN_M:g} m higher for altitude error"
    if side_lo < guaranteed_side_px:
        raise ConfigError(
            f"mission altitude_m auto: a {size_m:g} m marker is only {side_lo:.1f} px across at min_altitude_m "
            f"{min_altitude_m:g} m ({margin}, tilts up to {search_scale.SEARCH_TILT_DEG:g} deg), below the "
            f"detector's guaranteed {guaranteed_side_px:g} px: no search altitude works; use a bigger marker, a "
            f"camera with a longer focal length, or give altitude_m in metres")
    side_hi = _side_px(camera, R_body_cam, size_m, max_altitude_m)
    if side_hi >= guaranteed_side_px:
        return AutoAltitude(float(max_altitude_m), side_hi, size_m, True,
                            f"search altitude {max_altitude_m:g} m (auto, capped by max_altitude_m): a {size_m:g} m "
                            f"marker is at least {side_hi:.1f} px across there, the detector needs "
                            f"{guaranteed_side_px:g} px")
    # on the STEP_M grid: the highest ok step between lo (ok) and max_altitude_m (not ok); the side
    # scales nearly as 1 / (altitude + margin), so the first two probes usually settle it
    seen: dict[int, float] = {}

    def ok(step: int) -> float | None:
        if step not in seen:
            seen[step] = _side_px(camera, R_body_cam, size_m, step * STEP_M)
        return seen[step] if seen[step] >= guaranteed_side_px else None

    good, bad = math.ceil(lo / STEP_M - 1e-9), math.floor(max_altitude_m / STEP_M + 1e-9)
    side = side_lo
    if ok(good) is None:  # lo itself off the grid: lo is ok, its step up is not
        bad = good
        good = None
    k = side_lo * (lo + search_scale.ALTITUDE_MARGIN_M)
    guess = math.floor((k / guaranteed_side_px - search_scale.ALTITUDE_MARGIN_M) / STEP_M + 1e-9) \
        if math.isfinite(k) else None
    probes = [guess, guess + 1] if guess is not None else []
    while good is not None and bad - good > 1:
        mid = probes.pop(0) if probes else (good + bad) // 2
        if not good < mid < bad:
            continue
        s_mid = ok(mid)
        if s_mid is None:
            bad = mid
        else:
            good, side = mid, s_mid
    if good is None:
        h = lo
    else:
        h, side = round(good * STEP_M, 6), seen[good]
    return AutoAltitude(h, side, size_m, False,
                        f"search altitude {h:g} m (auto): the highest at which a {size_m:g} m marker stays at least "
                        f"{guaranteed_side_px:g} px across (the detector's guaranteed size; {side:.1f} px at worst "
                        f"over the image, tilts up to {search_scale.SEARCH_TILT_DEG:g} deg, {margin})")


def smallest_marker_m(markers) -> float | None:
    """The smallest wanted marker's side (metres): markers.target_ids' sizes, else every size given."""
    sizes = [markers.size_of(i) for i in markers.target_ids] if markers.target_ids else \
        [markers.size_m, *markers.sizes_m.values()]
    sizes = [s for s in sizes if s]
    return min(sizes) if sizes else None


def resolve(mission, markers, camera, vehicle):
    """(the MissionConfig to fly, its AutoAltitude or None): `mission` as it is when its altitude_m is a
    number, else with the auto altitude in (validated again: final_altitude_m must not be above it).
    ConfigError (exit 2) in one line when no altitude works. vehicle: VehicleConfig (the mount)."""
    from pydantic import ValidationError

    from markercli.config import MissionConfig

    if not mission.auto_altitude:
        return mission, None
    size = smallest_marker_m(markers)
    if size is None:
        raise ConfigError("mission altitude_m auto: no marker size is known (markers.yaml size_m) to choose it from")
    auto = auto_altitude(camera, vehicle.R_body_cam_matrix(), size, mission.min_altitude_m, mission.max_altitude_m)
    if auto.altitude_m < mission.final_altitude_m:
        raise ConfigError(f"mission altitude_m auto: the highest search altitude a {size:g} m marker allows, "
                          f"{auto.altitude_m:g} m, is below final_altitude_m {mission.final_altitude_m:g} m: "
                          f"lower final_altitude_m or give altitude_m in metres")
    try:
        m = MissionConfig.model_validate({**mission.model_dump(), "altitude_m": auto.altitude_m})
    except ValidationError as exc:
        msg = exc.errors()[0]["msg"].removeprefix("Value error, ")
        raise ConfigError(f"mission altitude_m auto ({auto.altitude_m:g} m): {msg}") from None
    return m, auto


def summary_of(auto: AutoAltitude | None, mission) -> dict:
    """summary.json's search_altitude: the altitude flown and how it was chosen."""
    if auto is None:
        return {"altitude_m": mission.altitude_m, "chosen": "given"}
    return {"altitude_m": auto.altitude_m, "chosen": "auto", "capped_by_max_altitude_m": auto.capped,
            "marker_size_m": auto.size_m, "guaranteed_side_px": GUARANTEED_SIDE_PX,
            "least_side_px": round(auto.side_px, 2), "altitude_margin_m": search_scale.ALTITUDE_MARGIN_M,
            "tilt_deg": search_scale.SEARCH_TILT_DEG, "why": auto.why}


# ---------------------------------------------------------------------------------------------------------------
# the searched area
# ---------------------------------------------------------------------------------------------------------------


def strip_area_m2(plan_ne_m: NDArray[np.float64], strip_width_m: float, cell_m: float = 0.05) -> float:
    """Ground (m^2) within strip_width_m / 2 of the plan's track (the polyline `plan_ne_m`, (N, 2) north,
    east metres): the union of the footprint strips, each point counted once; on a `cell_m` grid."""
    p = np.asarray(plan_ne_m, float).reshape(-1, 2)
    r = strip_width_m / 2.0
    if len(p) == 0 or r <= 0:
        return 0.0
    lo, hi = p.min(axis=0) - r, p.max(axis=0) + r
    n = np.arange(lo[0] + cell_m / 2, hi[0], cell_m)
    e = np.arange(lo[1] + cell_m / 2, hi[1], cell_m)
    g = np.stack(np.meshgrid(n, e, indexing="ij"), axis=-1).reshape(-1, 2)
    inside = np.zeros(len(g), bool)
    segs = list(zip(p[:-1], p[1:])) if len(p) > 1 else [(p[0], p[0])]
    for a, b in segs:
        ab = b - a
        t = np.clip(((g - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        inside |= np.hypot(*(g - (a + t[:, None] * ab)).T) <= r
    return float(inside.sum()) * cell_m * cell_m


def track_length_m(plan_ne_m: NDArray[np.float64]) -> float:
    p = np.asarray(plan_ne_m, float).reshape(-1, 2)
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


def searched_rate(plan_ne_m, strip_width_m: float, flown_m: float, search_time_s: float) -> dict:
    """summary.json's search.area: the plan's footprint strip (strip_area_m2, overlaps once) per metre of
    its track, times the metres flown in SEARCH, per minute of SEARCH: m^2/min. A whole plan flown gives
    the plan's strip area over the search time."""
    area = strip_area_m2(plan_ne_m, strip_width_m)
    track = track_length_m(plan_ne_m)
    searched = area / track * flown_m if track > 0 else 0.0
    return {"strip_width_m": round(strip_width_m, 3), "plan_track_m": round(track, 2),
            "plan_area_m2": round(area, 2), "flown_m": round(flown_m, 2), "time_s": round(search_time_s, 2),
            "searched_area_m2": round(searched, 2),
            "area_per_min_m2": round(searched / search_time_s * 60.0, 2) if search_time_s > 0 else None}
