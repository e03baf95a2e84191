"""The heading target of the simulated copter, like ArduCopter's auto_yaw (ArduCopter/autoyaw.cpp):
hold, a fixed turn (CONDITION_YAW: Mode::AutoYaw::set_fixed_yaw), face the next waypoint or the
course (WP_YAW_BEHAVIOR), or a rate (SET_POSITION_TARGET yaw_rate, lapsing like GUID_TIMEOUT).
Angles radians, clockwise from north; the target is slewed at ATC_SLEW_YAW."""

from __future__ import annotations

import math
from enum import Enum, auto

import numpy as np

from markercli import frames
from sim.config import SimSpec
from sim.control import sqrt_controller
from sim.copter_params import POS_YAW_MIN_SPEED_FRACTION
from markercli.mavlink.protocol import mavlink

RATE_TIMEOUT_S = 3.0


class YawMode(Enum):
    HOLD = auto()     # keep the heading target
    FIXED = auto()    # turn by `remaining` (CONDITION_YAW)
    LOOK = auto()     # face a bearing (WP_YAW_BEHAVIOR 1, 2)
    COURSE = auto()   # face along the course flown (WP_YAW_BEHAVIOR 3)
    TRAVEL = auto()   # GUIDED default (WP_YAW_BEHAVIOR 1, 2): face the desired velocity when moving
    RATE = auto()     # turn at a rate (SET_POSITION_TARGET yaw_rate)


class YawControl:
    """Heading target and how it moves (see the module docstring)."""

    def __init__(self, spec: SimSpec, heading_rad: float):
        self.spec = spec
        self.target = heading_rad
        self.mode = YawMode.HOLD
        self.remaining = 0.0      # FIXED: what is left to turn (signed, rad)
        self.rate = self.slew_rad_s
        self.rate_cmd = 0.0       # RATE: rad/s
        self.rate_until = 0.0
        self.look = 0.0           # LOOK: the bearing to face (rad)

    @property
    def slew_rad_s(self) -> float:
        return math.radians(self.spec.yaw_rate_deg_s)

    def hold(self, heading_rad: float) -> None:
        self.mode, self.target = YawMode.HOLD, heading_rad

    def condition_yaw(self, angle_deg: float, rate_deg_s: float, direction: float, relative: float) -> int:
        """MAV_CMD_CONDITION_YAW (GCS_MAVLINK_Copter::handle_MAV_CMD_CONDITION_YAW): MAV_RESULT."""
        if not (math.isfinite(angle_deg) and 0.0 <= angle_deg <= 360.0) or relative not in (0.0, 1.0):
            return mavlink.MAV_RESULT_FAILED
        if not math.isfinite(rate_deg_s) or rate_deg_s < 0 or not math.isfinite(direction):
            return mavlink.MAV_RESULT_FAILED
        self.fixed(math.radians(angle_deg), math.radians(rate_deg_s), int(np.sign(direction)), bool(relative))
        return mavlink.MAV_RESULT_ACCEPTED

    def fixed(self, angle_rad: float, rate_rad_s: float, direction: int, relative: bool) -> None:
        if relative:
            offset = angle_rad * (-1.0 if direction < 0 else 1.0)
        else:
            offset = frames.wrap_pi(angle_rad - self.target)
            if direction < 0 and offset > 0:
                offset -= 2 * math.pi
            elif direction > 0 and offset < 0:
                offset += 2 * math.pi
        self.mode = YawMode.FIXED
        self.remaining = offset
        # Mode::AutoYaw::set_fixed_yaw_rad: the turn rate asked for, at most ATC_SLEW_YAW
        self.rate = min(rate_rad_s, self.slew_rad_s) if rate_rad_s > 0 else self.slew_rad_s

    def look_at(self, bearing_rad: float) -> None:
        """WP_YAW_BEHAVIOR: 1/2 face the next waypoint, 3 face along the course flown."""
        self.mode = YawMode.COURSE if self.spec.wp_yaw_behavior == 3 else YawMode.LOOK
        self.look = bearing_rad
        self.rate = self.slew_rad_s

    def default_for_target(self) -> None:
        """A GUIDED target without yaw or yaw rate: ModeGuided::set_yaw_state_rad falls back to
        auto_yaw.set_mode_to_default (ArduCopter/autoyaw.cpp, WP_YAW_BEHAVIOR): 0 hold, 1 and 2
        LOOK_AT_NEXT_WP = the position controller's yaw, i.e. along the desired velocity once it
        exceeds 5 % of the maximum speed (AC_PosControl::calculate_yaw_and_rate_yaw), 3 the course."""
        behavior = self.spec.wp_yaw_behavior
        if behavior == 0:
            self.mode = YawMode.HOLD
            return
        self.mode = YawMode.COURSE if behavior == 3 else YawMode.TRAVEL
        self.rate = self.slew_rad_s

    def from_target(self, yaw_rad: float | None, yaw_rate: float | None, relative: bool, heading_rad: float,
                    time_s: float) -> None:
        """The yaw or yaw rate of a SET_POSITION_TARGET (relative in body frames)."""
        if yaw_rad is not None and math.isfinite(yaw_rad):
            target = heading_rad + yaw_rad if relative else yaw_rad
            self.fixed(frames.wrap_pi(target) % (2 * math.pi), 0.0, 0, False)
        elif yaw_rate is not None and math.isfinite(yaw_rate):
            lim = self.slew_rad_s
            self.mode, self.rate_cmd = YawMode.RATE, min(max(yaw_rate, -lim), lim)
            self.rate_until = time_s + RATE_TIMEOUT_S

    def rate_ff(self) -> float:
        """Heading-rate feed-forward (rad/s) for the attitude controller."""
        if self.mode == YawMode.FIXED and abs(self.remaining) > 1e-3:
            return math.copysign(self.rate, self.remaining)
        if self.mode == YawMode.RATE:
            return self.rate_cmd
        return 0.0

    def update(self, dt: float, heading_rad: float, landed: bool, v_ref_ned: np.ndarray, time_s: float) -> None:
        if landed:
            self.target = heading_rad
            return
        if self.mode == YawMode.FIXED and self.remaining != 0.0:
            step = math.copysign(min(abs(self.remaining), self.rate * dt), self.remaining)
            self.target = frames.wrap_pi(self.target + step)
            self.remaining -= step
            if abs(self.remaining) < 1e-9:
                self.remaining = 0.0
        elif self.mode in (YawMode.LOOK, YawMode.COURSE, YawMode.TRAVEL):
            # turn toward the leg's bearing (or the course / the desired velocity, when moving)
            # at the yaw slew rate
            speed = math.hypot(v_ref_ned[0], v_ref_ned[1])
            if self.mode == YawMode.TRAVEL:
                if speed <= POS_YAW_MIN_SPEED_FRACTION * self.spec.wpnav_speed_mps:
                    return
                self.look = math.atan2(v_ref_ned[1], v_ref_ned[0])
            elif self.mode == YawMode.COURSE and speed > 1.0:
                self.look = math.atan2(v_ref_ned[1], v_ref_ned[0])
            err = frames.wrap_pi(self.look - self.target)
            self.target = frames.wrap_pi(self.target + math.copysign(min(abs(err), self.rate * dt), err))
        elif self.mode == YawMode.RATE:
            if time_s > self.rate_until:
                self.mode = YawMode.HOLD
            else:
                self.target = frames.wrap_pi(self.target + self.rate_cmd * dt)


class YawShaper:
    """The attitude controller's input shaping of the heading (AC_AttitudeControl::
    input_thrust_vector_heading -> input_shaping_angle, libraries/AC_AttitudeControl/
    AC_AttitudeControl.cpp): the commanded heading is followed at a rate of the heading rate
    plus sqrt_controller(error, 1 / ATC_INPUT_TC, ATC_ACCEL_Y_MAX), within ATC_SLEW_YAW, changed
    at most at ATC_ACCEL_Y_MAX. What the vehicle's attitude loop then tracks (rad, rad/s)."""

    def __init__(self, heading_rad: float, input_tc_s: float, accel_max_rad_s2: float, slew_rad_s: float):
        self.input_tc_s, self.accel_max, self.slew = input_tc_s, accel_max_rad_s2, slew_rad_s
        self.heading = heading_rad
        self.rate = 0.0

    def reset(self, heading_rad: float) -> None:
        self.heading, self.rate = heading_rad, 0.0

    def update(self, dt: float, target_rad: float, target_rate: float) -> None:
        err = frames.wrap_pi(target_rad - self.heading)
        desired = target_rate + math.copysign(
            sqrt_controller(abs(err), 1.0 / max(self.input_tc_s, 0.01), self.accel_max), err)
        desired = min(max(desired, -self.slew), self.slew)
        self.rate += min(max(desired - self.rate, -self.accel_max * dt), self.accel_max * dt)
        step = self.rate * dt
        if abs(step) > abs(err) and abs(target_rate) < 1e-9:  # arrive, do not overshoot a held heading
            step, self.rate = err, 0.0
        self.heading = frames.wrap_pi(self.heading + step)
