"""AUTO mode: the uploaded mission, run like ArduCopter's ModeAuto + AP_Mission.

Mission item 0 is home (AP_Mission keeps home at index 0). Supported: NAV_WAYPOINT (hold
time, lat/lon/alt 0 = current), NAV_TAKEOFF, NAV_LOITER_TIME, NAV_LOITER_UNLIM,
NAV_RETURN_TO_LAUNCH, NAV_LAND, CONDITION_YAW, DO_CHANGE_SPEED. At the end of the mission
the vehicle holds position in AUTO (or disarms if landed), like ModeAuto's exit_mission.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, auto
from typing import TYPE_CHECKING, Protocol

import numpy as np

from markercli.mavlink.protocol import (ABSOLUTE_ALT_FRAMES, GLOBAL_FRAMES, MissionItem, mavlink)

if TYPE_CHECKING:
    from sim.ap_types import Events
    from sim.config import SimSpec, WorldConfig
    from sim.control import FlightController

NAV_COMMANDS = {
    mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_LAND,
}
DO_COMMANDS = {mavlink.MAV_CMD_CONDITION_YAW, mavlink.MAV_CMD_DO_CHANGE_SPEED}
WPNAV_YAW_DIST_MIN_M = 2.0


def check_mission_item(item: MissionItem) -> int:
    """MAV_MISSION_RESULT for an uploaded item (MAV_MISSION_ACCEPTED if it is usable)."""
    if item.command not in NAV_COMMANDS and item.command not in DO_COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.command in NAV_COMMANDS and item.seq > 0:
        if item.frame not in GLOBAL_FRAMES and item.command != mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        if not (math.isfinite(item.lat_deg) and -90.0 <= item.lat_deg <= 90.0):
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not (math.isfinite(item.lon_deg) and -180.0 <= item.lon_deg <= 180.0):
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        z = item.alt_m
        if not math.isfinite(z) or (item.frame not in ABSOLUTE_ALT_FRAMES and z < 0) or abs(z) > 10000:
            return mavlink.MAV_MISSION_INVALID_PARAM7
        if not (math.isfinite(item.param1) and item.param1 >= 0):
            return mavlink.MAV_MISSION_INVALID_PARAM1
    if item.command == mavlink.MAV_CMD_CONDITION_YAW and not (0.0 <= item.param1 <= 360.0):
        return mavlink.MAV_MISSION_INVALID_PARAM1
    return mavlink.MAV_MISSION_ACCEPTED


class NavKind(Enum):
    GOTO = auto()        # fly to a point (waypoint, take-off, loiter), then hold
    RTL = auto()         # NAV_RETURN_TO_LAUNCH: the RTL state machine
    LAND_GOTO = auto()   # NAV_LAND: fly over the point first
    LANDING = auto()     # NAV_LAND: descending


@dataclass
class NavState:
    """The running NAV command."""

    item: MissionItem
    kind: NavKind
    landing: bool = False
    hold_until: float | None = None
    xy: np.ndarray | None = None


class _Rtl(Protocol):
    def start(self) -> None: ...
    def run(self, p: np.ndarray) -> None: ...


class MissionVehicle(Protocol):
    """What AUTO needs of the vehicle that runs it (:class:`sim.autopilot.Autopilot` is one):
    its state, its flight controller's reference and the moves the mission items ask for."""

    world: WorldConfig
    spec: SimSpec
    fc: FlightController
    events: Events
    rtl: _Rtl
    home_ned: np.ndarray
    landed: bool
    auto_armed: bool

    @property
    def time_s(self) -> float: ...
    @property
    def taking_off(self) -> bool: ...
    def text(self, text: str, severity: int = ...) -> None: ...
    def local_of(self, lat_deg: float, lon_deg: float) -> np.ndarray: ...
    def hold_here(self) -> None: ...
    def start_takeoff(self, alt_m: float) -> None: ...
    def fixed_yaw(self, angle_rad: float, rate_rad_s: float, direction: int, relative: bool) -> None: ...
    def look_at(self, bearing_rad: float) -> None: ...
    def land_step(self, xy: np.ndarray) -> None: ...


class AutoMission:
    """Runs the mission of a :class:`MissionVehicle` (the :class:`~sim.autopilot.Autopilot`) in AUTO."""

    def __init__(self, ap: MissionVehicle):
        self.ap = ap
        self.items: list[MissionItem] = []
        self.current = 0
        self.nav: NavState | None = None
        self.done = False

    # ---- state
    def restart_if_complete(self) -> None:
        """AP_Mission::start_or_resume with MIS_RESTART 0: a finished mission starts again at 1."""
        if self.done:
            self.done = False
            self.set_current(1)

    def set_current(self, seq: int) -> None:
        self.current = seq
        self.ap.events.mission_current_changed = True
        self.nav = None
        self.done = False

    def enter(self) -> None:
        self.done = False
        if self.current < 1 or self.current >= len(self.items):
            self.set_current(1)
        self.nav = None

    @property
    def landing(self) -> bool:
        return self.nav is not None and self.nav.landing

    def finish_landing(self) -> None:
        """Touch-down of a NAV_LAND / NAV_RETURN_TO_LAUNCH: reached, mission over."""
        if self.nav is not None:
            self.ap.events.reached.append(self.nav.item.seq)
        self.nav = None
        self.done = True

    # ---- running
    def run(self, p: np.ndarray) -> None:
        ap = self.ap
        if self.done or not ap.auto_armed:
            return
        while self.nav is None:
            if self.current >= len(self.items):
                self.done = True
                ap.text("Mission complete")
                if not ap.landed:
                    ap.hold_here()
                return
            item = self.items[self.current]
            if item.command in DO_COMMANDS:
                self._do_command(item)
                self._advance()
                continue
            self.nav = self._start_nav(item, p)
        self._continue_nav(p)

    def _advance(self) -> None:
        self.set_current(self.current + 1)

    def _do_command(self, item: MissionItem) -> None:
        ap = self.ap
        if item.command == mavlink.MAV_CMD_CONDITION_YAW:
            rate = math.radians(item.param2) if math.isfinite(item.param2) and item.param2 > 0 else 0.0
            direction = int(np.sign(item.param3)) if math.isfinite(item.param3) else 0
            ap.fixed_yaw(math.radians(item.param1), rate, direction, item.param4 == 1.0)
        elif item.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and item.param2 > 0:
            ap.fc.ref.speed_xy = min(float(item.param2), 20.0)

    def item_target(self, item: MissionItem, p: np.ndarray) -> np.ndarray:
        """Local NED of a mission item's location (0 lat/lon/alt = the current one)."""
        ap = self.ap
        if item.has_location():
            loc = ap.local_of(item.lat_deg, item.lon_deg)
            north, east = loc[0], loc[1]
        else:
            north, east = p[0], p[1]
        if item.alt_m == 0 and item.command != mavlink.MAV_CMD_NAV_TAKEOFF:
            down = p[2]
        elif item.frame in ABSOLUTE_ALT_FRAMES:
            down = -(item.alt_m - ap.world.home.alt_m)
        else:
            down = ap.home_ned[2] - item.alt_m
        return np.array([north, east, down])

    def _start_nav(self, item: MissionItem, p: np.ndarray) -> NavState:
        ap = self.ap
        ref = ap.fc.ref
        c = item.command
        if c == mavlink.MAV_CMD_NAV_TAKEOFF:
            target = self.item_target(item, p)
            if ap.landed:
                ap.start_takeoff(max(ap.home_ned[2] - target[2], 0.5))
            else:
                ref.set_destination(np.array([ref.p[0], ref.p[1], min(target[2], ref.p[2])]))
            return NavState(item, NavKind.GOTO)
        if c in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_CMD_NAV_LOITER_UNLIM):
            target = self.item_target(item, p)
            ref.set_destination(target)
            d = target[:2] - ref.p[:2]
            if ap.spec.wp_yaw_behavior in (1, 2, 3) and math.hypot(*d) >= WPNAV_YAW_DIST_MIN_M:
                ap.look_at(math.atan2(d[1], d[0]))
            return NavState(item, NavKind.GOTO)
        if c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            ap.rtl.start()
            return NavState(item, NavKind.RTL, landing=True)
        if c == mavlink.MAV_CMD_NAV_LAND:
            target = self.item_target(item, p)
            if not item.has_location():
                target[:2] = ref.p[:2]
            ref.set_destination(np.array([target[0], target[1], ref.p[2]]))
            return NavState(item, NavKind.LAND_GOTO, landing=True, xy=target[:2].copy())
        return NavState(item, NavKind.GOTO)

    def _continue_nav(self, p: np.ndarray) -> None:
        ap = self.ap
        n = self.nav
        ref = ap.fc.ref
        c = n.item.command
        if n.kind == NavKind.GOTO:
            if n.hold_until is None and not ap.taking_off:
                dist = float(np.linalg.norm(p - ref.dest)) if ref.dest is not None else 0.0
                if ref.reached(0.05) and dist < ap.spec.wpnav_radius_m:
                    ap.events.reached.append(n.item.seq)
                    if c == mavlink.MAV_CMD_NAV_TAKEOFF:
                        ap.text("Takeoff complete")
                    hold = n.item.param1 if c in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME) \
                        else 0.0
                    if c == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
                        hold = math.inf
                    n.hold_until = ap.time_s + hold
            if n.hold_until is not None and ap.time_s >= n.hold_until:
                self._advance()
        elif n.kind == NavKind.RTL:
            ap.rtl.run(p)
        elif n.kind == NavKind.LAND_GOTO:
            if ref.reached(0.1):
                n.kind = NavKind.LANDING
        elif n.kind == NavKind.LANDING:
            ap.land_step(n.xy)
