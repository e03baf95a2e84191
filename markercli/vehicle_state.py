"""The vehicle's state as the link reports it and the mission controller reads it (one type for both:
the controller must not import the link, and the link must not import the mission)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class VehicleState:
    """The newest vehicle state. Angles radians, lat/lon degrees, altitudes metres.

    rel_alt_m: above home (GLOBAL_POSITION_INT.relative_alt). v_ned_mps: (3,) ground velocity
    (m/s). yaw_rate_rps: body yaw rate (ATTITUDE.yawspeed), None when unknown. time_s: vehicle
    time (s since boot) of the position.
    """

    time_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    rel_alt_m: float
    v_ned_mps: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    mode: str
    armed: bool
    yaw_rate_rps: float | None = None

    @property
    def ground_speed_mps(self) -> float:
        return math.hypot(self.v_ned_mps[0], self.v_ned_mps[1])
