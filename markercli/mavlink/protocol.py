"""The MAVLink contract between a ground station (markercli fly) and an ArduCopter-like vehicle.

Both ends import this module: the client (:mod:`markercli.mavlink_link`) and the simulated
vehicle (:mod:`sim.mavlink_endpoint`, :mod:`sim.autopilot`), so a field means the same on both
sides. Every meaning here is taken from ArduPilot's source or common.xml; docs/sim.md has the
conformance table that names the ArduPilot function behind each row.

No import-time side effects: the MAVLink 2 dialect module is imported directly
(``pymavlink.dialects.v20.ardupilotmega``); nothing sets ``MAVLINK20`` in the environment.
A pymavlink *connection* that speaks MAVLink 2 comes from
:func:`markercli.mavlink.connections.open_connection`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from pymavlink.dialects.v20 import ardupilotmega as dialect

#: the dialect module (message classes, enums, constants); MAVLink 2 wire format
mavlink = dialect


class CopterMode(IntEnum):
    """ArduCopter flight modes: HEARTBEAT.custom_mode, DO_SET_MODE param2.

    From ArduCopter/mode.h, ``enum class Mode::Number : uint8_t`` (the numbers are part of
    the MAVLink contract and never change). Not built from pymavlink's
    ``mavutil.mode_mapping_acm``: importing mavutil sets ``MAVLINK_DIALECT`` in the environment
    and loads the MAVLink 1 ``all`` dialect (the side effects this module avoids), and its table
    keeps numbers mode.h retired (8 POSITION, 10 OF_LOITER). tests/unit/test_mavlink_protocol.py
    checks every mode here against that table.
    """

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21
    FLOWHOLD = 22
    FOLLOW = 23
    ZIGZAG = 24
    SYSTEMID = 25
    AUTOROTATE = 26
    AUTO_RTL = 27
    TURTLE = 28

    @classmethod
    def of(cls, mode: str | int | CopterMode) -> CopterMode:
        """The mode for a name ('LOITER', case-insensitive) or number; ValueError if unknown."""
        if isinstance(mode, str):
            try:
                return cls[mode.strip().upper()]
            except KeyError:
                raise ValueError(f"unknown ArduCopter mode {mode!r}") from None
        return cls(int(mode))


#: modes in which ArduCopter's pilot throttle sets the climb rate (get_pilot_desired_climb_rate):
#: with no RC the throttle is low and the copter descends (mode_loiter.cpp, mode_althold.cpp, mode_poshold.cpp)
PILOT_THROTTLE_MODES = frozenset({CopterMode.ALT_HOLD, CopterMode.LOITER, CopterMode.POSHOLD})
#: modes that hold position and height with no pilot input (mode_guided.cpp, mode_brake.cpp)
NO_PILOT_HOLD_MODES = frozenset({CopterMode.GUIDED, CopterMode.BRAKE})

MAV_FRAME_BODY_OFFSET_NED = 9  # deprecated in common.xml, still what ArduPilot expects for body offsets

# ---------------------------------------------------------------------------- units


def deg_to_e7(deg: float) -> int:
    """Degrees -> the int32 degE7 of MISSION_ITEM_INT / GLOBAL_POSITION_INT / COMMAND_INT x, y."""
    return int(round(float(deg) * 1e7))


def e7_to_deg(e7: int | float) -> float:
    return float(e7) * 1e-7


def m_to_mm(m: float) -> int:
    return int(round(float(m) * 1000.0))


def mm_to_m(mm: int | float) -> float:
    return float(mm) / 1000.0


def mps_to_cmps(v: float) -> int:
    return int(round(float(v) * 100.0))


def cmps_to_mps(v: int | float) -> float:
    return float(v) / 100.0


def rad_to_cdeg(rad: float) -> int:
    """Heading (rad, clockwise from north) -> 0..35999 centidegrees (GLOBAL_POSITION_INT.hdg)."""
    return int(round(math.degrees(rad) % 360.0 * 100.0)) % 36000


# ---------------------------------------------------------------------------- SET_POSITION_TARGET type masks
_M = mavlink
_POS = _M.POSITION_TARGET_TYPEMASK_X_IGNORE | _M.POSITION_TARGET_TYPEMASK_Y_IGNORE | _M.POSITION_TARGET_TYPEMASK_Z_IGNORE
_VEL = _M.POSITION_TARGET_TYPEMASK_VX_IGNORE | _M.POSITION_TARGET_TYPEMASK_VY_IGNORE | _M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
_ACC = _M.POSITION_TARGET_TYPEMASK_AX_IGNORE | _M.POSITION_TARGET_TYPEMASK_AY_IGNORE | _M.POSITION_TARGET_TYPEMASK_AZ_IGNORE


@dataclass(frozen=True)
class TargetFields:
    """Which fields of a SET_POSITION_TARGET_* the vehicle uses (decoded type_mask).

    ArduCopter (GCS_MAVLink_Copter.cpp, handle_message_set_position_target_local_ned /
    _global_int) treats a group as used when none of its three IGNORE bits is set.
    """

    position: bool
    velocity: bool
    acceleration: bool
    force: bool
    yaw: bool
    yaw_rate: bool


def type_mask(*, position: bool = False, velocity: bool = False, acceleration: bool = False,
              yaw: bool = False, yaw_rate: bool = False) -> int:
    """The type_mask that uses exactly these groups (everything else ignored)."""
    mask = 0
    for used, bits in ((position, _POS), (velocity, _VEL), (acceleration, _ACC),
                       (yaw, _M.POSITION_TARGET_TYPEMASK_YAW_IGNORE),
                       (yaw_rate, _M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)):
        if not used:
            mask |= bits
    return mask


def decode_type_mask(mask: int) -> TargetFields:
    return TargetFields(position=not mask & _POS, velocity=not mask & _VEL, acceleration=not mask & _ACC,
                        force=bool(mask & _M.POSITION_TARGET_TYPEMASK_FORCE_SET),
                        yaw=not mask & _M.POSITION_TARGET_TYPEMASK_YAW_IGNORE,
                        yaw_rate=not mask & _M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


#: position only: ignore velocity, acceleration, yaw, yaw rate
TYPE_MASK_POSITION_ONLY = type_mask(position=True)

LOCAL_FRAMES = frozenset({_M.MAV_FRAME_LOCAL_NED, _M.MAV_FRAME_LOCAL_OFFSET_NED, _M.MAV_FRAME_BODY_NED,
                          MAV_FRAME_BODY_OFFSET_NED})
BODY_FRAMES = frozenset({_M.MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED})
GLOBAL_FRAMES = frozenset({
    _M.MAV_FRAME_GLOBAL, _M.MAV_FRAME_GLOBAL_INT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, _M.MAV_FRAME_GLOBAL_TERRAIN_ALT, _M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})
ABSOLUTE_ALT_FRAMES = frozenset({_M.MAV_FRAME_GLOBAL, _M.MAV_FRAME_GLOBAL_INT})
RELATIVE_ALT_FRAMES = frozenset({_M.MAV_FRAME_GLOBAL_RELATIVE_ALT, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
TERRAIN_ALT_FRAMES = frozenset({_M.MAV_FRAME_GLOBAL_TERRAIN_ALT, _M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})

# ---------------------------------------------------------------------------- mission items


@dataclass(frozen=True)
class MissionItem:
    """One mission item (MISSION_ITEM_INT): lat/lon degrees, alt metres in `frame`.

    seq: its index in the mission (0 = home, AP_Mission keeps home at index 0).
    """

    command: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    frame: int = _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    autocontinue: int = 1
    seq: int = 0

    @classmethod
    def from_message(cls, msg) -> MissionItem:
        """From a received MISSION_ITEM_INT (x, y degE7) or legacy MISSION_ITEM (x, y degrees)."""
        if msg.get_type() == "MISSION_ITEM_INT":
            lat, lon = e7_to_deg(msg.x), e7_to_deg(msg.y)
        else:
            lat, lon = float(msg.x), float(msg.y)
        return cls(msg.command, lat, lon, float(msg.z), msg.frame, msg.param1, msg.param2, msg.param3,
                   msg.param4, msg.autocontinue, msg.seq)

    def has_location(self) -> bool:
        """False for lat = lon = 0: ArduCopter then uses the current position (AP_Mission, mode_auto.cpp)."""
        return not (self.lat_deg == 0.0 and self.lon_deg == 0.0)

    def int_fields(self) -> tuple:
        """(frame, command, autocontinue, p1, p2, p3, p4, x degE7, y degE7, z) for mission_item_int_send."""
        return (self.frame, self.command, self.autocontinue, self.param1, self.param2, self.param3, self.param4,
                _safe_e7(self.lat_deg), _safe_e7(self.lon_deg), float(self.alt_m))


def _safe_e7(deg: float) -> int:
    return deg_to_e7(deg) if math.isfinite(deg) and abs(deg) <= 180.0 else 2**31 - 1


def send_mission_item_int(mav, target_system: int, target_component: int, item: MissionItem, current: int) -> None:
    """MISSION_ITEM_INT for `item` (mission_type MISSION)."""
    mav.mission_item_int_send(target_system, target_component, item.seq, *item.int_fields()[:2], current,
                              *item.int_fields()[2:], _M.MAV_MISSION_TYPE_MISSION)


# ---------------------------------------------------------------------------- commands


@dataclass(frozen=True)
class Command:
    """A MAV_CMD and its seven parameters, as COMMAND_LONG carries them (param5/6 lat/lon degrees)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int | None = None  # COMMAND_INT's frame (None: it came as COMMAND_LONG)

    def send_long(self, mav, target_system: int, target_component: int, confirmation: int = 0) -> None:
        mav.command_long_send(target_system, target_component, self.command, min(confirmation, 255), *self.params)

    def send_int(self, mav, target_system: int, target_component: int, frame: int) -> None:
        p = self.params
        mav.command_int_send(target_system, target_component, frame, self.command, 0, 0, p[0], p[1], p[2], p[3],
                             _safe_e7(p[4]), _safe_e7(p[5]), p[6])

    @classmethod
    def from_message(cls, msg) -> Command:
        """From a received COMMAND_LONG or COMMAND_INT (x, y degE7 -> degrees)."""
        if msg.get_type() == "COMMAND_INT":
            return cls(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, e7_to_deg(msg.x),
                                     e7_to_deg(msg.y), float(msg.z)), msg.frame)
        return cls(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                                 msg.param7))


def _cmd(command: int, *params: float) -> Command:
    return Command(command, tuple(float(p) for p in (list(params) + [0.0] * (7 - len(params)))))


#: ArduPilot's magic number in COMPONENT_ARM_DISARM param2 that forces (dis)arming (AP_Arming, GCS_Common.cpp
#: handle_command_component_arm_disarm)
FORCE_MAGIC = 21196.0


def arm_disarm(arm: bool, force: bool = False) -> Command:
    return _cmd(_M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, FORCE_MAGIC if force else 0.0)


def takeoff(alt_m: float) -> Command:
    """NAV_TAKEOFF: param7 altitude above home (m); yaw NaN = keep (ArduCopter ignores params 1-6 in GUIDED)."""
    return _cmd(_M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m)


def set_mode(mode: str | int | CopterMode) -> Command:
    """DO_SET_MODE with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and the copter mode number."""
    return _cmd(_M.MAV_CMD_DO_SET_MODE, _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(CopterMode.of(mode)))


def mission_start() -> Command:
    """MISSION_START with param1 = param2 = 0: ArduCopter DENIES any other first/last item
    (GCS_MAVLink_Copter.cpp, handle_MAV_CMD_MISSION_START)."""
    return _cmd(_M.MAV_CMD_MISSION_START, 0, 0)


def condition_yaw(angle_deg: float, rate_dps: float, direction: int, relative: bool) -> Command:
    return _cmd(_M.MAV_CMD_CONDITION_YAW, angle_deg, rate_dps, direction, 1.0 if relative else 0.0)


def set_message_interval(msg_id: int, hz: float) -> Command:
    return _cmd(_M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)


def request_message(msg_id: int) -> Command:
    return _cmd(_M.MAV_CMD_REQUEST_MESSAGE, msg_id)


def change_speed(speed_mps: float, speed_type: int = 1) -> Command:
    return _cmd(_M.MAV_CMD_DO_CHANGE_SPEED, speed_type, speed_mps, -1)


def return_to_launch() -> Command:
    return _cmd(_M.MAV_CMD_NAV_RETURN_TO_LAUNCH)


def land() -> Command:
    return _cmd(_M.MAV_CMD_NAV_LAND)


@dataclass(frozen=True)
class ArmRequest:
    arm: bool | None      # None: param1 neither 0 nor 1 (ArduPilot answers DENIED... see parse)
    force: bool


def parse_arm_disarm(c: Command) -> ArmRequest:
    p1 = c.params[0]
    arm = True if p1 == 1.0 else (False if p1 == 0.0 else None)
    return ArmRequest(arm, abs(c.params[1] - FORCE_MAGIC) < 0.5)


def parse_set_mode(c: Command) -> CopterMode | None:
    """The requested mode, or None when the custom-mode flag is missing or the number unknown."""
    if not math.isfinite(c.params[0]) or not int(c.params[0]) & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    try:
        return CopterMode(int(c.params[1])) if math.isfinite(c.params[1]) else None
    except ValueError:
        return None


def parse_mission_start(c: Command) -> tuple[float, float]:
    """(first item, last item); ArduCopter supports only (0, 0). NaN counts as non-zero."""
    return c.params[0], c.params[1]


def mission_start_params_supported(c: Command) -> bool:
    first, last = parse_mission_start(c)
    return first == 0.0 and last == 0.0


@dataclass(frozen=True)
class YawRequest:
    angle_deg: float
    rate_dps: float
    direction: int        # -1 ccw, 1 cw, 0 shortest
    relative: bool | None  # None: param4 neither 0 nor 1


def parse_condition_yaw(c: Command) -> YawRequest:
    p = c.params
    rel = True if p[3] == 1.0 else (False if p[3] == 0.0 else None)
    direction = int(math.copysign(1, p[2])) if math.isfinite(p[2]) and p[2] != 0 else 0
    return YawRequest(p[0], p[1], direction, rel)


def parse_takeoff_alt_m(c: Command) -> float:
    return float(c.params[6])


@dataclass(frozen=True)
class Location:
    """lat/lon degrees, alt metres in `frame` (from param5/6/7 or COMMAND_INT x/y/z)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    frame: int

    def valid_latlon(self) -> bool:
        return (math.isfinite(self.lat_deg) and math.isfinite(self.lon_deg) and -90 <= self.lat_deg <= 90
                and -180 <= self.lon_deg <= 180)


def command_location(c: Command, default_frame: int = _M.MAV_FRAME_GLOBAL_RELATIVE_ALT) -> Location:
    return Location(c.params[4], c.params[5], c.params[6], c.frame if c.frame is not None else default_frame)


# ---------------------------------------------------------------------------- results


def result_name(result: int) -> str:
    """'ACCEPTED', 'DENIED', ... for a MAV_RESULT value."""
    e = _M.enums["MAV_RESULT"].get(result)
    return e.name.replace("MAV_RESULT_", "") if e is not None else f"result {result}"


def command_name(cmd: int) -> str:
    e = _M.enums["MAV_CMD"].get(cmd)
    return e.name if e is not None else f"command {cmd}"


def mission_result_name(t: int) -> str:
    e = _M.enums["MAV_MISSION_RESULT"].get(t)
    return e.name.replace("MAV_MISSION_", "") if e is not None else f"result {t}"


# ---------------------------------------------------------------------------- LANDING_TARGET


@dataclass(frozen=True)
class LandingTarget:
    """A target sighting in the body FRD frame: line of sight (3,) (any length) and distance m (0 = unknown)."""

    los_frd: tuple[float, float, float]
    distance_m: float


def send_landing_target(mav, angle_x_rad: float, angle_y_rad: float, distance_m: float,
                        p_body_target_m: tuple[float, float, float] | None = None, time_usec: int = 0) -> None:
    """LANDING_TARGET in MAV_FRAME_BODY_FRD: angles of the target from the camera centre (x right,
    y down, radians), distance > 0, optional FRD position (position_valid = 1).

    AC_PrecLand_Companion::handle_msg (libraries/AC_PrecLand/AC_PrecLand_Companion.cpp) uses the
    angles and distance when position_valid is 0 (older versions) or the x/y/z position in
    MAV_FRAME_BODY_FRD when it is 1."""
    x, y, z = p_body_target_m if p_body_target_m is not None else (0.0, 0.0, 0.0)
    mav.landing_target_send(time_usec, 0, _M.MAV_FRAME_BODY_FRD, float(angle_x_rad), float(angle_y_rad),
                            max(float(distance_m), 0.01), 0.0, 0.0, float(x), float(y), float(z),
                            [1.0, 0.0, 0.0, 0.0], _M.LANDING_TARGET_TYPE_VISION_FIDUCIAL,
                            1 if p_body_target_m is not None else 0)


def decode_landing_target(msg) -> LandingTarget | None:
    """The sighting a LANDING_TARGET carries, or None when it is malformed (dropped like no sighting)."""
    values = [msg.angle_x, msg.angle_y, msg.distance, msg.x, msg.y, msg.z]
    if not all(math.isfinite(v) for v in values) or msg.distance < 0:
        return None
    if not (abs(msg.angle_x) < math.pi / 2 and abs(msg.angle_y) < math.pi / 2):
        return None
    if getattr(msg, "position_valid", 0) == 1:
        # AC_PrecLand_Companion::handle_msg: BODY_FRD only, and the distance must be positive
        if msg.frame != _M.MAV_FRAME_BODY_FRD or not msg.distance > 0:
            return None
        return LandingTarget((float(msg.x), float(msg.y), float(msg.z)), float(msg.distance))
    # camera x right / y down angles -> FRD: forward = -tan(angle_y), right = tan(angle_x), down = 1
    return LandingTarget((-math.tan(msg.angle_y), math.tan(msg.angle_x), 1.0), float(msg.distance))


# ---------------------------------------------------------------------------- EKF / SYS_STATUS

#: EKF_STATUS_REPORT flags a GPS-navigating EKF sets (AP_NavEKF3_Outputs.cpp, send_status_report)
EKF_READY_FLAGS = (_M.EKF_ATTITUDE | _M.EKF_VELOCITY_HORIZ | _M.EKF_POS_HORIZ_ABS | _M.EKF_POS_VERT_ABS)
EKF_NAV_FLAGS = (EKF_READY_FLAGS | _M.EKF_VELOCITY_VERT | _M.EKF_POS_HORIZ_REL | _M.EKF_POS_VERT_AGL
                 | _M.EKF_PRED_POS_HORIZ_REL | _M.EKF_PRED_POS_HORIZ_ABS)
#: before GPS is used: attitude and height, constant-position mode
EKF_NO_GPS_FLAGS = _M.EKF_ATTITUDE | _M.EKF_VELOCITY_VERT | _M.EKF_POS_VERT_ABS | _M.EKF_CONST_POS_MODE


def ekf_uses_gps(flags: int) -> bool:
    """Attitude, velocity and absolute position good and not in constant-position mode."""
    bad = _M.EKF_UNINITIALIZED | _M.EKF_CONST_POS_MODE
    return (flags & EKF_READY_FLAGS) == EKF_READY_FLAGS and not flags & bad


SYS_STATUS_SENSORS = (
    _M.MAV_SYS_STATUS_SENSOR_3D_GYRO | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | _M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | _M.MAV_SYS_STATUS_SENSOR_GPS
    | _M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | _M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | _M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | _M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | _M.MAV_SYS_STATUS_AHRS | _M.MAV_SYS_STATUS_PREARM_CHECK)


def sys_status_health(gps_ok: bool, ahrs_ok: bool, prearm_ok: bool) -> int:
    health = SYS_STATUS_SENSORS & ~(_M.MAV_SYS_STATUS_SENSOR_GPS | _M.MAV_SYS_STATUS_AHRS
                                    | _M.MAV_SYS_STATUS_PREARM_CHECK)
    if gps_ok:
        health |= _M.MAV_SYS_STATUS_SENSOR_GPS
    if ahrs_ok:
        health |= _M.MAV_SYS_STATUS_AHRS
    if prearm_ok:
        health |= _M.MAV_SYS_STATUS_PREARM_CHECK
    return health


# ---------------------------------------------------------------------------- RC

#: RC_CHANNELS_OVERRIDE: 0 and UINT16_MAX mean "release / ignore" (GCS_Common.cpp handle_rc_channels_override)
RC_RELEASE = (0, 65535)
#: ArduCopter's RC_OVERRIDE_TIME default: overrides lapse after 3 s without a new one (RC_Channels.cpp)
RC_OVERRIDE_TIME_S = 3.0
RC_CHANNELS = 18
