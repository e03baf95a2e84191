"""A survey (`markercli fly --survey`): every marker seen, its repeated sightings fused into one
position with an uncertainty, as a ground-control-point list (GeoJSON, CSV).

A sighting is one frame's geolocation of one marker, in local NED metres from home (north, east,
down; the vehicle's pose at the frame's capture time, :func:`markercli.fly.marker_fixes`). The
sightings of an id are fused robustly (:func:`fuse`): the coordinate-wise median, sightings farther
than a gate from it rejected as outliers (a wrong pose, a bad frame), the mean of the rest.

``sigma_m`` is the **1-sigma horizontal** uncertainty of the fused position, in metres: the
radial RMS error (DRMS, sqrt(sigma_north^2 + sigma_east^2)), so about 63 % to 68 % of surveyed
markers lie within sigma_m of the truth and 95 % or more within 2 x sigma_m. It combines

- the spread of the sightings: their radial RMS scatter over sqrt(independent looks), a look
  being the sightings of one LOOK_S window (consecutive frames share their GPS error and pose
  geometry, so 30 frames of one second are not 30 independent measurements);
- the receiver's horizontal accuracy (GPS_RAW_INT h_acc, taken as a 1-sigma radial error) when
  known: a GPS bias moves every sighting alike and no number of frames averages it out;
- a range-proportional pose bias (POSE_BIAS_REL of the mean camera-to-marker distance): a focal
  length or marker size slightly off scales every sighting's offset alike.

markercli has no per-sighting error model beyond these; the spread stands for the random part.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from markercli import geodesy
from markercli.errors import InputError
from markercli.fileio import atomic_write_text

#: sightings within one window of this many seconds are one independent look (see the module doc)
LOOK_S = 0.5
#: the range-proportional pose bias (fraction of the camera-to-marker distance, 1-sigma)
POSE_BIAS_REL = 0.01
#: a sighting farther than this many sigmas (per axis) from the others is an outlier (a wrong pose
#: is metres off; 4 sigma: 0.03 % of a 2-D Gaussian's sightings lie beyond it)
REJECT_K = 4.0
#: ... but never closer than this (m): a tight cluster must not reject its own jitter
MIN_GATE_M = 0.1
#: a marker counts as surveyed (named in flight) from this many sightings
MIN_SIGHTINGS = 3


@dataclass(frozen=True)
class SurveySighting:
    """One frame's geolocation of marker `marker_id`: metres north, east and down of home (local NED;
    down_m None: the vehicle's altitude unknown), distance_m from the camera (None: unknown),
    gps_h_acc_m the receiver's reported accuracy then (None: unknown)."""

    time_s: float
    marker_id: int
    north_m: float
    east_m: float
    down_m: float | None = None
    distance_m: float | None = None
    gps_h_acc_m: float | None = None


@dataclass(frozen=True)
class SurveyMarker:
    """A surveyed marker: the fused position (metres from home and WGS84; alt_m AMSL, None if unknown),
    sigma_m (1-sigma horizontal, metres: see the module doc), the sightings used and rejected,
    spread_m (the radial RMS scatter of the sightings used) and the independent looks among them."""

    marker_id: int
    north_m: float
    east_m: float
    down_m: float | None
    lat_deg: float
    lon_deg: float
    alt_m: float | None
    sigma_m: float
    sightings: int
    rejected: int
    spread_m: float
    looks: int

    def row(self) -> dict[str, Any]:
        """The marker for summary.json (rounded: mm, 1e-9 deg)."""
        return {"id": self.marker_id, "lat_deg": round(self.lat_deg, 9), "lon_deg": round(self.lon_deg, 9),
                "alt_m": None if self.alt_m is None else round(self.alt_m, 3),
                "north_m": round(self.north_m, 3), "east_m": round(self.east_m, 3),
                "sigma_m": round(self.sigma_m, 3), "sightings": self.sightings, "rejected": self.rejected,
                "spread_m": round(self.spread_m, 3), "looks": self.looks}


def _inliers(ne: np.ndarray) -> np.ndarray:
    """Mask of the sightings (n, 2) within the gate: REJECT_K robust sigmas (per axis) of their
    coordinate-wise median (the median radius of a 2-D Gaussian is 1.1774 sigma), then again
    around the mean of those with the sigma of their own scatter (the median's is noisy in a few
    sightings and would cut a Gaussian's tail)."""
    if len(ne) < 3:
        return np.ones(len(ne), dtype=bool)
    r = np.hypot(*(ne - np.median(ne, axis=0)).T)
    keep = r <= max(REJECT_K * float(np.median(r)) / 1.1774, MIN_GATE_M)
    if keep.sum() >= 2:
        c = ne[keep].mean(axis=0)
        r = np.hypot(*(ne - c).T)
        sigma = math.sqrt(float(np.sum(r[keep] ** 2)) / (2 * (keep.sum() - 1)))
        keep = r <= max(REJECT_K * sigma, MIN_GATE_M)
    return keep


def fuse(sightings: Iterable[SurveySighting], home: tuple[float, float, float]) -> SurveyMarker:
    """One marker's sightings (all of one id) fused into one estimate; home = (lat_deg, lon_deg,
    alt_m AMSL) of the local NED origin. InputError for no sightings or mixed ids."""
    rows = list(sightings)
    if not rows:
        raise InputError("no sightings to fuse")
    ids = {s.marker_id for s in rows}
    if len(ids) != 1:
        raise InputError(f"sightings of several markers fused as one: ids {sorted(ids)}")
    ne = np.array([(s.north_m, s.east_m) for s in rows], dtype=float)
    keep = _inliers(ne)
    used = [s for s, k in zip(rows, keep) if k]
    n, e = (float(x) for x in ne[keep].mean(axis=0))
    downs = [s.down_m for s in used if s.down_m is not None]
    down = float(np.mean(downs)) if downs else None
    spread = float(np.sqrt(np.mean(np.sum((ne[keep] - (n, e)) ** 2, axis=1)) * len(used) / max(len(used) - 1, 1)))
    looks = len({math.floor(s.time_s / LOOK_S) for s in used})
    h_acc = [s.gps_h_acc_m for s in used if s.gps_h_acc_m is not None]
    gps = float(np.sqrt(np.mean(np.square(h_acc)))) if h_acc else 0.0
    dist = [s.distance_m for s in used if s.distance_m is not None]
    pose = POSE_BIAS_REL * float(np.mean(dist)) if dist else 0.0
    sigma = math.sqrt(spread * spread / looks + gps * gps + pose * pose)
    lat, lon = geodesy.offset_ned(home[0], home[1], n, e)
    return SurveyMarker(next(iter(ids)), n, e, down, lat, lon, None if down is None else home[2] - down,
                        sigma, len(used), len(rows) - len(used), spread, looks)


class Survey:
    """The sightings of one flight, by id; home = (lat_deg, lon_deg, alt_m AMSL) of the local NED origin."""

    def __init__(self, home: tuple[float, float, float], min_sightings: int = MIN_SIGHTINGS):
        self.home = tuple(home)
        self.min_sightings = min_sightings
        self.by_id: dict[int, list[SurveySighting]] = {}

    def add(self, s: SurveySighting) -> SurveyMarker | None:
        """Take one sighting; the marker's estimate when this sighting makes it surveyed (its
        min_sightings-th), else None."""
        rows = self.by_id.setdefault(s.marker_id, [])
        rows.append(s)
        return fuse(rows, self.home) if len(rows) == self.min_sightings else None

    def markers(self) -> list[SurveyMarker]:
        """Every marker seen at least min_sightings times, fused, by id."""
        return [fuse(rows, self.home) for i, rows in sorted(self.by_id.items()) if len(rows) >= self.min_sightings]

    def summary(self, markers: list[SurveyMarker] | None = None) -> dict[str, Any]:
        """summary.json's survey block: how many markers were found, each one's row, and the ids seen
        too few times to count."""
        ms = self.markers() if markers is None else markers
        few = sorted(i for i, rows in self.by_id.items() if len(rows) < self.min_sightings)
        return {"markers_found": len(ms), "ids": [m.marker_id for m in ms], "min_sightings": self.min_sightings,
                "sigma": "1-sigma horizontal (radial RMS) uncertainty, metres",
                "markers": {str(m.marker_id): m.row() for m in ms}, "seen_too_few_times": few}


def geojson(markers: list[SurveyMarker]) -> dict[str, Any]:
    """A GeoJSON FeatureCollection (RFC 7946: [lon, lat(, alt)]) of one Point per surveyed marker."""
    feats = []
    for m in markers:
        coords = [round(m.lon_deg, 9), round(m.lat_deg, 9)] + ([round(m.alt_m, 3)] if m.alt_m is not None else [])
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": coords},
                      "properties": {"id": m.marker_id, "sightings": m.sightings, "sigma_m": round(m.sigma_m, 3),
                                     "alt": None if m.alt_m is None else round(m.alt_m, 3),
                                     "rejected": m.rejected, "north_m": round(m.north_m, 3),
                                     "east_m": round(m.east_m, 3)}})
    return {"type": "FeatureCollection", "features": feats}


CSV_COLUMNS = ("id", "lat_deg", "lon_deg", "alt_m", "sigma_m", "sightings")


def csv_text(markers: list[SurveyMarker]) -> str:
    """survey.csv: one row per surveyed marker (alt_m empty when unknown)."""
    lines = [",".join(CSV_COLUMNS)]
    for m in markers:
        alt = "" if m.alt_m is None else f"{m.alt_m:.3f}"
        lines.append(f"{m.marker_id},{m.lat_deg:.9f},{m.lon_deg:.9f},{alt},{m.sigma_m:.3f},{m.sightings}")
    return "\n".join(lines) + "\n"


def write(folder: str | Path, markers: list[SurveyMarker]) -> list[Path]:
    """survey.geojson and survey.csv in `folder` (a flight's own log folder), each written atomically.
    OSError or InputError from the writer when one cannot be written."""
    import json

    folder = Path(folder)
    return [atomic_write_text(folder / "survey.geojson", json.dumps(geojson(markers), indent=1) + "\n"),
            atomic_write_text(folder / "survey.csv", csv_text(markers))]
