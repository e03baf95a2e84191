"""mission.yaml: the search-and-approach mission of ``markercli fly`` (read by markercli.mission_controller)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from markercli.config.base import PositiveFloat, Strict, load_model

class SearchArea(Strict):
    """A rectangle for the lawnmower search, metres north/east of home."""

    north_min_m: float = -10.0
    north_max_m: float = 10.0
    east_min_m: float = -10.0
    east_max_m: float = 10.0

    @model_validator(mode="after")
    def _order(self) -> SearchArea:
        if self.north_max_m <= self.north_min_m or self.east_max_m <= self.east_min_m:
            raise ValueError("north_max_m/east_max_m must be larger than north_min_m/east_min_m")
        return self


class StateTimeouts(Strict):
    """Longest time (vehicle seconds) each state of `markercli fly` may take."""

    connect_s: PositiveFloat = 60.0
    takeoff_s: PositiveFloat = 60.0
    search_s: PositiveFloat = 300.0
    approach_gps_s: PositiveFloat = 60.0
    approach_visual_s: PositiveFloat = 90.0
    align_s: PositiveFloat = 30.0
    descend_s: PositiveFloat = 60.0
    land_s: PositiveFloat = 90.0
    reacquire_s: PositiveFloat = 30.0
    rtl_s: PositiveFloat = 120.0


SafeAction = Literal["hold", "rtl", "land", "loiter"]


class MissionConfig(Strict):
    """mission.yaml: the search-and-approach mission of `markercli fly` (thesis ch. 5 defaults).

    Lengths metres, angles degrees, times vehicle seconds.
    """

    #: the search altitude above home, metres, or "auto": the highest at which the smallest wanted marker
    #: stays at or above the detector's guaranteed side (markercli.search_altitude), within
    #: min_altitude_m .. max_altitude_m; fly resolves it to a number before it flies
    altitude_m: PositiveFloat | Literal["auto"] = 4.0
    pattern: Literal["square", "lawnmower"] = "square"
    square_side_m: PositiveFloat = 8.0
    area: SearchArea = SearchArea()
    footprint_overlap: float = Field(0.3, ge=0, lt=0.95)
    speed_mps: PositiveFloat = 2.0
    confirm_frames: int = Field(3, ge=1, le=100)
    gate_m: PositiveFloat = 1.0
    tolerance_m: PositiveFloat = 0.10
    yaw_tolerance_deg: PositiveFloat = 3.0
    final_altitude_m: PositiveFloat = 2.0
    max_step_m: PositiveFloat = 3.0
    land: bool = False
    link_timeout_s: PositiveFloat = 3.0
    #: safe actions (hold: BRAKE then GUIDED position hold; rtl; land; loiter: needs a pilot's throttle)
    failsafe: SafeAction = "hold"
    on_interrupt: SafeAction = "hold"
    on_abort: SafeAction = "hold"
    max_distance_m: PositiveFloat = 100.0
    min_altitude_m: float = Field(1.0, ge=0)
    max_altitude_m: PositiveFloat = 120.0
    lost_frames: int = Field(10, ge=1)
    timeouts: StateTimeouts = StateTimeouts()

    @field_validator("altitude_m", mode="before")
    @classmethod
    def _altitude(cls, v: Any) -> Any:
        if isinstance(v, str) and v.strip().lower() == "auto":
            return "auto"
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"must be a height in metres (a number above 0) or 'auto', not {v!r}")
        if v <= 0:
            raise ValueError(f"must be above 0 m (or 'auto'), not {v:g}")
        return v

    @property
    def auto_altitude(self) -> bool:
        """True while altitude_m is 'auto' (not yet resolved by markercli.search_altitude.resolve)."""
        return self.altitude_m == "auto"

    @model_validator(mode="before")
    @classmethod
    def _retired_keys(cls, data: Any) -> Any:
        # settle_s (a wait after each correction) was never read: the approach geolocates every
        # frame from the pose at its time, so it measures while moving and needs no wait
        if isinstance(data, dict) and "settle_s" in data:
            raise ValueError("settle_s: no longer a mission setting (the approach measures while the vehicle "
                             "moves and waits for it to stop only to converge): delete the line")
        return data

    @model_validator(mode="after")
    def _heights(self) -> MissionConfig:
        if self.auto_altitude:  # the rest is checked against the altitude fly chooses (search_altitude.resolve)
            if self.max_altitude_m < self.min_altitude_m:
                raise ValueError(f"altitude_m auto: max_altitude_m {self.max_altitude_m:g} is below "
                                 f"min_altitude_m {self.min_altitude_m:g}")
            if self.final_altitude_m > self.max_altitude_m:
                raise ValueError("final_altitude_m must not be above max_altitude_m")
            if self.min_altitude_m > self.final_altitude_m and not self.land:
                raise ValueError("min_altitude_m must not be above final_altitude_m")
            return self._reach()
        if self.final_altitude_m > self.altitude_m:
            raise ValueError("final_altitude_m must not be above altitude_m")
        if self.min_altitude_m > self.final_altitude_m and not self.land:
            raise ValueError("min_altitude_m must not be above final_altitude_m")
        if self.min_altitude_m > self.altitude_m:
            raise ValueError("min_altitude_m must not be above altitude_m")
        if self.altitude_m > self.max_altitude_m:
            raise ValueError(f"altitude_m {self.altitude_m:g} is above max_altitude_m {self.max_altitude_m:g}")
        return self._reach()

    def _reach(self) -> MissionConfig:
        reach = self.search_reach_m()
        if reach > self.max_distance_m:
            raise ValueError(f"the {self.pattern} search reaches {reach:.1f} m from home, beyond "
                             f"max_distance_m {self.max_distance_m:g}: the fence cannot hold it")
        return self

    def search_reach_m(self) -> float:
        """Farthest distance from home (m) the search pattern can take the vehicle: the
        square's corners, or the lawnmower area's farthest corner."""
        if self.pattern == "square":
            return self.square_side_m / 2.0 * math.sqrt(2.0)
        a = self.area
        return max(math.hypot(n, e) for n in (a.north_min_m, a.north_max_m) for e in (a.east_min_m, a.east_max_m))


def load_mission(path: str | Path) -> MissionConfig:
    return load_model(MissionConfig, path, "mission")
