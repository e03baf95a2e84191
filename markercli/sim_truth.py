"""Simulator ground truth for the fly logs (the CLI wires it in; fly.py never sees a world).

:class:`SimTruth` turns a simulator's truth callable (returning a record with
time_s, p_ned_m, v_ned_mps, R_ned_body, armed, mode, or that tuple) and the
world's markers into what :class:`markercli.fly.FlightTruth` asks for: true_*
telemetry columns, the true final errors for summary.json, the true markers for
flight.png. Nothing here imports the simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from markercli import frames
from markercli.config import MarkersConfig


@dataclass(frozen=True)
class TruthMarker:
    """A marker's true place in the simulator: metres from home, yaw of its +X (deg, from north)."""

    marker_id: int
    north_m: float
    east_m: float
    yaw_deg: float


def truth_tuple(t) -> tuple:
    """(time_s, p_ned_m, v_ned_mps, R_ned_body, armed, mode) of a simulator truth record or tuple."""
    if hasattr(t, "p_ned_m"):
        return (t.time_s, np.asarray(t.p_ned_m), np.asarray(t.v_ned_mps), np.asarray(t.R_ned_body), t.armed, t.mode)
    return tuple(t)


def markers_from_world(world) -> MarkersConfig:
    """A markers config matching a simulator world: its first marker's dictionary,
    each marker's size, any id wanted."""
    if not world.markers:
        return MarkersConfig()
    d = world.markers[0].dictionary
    same = [m for m in world.markers if m.dictionary == d]
    return MarkersConfig(dictionary=d, size_m=same[0].size_m, sizes_m={m.id: m.size_m for m in same})


def truth_markers_of(world) -> list[TruthMarker]:
    """The world's markers as TruthMarker (metres from home, yaw of +X from north)."""
    return [TruthMarker(m.id, m.north_m, m.east_m, m.yaw_deg) for m in world.markers]


class SimTruth:
    """truth: the simulator's truth callable; markers: the world's true markers; source: where the
    truth comes from, for summary.json ("simulator": the embedded one; "SIMSTATE": read over MAVLink)."""

    def __init__(self, truth: Callable[[], Any], markers: list[TruthMarker], source: str = "simulator"):
        self.truth = truth
        self.markers = list(markers)
        self.source = source

    @classmethod
    def of_world(cls, truth: Callable[[], Any], world) -> SimTruth:
        return cls(truth, truth_markers_of(world))

    def row(self) -> dict:
        t, p, _v, R, _armed, _mode = truth_tuple(self.truth())
        return {"true_t_s": t, "true_north_m": p[0], "true_east_m": p[1], "true_down_m": p[2],
                "true_yaw_deg": frames.wrap_360(math.degrees(frames.attitude_from_R_ned_body(R)[2]))}

    def markers_ne(self) -> list[tuple[float, float]]:
        return [(tm.north_m, tm.east_m) for tm in self.markers]

    def summary(self, marker_id: int | None, estimate_ne: tuple[float, float] | None) -> dict:
        """The vehicle's true pose, and its errors against the marker flown to (the confirmed
        id, else the nearest marker)."""
        _t, p, _v, R, armed, mode = truth_tuple(self.truth())
        yaw = math.degrees(frames.attitude_from_R_ned_body(R)[2])
        out: dict[str, Any] = {"source": self.source, "vehicle_north_m": float(p[0]), "vehicle_east_m": float(p[1]),
                               "vehicle_down_m": float(p[2]), "vehicle_yaw_deg": frames.wrap_360(yaw),
                               "armed": bool(armed), "mode": mode}
        if not self.markers:
            return out
        tm = next((m for m in self.markers if m.marker_id == marker_id), None)
        if tm is None:
            tm = min(self.markers, key=lambda m: math.hypot(m.north_m - p[0], m.east_m - p[1]))
        est_err = (float(math.hypot(estimate_ne[0] - tm.north_m, estimate_ne[1] - tm.east_m))
                   if estimate_ne is not None else None)
        out.update({"marker_id": tm.marker_id, "marker_north_m": tm.north_m, "marker_east_m": tm.east_m,
                    "horizontal_error_m": float(math.hypot(p[0] - tm.north_m, p[1] - tm.east_m)),
                    "yaw_error_deg": frames.wrap_180(yaw - tm.yaw_deg), "estimate_error_m": est_err})
        return out
